"""Stress-free (minimal Helfrich energy) vesicle shapes at fixed reduced volume.

A deflated vesicle at rest takes the shape that minimises the bending energy
E_b = 2 kappa int H^2 dA at fixed area A and volume V, i.e. at fixed reduced
volume nu = 3 sqrt(4 pi) V / A^(3/2) (E_b is scale invariant). This module
computes the up-down symmetric minimisers on the prolate and the oblate branch
(Seifert, Berndl & Lipowsky 1991, spontaneous curvature zero), spectrally
accurately and differentiably with respect to nu.

Method
------
The generating curve, from the north pole (sigma = 0) to the south pole
(sigma = 1), is described by its tangent angle as a function of the normalised
arclength sigma = s / L:

    psi(sigma) = pi sigma + sum_{k=1}^{M} c_k sin(2 k pi sigma),

with t = (cos psi, -sin psi) (the convention of ``jaxves.geometry``), so that
r(sigma) = L int_0^sigma cos psi and z(sigma) = -L int_0^sigma sin psi. Only even
harmonics appear: psi(1 - sigma) = pi - psi(sigma), which is exactly the family
of shapes mirror-symmetric about the equator. In it the closure r(1) = 0 holds
identically, both poles are regular (psi extends to an odd function through
each pole), and the parametrisation is equal-arclength by construction, so
there is no tangential (reparametrisation) degeneracy: the only freedom left,
the scale L, drops out of the scale-invariant energy (set L = 1 while solving).

With rho = r / L,

    E / (8 pi kappa) = (1/8) int_0^1 (psi' + sin psi / rho)^2 rho dsigma,
    A = 2 pi L^2 int_0^1 rho dsigma,   V = pi L^3 int_0^1 rho^2 sin psi dsigma.

By the mirror symmetry every integral is twice the one over [0, 1/2]; it is
evaluated by Gauss-Legendre quadrature on Q points, rho at the same points by
the exact integral of the degree Q-1 Legendre interpolant of cos psi (a dense
"integration matrix"), so everything converges spectrally (cos psi is entire).

The stationarity (KKT) conditions grad E - lambda grad nu = 0, nu(c) = nu0 are
solved by Newton's method with exact JAX Jacobians; lambda = dE*/dnu is the
Lagrange multiplier. The initial guess is the tangent angle of the spheroid of
the requested branch whose reduced volume is nu (projected onto the M modes,
multiplier by least squares). Below nu = 0.75 the spheroid is a poor guess
(the oblate minimisers become discocytes), so the solution is continued in nu
from 0.75 in 12 equal steps (secant predictor, 3 Newton corrections each); a
traced nu (jit, vmap, grad) takes the same fixed-length loop, which for
nu >= 0.75 simply iterates Newton at nu. The final
solve is ``optimistix.root_find`` with ``optimistix.Newton`` to the tolerance,
differentiated implicitly (``optimistix.ImplicitAdjoint``), so the shape and
the energy are differentiable with respect to nu (``jax.grad``, ``jax.jit``).
The compiled solver is cached per (M, quadrature size, branch, tolerance).

A concrete nu >= 0.75 needs no continuation and no derivatives with respect to
nu: it is solved in numpy (``_solve_numpy``), with no program to compile (the
JAX solve's tracing and compile took ~1.2 s of a fresh process). Newton from the
spheroid guess converges in at most 8 steps on the closed-form gradients (the
adjoint of the quadrature written out, ``_Model.gradients_closed_form``) and
their exact Jacobian by complex steps (Squire & Trapp 1998: d f / d c_k =
Im f(c + i h e_k) / h, no difference taken). It finds the JAX solve's minimiser
to ~1e-13 in the coefficients (tests/test_shapes.py), and samples the Shape in
numpy too.
Diagnostics (KKT residual, convergence flag, the smallest eigenvalue of the
Hessian of the Lagrangian on the constraint's tangent space, sign of c_1) are
checked after the solve: RuntimeError if Newton failed, or found a stationary
point that is not a local minimum on the requested branch.

The result is scaled to unit volume (equivalent radius 1), centred (equator at
z = 0, north pole at +z) and sampled at the n + 1 equal-arclength nodes
sigma_j = j / n (the ``alpha_j = pi j / n`` grid of ``jaxves.geometry``), with
r = 0 exactly at the poles and exact mirror symmetry.
"""
from __future__ import annotations

import functools
import math
import operator

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import compilation
from ._checks import check_range, is_concrete, require_x64
from .config import N_MULTIPLE, RANGES
from .geometry import Shape, aspect_ratio, spheroid, with_resolution

BRANCHES = ("prolate", "oblate")

