"""Spectral calculus on the generating-curve grid alpha_j = pi j / n, j = 0..n.

The generating curve runs from the north pole (alpha = 0) to the south pole
(alpha = pi). Fields are sampled on the n + 1 equispaced nodes *including* the
poles. A scalar field f(alpha) on the surface of revolution extends to a smooth
2 pi-periodic **even** function (f(-alpha) = f(alpha)); the radial coordinate
r and radial vector components extend as **odd** functions (they vanish on the
axis). On the 2n-point periodic extension, every operation below is a
trigonometric (Fourier) operation, hence spectrally accurate for smooth shapes:
this is the sine/cosine series r = sum a_k sin(k alpha), z = sum b_k cos(k alpha)
of the generating curve (``jaxves.geometry``), evaluated through the FFT or, between the
nodes, through its real coefficients (``series_matrix``, cached per n).

Parity is passed as ``odd=True/False``. Functions are pure and jittable.

The numpy constants (nodes, weights, matrices) are built once per n and returned read-only
(``cached_constant``): a traced function that uses one twice then embeds it once, and the step's
repeated derivatives of one field share one operation (JAX embeds one constant per numpy object
and XLA merged none of the equal copies: the stepping program had 287 fusions instead of 253 and
compiled in 1.12x the time, benchmarks/results/compile_profile.md).
"""
from __future__ import annotations

import functools
import inspect

import numpy as np
import jax.numpy as jnp


