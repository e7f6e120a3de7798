"""Axisymmetric vesicle shapes and their differential geometry.

Representation: the generating curve (r(alpha), z(alpha)), alpha in [0, pi] from
the north pole to the south pole, sampled on n + 1 equispaced nodes including
both poles (``spectral.nodes``). r extends to an odd and z to an even
2 pi-periodic function, so the curve is the trigonometric series
r = sum a_k sin(k alpha), z = sum b_k cos(k alpha). Why:
for a smooth surface of revolution both extensions are smooth, so derivatives,
curvatures and surface integrals converge spectrally (exponentially in n), the
axis regularity (r odd, z even) is built in, and everything is a few FFTs of
length 2n. Nodes are kept near equal arclength by ``resample``.

Conventions (those of the whole package): outward normal n = (-z', r') / s'; tangent
angle psi with t = (cos psi, -sin psi); k1 = d psi / ds (meridional),
k2 = sin(psi) / r (azimuthal), H = (k1 + k2) / 2 = +1 on the unit sphere,
K = k1 k2. At the poles k2 -> k1 and Lap_s f -> 2 f_ss.
"""
from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import compilation, spectral
from ._checks import check_float_array, check_range, is_concrete


class Shape(eqx.Module):
    """A vesicle shape: node coordinates r, z (shape (n+1,)) from north to south pole."""

    r: jax.Array
    z: jax.Array

    def __init__(self, r, z):
        r = check_float_array(r, "r")
        z = check_float_array(z, "z")
        if r.ndim != 1 or r.shape != z.shape or r.shape[0] < 9:
            raise ValueError(f"r and z must be 1-D arrays of equal length n+1 >= 9, got {r.shape} and {z.shape}")
        self.r = r
        self.z = z

    @property
    def n(self) -> int:
        """Number of intervals (the shape has n + 1 nodes)."""
        return self.r.shape[-1] - 1

    def points(self):
        """Node coordinates (r, z), north pole first."""
        return self.r, self.z

    def geometry(self) -> "Geometry":
        return geometry(self)

    @property
    def area(self):
        return area(self)

    @property
    def volume(self):
        return volume(self)

    @property
    def reduced_volume(self):
        return reduced_volume(self)

    @property
    def aspect_ratio(self):
        return aspect_ratio(self)

    def bending_energy(self):
        return bending_energy(self)


class Geometry(eqx.Module):
    """Differential geometry at the nodes (all arrays shape (n+1,))."""

    r: jax.Array
    z: jax.Array
    dr: jax.Array  # dr/dalpha
    dz: jax.Array  # dz/dalpha
    speed: jax.Array  # ds/dalpha
    t_r: jax.Array
    t_z: jax.Array
    n_r: jax.Array
    n_z: jax.Array
    k1: jax.Array
    k2: jax.Array
    H: jax.Array
    K: jax.Array


@spectral.cached_constant
def pole_mask(n: int) -> np.ndarray:
    """True at the two poles of the n + 1 nodes (numpy, cached, read-only)."""
    mask = np.zeros(n + 1, dtype=bool)
    mask[0] = mask[-1] = True
    return mask


def geometry(shape: Shape) -> Geometry:
    """Tangent, outward normal, principal, mean and Gaussian curvatures at the nodes."""
    r, z = shape.r, shape.z
    dr = spectral.derivative(r, odd=True)
    dz = spectral.derivative(z, odd=False)
    d2r = spectral.derivative(r, odd=True, order=2)
    d2z = spectral.derivative(z, odd=False, order=2)
    speed = jnp.sqrt(dr**2 + dz**2)
    k1 = (dz * d2r - dr * d2z) / speed**3
    pole = pole_mask(shape.n)
    r_safe = jnp.where(pole, 1.0, r)
    dr_safe = jnp.where(pole, dr, 1.0)
    k2 = jnp.where(pole, -d2z / (speed * dr_safe), -dz / (speed * r_safe))
    return Geometry(
        r=r, z=z, dr=dr, dz=dz, speed=speed,
        t_r=dr / speed, t_z=dz / speed, n_r=-dz / speed, n_z=dr / speed,
        k1=k1, k2=k2, H=0.5 * (k1 + k2), K=k1 * k2,
    )


def arc_derivative(f, speed, odd: bool):
    """df/ds = (df/dalpha) / s' (parity flips)."""
    return spectral.derivative(f, odd=odd) / speed


def surface_laplacian(f, geo: Geometry):
    """Lap_s f = f_ss + (r_s / r) f_s for an axisymmetric scalar f; 2 f_ss on the axis."""
    f_s = arc_derivative(f, geo.speed, odd=False)
    f_ss = arc_derivative(f_s, geo.speed, odd=True)
    pole = pole_mask(f.shape[-1] - 1)
    r_safe = jnp.where(pole, 1.0, geo.r)
    return jnp.where(pole, 2.0 * f_ss, f_ss + geo.t_r * f_s / r_safe)