#: Reduced volumes for which the solver is validated: Newton converges to a
#: strict local minimum within the up-down symmetric family, on the requested
#: branch. It is the global minimiser (Seifert et al. 1991) for the prolate
#: branch at nu >= 0.652 and the oblate branch for 0.592 <= nu <= 0.651; outside
#: these it is metastable (prolate dumbbells below 0.652, discocytes below
#: 0.592 where stomatocytes win). The oblate walls touch at the centre at
#: nu ~ 0.51 (self-contact), hence its lower end; within 1e-5 of nu = 1 the
#: vesicle is a sphere to 1e-5 in energy and the KKT system degenerates.
SUPPORTED_RANGE = {"prolate": (0.55, 0.99999), "oblate": (0.52, 0.99999)}

#: Smallest n accepted by ``stress_free_shape``: the sampled Shape's bending
#: energy (geometry.bending_energy at n + 1 nodes) is within ~1e-8 of the
#: converged minimum at n = 16 for nu >= 0.9; n = 32 gives ~1e-8 down to
#: nu = 0.55 (tables in benchmarks/results/stress_free.md).
MIN_N = 16

_CONTINUATION_START = 0.75  # below this, continue in nu from here
_CONTINUATION_STEPS = 12
_CORRECTIONS = 3  # Newton corrections per continuation step (the final solve converges fully)
_MAX_NEWTON_STEPS = 40


# --------------------------------------------------------------------------
# Quadrature on [0, 1/2]
# --------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _half_quadrature(q: int):
    """Gauss-Legendre nodes/weights on [0, 1/2] and the cumulative-integral matrix.

    ``C @ f`` is int_0^{sigma_i} p(s) ds for the degree q-1 interpolant p of the
    samples f at the nodes (exact Legendre integration).
    """
    x, w = np.polynomial.legendre.leggauss(q)
    vander = np.polynomial.legendre.legvander(x, q)  # P_m(x_i), m = 0..q
    to_coef = (2.0 * np.arange(q) + 1.0)[:, None] / 2.0 * (vander[:, :q].T * w[None, :])
    # int_{-1}^{x} P_m = (P_{m+1} - P_{m-1}) / (2m + 1) for m >= 1 (from (2m+1) P_m = P'_{m+1} - P'_{m-1};
    # P_{m+1}(-1) = P_{m-1}(-1)), and x + 1 for m = 0
    m = np.arange(1, q)
    integ = np.concatenate([(x + 1.0)[:, None], (vander[:, 2:] - vander[:, :-2]) / (2.0 * m + 1.0)], axis=1)
    half = 0.5
    sigma = (x + 1.0) * half / 2.0
    return sigma, w * half / 2.0, (integ @ to_coef) * half / 2.0


