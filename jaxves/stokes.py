"""Stokes flow of the two fluids driven by the membrane force (seed eq. veleqn).

Interface velocity (viscosities scaled by mu_e, force f exerted on the fluid):
    u(x0) = 1/(4 pi (1 + lam)) int G . f dA + (1 - lam)/(4 pi (1 + lam)) int u . T . n dA
with the Oseen tensor G and stresslet T (Pozrikidis 1992, eq. 5.3.9). For lam = 1
only the single layer is assembled; otherwise the second-kind equation is
solved for u. ``mobility`` is the matrix M with u = M f on the nodes.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import quadrature
from ._checks import check_float_array
from .geometry import Shape


def mobility(shape: Shape, physics, rule: quadrature.Rule, unit_viscosity_ratio: bool, single_layer=None,
             mirror: bool = False):
    """Matrix M (2(n+1), 2(n+1)) with [u_r; u_z] = M [f_r; f_z].

    unit_viscosity_ratio (static) skips the double layer when lam == 1;
    single_layer: an already assembled Stokes single-layer matrix (optional);
    mirror (static): the shape is symmetric about z = 0 (half the kernel rows).
    """
    src = quadrature.sources(rule, shape)
    single = quadrature.stokes_single(rule, shape, src, mirror) if single_layer is None else single_layer
    single = single / (4.0 * jnp.pi * (1.0 + physics.lam))
    if unit_viscosity_ratio:
        return single
    double = quadrature.stokes_double(rule, shape, src, mirror) * (1.0 - physics.lam) / (4.0 * jnp.pi * (1.0 + physics.lam))
    return jnp.linalg.solve(jnp.eye(single.shape[0]) - double, single)


def velocity(shape: Shape, force, physics, numerics=None):
    """Boundary-integral velocity (u_r, u_z) at the nodes for a force density (f_r, f_z) on the fluid.

    No tension constraint is applied; lam from physics.
    """
    from .config import Numerics

    f_r = check_float_array(force[0], "force[0]")
    f_z = check_float_array(force[1], "force[1]")
    if f_r.shape != shape.r.shape or f_z.shape != shape.r.shape:
        raise ValueError(f"force components must have shape {shape.r.shape}")
    numerics = Numerics(n=shape.n) if numerics is None else numerics
    rule = quadrature.rule(shape.n, numerics.nodes_per_panel, numerics.panel_order)
    u = _velocity_jit(shape, jnp.concatenate([f_r, f_z]), physics, rule, physics.is_unit_viscosity_ratio())
    return u[: shape.n + 1], u[shape.n + 1:]


@functools.partial(jax.jit, static_argnums=4)
def _velocity_jit(shape, f, physics, rule, unit):
    return mobility(shape, physics, rule, unit) @ f
