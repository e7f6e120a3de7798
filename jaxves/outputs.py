"""The output fields of a simulation, declared once.

Every place that stores or writes results (the step's outputs, ``Solution``,
``Result``, the NetCDF variables of runs and sweeps) takes its names, units
and descriptions from ``SCALARS`` (one value per saved time) and ``NODES``
(one value per node of the generating curve, n + 1 per saved time).
Units are those of the dimensionless model of the seed paper (Das et al., Sec. II):
time in t_c = a C_m / sigma_e, lengths in the equivalent radius a, the TMP in
E0 a, stresses in eps_e eps0 E0^2, the tension in mu_e a / t_c, the energy in
8 pi kappa_b; ``LAB_UNITS`` gives each scale in SI (UDUNITS spelling) for a
``jaxves.units.DimensionalSetup``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

from .geometry import Shape, area, bending_energy, extents, geometry, surface_integral, volume
from .units import EPS0


class Field(NamedTuple):
    """One output field: its name, unit and a one-line description."""

    name: str
    units: str
    description: str


TIME = Field("t", "t_c", "time (units of t_c = a C_m / sigma_e)")

SCALARS = (
    Field("aspect_ratio", "1", "aspect ratio (max z - min z) / (2 max r): > 1 prolate, < 1 oblate"),
    Field("pole_ratio", "1", "pole-to-pole length over maximum diameter, (z_north - z_south) / (2 max r)"),
    Field("tmp_pole", "E0 a", "transmembrane potential phi_m at the north pole (averaged field model: its amplitude)"),
    Field("area", "a^2", "membrane area"),
    Field("volume", "a^3", "enclosed volume"),
    Field("energy", "8 pi kappa_b", "Helfrich bending energy"),
    Field("level", "E0", "field amplitude e(t) of the step ending here (applied field e(t) E0 along +z)"),
    Field("pore_fraction", "1", "area fraction of the membrane covered by pores, integral of N pi r_p^2 dA / A "
                                "(jaxves.poration; 0 without poration)"),
    Field("pore_conductance", "sigma_e a", "total conductance of the pores opened beyond the resting density, "
                                           "integral of g_p (N/N0 - 1) dA (0 without poration)"),
    Field("pore_current", "sigma_e E0 a^2", "current through those pores into the vesicle, "
                                            "integral of g_p (N/N0 - 1) |phi_m| dA / 2 (0 without poration)"),
)

NODES = (
    Field("r", "a", "radial coordinate of the generating curve, north pole to south pole"),
    Field("z", "a", "axial coordinate of the generating curve"),
    Field("tmp", "E0 a", "transmembrane potential phi_m = phi_i - phi_e at the nodes (averaged field model: "
                         "its amplitude in phase with the north pole)"),
    Field("tension", "mu_e a / t_c", "membrane tension zeta (NaN where not computed)"),
    Field("tau_n", "eps_e eps0 E0^2", "normal Maxwell traction ((T_e - T_i).n).n"),
    Field("tau_t", "eps_e eps0 E0^2", "tangential Maxwell traction ((T_e - T_i).n).t, t from north to south pole"),
    Field("log_pores", "1", "ln(N / N0): pore density over the resting density N0 of jaxves.poration "
                            "(0 without poration)"),
)

SCALAR_NAMES = tuple(f.name for f in SCALARS)
NODE_NAMES = tuple(f.name for f in NODES)
#: row of ln(N / N0) in the node fields of a step and of saved frames
LOG_PORES_ROW = NODE_NAMES.index("log_pores")
FIELDS = {f.name: f for f in (TIME,) + SCALARS + NODES}

#: laboratory units of the model's scales: scale -> (UDUNITS unit, factor from a jaxves.units.DimensionalSetup)
LAB_UNITS = {
    "t_c": ("s", lambda d: d.t_c),
    "a": ("m", lambda d: d.a),
    "a^2": ("m2", lambda d: d.a**2),
    "a^3": ("m3", lambda d: d.a**3),
    "E0": ("V m-1", lambda d: d.E0),
    "E0 a": ("V", lambda d: d.potential_scale),
    "eps_e eps0 E0^2": ("Pa", lambda d: d.eps_e * EPS0 * d.E0**2),
    "mu_e a / t_c": ("N m-1", lambda d: d.mu_e * d.a / d.t_c),
    "8 pi kappa_b": ("J", lambda d: 8 * math.pi * d.kappa_b),
    "sigma_e a": ("S", lambda d: d.sigma_e * d.a),
    "sigma_e E0 a^2": ("A", lambda d: d.sigma_e * d.E0 * d.a**2),
}


def scalars(r, z, tmp, level, log_pores, poration=None) -> dict:
    """The SCALARS of one shape (r, z) with TMP ``tmp``, field level ``level`` and pore density
    exp(log_pores) N0 (``poration``: a jaxves.Poration, or None)."""
    shape = Shape(r, z)
    height, diameter = extents(shape)  # once for both ratios
    if poration is None:
        total = area(shape)
        pores = dict(pore_fraction=jnp.zeros_like(total), pore_conductance=jnp.zeros_like(total),
                     pore_current=jnp.zeros_like(total))
    else:
        geo = geometry(shape)  # once for the four integrals
        total = surface_integral(jnp.ones_like(r), shape, geo)
        density = jnp.exp(log_pores)
        g = poration.conductance(density)
        pores = dict(pore_fraction=poration.pore_area * surface_integral(density, shape, geo) / total,
                     pore_conductance=surface_integral(g, shape, geo),
                     pore_current=0.5 * surface_integral(g * jnp.abs(tmp), shape, geo))
    return dict(aspect_ratio=height / diameter, pole_ratio=(z[0] - z[-1]) / diameter, tmp_pole=tmp[0],
                area=total, volume=volume(shape), energy=bending_energy(shape),
                level=jnp.asarray(level, dtype=r.dtype), **pores)
