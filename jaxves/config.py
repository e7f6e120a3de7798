"""Physical and numerical parameters as immutable pytrees (DESIGN.md section 4).

Physics holds what a user sweeps or differentiates (array leaves); Numerics
holds what changes the compiled program (static fields).
"""
from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ._checks import check_range, is_concrete

SCHEMES = ("sbdf1", "sbdf2")
SYMMETRIES = ("auto", "mirror", "none")


class Physics(eqx.Module):
    """Dimensionless parameters of the seed model (Sec. II of the seed paper).

    nu: reduced volume 3 sqrt(4 pi) V / A^(3/2), in (0, 1).
    chi: bending rigidity C_m kappa_b / (sigma_e mu_e a^2) (= 1/t_b), > 0.
    beta: field strength a C_m eps_e eps0 E0^2 / (sigma_e mu_e) (= 1/t_h), >= 0.
    sigma_r: conductivity ratio sigma_i / sigma_e, > 0.
    lam: viscosity ratio mu_i / mu_e, > 0.
    eps_r: permittivity ratio eps_i / eps_e, > 0.
    conductance: membrane conductance g in d phi_m/dt = E_n,out - g phi_m, >= 0.
    """

    nu: float = 0.9
    chi: float = 0.01
    beta: float = 2.0
    sigma_r: float = 0.1
    lam: float = 1.0
    eps_r: float = 1.0
    conductance: float = 0.0

    def __check_init__(self):
        check_range("nu", self.nu, 0.0, 1.0, low_open=True, high_open=True)
        check_range("chi", self.chi, 0.0, low_open=True)
        check_range("beta", self.beta, 0.0)
        check_range("sigma_r", self.sigma_r, 0.0, low_open=True)
        check_range("lam", self.lam, 0.0, low_open=True)
        check_range("eps_r", self.eps_r, 0.0, low_open=True)
        check_range("conductance", self.conductance, 0.0)

    @property
    def t_m(self):
        """Membrane charging time t_m = 1/2 + 1/sigma_r (sphere, Schwan)."""
        return 0.5 + 1.0 / self.sigma_r

    @property
    def viscous_single(self):
        """Single-layer prefactor 1/(4 pi (1 + lam)) of the boundary integral equation."""
        return 1.0 / (4.0 * jnp.pi * (1.0 + self.lam))

    def is_unit_viscosity_ratio(self) -> bool:
        """True when lam == 1 is known at trace time (double layer not needed)."""
        return is_concrete(self.lam) and float(self.lam) == 1.0


