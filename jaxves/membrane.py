"""Membrane mechanics: Helfrich bending force, tension force, surface divergence.

Forces are densities exerted by the membrane on the fluid (the membrane force
f^m of the boundary integral equation, Sec. II of the seed paper), as (f_r, f_z)
at the nodes. Signs: bending is minus the variation of
E_b = 2 kappa int H^2 dA, a tense sphere (zeta > 0) is pulled inward.
"""
from __future__ import annotations


import jax.numpy as jnp

from . import spectral
from .geometry import Geometry, Shape, arc_derivative, geometry, pole_mask, surface_laplacian


def bending_force(shape: Shape, chi):
    """f_b = chi [2 Lap_s H + 4 H (H^2 - K)] n (seed eq. for f^m; Helfrich shape equation)."""
    geo = geometry(shape)
    magnitude = chi * (2.0 * surface_laplacian(geo.H, geo) + 4.0 * geo.H * (geo.H**2 - geo.K))
    return magnitude * geo.n_r, magnitude * geo.n_z


def membrane_force_flat(x, chi, zeta):
    """Bending plus tension force on the stacked coordinates x = [r, z] at a given
    tension zeta (for the Jacobian d f / d x that makes both implicit in the shape)."""
    n1 = x.shape[-1] // 2
    shape = Shape(x[:n1], x[n1:])
    fr, fz = bending_force(shape, chi)
    tr, tz = tension_force(shape, zeta)
    return jnp.concatenate([fr + tr, fz + tz])


def tension_force(shape: Shape, zeta, geo: Geometry | None = None):
    """f_t = grad_s zeta - 2 H zeta n = div_s(zeta P) (surface tension zeta)."""
    geo = geometry(shape) if geo is None else geo
    zeta_s = arc_derivative(zeta, geo.speed, odd=False)
    magnitude = -2.0 * geo.H * zeta
    return magnitude * geo.n_r + zeta_s * geo.t_r, magnitude * geo.n_z + zeta_s * geo.t_z


def tension_matrix(geo: Geometry):
    """Matrix T (2(n+1), n+1) with [f_r; f_z] = T zeta (the linear map of ``tension_force``)."""
    n = geo.r.shape[-1] - 1
    d_even = jnp.asarray(spectral.derivative_matrix(n, odd=False))
    ds = d_even / geo.speed[:, None]
    top = jnp.diag(-2.0 * geo.H * geo.n_r) + geo.t_r[:, None] * ds
    bottom = jnp.diag(-2.0 * geo.H * geo.n_z) + geo.t_z[:, None] * ds
    return jnp.concatenate([top, bottom], axis=0)


def divergence_matrix(geo: Geometry):
    """Matrix Div (n+1, 2(n+1)) of div_s u = t . du/ds + u_r / r (2 du_r/ds on the axis)."""
    n = geo.r.shape[-1] - 1
    d_even, d_odd = (jnp.asarray(spectral.derivative_matrix(n, odd)) for odd in (False, True))
    pole = pole_mask(n)
    r_safe = jnp.where(pole, 1.0, geo.r)
    along_r = (geo.t_r / geo.speed)[:, None] * d_odd
    hoop = jnp.where(pole[:, None], along_r, jnp.diag(jnp.where(pole, 0.0, 1.0 / r_safe)))
    return jnp.concatenate([along_r + hoop, (geo.t_z / geo.speed)[:, None] * d_even], axis=1)


def surface_divergence(shape: Shape, u_r, u_z):
    """div_s u of an axisymmetric velocity field at the nodes."""
    return divergence_matrix(geometry(shape)) @ jnp.concatenate([u_r, u_z])