def tangent_angle(shape: Shape):
    """psi with t = (cos psi, -sin psi): 0 at the north pole, pi at the south pole."""
    geo = geometry(shape)
    return jnp.unwrap(jnp.arctan2(-geo.t_z, geo.t_r))


def arclength(shape: Shape):
    """Arclength s from the north pole at each node."""
    speed = geometry(shape).speed
    return spectral.cumulative_integral(speed, jnp.asarray(spectral.nodes(shape.n)), odd=False)


def surface_integral(f, shape: Shape, geo: Geometry | None = None):
    """int f dA = 2 pi int_0^pi f r s' d alpha for an axisymmetric scalar f at the nodes."""
    geo = geometry(shape) if geo is None else geo
    w = jnp.asarray(spectral.odd_quadrature_weights(shape.n))
    return 2.0 * jnp.pi * jnp.dot(w, f * geo.r * geo.speed)


def area(shape: Shape):
    """Surface area A = 2 pi int r ds."""
    return surface_integral(jnp.ones_like(shape.r), shape)


def volume(shape: Shape):
    """Enclosed volume V = pi int r^2 (-dz/dalpha) d alpha."""
    w = jnp.asarray(spectral.odd_quadrature_weights(shape.n))
    dz = spectral.derivative(shape.z, odd=False)
    return jnp.pi * jnp.dot(w, -shape.r**2 * dz)


def reduced_volume(shape: Shape):
    """nu = 3 sqrt(4 pi) V / A^(3/2) (1 for a sphere)."""
    return 3.0 * jnp.sqrt(4.0 * jnp.pi) * volume(shape) / area(shape) ** 1.5


def bending_energy(shape: Shape):
    """Helfrich energy 2 kappa int H^2 dA in units of 8 pi kappa (sphere = 1)."""
    geo = geometry(shape)
    return surface_integral(geo.H**2, shape, geo) / (4.0 * jnp.pi)


def centroid_z(shape: Shape):
    """z of the centre of volume, int z dV / V."""
    w = jnp.asarray(spectral.odd_quadrature_weights(shape.n))
    dz = spectral.derivative(shape.z, odd=False)
    return jnp.pi * jnp.dot(w, -shape.r**2 * shape.z * dz) / volume(shape)


@functools.lru_cache(maxsize=None)
def _dense_search(n: int, odd: bool, oversample: int):
    """Angles (oversample n + 1 equispaced on [0, pi]) and the interpolation matrix onto them (numpy, cached)."""
    fine = np.linspace(0.0, np.pi, oversample * n + 1)
    return fine, spectral.interpolation_matrix(n, fine, odd)


@functools.partial(jax.jit, static_argnames=("oversample", "newton_steps"))  # eager calls: compiled once
def extents(shape: Shape, oversample: int = 8, newton_steps: int = 4):
    """(max z - min z, 2 max r) of the continuous curve.

    Each extremum of the interpolant: the largest of a dense search (oversample n + 1 angles,
    cached interpolation matrices), refined by Newton on f'(alpha) = 0 (steps clipped to one node
    spacing; never below the dense value). The three extrema (max z, min z, max r) iterate together,
    on the real series coefficients of z (cosines) and r (sines) (``spectral.series_matrix``).
    """
    n = shape.n
    fine, z_fine = _dense_search(n, False, oversample)
    _, r_fine = _dense_search(n, True, oversample)
    z_values, r_values = jnp.asarray(z_fine) @ shape.z, jnp.asarray(r_fine) @ shape.r
    sign = jnp.array([1.0, -1.0, 1.0])
    dense = jnp.stack([jnp.max(z_values), -jnp.min(z_values), jnp.max(r_values)])
    start = jnp.asarray(fine)[jnp.stack([jnp.argmax(z_values), jnp.argmin(z_values), jnp.argmax(r_values)])]
    z_coef = jnp.asarray(spectral.series_matrix(n, False)) @ shape.z
    coef = jnp.stack([z_coef, z_coef, jnp.asarray(spectral.series_matrix(n, True)) @ shape.r])
    odd = jnp.array([False, False, True])[:, None]
    k = jnp.arange(n + 1)

    def waves(a):
        """The basis of f, of f' and of f'' at the angles a (3,): (3, n+1) each."""
        cos, sin = jnp.cos(k * a[:, None]), jnp.sin(k * a[:, None])
        return jnp.where(odd, sin, cos), k * jnp.where(odd, cos, -sin), -k * k * jnp.where(odd, sin, cos)

    def newton(_, a):
        _, first, second = waves(a)
        d1, d2 = jnp.sum(coef * first, axis=-1), jnp.sum(coef * second, axis=-1)
        step = jnp.where(jnp.abs(d2) > 0, d1 / jnp.where(d2 == 0, 1.0, d2), 0.0)
        return jnp.clip(a - jnp.clip(step, -jnp.pi / n, jnp.pi / n), 0.0, jnp.pi)

    # fori_loop rather than an unrolled loop: one compiled body (compile time)
    a = jax.lax.fori_loop(0, newton_steps, newton, start)
    extrema = jnp.maximum(sign * jnp.sum(coef * waves(a)[0], axis=-1), dense)
    return extrema[0] + extrema[1], 2.0 * extrema[2]


