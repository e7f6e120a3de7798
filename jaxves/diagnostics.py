"""Simulation results and the quantities derived from them.

Result holds the per-step time series and the saved frames; ``sequence`` is the
prolate/oblate transition sequence read from the aspect ratio crossing 1, and
``legendre_modes`` is the seed's shape analysis r_s(theta) = R_0 + sum s_l P_l(cos theta).
"""
from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import spectral
from .geometry import Shape


def transition_sequence(aspect_ratio, hysteresis: float = 1e-3) -> str:
    """'P'/'O' letters for each phase of aspect_ratio > 1 / < 1, e.g. 'POP'.

    A new phase counts once the ratio has gone past 1 -/+ hysteresis, so that
    round-off wiggles around 1 do not register as transitions.
    """
    ar = np.asarray(aspect_ratio, dtype=float)
    ar = ar[np.isfinite(ar)]
    if ar.size == 0:
        return ""
    seq = "P" if ar[0] >= 1.0 else "O"
    for value in ar[1:]:
        if seq[-1] == "P" and value < 1.0 - hysteresis:
            seq += "O"
        elif seq[-1] == "O" and value > 1.0 + hysteresis:
            seq += "P"
    return seq


def legendre_modes(shape: Shape, lmax: int = 8):
    """s_l of r_s(theta) = sum_l s_l P_l(cos theta) about the centroid (s_0 = R_0).

    r_s is the polar radius of the generating curve as a function of the polar
    angle theta from the +z axis (the shape must be star-shaped about its
    centroid); s_l = (2l+1)/2 int_0^pi r_s P_l(cos theta) sin theta d theta.
    """
    from .geometry import centroid_z

    z = shape.z - centroid_z(shape)
    theta = jnp.arctan2(shape.r, z)
    radius = jnp.sqrt(shape.r**2 + z**2)
    # d theta/d alpha = (z r' - r z') / (r^2 + z^2) (theta itself is not periodic in alpha)
    dtheta = (z * spectral.derivative(shape.r, odd=True) - shape.r * spectral.derivative(shape.z, odd=False)) / radius**2
    x = jnp.cos(theta)
    w = jnp.asarray(spectral.odd_quadrature_weights(shape.n))
    p_prev, p = jnp.ones_like(x), x
    modes = [0.5 * jnp.dot(w, radius * jnp.sin(theta) * dtheta)]
    for l in range(1, lmax + 1):
        modes.append((2 * l + 1) / 2 * jnp.dot(w, radius * p * jnp.sin(theta) * dtheta))
        p_prev, p = p, ((2 * l + 1) * x * p - l * p_prev) / (l + 1)
    return jnp.stack(modes)


class Result(eqx.Module):
    """Output of ``jaxves.simulate``.

    Per step (shape (steps+1,)): t, aspect_ratio, pole_ratio (pole-to-pole
    length over diameter), tmp_pole (TMP at the north pole), area, volume,
    energy (Helfrich, units of 8 pi kappa), level (field amplitude), pore_fraction,
    pore_conductance, pore_current (``jaxves.poration``; 0 without it).
    Per saved frame (shape (frames, n+1) unless noted): frame_t (frames,),
    shapes (frames, 2, n+1) with [r, z], tmp (TMP along the arclength), tension,
    tau_n, tau_t (Maxwell tractions), log_pores (ln N/N0). status (0 ok), fail_time, message;
    peak_resolution, peak_time: the largest curvature x node spacing over the steps and when
    (``warning``: set where the shape sharpened past ``integrate.SHARPENED_LIMIT``).
    Names, units and descriptions: ``jaxves.outputs``.
    """

    t: jax.Array
    aspect_ratio: jax.Array
    pole_ratio: jax.Array
    tmp_pole: jax.Array
    area: jax.Array
    volume: jax.Array
    energy: jax.Array
    level: jax.Array
    pore_fraction: jax.Array
    pore_conductance: jax.Array
    pore_current: jax.Array
    frame_t: jax.Array
    shapes: jax.Array
    tmp: jax.Array
    tension: jax.Array
    tau_n: jax.Array
    tau_t: jax.Array
    log_pores: jax.Array
    status: int = eqx.field(static=True, default=0)
    fail_time: float = eqx.field(static=True, default=float("nan"))
    message: str = eqx.field(static=True, default="ok")
    metadata: dict = eqx.field(static=True, default_factory=dict)
    peak_resolution: float = eqx.field(static=True, default=float("nan"))
    peak_time: float = eqx.field(static=True, default=float("nan"))

    @property
    def warning(self) -> str:
        """'' or the warning that the shape sharpened to about one node spacing."""
        from .integrate import sharpened_warning

        return sharpened_warning(self.peak_resolution, self.peak_time)

    @property
    def sequence(self) -> str:
        """Prolate/oblate transition sequence, e.g. 'POP' (from aspect_ratio crossing 1)."""
        return transition_sequence(self.aspect_ratio)

    @property
    def final_shape_kind(self) -> str:
        """'prolate' or 'oblate' at the last step."""
        return "prolate" if float(self.aspect_ratio[-1]) >= 1.0 else "oblate"

    def shape_at(self, index: int) -> Shape:
        """The saved frame ``index`` as a Shape."""
        return Shape(self.shapes[index, 0], self.shapes[index, 1])

    def frame_index(self, time: float) -> int:
        """Index of the saved frame closest to ``time``."""
        return int(np.argmin(np.abs(np.asarray(self.frame_t) - time)))

    def arclength(self, index: int):
        """Arclength from the north pole at the nodes of frame ``index``."""
        from .geometry import arclength

        return arclength(self.shape_at(index))

    def legendre_modes(self, lmax: int = 8):
        """s_l (frames, lmax+1) of every saved frame."""
        return jnp.stack([legendre_modes(self.shape_at(i), lmax) for i in range(self.frame_t.shape[0])])

    @property
    def ok(self) -> bool:
        return self.status == 0