def cached_constant(build):
    """``build`` cached per value of its arguments (however they are passed: one object per constant),
    its numpy result read-only."""
    signature = inspect.signature(build)

    @functools.lru_cache(maxsize=None)
    def by_value(*args):
        out = np.asarray(build(*args))
        out.setflags(write=False)
        return out

    @functools.wraps(build)
    def cached(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        return by_value(*bound.args)

    return cached


@cached_constant
def nodes(n: int) -> np.ndarray:
    """The n + 1 grid angles alpha_j = pi j / n (north pole first; numpy, cached, read-only)."""
    return np.pi * np.arange(n + 1) / n


def extend(f, odd: bool):
    """Periodic extension of samples f_0..f_n to 2n points (even or odd)."""
    interior = f[..., -2:0:-1]
    return jnp.concatenate([f, -interior if odd else interior], axis=-1)


def _coefficients(f, odd: bool):
    """rfft coefficients F_k, k = 0..n, of the 2n-point extension."""
    return jnp.fft.rfft(extend(f, odd), axis=-1)


#: largest n whose derivatives are a dense matrix product; above it, the FFT
MATRIX_DERIVATIVE_MAX_N = 64


def derivative(f, odd: bool, order: int = 1):
    """d^order f / d alpha^order at the nodes (result has the opposite parity if order is odd).

    Multiplies the Fourier coefficients by (i k)^order; the Nyquist mode is dropped for
    odd orders (its derivative vanishes at the nodes). Up to n = MATRIX_DERIVATIVE_MAX_N
    as one dense matrix on the node values (``derivative_matrix``: one operation of the
    compiled step instead of the FFT pair and the extension); above it by the FFT (O(n log n),
    and half the matrix's round-off in second derivatives at n = 128: 4e-13 against 6e-13
    relative).
    """
    n = f.shape[-1] - 1
    if n <= MATRIX_DERIVATIVE_MAX_N:
        return f @ _derivative_matrix_t(n, odd, order)
    return jnp.fft.irfft(_coefficients(f, odd) * _multiplier(n, order), n=2 * n, axis=-1)[..., : n + 1]


def _multiplier(n: int, order: int) -> np.ndarray:
    """(i k)^order for k = 0..n, the Nyquist mode dropped for odd orders (numpy)."""
    mult = (1j * np.arange(n + 1)) ** order
    if order % 2 == 1:
        mult[n] = 0.0
    return mult


def _extended_identity(n: int, odd: bool) -> np.ndarray:
    """Rows: the 2n-point periodic extensions (``extend``) of the n + 1 unit vectors (numpy)."""
    eye = np.eye(n + 1)
    return np.concatenate([eye, (-1.0 if odd else 1.0) * eye[:, -2:0:-1]], axis=1)


@cached_constant
def derivative_matrix(n: int, odd: bool, order: int = 1) -> np.ndarray:
    """(n+1, n+1) matrix D with D @ f = d^order f / d alpha^order at the nodes (numpy, cached, read-only).

    Column j is the FFT derivative of the unit vector e_j: (i k)^order on the rfft of its
    2n-point extension, the Nyquist mode dropped for odd orders (its derivative vanishes
    at the nodes).
    """
    spectra = np.fft.rfft(_extended_identity(n, odd), axis=1) * _multiplier(n, order)
    return np.fft.irfft(spectra, n=2 * n, axis=1)[:, : n + 1].T


@cached_constant
def _derivative_matrix_t(n: int, odd: bool, order: int) -> np.ndarray:
    return np.ascontiguousarray(derivative_matrix(n, odd, order).T)


def _series_weights(n: int):
    """Weights w_k of Re(F_k e^{ik alpha}) in the interpolant (1/2n) sum_k w_k Re(...)."""
    w = np.full(n + 1, 2.0)
    w[0] = 1.0
    w[n] = 1.0
    return w / (2 * n)


@cached_constant
def series_matrix(n: int, odd: bool) -> np.ndarray:
    """(n+1, n+1) matrix S with c = S @ f the real coefficients of the interpolant (numpy, cached, read-only):
    f(alpha) = sum_k c_k cos(k alpha) (even) or sum_k c_k sin(k alpha) (odd), k = 0..n."""
    spectra = np.fft.rfft(_extended_identity(n, odd), axis=1) * _series_weights(n)  # (basis j, mode k)
    return (-spectra.imag if odd else spectra.real).T


@cached_constant
def _series_matrix_t(n: int, odd: bool) -> np.ndarray:
    return np.ascontiguousarray(series_matrix(n, odd).T)


def _real_coefficients(f, odd: bool):
    """c_k, k = 0..n, of the interpolant sum_k c_k cos(k alpha) (even) or sin(k alpha) (odd), over
    f's last axis (``series_matrix``)."""
    return f @ _series_matrix_t(f.shape[-1] - 1, odd)


#: d^j/dx^j of cos x, j = 0..3; sin x is the third, so the q-th derivative of sin x is entry (q - 1) mod 4
_COS_DERIVATIVES = (jnp.cos, lambda x: -jnp.sin(x), lambda x: -jnp.cos(x), jnp.sin)


def evaluate(f, alpha, odd: bool, order: int = 0):
    """The trigonometric interpolant of f (or its derivative) at arbitrary angles:
    d^q/d alpha^q sum_k c_k cos(k alpha) = sum_k c_k k^q cos^(q)(k alpha) (even; sin(k alpha) odd),
    with the real coefficients c_k of ``series_matrix``.

    f has shape (..., n+1); alpha any shape; the result has the shape f.shape[:-1] + alpha.shape.
    """
    n = f.shape[-1] - 1
    wave = _COS_DERIVATIVES[(order - (1 if odd else 0)) % 4]
    basis = wave(jnp.asarray(alpha)[..., None] * _wavenumbers(n, 0, 1)) * _wavenumbers(n, 0, order)
    return jnp.tensordot(_real_coefficients(f, odd), basis, axes=([-1], [-1]))


@cached_constant
def _wavenumbers(n: int, first: int, power: int) -> np.ndarray:
    """k^power for k = first..n (float)."""
    return np.arange(first, n + 1, dtype=float) ** power


def interpolation_matrix(n: int, alpha: np.ndarray, odd: bool, order: int = 0) -> np.ndarray:
    """Dense matrix M with (M @ f) = d^order f/d alpha^order evaluated at ``alpha`` (numpy, built once)."""
    coef = np.fft.rfft(_extended_identity(n, odd), axis=1) * _series_weights(n)  # (n+1 basis, n+1 k)
    k = np.arange(n + 1)
    phase = np.exp(1j * k * np.asarray(alpha)[:, None]) * (1j * k) ** order
    return np.real(phase @ coef.T)


@cached_constant
def odd_quadrature_weights(n: int) -> np.ndarray:
    """Weights W with int_0^pi f d alpha = W . f for f odd about both poles.

    Exact for f = sum_{k<n} b_k sin(k alpha): a Clenshaw-Curtis/Fejer rule in
    x = cos(alpha). Integrands of surface integrals (r ds, r^2 dz, ...) are odd.
    """
    coef = np.fft.rfft(_extended_identity(n, True), axis=1) * _series_weights(n)
    k = np.arange(1, n + 1)
    integral_of_mode = (np.exp(1j * k * np.pi) - 1.0) / (1j * k)
    w = np.real(coef[:, 1:] @ integral_of_mode)
    w[0] = w[-1] = 0.0
    return w


def cumulative_integral(f, alpha, odd: bool):
    """int_0^alpha f(a) da for the interpolant of f (any parity), at angles ``alpha``: with the real
    coefficients c_k, c_0 alpha + sum_{k>=1} c_k sin(k alpha) / k (even) or
    sum_k c_k (1 - cos(k alpha)) / k (odd). f (..., n+1) as in ``evaluate``."""
    n = f.shape[-1] - 1
    k = _wavenumbers(n, 1, 1)
    alpha = jnp.asarray(alpha)
    phase = alpha[..., None] * k
    c = _real_coefficients(f, odd)
    if odd:
        return jnp.tensordot(c[..., 1:], (1.0 - jnp.cos(phase)) / k, axes=([-1], [-1]))
    mean = jnp.expand_dims(c[..., 0], tuple(range(c.ndim - 1, c.ndim - 1 + alpha.ndim)))
    return mean * alpha + jnp.tensordot(c[..., 1:], jnp.sin(phase) / k, axes=([-1], [-1]))


def lowpass(f, odd: bool, strength: float = 36.0, order: int = 36):
    """Exponential spectral filter exp(-strength (k/n)^order) (Hou & Li 2007)."""
    n = f.shape[-1] - 1
    k = jnp.arange(n + 1) / n
    sigma = jnp.exp(-strength * k**order)
    return jnp.fft.irfft(_coefficients(f, odd) * sigma, n=2 * n, axis=-1)[..., : n + 1]