def aspect_ratio(shape: Shape):
    """Axial extent over equatorial diameter, (max z - min z) / (2 max r): > 1 prolate, < 1 oblate."""
    height, diameter = extents(shape)
    return height / diameter


def pole_to_pole_ratio(shape: Shape):
    """Pole-to-pole length over diameter, (z_north - z_south) / (2 max r).

    Differs from ``aspect_ratio`` when the poles dimple inward.
    """
    return (shape.z[0] - shape.z[-1]) / extents(shape)[1]


@functools.partial(jax.jit, static_argnames="newton_steps")
def equal_arclength_angles(shape: Shape, newton_steps: int = 8):
    """Parameter angles alpha*_j at which the arclength is j L / n (Newton on s(alpha))."""
    n = shape.n
    speed = geometry(shape).speed
    alpha0 = jnp.asarray(spectral.nodes(n))
    target = spectral.cumulative_integral(speed, jnp.pi, odd=False) * alpha0 / jnp.pi
    def newton(_, a):
        s = spectral.cumulative_integral(speed, a, odd=False)
        return jnp.clip(a - (s - target) / spectral.evaluate(speed, a, odd=False), 0.0, jnp.pi)

    a = jax.lax.fori_loop(0, newton_steps, newton, alpha0)
    return a.at[0].set(0.0).at[-1].set(jnp.pi)


def evaluate_shape(shape: Shape, alpha) -> Shape:
    """The shape sampled at parameter angles alpha (alpha[0] = 0 and alpha[-1] = pi)."""
    r = spectral.evaluate(shape.r, alpha, odd=True).at[0].set(0.0).at[-1].set(0.0)
    return Shape(r, spectral.evaluate(shape.z, alpha, odd=False))


def resample(shape: Shape, *fields):
    """Redistribute the nodes to equal arclength (spectral interpolation).

    Scalar fields (even about the poles, e.g. the transmembrane potential) on the
    old nodes are carried to the new ones. Returns the new Shape, followed by the
    resampled fields if any were given.
    """
    a = equal_arclength_angles(shape)
    new = evaluate_shape(shape, a)
    if not fields:
        return new
    return (new, *(spectral.evaluate(f, a, odd=False) for f in fields))


def with_resolution(shape: Shape, n: int) -> Shape:
    """The same curve on n intervals (spectral interpolation, then equal arclength)."""
    if n == shape.n:
        return shape
    return _resampled_to(shape, n)


@compilation.jit(compile=compilation.ONCE)
def _resampled_to(shape: Shape, n: int) -> Shape:
    # one compiled program (eager calls would compile every operation on its own: ~1.7 s per fresh process)
    return resample(evaluate_shape(shape, jnp.asarray(spectral.nodes(n))))


def recentre(shape: Shape) -> Shape:
    """Translate along z so that the centroid is at z = 0."""
    return Shape(shape.r, shape.z - centroid_z(shape))


def rescale_to_unit_volume(shape: Shape) -> Shape:
    """Scale so that the equivalent-sphere radius (3V/4pi)^(1/3) is 1."""
    factor = (volume(shape) * 3.0 / (4.0 * jnp.pi)) ** (-1.0 / 3.0)
    return Shape(shape.r * factor, shape.z * factor)


def spheroid(aspect_ratio: float, n: int = 64) -> Shape:
    """Spheroid with axial/equatorial semi-axis ratio ``aspect_ratio`` and unit equivalent volume.

    Semi-axes c = q^(2/3) (along z) and b = q^(-1/3), nodes at equal arclength.
    """
    check_range("aspect_ratio", aspect_ratio, 0.0, 20.0, low_open=True)
    if not isinstance(n, int) or n < 8:
        raise ValueError(f"n = {n} must be an integer >= 8")
    q = jnp.asarray(aspect_ratio, dtype=jnp.float64)
    alpha = jnp.asarray(spectral.nodes(n))
    b, c = q ** (-1.0 / 3.0), q ** (2.0 / 3.0)
    shape = Shape((b * jnp.sin(alpha)).at[0].set(0.0).at[-1].set(0.0), c * jnp.cos(alpha))
    for _ in range(2):
        shape = resample(shape)
    return shape


def sphere(n: int = 64, radius: float = 1.0) -> Shape:
    """Sphere of the given radius (equal arclength nodes)."""
    alpha = jnp.asarray(spectral.nodes(n))
    return Shape((radius * jnp.sin(alpha)).at[0].set(0.0).at[-1].set(0.0), radius * jnp.cos(alpha))


def is_symmetric(shape: Shape, tol: float = 1e-10) -> bool:
    """Whether the shape is mirror-symmetric about z = 0 (concrete shapes only)."""
    if not is_concrete(shape.r):
        return False
    r, z = np.asarray(shape.r), np.asarray(shape.z)  # numpy: no compiles for a yes/no on concrete values
    return bool(np.max(np.abs(r - r[::-1])) < tol and np.max(np.abs(z + z[::-1])) < tol)
