"""Boundary-integral operators on the generating curve by Gauss-Legendre panels.

An axisymmetric surface integral of a ring kernel k(x0; x) against a density f is
    I(x0) = int_0^pi k(x0; x(alpha)) f(alpha) r(alpha) s'(alpha) d alpha.
[0, pi] is cut into panels (``nodes_per_panel`` node spacings wide) carrying
``panel_order`` Gauss-Legendre points each. Geometry and densities at the
quadrature points come from the spectral interpolant of the node values (exact
for the band-limited representation), so every operator is a dense matrix
acting on node values.

Targets are the nodes. The ring kernels are log-singular at the target,
k = k_smooth + c(alpha) (-ln m1) with -ln m1 = -2 ln|alpha - alpha0| + smooth, where
c is the (windowed) log coefficient returned by ``jaxves.kernels``. On every
panel within half a panel of the target, the term -2 c ln|alpha - alpha0| is
integrated by product quadrature: Gauss-Legendre weights are replaced by
exact weights for int l_q(alpha) ln|alpha - alpha0| d alpha (l_q the Lagrange
basis of the panel), computed once in numpy. The correction matrix depends
only on the grid, not on the shape, so it is built once per resolution.

Mirror-symmetric fast path (``mirror=True``): for a shape symmetric about
z = 0 (r(pi - alpha) = r(alpha), z(pi - alpha) = -z(alpha)) the panels and
the quadrature points are symmetric too, so an operator A on node values obeys
A_ab[n - i, j] = s_a s_b A_ab[i, n - j] with s = +1 for scalars and r
components and s = -1 for z components. Only the rows of the upper half of
the targets (i <= n/2) are evaluated; the others are their mirror images.
This halves the kernel evaluations, the largest cost of a time step.
"""
from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import kernels, spectral
from .geometry import Shape


def _graded_gauss(length: float, order: int = 24, levels: int = 60):
    """Distances d in (0, length) and weights, graded geometrically toward d = 0."""
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.concatenate([[0.0], length * 0.5 ** np.arange(levels + 1)[::-1]])
    lo, hi = edges[:-1, None], edges[1:, None]
    return (0.5 * (lo + hi) + 0.5 * (hi - lo) * x).ravel(), (0.5 * (hi - lo) * w).ravel()


def _log_moments(t0: float, order: int) -> np.ndarray:
    """int_{-1}^{1} P_k(t) ln|t - t0| dt for k < order (t0 inside or outside [-1, 1])."""
    if -1.0 < t0 < 1.0:
        pieces = [(t0, t0 + 1.0, -1.0), (t0, 1.0 - t0, 1.0)]  # (start, length, direction)
    else:
        start = float(np.clip(t0, -1.0, 1.0))
        pieces = [(start, 2.0, -np.sign(start))]
    total = np.zeros(order)
    for start, length, direction in pieces:
        d, w = _graded_gauss(length)
        x = start + direction * d
        log_distance = np.log(d + abs(start - t0))
        total += (w * log_distance) @ np.polynomial.legendre.legvander(x, order - 1)
    return total


class Rule(eqx.Module):
    """Panel quadrature for n intervals (all arrays are constants of the grid)."""

    alpha: jax.Array  # (Q,) quadrature angles
    weight: jax.Array  # (Q,) Gauss-Legendre weights in alpha
    to_even: jax.Array  # (Q, n+1) interpolation of even node fields
    to_odd: jax.Array  # (Q, n+1) interpolation of odd node fields
    d_even: jax.Array  # (Q, n+1) d/dalpha of even node fields at the points
    d_odd: jax.Array  # (Q, n+1)
    log_correction: jax.Array  # (n+1, Q) product-quadrature minus GL weights for ln|alpha - alpha_i|


def _panel_edges(n: int, nodes_per_panel: int, pole_levels: int) -> np.ndarray:
    """Panel edges in alpha: uniform, with the two pole panels split geometrically.

    Near the axis the ring kernels vary on the scale of the distance to the
    axis (the image of the target across the axis), so the pole panels are
    refined dyadically toward the poles.
    """
    n_panels = n // nodes_per_panel
    h = np.pi / n_panels
    inner = h * np.arange(1, n_panels)
    graded = h * 0.5 ** np.arange(1, pole_levels + 1)[::-1]
    return np.concatenate([[0.0], graded, inner, np.pi - graded[::-1], [np.pi]])


