"""The output fields of a simulation, declared once.

Every place that stores or writes results (the step's outputs, ``Solution``,
``Result``, the NetCDF variables of runs and sweeps) takes its names, units
and descriptions from ``SCALARS`` (one value per saved time) and ``NODES``
(one value per node of the generating curve, n + 1 per saved time).
Units are those of the dimensionless model of the seed paper (lengths in the
equivalent radius a, the TMP in a E0, stresses in eps_e eps0 E0^2, the tension
in the viscous scale mu_e / t_c, the energy in 8 pi kappa).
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


SCALARS = (
    Field("aspect_ratio", "1", "total height over equatorial diameter, (max z - min z) / (2 max r)"),
    Field("pole_ratio", "1", "pole-to-pole length over equatorial diameter, (z_north - z_south) / (2 max r)"),
    Field("tmp_pole", "a E0", "transmembrane potential at the north pole"),
    Field("area", "a^2", "membrane area"),
    Field("volume", "a^3", "enclosed volume"),
    Field("energy", "8 pi kappa", "Helfrich bending energy"),
    Field("level", "E0", "applied field amplitude e(t) of the step that ends at this time"),
)

NODES = (
    Field("r", "a", "radial coordinate of the generating curve, north pole to south pole"),
    Field("z", "a", "axial coordinate of the generating curve"),
    Field("tmp", "a E0", "transmembrane potential phi_m"),
    Field("tension", "mu_e a / t_c", "membrane tension (Lagrange multiplier of surface incompressibility)"),
    Field("tau_n", "eps_e eps0 E0^2", "normal Maxwell traction"),
    Field("tau_t", "eps_e eps0 E0^2", "tangential Maxwell traction"),
)

SCALAR_NAMES = tuple(f.name for f in SCALARS)
NODE_NAMES = tuple(f.name for f in NODES)
FIELDS = {f.name: f for f in SCALARS + NODES}


def scalars(r, z, tmp, level) -> dict:
    """The SCALARS of one shape (r, z) with TMP ``tmp`` and field level ``level``."""
    shape = Shape(r, z)
    height, diameter = extents(shape)  # once for both ratios
    return dict(aspect_ratio=height / diameter, pole_ratio=(z[0] - z[-1]) / diameter, tmp_pole=tmp[0],
                area=area(shape), volume=volume(shape), energy=bending_energy(shape),
                level=jnp.asarray(level, dtype=r.dtype))