def default_modes(n: int) -> int:
    """Number M of tangent-angle modes used for a given n: M = max(n // 4, 12).

    M = 12 already converges the energy to ~1e-13 for nu >= 0.6 (both
    branches); the sampled Shape's accuracy is then limited by n alone.
    """
    return max(n // 4, 12)


def _default_quadrature(m: int) -> int:
    return 2 * m + 48


class _Model(eqx.Module):
    """Energy, area, volume of the tangent-angle series (L = 1) on a fixed quadrature."""

    sigma: np.ndarray
    weights: np.ndarray
    cumint: np.ndarray
    sin_k: np.ndarray
    dsin_k: np.ndarray

    def __init__(self, m: int, q: int):
        sigma, w, cum = _half_quadrature(q)
        k = np.arange(1, m + 1)
        arg = 2.0 * np.pi * sigma[:, None] * k[None, :]
        self.sigma = sigma
        self.weights = w
        self.cumint = cum
        self.sin_k = np.sin(arg)
        self.dsin_k = 2.0 * np.pi * k[None, :] * np.cos(arg)

    def _profile(self, c, xp):
        """sin psi, cos psi, rho and g = psi' + sin psi / rho at the nodes, for c (..., M) in xp."""
        psi = np.pi * self.sigma + c @ self.sin_k.T
        sin_psi, cos_psi = xp.sin(psi), xp.cos(psi)
        rho = cos_psi @ self.cumint.T
        return sin_psi, cos_psi, rho, np.pi + c @ self.dsin_k.T + sin_psi / rho

    def _integrals(self, sin_psi, rho, g, xp):
        """(E, A, V) = (1/4 int g^2 rho, 4 pi int rho, 2 pi int rho^2 sin psi) over [0, 1/2] (twice: the
        whole curve, L = 1)."""
        w = self.weights
        return (0.25 * xp.sum(w * g**2 * rho, axis=-1), 4.0 * np.pi * xp.sum(w * rho, axis=-1),
                2.0 * np.pi * xp.sum(w * rho**2 * sin_psi, axis=-1))

    def parts(self, c, xp=jnp):
        """(E, A, V) of the coefficients c (..., M), each of shape c.shape[:-1]; xp: jax.numpy, or numpy (the
        numpy solve and sampling)."""
        sin_psi, _, rho, g = self._profile(c, xp)
        return self._integrals(sin_psi, rho, g, xp)

    def energy(self, c):
        return self.parts(c)[0]

    def reduced_volume(self, c):
        _, area, volume = self.parts(c)
        return _reduced_volume(area, volume)

    def gradients(self, c):
        """Reduced volume, grad E and grad nu with one (vectorised) reverse pass."""
        values, pullback = jax.vjp(lambda c_: jnp.stack(self.parts(c_)), c)
        rows = jax.vmap(pullback)(jnp.eye(3, dtype=values.dtype))[0]  # (3, M): grad E, grad A, grad V
        return _constraint_gradients(values, rows)

    def gradients_closed_form(self, c, xp=np):
        """``gradients`` from the adjoint of ``parts`` written out, for c (..., M) in xp (numpy by default):

            grad E = D^T a + S^T (a cos psi / rho - sin psi C^T e),
            grad A = -4 pi S^T (sin psi C^T w),  grad V = 2 pi S^T (w rho^2 cos psi - sin psi C^T (2 w rho sin psi)),

        with S, D the sine modes and their sigma-derivatives at the nodes, C the cumulative integral,
        g = psi' + sin psi / rho, a = w g rho / 2, e = w g^2 / 4 - a sin psi / rho^2. Analytic in c, so at
        complex c + i h e_k its imaginary part over h is the k-th derivative of the gradients to round-off
        (complex step: Squire & Trapp, SIAM Rev. 40, 110, 1998): the exact KKT Jacobian without autodiff."""
        sin_psi, cos_psi, rho, g = self._profile(c, xp)
        w = self.weights
        a = 0.5 * w * g * rho
        e = 0.25 * w * g**2 - a * sin_psi / rho**2
        rows = (a @ self.dsin_k + (a * cos_psi / rho - sin_psi * (e @ self.cumint)) @ self.sin_k,
                -4.0 * np.pi * (sin_psi * (w @ self.cumint)) @ self.sin_k,
                2.0 * np.pi * (w * rho**2 * cos_psi - sin_psi * ((2.0 * w * rho * sin_psi) @ self.cumint)) @ self.sin_k)
        return _constraint_gradients(self._integrals(sin_psi, rho, g, xp), rows)

    def kkt(self, y, nu0, gradients=None):
        """grad E - lambda grad nu and nu - nu0 at y = (c, lambda) (..., M + 1); ``gradients`` a method
        (c -> (nu, grad E, grad nu)): ``gradients`` (JAX, the default) or ``gradients_closed_form``."""
        c, lam = y[..., :-1], y[..., -1:]
        nu, grad_e, grad_nu = (gradients or self.gradients)(c)
        xp = jnp if gradients is None else np
        return xp.concatenate([grad_e - lam * grad_nu, (nu - nu0)[..., None]], axis=-1)


_REDUCED_VOLUME = 3.0 * math.sqrt(4.0 * math.pi)  # nu = this V / A^(3/2)


def _reduced_volume(area, volume):
    """nu = 3 sqrt(4 pi) V / A^(3/2)."""
    return _REDUCED_VOLUME * volume / area**1.5


def _constraint_gradients(values, rows):
    """(nu, grad E, grad nu) from (E, A, V) and their gradients rows (3, ..., M)."""
    area, volume = values[1][..., None], values[2][..., None]
    nu = _reduced_volume(values[1], values[2])
    grad_nu = _REDUCED_VOLUME * (rows[2] / area**1.5 - 1.5 * volume * rows[1] / area**2.5)
    return nu, rows[0], grad_nu


# --------------------------------------------------------------------------
# Initial guess: spheroid of the given reduced volume
# --------------------------------------------------------------------------
def spheroid_reduced_volume(q):
    """Reduced volume of the spheroid with axial/equatorial semi-axis ratio q (closed form)."""
    q = jnp.asarray(q, dtype=jnp.float64)
    e2 = jnp.abs(1.0 - jnp.where(q >= 1.0, 1.0 / q**2, q**2))
    e = jnp.sqrt(jnp.maximum(e2, 1e-30))
    small = e2 < 1e-12
    es = jnp.where(small, 0.5, e)
    prolate_factor = jnp.where(small, 1.0, q * jnp.arcsin(es) / es)  # (c/b) arcsin(e)/e
    oblate_factor = jnp.where(small, 1.0, (1.0 - es**2) * jnp.arctanh(es) / es)
    area = 2.0 * np.pi * (1.0 + jnp.where(q >= 1.0, prolate_factor, oblate_factor))
    volume = 4.0 / 3.0 * np.pi * q
    return _reduced_volume(area, volume)


def _spheroid_aspect(nu, branch: str):
    """Aspect ratio q of the spheroid of reduced volume nu on the branch (bisection in log q)."""
    lo, hi = (0.0, math.log(50.0)) if branch == "prolate" else (math.log(0.01), 0.0)

    def body(_, bounds):
        a, b = bounds
        mid = 0.5 * (a + b)
        f = spheroid_reduced_volume(jnp.exp(mid)) - nu
        # nu_sph decreases away from q = 1 on both sides
        if branch == "prolate":
            return jnp.where(f > 0, mid, a), jnp.where(f > 0, b, mid)
        return jnp.where(f > 0, a, mid), jnp.where(f > 0, mid, b)

    a, b = jax.lax.fori_loop(0, 80, body, (jnp.asarray(lo), jnp.asarray(hi)))
    return jnp.exp(0.5 * (a + b))


def _spheroid_coefficients(q, m: int, nquad: int = 256, xp=jnp):
    """Sine coefficients c_k of psi(sigma) - pi sigma for the spheroid x^2 + z^2/q^2 = 1 (xp: jax.numpy
    or numpy)."""
    tq, wq, cum = _half_quadrature(nquad)  # nodes on [0, 1/2] -> t = pi tq in [0, pi/2]
    t = np.pi * tq
    w = np.pi * wq
    cum = np.pi * cum
    speed = xp.sqrt(np.cos(t) ** 2 + q**2 * np.sin(t) ** 2)  # ds/dt
    s = cum @ speed
    total = 2.0 * xp.sum(w * speed)
    sig = s / total
    psi = xp.arctan2(q * np.sin(t), np.cos(t))
    g = psi - np.pi * sig
    k = np.arange(1, m + 1)
    return 4.0 * xp.sum((w * g * speed / total)[:, None] * xp.sin(2.0 * np.pi * sig[:, None] * k[None, :]), axis=0)


# --------------------------------------------------------------------------
# The solver
# --------------------------------------------------------------------------
class StressFreeSolution(eqx.Module):
    """Converged tangent-angle solution (L = 1 units) and diagnostics.

    coefficients: c_1..c_M of psi(sigma) = pi sigma + sum c_k sin(2 k pi sigma).
    multiplier: the Lagrange multiplier lambda = dE*/dnu.
    energy: E / (8 pi kappa) of the minimiser.
    reduced_volume: nu of the solution (= the requested nu to ~1e-15).
    residual: max |KKT residual| at the returned point.
    converged: the final Newton solve (optimistix, or the numpy Newton) reported success.
    num_steps: Newton steps of the final solve.
    min_curvature: smallest eigenvalue of the Hessian of the Lagrangian
        restricted to the tangent space of the constraint (> 0: strict local
        minimum within the symmetric family).
    lead_coefficient: c_1 without gradient (> 0 prolate, < 0 oblate).
    """

    coefficients: jax.Array
    multiplier: jax.Array
    energy: jax.Array
    reduced_volume: jax.Array
    residual: jax.Array
    converged: jax.Array
    num_steps: jax.Array
    min_curvature: jax.Array
    lead_coefficient: jax.Array


def _reduced_hessian_min_eig(kkt_jacobian, xp=jnp):
    """Smallest eigenvalue of the Lagrangian's Hessian on the tangent space of nu(c) = const.

    The KKT Jacobian is [[H_E - lambda H_nu, -grad nu], [grad nu^T, 0]] (xp: jax.numpy or numpy).
    """
    hess = kkt_jacobian[:-1, :-1]
    hess = 0.5 * (hess + hess.T)
    g = kkt_jacobian[-1, :-1]
    qmat, _ = xp.linalg.qr(g[:, None], mode="complete")
    z = qmat[:, 1:]
    return xp.min(xp.linalg.eigvalsh(z.T @ hess @ z))


#: imaginary step of the complex-step KKT Jacobian (any tiny step: no difference is taken)
_COMPLEX_STEP = 1e-100


def _kkt_jacobian(model: _Model, y, nu):
    """d kkt / d y (M + 1, M + 1) in numpy, exact to round-off: the complex steps of the closed-form
    gradients, Im kkt(y + i h e_j) / h, all columns at once."""
    probes = y + 1j * _COMPLEX_STEP * np.eye(y.size)
    return model.kkt(probes, nu, model.gradients_closed_form).imag.T / _COMPLEX_STEP


def _solve_numpy(model: _Model, branch: str, tol: float, nu) -> StressFreeSolution:
    """``_solver``'s solve for a concrete nu >= _CONTINUATION_START, in numpy: Newton from the spheroid guess
    on the KKT system with the closed-form gradients and their exact Jacobian (``_kkt_jacobian``). It
    compiles no program (a fresh process saves the ~1.2 s of tracing and compiling the JAX solve) and finds
    the same minimiser (tests/test_shapes.py)."""
    nu = float(nu)
    m = model.sin_k.shape[1]
    grads = model.gradients_closed_form
    c0 = _spheroid_coefficients(spheroid_aspect_ratio(nu, branch), m, xp=np)
    _, ge, gn = grads(c0)
    y = np.append(c0, np.dot(ge, gn) / np.dot(gn, gn))
    converged, steps = False, 0
    while not converged and steps < _MAX_NEWTON_STEPS:
        jac = _kkt_jacobian(model, y, nu)
        step = np.linalg.solve(jac, model.kkt(y, nu, grads))
        y, steps = y - step, steps + 1
        converged = bool(np.all(np.abs(step) <= tol * (1.0 + np.abs(y))))
    energy, area, volume = model.parts(y[:-1], xp=np)
    return StressFreeSolution(
        coefficients=y[:-1], multiplier=y[-1], energy=energy, reduced_volume=_reduced_volume(area, volume),
        residual=np.max(np.abs(model.kkt(y, nu, grads))), converged=np.asarray(converged),
        num_steps=np.asarray(steps), min_curvature=_reduced_hessian_min_eig(jac, xp=np), lead_coefficient=y[0])


@functools.lru_cache(maxsize=None)
def _solver(m: int, q: int, branch: str, tol: float, continued: bool = True):
    """The solve nu -> StressFreeSolution for static sizes (cached): with ``continued`` jitted JAX (any nu,
    traced too: differentiable), without it ``_solve_numpy`` (a concrete nu >= _CONTINUATION_START)."""
    if not continued:
        return functools.partial(_solve_numpy, _Model(m, q), branch, tol)
    import optimistix as optx  # here, not at import: a process whose shapes are all numpy solves skips its ~0.15 s

    model = _Model(m, q)
    newton = optx.Newton(rtol=tol, atol=tol)

    def multiplier_guess(c):
        _, ge, gn = model.gradients(c)
        return jnp.dot(ge, gn) / jnp.dot(gn, gn)

    def solve(nu):
        nu = jnp.asarray(nu, dtype=jnp.float64)
        nu_c = jax.lax.stop_gradient(nu)
        nu_start = jnp.maximum(nu_c, _CONTINUATION_START)
        c0 = _spheroid_coefficients(_spheroid_aspect(nu_start, branch), m)
        y0 = jnp.concatenate([c0, multiplier_guess(c0)[None]])

        def newton_step(_, state):
            y, _, nu_t = state
            jac = jax.jacfwd(model.kkt)(y, nu_t)
            return y - jnp.linalg.solve(jac, model.kkt(y, nu_t)), jac, nu_t

        def continuation(carry, frac):
            # nu_start -> nu in equal steps: secant predictor, then Newton corrections.
            # Step 0 (frac = 0) only corrects, i.e. iterates Newton on the spheroid guess.
            y, y_old, nu_prev, nu_old, jac = carry
            nu_next = nu_start + (nu_c - nu_start) * frac
            step_old = nu_prev - nu_old
            slope = jnp.where(step_old == 0.0, 0.0, 1.0) / jnp.where(step_old == 0.0, 1.0, step_old)
            pred = y + (y - y_old) * slope * (nu_next - nu_prev)
            y_new, jac, _ = jax.lax.fori_loop(0, _CORRECTIONS, newton_step, (pred, jac, nu_next))
            return (y_new, y, nu_next, nu_prev, jac), None

        fracs = jnp.arange(0, _CONTINUATION_STEPS + 1) / _CONTINUATION_STEPS
        init = (y0, y0, nu_start, nu_start, jnp.zeros((m + 1, m + 1)))
        (y_cont, _, _, _, jac_last), _ = jax.lax.scan(continuation, init, fracs)
        y_cont = jax.lax.stop_gradient(y_cont)
        # final solve through optimistix: Newton to tolerance, implicit differentiation w.r.t. nu
        final = optx.root_find(model.kkt, newton, y_cont, args=nu, max_steps=_MAX_NEWTON_STEPS, throw=False,
                               adjoint=optx.ImplicitAdjoint())
        y = final.value
        c, lam = y[:-1], y[-1]
        y_ng = jax.lax.stop_gradient(y)
        residual = jnp.max(jnp.abs(model.kkt(y_ng, jax.lax.stop_gradient(nu))))
        return StressFreeSolution(
            coefficients=c,
            multiplier=lam,
            energy=model.energy(c),
            reduced_volume=model.reduced_volume(c),
            residual=residual,
            converged=final.result == optx.RESULTS.successful,
            num_steps=final.stats["num_steps"],
            # KKT Jacobian of the last continuation correction (within ~1e-8 of the solution), or at it
            min_curvature=_reduced_hessian_min_eig(jax.lax.stop_gradient(jac_last)),
            lead_coefficient=y_ng[0],
        )

    return compilation.jit(solve, compile=compilation.ONCE)


@functools.lru_cache(maxsize=None)
def _sampling(m: int, q: int, n: int):
    """c -> (r, z) at sigma_j = j / n, unit volume, equator at z = 0, in xp (jax.numpy or numpy; cached)."""
    model = _Model(m, q)
    x, w = np.polynomial.legendre.leggauss(q)
    x01, w01 = (x + 1.0) / 2.0, w / 2.0  # Gauss-Legendre on [0, 1]
    half = n // 2
    sig = np.arange(half + 1) / n  # 0 .. 1/2
    k = np.arange(1, m + 1)
    # r_j = sig_j int_0^1 cos psi(sig_j x) dx ; z_j = (1/2 - sig_j) int_0^1 sin psi(sig_j + (1/2 - sig_j) x) dx
    s_r = sig[:, None] * x01[None, :]
    s_z = sig[:, None] + (0.5 - sig[:, None]) * x01[None, :]
    sin_r = np.sin(2.0 * np.pi * s_r[..., None] * k)
    sin_z = np.sin(2.0 * np.pi * s_z[..., None] * k)
    pole, equator = np.arange(half + 1) == 0, np.arange(half + 1) == half

    def sample(c, xp=jnp):
        _, _, volume = model.parts(c, xp)
        scale = (4.0 * np.pi / 3.0 / volume) ** (1.0 / 3.0)  # L giving unit volume
        r_half = xp.where(pole, 0.0, scale * sig * (xp.cos(np.pi * s_r + sin_r @ c) @ w01))
        z_half = xp.where(equator, 0.0, scale * (0.5 - sig) * (xp.sin(np.pi * s_z + sin_z @ c) @ w01))
        return xp.concatenate([r_half, r_half[-2::-1]]), xp.concatenate([z_half, -z_half[-2::-1]])

    return sample


@functools.lru_cache(maxsize=None)
def _sampler(m: int, q: int, n: int):
    """``_sampling`` jitted, for traced coefficients (cached)."""
    return compilation.jit(_sampling(m, q, n), compile=compilation.ONCE)


# --------------------------------------------------------------------------
# Validation and public API
# --------------------------------------------------------------------------
def _check_inputs(nu, branch, n, modes, tol):
    require_x64()
    if branch not in BRANCHES:
        raise ValueError(f"branch = {branch!r} is not one of {BRANCHES}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < MIN_N or n % N_MULTIPLE:
        raise ValueError(
            f"n = {n!r} must be an integer multiple of {N_MULTIPLE} and >= {MIN_N} "
            f"(n = {MIN_N} gives ~1e-8 accuracy of the sampled shape's bending energy for nu >= 0.9; "
            f"use n >= 32 for that accuracy down to nu = 0.55)"
        )
    if modes is not None and (isinstance(modes, bool) or not isinstance(modes, (int, np.integer)) or not 2 <= modes <= 256):
        raise ValueError(f"modes = {modes!r} must be an integer in [2, 256] (or None for max(n // 4, 12))")
    if not isinstance(tol, (int, float)) or not math.isfinite(tol) or not 1e-16 <= tol <= 1e-6:
        raise ValueError(f"tol = {tol!r} must be a finite number in [1e-16, 1e-6]")
    if is_concrete(nu):
        arr = np.asarray(nu)
        if arr.ndim != 0:
            raise ValueError(f"nu must be a scalar, got shape {arr.shape}")
        if np.issubdtype(arr.dtype, np.floating) and arr.dtype != np.float64:
            raise TypeError(f"nu has dtype {arr.dtype}; pass a float64 value")
        check_range("nu", nu, *RANGES["nu"])
        lo, hi = SUPPORTED_RANGE[branch]
        if not lo <= float(arr) <= hi:
            other = ", ".join(f"{b}: [{a}, {c}]" for b, (a, c) in SUPPORTED_RANGE.items())
            raise ValueError(
                f"nu = {float(arr)} is outside the supported range [{lo}, {hi}] of the {branch} branch "
                f"(supported: {other}). Below these the minimiser is not an up-down symmetric "
                f"{branch} shape (stomatocytes, self-contact, or no convergence); at nu = 1 the "
                f"vesicle is a sphere (use jaxves.sphere)"
            )
    elif getattr(nu, "ndim", 0) != 0:
        raise ValueError(f"nu must be a scalar, got shape {nu.shape}")


def _sizes(n, modes):
    m = default_modes(n) if modes is None else operator.index(modes)
    return m, _default_quadrature(m)


def solve_stress_free(nu, branch: str = "prolate", n: int = 64, modes: int | None = None,
                      tol: float = 1e-13, check: bool = True) -> StressFreeSolution:
    """Solve the KKT system for the stress-free shape; return coefficients and diagnostics.

    Raises RuntimeError (for concrete nu, when ``check``) if Newton did not
    converge or converged to a point that is not a local minimum on the branch.
    """
    _check_inputs(nu, branch, n, modes, tol)
    m, q = _sizes(n, modes)
    continued = not (is_concrete(nu) and float(nu) >= _CONTINUATION_START)
    sol = _solver(m, q, branch, float(tol), continued)(nu)
    if check:
        diagnostics = _concrete_diagnostics(sol)
        if diagnostics is not None:
            _raise_if_failed(*diagnostics, nu, branch, tol)
        else:  # under jit: a runtime check (raises an equinox RuntimeError when the program runs)
            sign = 1.0 if branch == "prolate" else -1.0
            bad = ~sol.converged | ~(sol.residual <= 1e3 * tol) | (sign * sol.lead_coefficient <= 0) \
                | ~(sol.min_curvature > 0)
            msg = f"stress-free Newton solve failed (no convergence, or not a local minimum on the {branch} branch)"
            sol = eqx.tree_at(lambda s: (s.coefficients, s.energy), sol,
                              (eqx.error_if(sol.coefficients, bad, msg), eqx.error_if(sol.energy, bad, msg)))
    return sol


def _concrete_diagnostics(sol: StressFreeSolution):
    """(residual, converged, c1, min_curvature) as Python values, or None under jit tracing."""
    try:
        return (float(sol.residual), bool(sol.converged), float(sol.lead_coefficient),
                float(sol.min_curvature))
    except jax.errors.ConcretizationTypeError:
        return None


def _raise_if_failed(residual, converged, c1, min_curvature, nu, branch: str, tol: float):
    nu_text = f"{float(nu)}" if is_concrete(nu) else "(traced)"
    if not converged or not math.isfinite(residual) or residual > 1e3 * tol:
        raise RuntimeError(
            f"stress-free Newton solve did not converge for nu = {nu_text}, branch = {branch!r}: "
            f"KKT residual {residual:.3e} (tolerance {tol:g}, converged flag {converged})"
        )
    if (c1 <= 0.0) if branch == "prolate" else (c1 >= 0.0):
        raise RuntimeError(
            f"stress-free solve for nu = {nu_text} converged (residual {residual:.3e}) to a shape off the "
            f"{branch} branch (c_1 = {c1:.4g})"
        )
    if not min_curvature > 0.0:
        raise RuntimeError(
            f"stress-free solve for nu = {nu_text}, branch = {branch!r} converged (residual {residual:.3e}) "
            f"to a stationary point that is not a local minimum (reduced Hessian eigenvalue "
            f"{min_curvature:.3e})"
        )


def stress_free_shape(nu, branch: str = "prolate", n: int = 64, modes: int | None = None,
                      tol: float = 1e-13) -> Shape:
    """Minimum of the Helfrich energy at reduced volume ``nu`` on the prolate or oblate branch.

    Args:
        nu: reduced volume; the prolate branch is supported for nu in
            ``SUPPORTED_RANGE['prolate']`` ([0.55, 0.99999]), the oblate for
            ``SUPPORTED_RANGE['oblate']`` ([0.52, 0.99999]). May be a JAX tracer
            (the result is differentiable with respect to nu).
        branch: 'prolate' (aspect ratio > 1) or 'oblate' (< 1).
        n: number of intervals of the returned Shape (n + 1 nodes, equal
            arclength, poles included); a multiple of 4, >= MIN_N.
        modes: number M of tangent-angle modes (default max(n // 4, 12)).
        tol: Newton tolerance on the KKT residual.

    Returns:
        Shape with unit volume (equivalent radius 1), equator at z = 0, north
        pole at +z, exactly mirror-symmetric, nodes at equal arclength.
    """
    return solution_shape(solve_stress_free(nu, branch, n, modes, tol), n)


def solution_shape(solution: StressFreeSolution, n: int = 64) -> Shape:
    """The Shape of a ``solve_stress_free`` solution: unit volume, centred, n + 1 equal-arclength nodes."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < MIN_N or n % N_MULTIPLE:
        raise ValueError(f"n = {n!r} must be an integer multiple of {N_MULTIPLE} and >= {MIN_N}")
    return _sampled(solution, int(n))


def _sampled(solution: StressFreeSolution, n: int) -> Shape:
    """``solution_shape`` without the check of n (any even n: the equal-arclength nodes sigma_j = j / n)."""
    c = solution.coefficients
    m = c.shape[-1]
    if is_concrete(c):  # numpy: no compile
        r, z = _sampling(m, _default_quadrature(m), int(n))(np.asarray(c), np)
    else:
        r, z = _sampler(m, _default_quadrature(m), int(n))(c)
    return Shape(r, z)


def stress_free_energy(nu, branch: str = "prolate", n: int = 64, modes: int | None = None,
                       tol: float = 1e-13):
    """Minimal bending energy E_b / (8 pi kappa) at reduced volume nu on the branch.

    Computed from the tangent-angle series with its own Gauss-Legendre
    quadrature (independent of the sampling n except through the default M = max(n // 4, 12)).
    Differentiable: d/dnu equals the Lagrange multiplier.
    """
    return solve_stress_free(nu, branch, n, modes, tol).energy


def branch_table(nus, branch: str = "prolate", n: int = 64, modes: int | None = None,
                 tol: float = 1e-13) -> dict:
    """Energy, aspect ratio and dE/dnu over a list of reduced volumes (numpy arrays)."""
    nus = [float(v) for v in np.atleast_1d(np.asarray(nus, dtype=np.float64))]
    for v in nus:
        _check_inputs(v, branch, n, modes, tol)
    energy, aspect, mult = [], [], []
    for v in nus:
        sol = solve_stress_free(v, branch, n, modes, tol)
        shape = solution_shape(sol, n)
        energy.append(float(sol.energy))
        aspect.append(float(aspect_ratio(shape)))
        mult.append(float(sol.multiplier))
    return {"nu": np.asarray(nus), "energy": np.asarray(energy), "aspect_ratio": np.asarray(aspect),
            "dE_dnu": np.asarray(mult), "branch": branch}


# ----------------------------------------------------------------------------
# the initial shape of a run
# ----------------------------------------------------------------------------
STARTS = ("stress-free", "spheroid")

#: intervals at which an initial shape is computed before it is resampled to the run's n:
#: the stress-free energy at n = 32 is converged to ~1e-8 down to nu = 0.55 (benchmarks/results/stress_free.md)
INITIAL_SHAPE_N = 32


def spheroid_nu(q: float) -> float:
    """Reduced volume of a spheroid with axial/equatorial semi-axis ratio q (closed form)."""
    if abs(q - 1.0) < 1e-12:
        return 1.0
    if q > 1.0:
        e = math.sqrt(1.0 - 1.0 / q**2)
        area = 2.0 * math.pi * (1.0 + q * math.asin(e) / e)
    else:
        e = math.sqrt(1.0 - q**2)
        area = 2.0 * math.pi * (1.0 + (1.0 - e**2) * math.atanh(e) / e)
    return _reduced_volume(area, 4.0 / 3.0 * math.pi * q)


def spheroid_aspect_ratio(nu: float, branch: str = "prolate") -> float:
    """Aspect ratio q of the spheroid with reduced volume nu (q > 1 prolate, q < 1 oblate), by bisection.

    nu(q) falls monotonically away from the sphere (q = 1) on both sides; the
    bisection runs in log q over [0, log 20] or [log 0.05, 0] (nu >= 0.33...).
    """
    check_range("nu", nu, *RANGES["nu"])
    lo, hi = (0.0, math.log(20.0)) if branch == "prolate" else (math.log(0.05), 0.0)
    if min(spheroid_nu(math.exp(lo)), spheroid_nu(math.exp(hi))) > nu:
        raise ValueError(f"no {branch} spheroid with aspect ratio in [0.05, 20] has reduced volume nu = {nu}")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        far = spheroid_nu(math.exp(mid)) < nu  # mid is further from the sphere than the answer
        if branch == "prolate":
            lo, hi = (lo, mid) if far else (mid, hi)
        else:
            lo, hi = (mid, hi) if far else (lo, mid)
        if hi - lo < 1e-15:
            break
    return math.exp(0.5 * (lo + hi))


@functools.lru_cache(maxsize=64)
def _initial_shape_cached(nu: float, n: int, start: str, branch: str) -> Shape:
    n_solve = max(n, INITIAL_SHAPE_N)
    if start == "stress-free":  # the curve solved at n_solve, sampled at the run's n: no resampling
        return _sampled(solve_stress_free(nu, branch, n=n_solve), n)
    return with_resolution(spheroid(spheroid_aspect_ratio(nu, branch), n=n_solve), n)


def initial_shape(nu, n: int, start: str = "stress-free", branch: str = "prolate") -> Shape:
    """The initial Shape of a run, the one function every entry point uses (simulate, solve's
    callers, the CLI, sweeps, pulse design, validation).

    start: 'stress-free' (minimum of the Helfrich energy at reduced volume nu, ``stress_free_shape``)
    or 'spheroid' (the spheroid of reduced volume nu); branch: 'prolate' or 'oblate'. The shape is
    computed at max(n, INITIAL_SHAPE_N) intervals, so every entry point starts from the same curve:
    the stress-free curve is sampled at the n + 1 equal-arclength nodes of the run (its tangent-angle
    modes give the curve between the nodes), the spheroid resampled to n (spectral interpolation, equal
    arclength); cached per (nu, n, start, branch).
    """
    if start not in STARTS:
        raise ValueError(f"start = {start!r} is not one of {STARTS}")
    if branch not in BRANCHES:
        raise ValueError(f"branch = {branch!r} is not one of {BRANCHES}")
    check_range("nu", nu, *RANGES["nu"])
    return _initial_shape_cached(float(nu), int(n), start, branch)