@functools.lru_cache(maxsize=None)
def _rule_arrays(n: int, nodes_per_panel: int, panel_order: int, pole_levels: int):
    edges = _panel_edges(n, nodes_per_panel, pole_levels)
    lo, hi = edges[:-1], edges[1:]
    half, centers = 0.5 * (hi - lo), 0.5 * (hi + lo)
    x, w = np.polynomial.legendre.leggauss(panel_order)
    alpha = (centers[:, None] + half[:, None] * x[None, :]).ravel()
    weight = (half[:, None] * w[None, :]).ravel()
    # Lagrange basis of a panel in Legendre coefficients: l_q = sum_k c_qk P_k.
    vander = np.polynomial.legendre.legvander(x, panel_order - 1)
    coef = (w[:, None] * vander) * (2 * np.arange(panel_order) + 1)[None, :] / 2.0
    correction = np.zeros((n + 1, alpha.size))
    for i, a0 in enumerate(spectral.nodes(n)):
        distance = np.maximum(np.maximum(lo - a0, a0 - hi), 0.0)
        for p in np.nonzero(distance < half)[0]:  # within half a panel width of the target
            t0 = (a0 - centers[p]) / half[p]
            exact = half[p] * (coef @ _log_moments(t0, panel_order) + np.log(half[p]) * w)
            sl = slice(p * panel_order, (p + 1) * panel_order)
            gl = weight[sl] * np.log(np.abs(alpha[sl] - a0))
            correction[i, sl] = exact - gl
    return (
        alpha, weight,
        spectral.interpolation_matrix(n, alpha, odd=False),
        spectral.interpolation_matrix(n, alpha, odd=True),
        spectral.interpolation_matrix(n, alpha, odd=False, order=1),
        spectral.interpolation_matrix(n, alpha, odd=True, order=1),
        correction,
    )


def rule(n: int, nodes_per_panel: int = 4, panel_order: int = 16, pole_levels: int = 3) -> Rule:
    """The quadrature rule for n intervals (cached per resolution)."""
    if n % nodes_per_panel:
        raise ValueError(f"nodes_per_panel = {nodes_per_panel} must divide n = {n}")
    # device_put, not jnp.asarray: no program compiled per array shape
    return Rule(*(jax.device_put(a) for a in _rule_arrays(n, nodes_per_panel, panel_order, pole_levels)))


class Sources(eqx.Module):
    """Geometry at the quadrature points."""

    r: jax.Array
    z: jax.Array
    n_r: jax.Array
    n_z: jax.Array
    jacobian: jax.Array  # r s' (the surface element is 2 pi r ds; the ring kernels carry the 2 pi)


def sources(q: Rule, shape: Shape) -> Sources:
    r = q.to_odd @ shape.r
    z = q.to_even @ shape.z
    dr = q.d_odd @ shape.r
    dz = q.d_even @ shape.z
    speed = jnp.sqrt(dr**2 + dz**2)
    return Sources(r=r, z=z, n_r=-dz / speed, n_z=dr / speed, jacobian=r * speed)


def _targets(shape: Shape, mirror: bool):
    """Target coordinates as columns: all nodes, or the upper half i <= n/2 (mirror)."""
    rows = shape.n // 2 + 1 if mirror else shape.n + 1
    return shape.r[:rows, None], shape.z[:rows, None]


def _mirror_rows(top, sign: float):
    """Complete an (n/2 + 1, n + 1) upper block by A[n - i, j] = sign * A[i, n - j]."""
    if top.shape[0] == top.shape[1]:
        return top
    return jnp.concatenate([top, sign * top[:-1][::-1, ::-1]], axis=0)


def _weights(q: Rule, src: Sources, value, logc):
    """Quadrature weights W[i, q(, a, b)] of int k f r s' d alpha with the log correction
    (i runs over the targets given to the kernel: all nodes or the upper half)."""
    extra = (None,) * (value.ndim - 2)
    w = q.weight[(None, slice(None)) + extra]
    corr = q.log_correction[(slice(None, value.shape[0]), slice(None)) + extra]
    jac = src.jacobian[(None, slice(None)) + extra]
    return (w * value - 2.0 * corr * logc) * jac