class Numerics(eqx.Module):
    """Discretisation and time-stepping settings (all static).

    n: number of intervals of the generating curve; fields live on n + 1 nodes
        from pole to pole (multiple of 4, >= 8).
    dt: target time step (each pulse segment uses segment_length / ceil(length / dt)).
    scheme: 'sbdf1' (first order) or 'sbdf2' (second order) semi-implicit BDF.
    panel_order: Gauss-Legendre points per quadrature panel.
    panels_per_node: quadrature panels per node spacing is 1 / nodes_per_panel;
        nodes_per_panel = n / number_of_panels.
    reparametrize: redistribute nodes to equal arclength when their spacing
        becomes uneven by more than reparametrize_threshold (relative).
    filter_strength: exponential filter exp(-s (k/n)^36) applied to the shape each
        step (0 disables).
    max_area_drift, max_volume_drift: relative drifts that stop a run as unstable.
    symmetry: 'mirror' uses the up-down mirror symmetry of the case (shape
        symmetric about z = 0; the uniform axial field keeps it): kernel rows are
        evaluated for the upper half of the targets only, the rest mirrored
        (jaxves.quadrature), and the state is symmetrised each step; about 1.4x
        faster per step. 'none': the general path. 'auto' (default): the entry
        points (simulate, sweeps, pulse design) choose 'mirror' when the initial
        shape is symmetric to 1e-10 and 'none' otherwise; the pure functions
        (integrate.step, trajectory) read 'auto' as 'none'.
    switch_start, switch_window: graded steps at the start of every pulse
        segment (t = 0 and each switch): the first step is switch_start * dt,
        each next one 1 + (1 - switch_start) dt / switch_window times larger,
        until they reach dt, so that the steps grow linearly in time over
        about switch_window time units (switch_start = 0 or 1, or
        switch_window = 0: equal steps). Resolves the transients after a
        switch (after a reversal or switch-off of a charged membrane the
        tension is strongly negative for about one time unit) and makes the
        first-order restart step small. A window fixed in time (not in steps)
        makes dt -> dt/2 halve every step: clean convergence orders. Measured
        on 12 BP(w, w) pulses (beta 1.5-4, w = 1-3 t_m) at n = 24, dt = 0.05
        (benchmarks/reversal_steps.py): a window of 0.2 lets 5 runs stop with
        area drift > 1 % within 1.5 time units of the reversal, 0.5 lets 2
        stop, 1.0 none, and all sequences match dt = 0.025. The growth per
        step stays below 2 (window >= dt), well inside the zero-stability
        bound 1 + sqrt(2) of variable-step BDF2. Cost: about 2.2 window / dt
        extra steps per switch; a segment much shorter than the window takes
        steps of about switch_start * dt throughout (use switch_window = 0,
        equal steps, when dt alone resolves the switch, e.g. dt = 1e-5).
    """

    n: int = eqx.field(static=True, default=32)
    dt: float = eqx.field(static=True, default=0.01)
    scheme: str = eqx.field(static=True, default="sbdf2")
    panel_order: int = eqx.field(static=True, default=16)
    nodes_per_panel: int = eqx.field(static=True, default=4)
    reparametrize: bool = eqx.field(static=True, default=True)
    reparametrize_threshold: float = eqx.field(static=True, default=0.05)
    filter_strength: float = eqx.field(static=True, default=0.0)
    max_area_drift: float = eqx.field(static=True, default=0.01)
    max_volume_drift: float = eqx.field(static=True, default=0.01)
    switch_start: float = eqx.field(static=True, default=0.05)
    switch_window: float = eqx.field(static=True, default=1.0)
    symmetry: str = eqx.field(static=True, default="auto")

    def __check_init__(self):
        if not isinstance(self.n, int) or self.n < 8 or self.n % 4:
            raise ValueError(f"n = {self.n} must be an integer multiple of 4 and >= 8")
        check_range("dt", self.dt, 0.0, 1.0, low_open=True)
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme = {self.scheme!r} is not one of {SCHEMES}")
        if not isinstance(self.panel_order, int) or not 4 <= self.panel_order <= 64:
            raise ValueError(f"panel_order = {self.panel_order} must be an integer in [4, 64]")
        if self.nodes_per_panel not in (1, 2, 4) or self.n % self.nodes_per_panel:
            raise ValueError(f"nodes_per_panel = {self.nodes_per_panel} must be 1, 2 or 4 and divide n")
        check_range("reparametrize_threshold", self.reparametrize_threshold, 0.0, 10.0)
        check_range("filter_strength", self.filter_strength, 0.0, 100.0)
        check_range("max_area_drift", self.max_area_drift, 0.0, 1.0, low_open=True)
        check_range("max_volume_drift", self.max_volume_drift, 0.0, 1.0, low_open=True)
        check_range("switch_start", self.switch_start, 0.0, 1.0)
        check_range("switch_window", self.switch_window, 0.0, 1e3)
        if 0 < self.switch_window < self.dt:
            raise ValueError(f"switch_window = {self.switch_window} must be 0 (equal steps) or >= dt = {self.dt} "
                             "(the graded steps then grow by at most 2x per step)")
        if self.symmetry not in SYMMETRIES:
            raise ValueError(f"symmetry = {self.symmetry!r} is not one of {SYMMETRIES}")

    @property
    def mirror(self) -> bool:
        """True when the mirror-symmetric fast path is on (symmetry == 'mirror')."""
        return self.symmetry == "mirror"

    def ramp(self) -> tuple:
        """Relative sizes (step / dt) of the graded first steps of every pulse segment."""
        if self.switch_window == 0:
            return ()
        growth = self.switch_growth
        sizes, h = [], self.switch_start
        while 0 < h < 1.0 - 1e-12:
            sizes.append(h)
            h *= growth
        return tuple(sizes)

    @property
    def switch_growth(self) -> float:
        """Ratio of consecutive graded steps, 1 + (1 - switch_start) dt / switch_window."""
        if self.switch_window == 0:
            return 1.0
        return 1.0 + (1.0 - self.switch_start) * self.dt / self.switch_window
