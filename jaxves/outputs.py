"""The output fields of a simulation, declared once.

Every place that stores or writes results (the step's outputs, ``Solution``,
``Result``, the NetCDF variables of runs and sweeps) takes its names, units
and descriptions from ``SCALARS`` (one value per saved time) and ``NODES``
(one value per node of the generating curve, n + 1 per saved time).
Units are those of the dimensionless model of the seed paper (Das et al., Sec. II):
time in t_c = a C_m / sigma_e, lengths in the equivalent radius a, the TMP in
E0 a, stresses in eps_e eps0 E0^2, the tension in mu_e a / t_c, the energy in
8 pi kappa_b.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .geometry import Shape, area, bending_energy, extents, volume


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
    Field("level", "1", "field amplitude e(t) of the step ending here (applied field e(t) E0 along +z)"),
)

NODES = (
    Field("r", "a", "radial coordinate of the generating curve, north pole to south pole"),
    Field("z", "a", "axial coordinate of the generating curve"),
    Field("tmp", "E0 a", "transmembrane potential phi_m = phi_i - phi_e at the nodes (averaged field model: "
                         "its amplitude in phase with the north pole)"),
    Field("tension", "mu_e a / t_c", "membrane tension zeta (NaN where not computed)"),
    Field("tau_n", "eps_e eps0 E0^2", "normal Maxwell traction ((T_e - T_i).n).n"),
    Field("tau_t", "eps_e eps0 E0^2", "tangential Maxwell traction ((T_e - T_i).n).t, t from north to south pole"),
)

SCALAR_NAMES = tuple(f.name for f in SCALARS)
NODE_NAMES = tuple(f.name for f in NODES)
FIELDS = {f.name: f for f in (TIME,) + SCALARS + NODES}


def scalars(r, z, tmp, level) -> dict:
    """The SCALARS of one shape (r, z) with TMP ``tmp`` and field level ``level``."""
    shape = Shape(r, z)
    height, diameter = extents(shape)  # once for both ratios
    return dict(aspect_ratio=height / diameter, pole_ratio=(z[0] - z[-1]) / diameter, tmp_pole=tmp[0],
                area=area(shape), volume=volume(shape), energy=bending_energy(shape),
                level=jnp.asarray(level, dtype=r.dtype))