def _scalar_operator(q: Rule, weights):
    """(n+1, n+1) matrix on even node fields from W[i, q] (mirrored if W has the upper rows only)."""
    return _mirror_rows(weights @ q.to_even, 1.0)


def _vector_operator(q: Rule, weights):
    """Assemble a (2(n+1), 2(n+1)) block matrix [[rr, rz], [zr, zz]] from weights[a][b] = W_ab[i, q]
    (mirrored block by block, sign -1 for rz and zr, if W has the upper rows only)."""
    interp = (q.to_odd, q.to_even)
    rows = [jnp.concatenate([_mirror_rows(weights[a][b] @ interp[b], 1.0 if a == b else -1.0)
                             for b in range(2)], axis=1) for a in range(2)]
    return jnp.concatenate(rows, axis=0)


def _vector_weights(q: Rule, src: Sources, parts):
    """``_weights`` of each component of nested (value, logc) pairs [a][b]."""
    return [[_weights(q, src, *parts[a][b]) for b in range(2)] for a in range(2)]


def laplace_single(q: Rule, shape: Shape, src: Sources | None = None, mirror: bool = False):
    """S[f](x_i) = int f G dA, G = 1/(4 pi |x - x_i|): matrix on even node fields, (n+1, n+1)."""
    src = sources(q, shape) if src is None else src
    value, logc = kernels.laplace_single(src.r[None, :], src.z[None, :], *_targets(shape, mirror))
    return _scalar_operator(q, _weights(q, src, value, logc))


def laplace_double(q: Rule, shape: Shape, src: Sources | None = None, mirror: bool = False):
    """D[f](x_i) = int f dG/dn dA (direct value; the jump is -1/2 inside, +1/2 outside): (n+1, n+1)."""
    src = sources(q, shape) if src is None else src
    value, logc = kernels.laplace_double(
        src.r[None, :], src.z[None, :], src.n_r[None, :], src.n_z[None, :], *_targets(shape, mirror))
    return _scalar_operator(q, _weights(q, src, value, logc))


def stokes_single(q: Rule, shape: Shape, src: Sources | None = None, mirror: bool = False):
    """int G . f dA with the Oseen tensor G_ij = d_ij/rho + x_i x_j/rho^3 on (f_r, f_z) -> (u_r, u_z)."""
    src = sources(q, shape) if src is None else src
    parts = kernels.stokes_single_components(src.r[None, :], src.z[None, :], *_targets(shape, mirror))
    return _vector_operator(q, _vector_weights(q, src, parts))


def stokes_double(q: Rule, shape: Shape, src: Sources | None = None, mirror: bool = False):
    """int u_j T_ijk n_k dA with T_ijk = -6 x_i x_j x_k / rho^5 (direct value) on (u_r, u_z)."""
    src = sources(q, shape) if src is None else src
    parts = kernels.stokes_double_components(
        src.r[None, :], src.z[None, :], src.n_r[None, :], src.n_z[None, :], *_targets(shape, mirror))
    return _vector_operator(q, _vector_weights(q, src, parts))


class LayerOperators(eqx.Module):
    """Laplace single and double layer and Stokes single layer on one shape."""

    laplace_single: jax.Array  # (n+1, n+1)
    laplace_double: jax.Array  # (n+1, n+1)
    stokes_single: jax.Array  # (2(n+1), 2(n+1))


def layer_operators(q: Rule, shape: Shape, src: Sources | None = None, mirror: bool = False) -> LayerOperators:
    """The three operators a time step needs, from one kernel evaluation per point pair
    (mirror: the shape is symmetric about z = 0; half the pairs, see the module docstring)."""
    src = sources(q, shape) if src is None else src
    (ls, ls_log), (ld, ld_log), stokes = kernels.single_layer_set(
        src.r[None, :], src.z[None, :], src.n_r[None, :], src.n_z[None, :], *_targets(shape, mirror))
    return LayerOperators(
        laplace_single=_scalar_operator(q, _weights(q, src, ls, ls_log)),
        laplace_double=_scalar_operator(q, _weights(q, src, ld, ld_log)),
        stokes_single=_vector_operator(q, _vector_weights(q, src, stokes)))
