"""Membrane properties from measured deformation: least-squares fits with uncertainties.

A :class:`Measurement` (times in seconds, the aspect ratio, the deformation D = (AR - 1)/(AR + 1)
or the pole TMP in volts, a noise level per point or none) and a :class:`Setting` (the known
``jaxves.units.DimensionalSetup``, reduced volume, pulse in seconds, numerics) define the model
y(t; x) of the chosen free parameters x (``FREE``: kappa_b, C_m, the conductivities and
viscosities, the radius, the reduced volume, the pulse's time offset t0). :func:`fit` minimises

    chi^2(x) = sum_i ((y(t_i; x) - y_i) / s_i)^2

with Levenberg-Marquardt (``optimistix.LevenbergMarquardt``) on the exact Jacobian of the
simulation (forward mode through ``jaxves.solve``: one pass of the primal and p tangents per
iteration), in log x for the positive parameters, within bounds (walls: a step past one is
refused), from the best of a start and a Latin hypercube of candidates (the misfit of a pulse
response can have several basins).
Uncertainties are those of the Gauss-Newton Hessian at the minimum (Bard 1974, Nonlinear
Parameter Estimation, ch. 7; Press et al., Numerical Recipes, Sec. 15.5):

    cov(log x) = s^2 (J^T J)^-1,   J_ij = d y(t_i) / d log x_j / s_i,

with s = 1 for given noise levels and s^2 = chi^2 / (m - p) (the residuals' variance) without;
the SI standard deviation is x sigma(log x). A direction of J^T J with sigma(log x) > 1 (the data
fix that combination to no better than a factor e) is reported as not identifiable, naming the
parameters that make it up.

The AC capacitance method (Salipante, Knorr, Dimova & Vlahovska 2012 Soft Matter 8:3810):
:func:`capacitance_from_switch_frequency` and :func:`switch_frequency_from_scan` give C_m from the
prolate-oblate switch frequency of a quasi-spherical vesicle (``jaxves.theory.switch_frequency``).
"""
from __future__ import annotations

import csv
import dataclasses
import math
import re
import time
import warnings
from typing import Mapping, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from . import compilation, quantities, theory
from ._checks import require_x64
from .config import Numerics, Physics
from .geometry import Shape, with_resolution
from .shapes import INITIAL_SHAPE_N, initial_shape, stress_free_shape
from .solver import SaveAt, plan_steps, solve
from .units import UNITS, DimensionalSetup
from .waveforms import stretch_time

__all__ = ["FREE", "SIGNALS", "Measurement", "Setting", "FitReport", "fit", "model_values", "signal_values", "setup_at",
           "capacitance_from_switch_frequency", "switch_frequency_from_scan", "NotIdentifiableWarning"]

#: parameters a fit may free: name -> SI unit. The setup's fields (``jaxves.units.UNITS``) that the
#: model depends on, the reduced volume nu (it sets the initial stress-free shape) and t0 [s], the time of
#: the pulse's start on the data's clock.
FREE = {**{k: UNITS[k] for k in ("kappa_b", "C_m", "sigma_e", "sigma_i", "mu_e", "mu_i", "a")}, "nu": "1", "t0": "s"}
#: free parameters fitted on a linear scale (the others in log x)
LINEAR = ("nu", "t0")
#: other names accepted for them
FREE_ALIASES = {"kappa": "kappa_b", "Cm": "C_m", "radius": "a"}
#: measured signals: name -> (unit, description)
SIGNALS = {
    "aspect_ratio": ("1", "aspect ratio (max z - min z) / (2 max r)"),
    "deformation": ("1", "deformation D = (AR - 1) / (AR + 1) (Taylor; > 0 prolate)"),
    "tmp_pole": ("V", "transmembrane potential at the pole facing the anode (north), volts"),
}
#: the bounds of every free parameter span [0, SPAN] in the variables of the minimiser (its damping is
#: absolute: a wider span damps the first steps more)
SPAN = 10.0
#: weighted residual of a point where the simulation failed (Levenberg-Marquardt then rejects the step)
FAILED_RESIDUAL = 1e6
#: a direction of the Hessian known to no better than this in log x is not identifiable
IDENTIFIABLE_LOG_SIGMA = 1.0


class NotIdentifiableWarning(UserWarning):
    """A combination of the free parameters is not determined by the data."""


# ----------------------------------------------------------------------------
# the data
# ----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Measurement:
    """A measured time series.

    times: (m,) strictly increasing, finite [s]; values: (m,) finite, in the signal's unit
    (``SIGNALS``); sigma: the noise level of each point (a number or (m,), > 0) or None: estimated
    from the residuals of the fit; signal: a key of ``SIGNALS``. ValueError naming the problem.
    """

    times: np.ndarray
    values: np.ndarray
    sigma: np.ndarray | None = None
    signal: str = "aspect_ratio"

    def __post_init__(self):
        if self.signal not in SIGNALS:
            raise ValueError(f"Measurement: signal {self.signal!r} is not one of {sorted(SIGNALS)}")
        t = _vector("times", self.times)
        v = _vector("values", self.values)
        if t.size != v.size:
            raise ValueError(f"Measurement: times ({t.size}) and values ({v.size}) must have the same length")
        if t.size < 2:
            raise ValueError(f"Measurement: need at least 2 points, got {t.size}")
        steps = np.diff(t)
        if np.any(steps == 0):
            i = int(np.argmax(steps == 0))
            raise ValueError(f"Measurement: duplicate time {t[i]!r} s at points {i} and {i + 1}")
        if np.any(steps < 0):
            i = int(np.argmax(steps < 0))
            raise ValueError(f"Measurement: times must be sorted (increasing); point {i + 1} ({t[i + 1]!r} s) "
                             f"comes before point {i} ({t[i]!r} s)")
        sigma = None
        if self.sigma is not None:
            sigma = np.broadcast_to(np.asarray(self.sigma, dtype=float), t.shape).copy()
            if not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
                raise ValueError("Measurement: sigma (the noise level per point) must be finite and > 0")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "sigma", sigma)

    @property
    def size(self) -> int:
        return int(self.times.size)

    @classmethod
    def from_csv(cls, path, signal: str | None = None) -> "Measurement":
        """Read a CSV file with a header: a time column that names its unit (``t_s``, ``t_ms``,
        ``t [ms]``, ``time (us)``), a value column (``aspect_ratio``, ``deformation`` or
        ``tmp_pole [V]``; ``signal`` picks one where several are present) and optionally ``sigma``
        (the noise level per point, in the signal's unit). Lines starting with '#' are comments."""
        with open(path, newline="") as f:
            rows = [row for row in csv.reader(line for line in f if not line.lstrip().startswith("#"))]
        rows = [[c.strip() for c in row] for row in rows if any(c.strip() for c in row)]
        if len(rows) < 2:
            raise ValueError(f"{path}: needs a header line and data lines")
        header = [_column(c) for c in rows[0]]
        names = [h[0] for h in header]
        time_cols = [i for i, name in enumerate(names) if name in ("t", "time")]
        if len(time_cols) != 1:
            raise ValueError(f"{path}: needs one time column (t_s, 't [ms]', ...); header {rows[0]}")
        it = time_cols[0]
        if header[it][1] is None:
            raise ValueError(f"{path}: the time column {rows[0][it]!r} has no unit; name it e.g. 't_s' or 't [ms]'")
        found = [s for s in SIGNALS if s in names]
        if signal is None and len(found) != 1:
            raise ValueError(f"{path}: needs one signal column of {sorted(SIGNALS)} (found {found}); "
                             "pass signal= to choose")
        signal = signal or found[0]
        if signal not in names:
            raise ValueError(f"{path}: no column {signal!r} (header {rows[0]})")
        iv = names.index(signal)
        try:
            data = np.array([[float(c) for c in row] for row in rows[1:]], dtype=float)
        except ValueError as e:
            raise ValueError(f"{path}: a data line is not numeric ({e})") from None
        if data.ndim != 2 or data.shape[1] != len(names):
            raise ValueError(f"{path}: every data line needs {len(names)} values")
        seconds = quantities.to_si(f"{path}: column {rows[0][it]!r}", f"1 {header[it][1]}", "s")
        values = data[:, iv] * _value_scale(path, rows[0][iv], header[iv][1], SIGNALS[signal][0])
        sigma = None
        if "sigma" in names:
            i_s = names.index("sigma")
            sigma = data[:, i_s] * _value_scale(path, rows[0][i_s], header[i_s][1], SIGNALS[signal][0])
        return cls(times=data[:, it] * seconds, values=values, sigma=sigma, signal=signal)


def _vector(name, x) -> np.ndarray:
    v = np.asarray(x, dtype=float).reshape(-1) if np.ndim(x) <= 1 else None
    if v is None:
        raise ValueError(f"Measurement: {name} must be a 1-D array, got shape {np.shape(x)}")
    bad = ~np.isfinite(v)
    if np.any(bad):
        raise ValueError(f"Measurement: {name} has a non-finite value (NaN or inf) at point {int(np.argmax(bad))}")
    return v


_UNIT_SUFFIX = {"s": "s", "ms": "ms", "us": "us", "ns": "ns", "v": "V", "mv": "mV"}


def _column(text: str) -> tuple:
    """(name, unit or None) of a header cell: 't [ms]', 'time (s)', 't_us', 'aspect_ratio'."""
    m = re.fullmatch(r"\s*([A-Za-z_][A-Za-z_0-9]*?)\s*[\[(]\s*([^\])]+?)\s*[\])]\s*", text)
    if m:
        return m.group(1).lower(), m.group(2)
    name = text.strip()
    for suffix, unit in _UNIT_SUFFIX.items():
        base = name[: -len(suffix) - 1]
        if name.lower().endswith("_" + suffix) and base.lower() in ("t", "time", "tmp_pole", "sigma"):
            return base.lower(), unit
    return name.lower(), None


def _value_scale(path, label, unit, expected) -> float:
    """The factor from a column's unit to the signal's unit (1 for dimensionless signals)."""
    if expected == "1":
        if unit not in (None, "1", "-"):
            raise ValueError(f"{path}: column {label!r} is dimensionless, got unit {unit!r}")
        return 1.0
    if unit is None:
        raise ValueError(f"{path}: column {label!r} has no unit; name it e.g. '{label} [V]'")
    return quantities.to_si(f"{path}: column {label!r}", f"1 {unit}", expected)


# ----------------------------------------------------------------------------
# the model
# ----------------------------------------------------------------------------
class Setting(eqx.Module):
    """What is known of the experiment: ``setup`` (a DimensionalSetup: the starting values of the free
    parameters, the fixed values of the others), ``nu`` (reduced volume), ``pulse`` (a pulse or drive
    with its times in seconds: ``pulses.unipolar(0.21)``; t = 0 is its start), ``numerics``, the
    initial shape's ``start`` and ``branch`` (``jaxves.initial_shape``)."""

    setup: DimensionalSetup = eqx.field(static=True)
    nu: float = eqx.field(static=True)
    pulse: eqx.Module
    numerics: Numerics = eqx.field(static=True)
    start: str = eqx.field(static=True)
    branch: str = eqx.field(static=True)
    shape: Shape  # the initial shape, computed once here (never inside a trace)

    def __init__(self, setup: DimensionalSetup, nu: float, pulse, numerics: Numerics | None = None,
                 start: str = "stress-free", branch: str = "prolate"):
        if not isinstance(setup, DimensionalSetup):
            raise TypeError("Setting: setup must be a jaxves.units.DimensionalSetup (SI units)")
        self.setup, self.nu, self.pulse = setup, float(nu), pulse
        self.numerics = Numerics() if numerics is None else numerics
        self.numerics.require_fixed_steps("fit (its steps are planned once for every estimate)")
        self.start, self.branch = start, branch
        self.shape = initial_shape(self.nu, self.numerics.n, start, branch)

    def value(self, name: str) -> float:
        """The setting's value of a free parameter (t0: 0)."""
        if name in LINEAR:
            return 0.0 if name == "t0" else self.nu
        return float(getattr(self.setup, name if name != "mu_i" else "mu_i_value"))


def _physics(setting: Setting, x: Mapping):
    """(Physics, t_c [s]) at the SI values x of the free parameters."""
    setup = setup_at(setting, x)
    groups = setup.to_physics(x.get("nu", setting.nu))
    if setting.setup.mu_i is None and "mu_i" not in x:
        groups["lam"] = 1.0  # equal viscosities stay exactly so (the program without the double layer)
    return Physics(**groups), setup.t_c


def setup_at(setting: Setting, x: Mapping) -> DimensionalSetup:
    """The setting's setup with the free setup fields of x (SI values; nu and t0 are not setup fields)."""
    return setting.setup.replace(**{k: v for k, v in x.items() if k not in LINEAR})


def _initial_shape(setting: Setting, x: Mapping) -> Shape:
    """The initial shape: the setting's, or with nu free the stress-free shape at x['nu'] (differentiable
    through its implicit Newton solve, ``shapes.solve_stress_free``)."""
    if "nu" not in x:
        return setting.shape
    shape = stress_free_shape(x["nu"], setting.branch, n=max(setting.numerics.n, INITIAL_SHAPE_N))
    return with_resolution(shape, setting.numerics.n)


def model_values(setting: Setting, x: Mapping, times, signal: str = "aspect_ratio", n_steps=None):
    """The model's signal at ``times`` [s] for the SI values ``x`` of the free parameters (pure,
    differentiable in x). Before the pulse (t < t0) the vesicle rests in its initial shape. ``n_steps``:
    the static steps per pulse segment (``_plan``); default planned at x (which must then be concrete)."""
    if signal not in SIGNALS:
        raise ValueError(f"model_values: signal {signal!r} is not one of {sorted(SIGNALS)}")
    if n_steps is None:
        n_steps, _ = _plan(setting, x, times, margin=1.0)
    physics, t_c = _physics(setting, x)
    t0 = x.get("t0", 0.0)
    ts = jnp.maximum((jnp.asarray(times) - t0) / t_c, 0.0)
    pulse = stretch_time(setting.pulse, 1.0 / t_c)
    sol = solve(_initial_shape(setting, x), physics, pulse, ts[-1], setting.numerics, SaveAt(ts=ts), n_steps=n_steps)
    return signal_values(signal, sol.ys["aspect_ratio"], sol.ys["tmp_pole"], setup_at(setting, x)), sol.status


def signal_values(signal: str, aspect_ratio, tmp_pole, setup: DimensionalSetup):
    """The measured signal (``SIGNALS``) of a run's aspect ratio and pole TMP (in E0 a): the aspect ratio,
    D = (AR - 1) / (AR + 1), or the TMP in volts."""
    if signal == "aspect_ratio":
        return aspect_ratio
    if signal == "deformation":
        return (aspect_ratio - 1.0) / (aspect_ratio + 1.0)
    return tmp_pole * setup.potential_scale


def _plan(setting: Setting, x: Mapping, times, margin: float = 1.5):
    """Static steps for the model at x, with room for t_c to fall by ``margin`` (steps then stay <= dt)."""
    _, t_c = _physics(setting, {k: float(v) for k, v in x.items()})
    t_end = (float(times[-1]) - float(x.get("t0", 0.0))) / t_c * margin
    return plan_steps(stretch_time(setting.pulse, margin / t_c), max(t_end, 1e-9), setting.numerics), t_c


# ----------------------------------------------------------------------------
# parametrisation: u in [0, SPAN] <-> x (SI, within bounds)
# ----------------------------------------------------------------------------
def _check_free(free, setting: Setting, measurement: Measurement) -> tuple:
    names = []
    for name in free:
        name = FREE_ALIASES.get(name, name)
        if name not in FREE:
            raise ValueError(f"fit: unknown free parameter {name!r}; valid: {', '.join(FREE)} "
                             f"(aliases {', '.join(FREE_ALIASES)})")
        if name in names:
            raise ValueError(f"fit: free parameter {name!r} given twice")
        names.append(name)
    if not names:
        raise ValueError("fit: name at least one free parameter")
    if "nu" in names and setting.start != "stress-free":
        raise ValueError("fit: nu can be fitted from the stress-free initial shape only (start = 'stress-free'), "
                         f"got start = {setting.start!r}")
    if measurement.size <= len(names):
        raise ValueError(f"fit: {measurement.size} data points cannot determine {len(names)} free parameters "
                         "(need more points than parameters)")
    return tuple(names)


def _bounds(names, setting: Setting, measurement: Measurement, bounds: Mapping | None) -> dict:
    """name -> (lo, hi) in SI: given, or a factor 10 around the setup's value (t0: +- a quarter of the record;
    nu: [nu - 0.1, nu + 0.09] within the valid range)."""
    span = float(measurement.times[-1] - measurement.times[0])
    out = {}
    for name in names:
        v = setting.value(name)
        default = {"t0": (-0.25 * span, 0.25 * span),
                   "nu": (max(v - 0.1, 0.55), min(v + 0.09, 0.995))}.get(name, (v / 10.0, v * 10.0))
        lo, hi = (bounds or {}).get(name, default)
        lo, hi = float(lo), float(hi)
        if not (lo < hi) or (name not in LINEAR and lo <= 0) or (name == "nu" and not (0.5 < lo and hi < 1.0)):
            valid = {"t0": "lo < hi", "nu": "0.5 < lo < hi < 1"}.get(name, "0 < lo < hi")
            raise ValueError(f"fit: bounds of {name} must be {valid} (got ({lo!r}, {hi!r}))")
        out[name] = (lo, hi)
    for name in bounds or {}:
        if FREE_ALIASES.get(name, name) not in out:
            raise ValueError(f"fit: bounds given for {name!r}, which is not a free parameter")
    return out


def _scale(name):
    """(to_s, from_s): x <-> s, log x for positive parameters, x itself for nu and t0."""
    return (lambda x: x, lambda s: s) if name in LINEAR else (jnp.log, jnp.exp)


def _to_x(u, names, bounds):
    """x = from_s(s_lo + (s_hi - s_lo) u / SPAN) per parameter, u clipped to [0, SPAN] (the bounds; a u outside them
    is a step the residuals refuse, ``_least_squares``). Unlike a sigmoid map, the walls add no
    stationary points of their own."""
    out = {}
    for i, name in enumerate(names):
        to_s, from_s = _scale(name)
        s_lo, s_hi = to_s(bounds[name][0]), to_s(bounds[name][1])
        out[name] = from_s(s_lo + (s_hi - s_lo) * jnp.clip(u[i], 0.0, SPAN) / SPAN)
    return out


def _to_u(x, names, bounds):
    u = []
    for name in names:
        to_s, _ = _scale(name)
        s_lo, s_hi = float(to_s(bounds[name][0])), float(to_s(bounds[name][1]))
        frac = (float(to_s(x[name])) - s_lo) / (s_hi - s_lo)
        if not 0.0 < frac < 1.0:
            raise ValueError(f"fit: the start value {x[name]!r} of {name} is not inside its bounds {bounds[name]}")
        u.append(frac * SPAN)
    return jnp.asarray(u)


def _twice(f):
    """v -> (f(v), f(v)) from one evaluation (jacfwd with has_aux: the Jacobian and the value)."""
    def g(v):
        y = f(v)
        return y, y
    return g


def _with_jacobian(f):
    """f: u -> y with a JVP rule that computes the whole Jacobian in one forward pass (jacfwd: the
    primal once, the p tangents batched), so a linearisation (optimistix) costs one simulation."""
    @jax.custom_jvp
    def g(u):
        return f(u)

    @g.defjvp
    def g_jvp(primals, tangents):
        (u,), (du,) = primals, tangents
        jac, y = jax.jacfwd(_twice(f), has_aux=True)(u)
        return y, jac @ du

    return g


# ----------------------------------------------------------------------------
# the fit
# ----------------------------------------------------------------------------
@dataclasses.dataclass
class FitReport:
    """The outcome of :func:`fit`.

    names: free parameters; values, sigmas: estimates and standard deviations [SI, ``FREE``];
    correlations: (p, p); chi2: sum of squared weighted residuals at the estimate; dof: m - p;
    noise: the noise level used (given, or estimated sqrt(chi2 / dof) of the unweighted residuals);
    noise_estimated: whether it was; model: the fitted signal at the data times; residuals:
    data - model; converged; starts: (start values, final chi2) of every Levenberg-Marquardt run;
    simulations: runs, those of the iterations with p tangents each, those of the candidates without;
    wall_time [s]; warnings: texts (not identifiable, at a bound).
    """

    names: tuple
    values: np.ndarray
    sigmas: np.ndarray
    correlations: np.ndarray
    chi2: float
    dof: int
    noise: np.ndarray
    noise_estimated: bool
    model: np.ndarray
    residuals: np.ndarray
    converged: bool
    starts: list
    simulations: int
    wall_time: float
    warnings: list

    @property
    def estimates(self) -> dict:
        """name -> (value, sigma) [SI]."""
        return {n: (float(v), float(s)) for n, v, s in zip(self.names, self.values, self.sigmas)}

    def to_json(self) -> dict:
        """The JSON record (``jaxves fit`` writes it to fit.json)."""
        return {
            "estimates": {n: {"value": float(v), "sigma": float(s), "unit": FREE[n]}
                          for n, v, s in zip(self.names, self.values, self.sigmas)},
            "correlations": {"names": list(self.names), "matrix": np.asarray(self.correlations).tolist()},
            "misfit": {"chi2": self.chi2, "dof": self.dof, "reduced_chi2": self.chi2 / self.dof,
                       "noise": float(np.mean(self.noise)), "noise_estimated": self.noise_estimated},
            "converged": self.converged,
            "starts": [{"start": dict(zip(self.names, map(float, s))), "chi2": float(c)} for s, c in self.starts],
            "simulations": self.simulations,
            "wall_time_s": self.wall_time,
            "warnings": list(self.warnings),
        }


def fit(measurement: Measurement, setting: Setting, free, *, start: Mapping | None = None,
        bounds: Mapping | None = None, starts: int = 2, candidates: int | None = None, seed: int = 0,
        rtol: float = 1e-5, max_steps: int = 40, replans: int = 3) -> FitReport:
    """Fit the free parameters to the measurement (see the module docstring).

    Arguments:
        measurement: the data; setting: what is known (its setup gives the start and the fixed values).
        free: names of ``FREE`` (or ``FREE_ALIASES``) to fit.
        start: SI start values (default the setting's; t0: 0); bounds: name -> (lo, hi) SI (default a
            factor 10 around the setup's value; t0 +- a quarter of the record; nu -0.1 .. +0.09).
        candidates: points of a Latin hypercube in the bounds (drawn with ``seed``; default 4 per free
            parameter, 0 for none) whose chi2 is computed beside the start's, in one batched run without
            derivatives, before any iteration: the misfit of a pulse response can have several basins.
        starts: Levenberg-Marquardt runs, from the ``starts`` points of lowest chi2 among the start and
            the candidates (at most candidates + 1); the lowest final chi2 wins.
        rtol: Levenberg-Marquardt's relative (and absolute, in the bounded variables) tolerance.
        max_steps: iterations per start.
        replans: times the static step plan may be redone when the estimate moved t_c by more than
            the plan's margin (1.5x).
    Returns: FitReport. Warns NotIdentifiableWarning for undetermined parameter combinations.
    Raises: ValueError naming a bad input, before any compilation.
    """
    require_x64()
    if not isinstance(measurement, Measurement):
        raise TypeError("fit: measurement must be a jaxves.inference.Measurement")
    if not isinstance(setting, Setting):
        raise TypeError("fit: setting must be a jaxves.inference.Setting")
    names = _check_free(free, setting, measurement)
    box = _bounds(names, setting, measurement, bounds)
    x_start = {n: setting.value(n) for n in names}
    for key, v in (start or {}).items():
        key = FREE_ALIASES.get(key, key)
        if key not in names:
            raise ValueError(f"fit: start value given for {key!r}, which is not a free parameter")
        x_start[key] = float(v)
    candidates = 4 * len(names) if candidates is None else int(candidates)
    if candidates < 0:
        raise ValueError(f"fit: candidates must be >= 0, got {candidates!r}")
    if int(starts) < 1:
        raise ValueError(f"fit: starts must be >= 1, got {starts!r}")
    starts = min(int(starts), candidates + 1)

    times = jnp.asarray(measurement.times)
    data = jnp.asarray(measurement.values)
    weights = jnp.asarray(1.0 / measurement.sigma) if measurement.sigma is not None else jnp.ones_like(data)
    clock = time.perf_counter()
    points = np.concatenate([np.asarray(_to_u(x_start, names, box))[None, :],
                             _latin_hypercube(candidates, len(names), seed) * SPAN])
    misfit = (_misfits(points, names, box, setting, measurement.signal, times, data, weights) if candidates
              else np.zeros(1))
    chosen = np.argsort(np.where(np.isfinite(misfit), misfit, np.inf), kind="stable")[:starts]
    runs = [_fit_from(jnp.asarray(points[k]), names, box, setting, measurement.signal, times, data, weights, rtol,
                      max_steps, replans) for k in chosen]
    best = min(runs, key=lambda run: run.chi2 if np.isfinite(run.chi2) else np.inf)
    report = _uncertainties(names, best, box, measurement)
    return dataclasses.replace(
        report, converged=best.converged, simulations=sum(run.simulations for run in runs) + candidates + 1,
        starts=[(np.array([float(v) for v in _to_x(jnp.asarray(points[k]), names, box).values()]), run.chi2)
                for k, run in zip(chosen, runs)],
        wall_time=time.perf_counter() - clock)


def _latin_hypercube(count: int, dims: int, seed: int) -> np.ndarray:
    """(count, dims) points in (0, 1)^dims, one in each of ``count`` equal strata of every dimension."""
    rng = np.random.default_rng(seed)
    strata = np.stack([rng.permutation(count) for _ in range(dims)], axis=1)
    return (strata + rng.uniform(0.05, 0.95, (count, dims))) / max(count, 1)


def _misfits(points, names, box, setting, signal, times, data, weights) -> np.ndarray:
    """chi2 at each row of points (bounded variables u), inf where the run fails: one vmapped run, no derivatives,
    on a step plan that covers every point."""
    plans = [_plan(setting, _concrete_x(jnp.asarray(u), names, box), times, margin=1.0)[0] for u in points]
    n_steps = tuple(int(c) for c in np.max(np.asarray(plans), axis=0))
    return np.asarray(_batched_misfit(jnp.asarray(points), names, box, setting, signal, times, data, weights,
                                      n_steps))


@compilation.by_numerics(lambda points, names, box, setting, *rest: setting.numerics)
def _batched_misfit(points, names, box, setting, signal, times, data, weights, n_steps):
    def chi2(u):
        r, ok = _weighted_residuals(u, names, box, setting, signal, times, data, weights, n_steps)
        return jnp.where(jnp.all(ok), jnp.sum(r**2), jnp.inf)

    return jax.vmap(chi2)(points)


def _weighted_residuals(u, names, box, setting, signal, times, data, weights, n_steps):
    """((model - data) * weights at u, whether each point counts): not where u is past the bounds or the run
    went unstable (parameters far from the data)."""
    values, status = model_values(setting, _to_x(u, names, box), times, signal, n_steps)
    ok = (status == 0) & jnp.all((u >= 0.0) & (u <= SPAN)) & jnp.isfinite(values)
    return (values - data) * weights, ok


class _Run(NamedTuple):
    """One start's outcome: u, weighted residuals and their Jacobian d r / d u there, chi2, simulations, success."""

    u: np.ndarray
    residuals: np.ndarray
    jacobian: np.ndarray
    chi2: float
    simulations: int
    converged: bool


def _fit_from(u0, names, box, setting, signal, times, data, weights, rtol, max_steps, replans) -> _Run:
    """Levenberg-Marquardt from u0, re-planning the static steps while the estimate leaves the plan's margin."""
    u, total = u0, 0
    for _ in range(replans + 1):
        n_steps, t_c_plan = _plan(setting, _concrete_x(u, names, box), times)
        u, r, jac, steps, ok = _least_squares(u, names, box, setting, signal, times, data, weights, rtol, max_steps,
                                              n_steps)
        total += int(steps) + 1  # the iterations, and the Jacobian at the end
        _, t_c = _physics(setting, _concrete_x(u, names, box))
        if t_c >= t_c_plan / 1.45:  # the plan still covers the estimate (steps <= dt)
            break
    r = np.asarray(r)
    return _Run(u=np.asarray(u), residuals=r, jacobian=np.asarray(jac), chi2=float(np.sum(r**2)), simulations=total,
                converged=bool(ok))


def _concrete_x(u, names, box) -> dict:
    return {k: float(v) for k, v in _to_x(u, names, box).items()}


@compilation.by_numerics(lambda u0, names, box, setting, *rest: setting.numerics)
def _least_squares(u0, names, box, setting, signal, times, data, weights, rtol, max_steps, n_steps):
    """(u, weighted residuals and their Jacobian at u, iterations, success) of Levenberg-Marquardt from u0."""
    def residuals(u):  # a point that does not count gets a residual that no step accepts
        r, ok = _weighted_residuals(u, names, box, setting, signal, times, data, weights, n_steps)
        return jnp.where(ok, r, FAILED_RESIDUAL)

    solver = optx.LevenbergMarquardt(rtol=rtol, atol=rtol)
    f = _with_jacobian(residuals)
    sol = optx.least_squares(lambda u, _: f(u), solver, u0, max_steps=max_steps, throw=False)
    jac, r = jax.jacfwd(_twice(residuals), has_aux=True)(sol.value)
    return sol.value, r, jac, sol.stats["num_steps"], sol.result == optx.RESULTS.successful


def _uncertainties(names, run: _Run, box, measurement) -> FitReport:
    """Covariance of the estimate from the Gauss-Newton Hessian (module docstring), from the Jacobian of the
    weighted residuals in u carried to s = log x (nu, t0: s = x) by ds/du = (s_hi - s_lo) / SPAN."""
    x = _concrete_x(jnp.asarray(run.u), names, box)
    s_range = np.array([float(_scale(n)[0](box[n][1]) - _scale(n)[0](box[n][0])) for n in names])
    jac = run.jacobian * SPAN / s_range[None, :]
    m, p = run.residuals.size, len(names)
    if measurement.sigma is None:  # unweighted residuals: the noise is their standard deviation
        noise = np.full(m, math.sqrt(run.chi2 / (m - p)))
        resid, jw, chi2 = -run.residuals, jac / noise[:, None], float(m - p)
    else:
        noise = measurement.sigma
        resid, jw, chi2 = -run.residuals * noise, jac, run.chi2
    _, sv, vt = np.linalg.svd(jw, full_matrices=False)
    inv = np.where(sv > sv[0] * 1e-14, 1.0 / np.maximum(sv, 1e-300), np.inf)
    cov_s = (vt.T * inv**2) @ vt
    sig_s = np.sqrt(np.diag(cov_s))
    values_x = np.array([x[n] for n in names])
    sigmas = np.array([sig_s[i] if n in LINEAR else x[n] * sig_s[i] for i, n in enumerate(names)])
    with np.errstate(invalid="ignore"):
        corr = cov_s / np.outer(sig_s, sig_s)
    notes = _identifiability(names, sv, vt, inv, measurement) + _at_bounds(names, x, box)
    for note in notes:
        warnings.warn(note, NotIdentifiableWarning, stacklevel=3)
    return FitReport(names=names, values=values_x, sigmas=sigmas, correlations=corr, chi2=chi2, dof=m - p,
                     noise=noise, noise_estimated=measurement.sigma is None, model=np.asarray(measurement.values) - resid,
                     residuals=resid, converged=run.converged, starts=[], simulations=0, wall_time=0.0, warnings=notes)


def _identifiability(names, sv, vt, inv, measurement) -> list:
    """A note for every direction of J^T J known to worse than IDENTIFIABLE_LOG_SIGMA in log x (t0 in
    fractions of the record, nu in units of 0.1), naming the parameters that make it up."""
    span = float(measurement.times[-1] - measurement.times[0])
    scale = np.array([{"t0": 1.0 / span, "nu": 10.0}.get(n, 1.0) for n in names])
    notes = []
    for k in range(len(sv)):
        weakest = inv[k] * np.linalg.norm(vt[k] * scale)
        if weakest > IDENTIFIABLE_LOG_SIGMA or not np.isfinite(weakest):
            direction = vt[k] * np.sign(vt[k][np.argmax(np.abs(vt[k]))])  # its largest component positive
            parts = " ".join(f"{c:+.2f} {n if n in LINEAR else 'log ' + n}" for c, n in zip(direction, names)
                             if abs(c) > 0.1)
            known = (f"only to +-{weakest:.3g} (a factor {math.exp(weakest):.3g})" if np.isfinite(weakest)
                     and weakest < 50 else "not at all")
            notes.append(f"not identifiable from these data: the combination {parts} is determined {known}; "
                         "fix one of its parameters or add data that separate them")
    return notes


def _at_bounds(names, x, box) -> list:
    notes = []
    for n in names:
        to_s = _scale(n)[0]
        lo, hi = box[n]
        frac = (float(to_s(x[n])) - float(to_s(lo))) / (float(to_s(hi)) - float(to_s(lo)))
        if frac < 1e-3 or frac > 1 - 1e-3:
            notes.append(f"{n} = {x[n]:.6g} is at its bound {lo if frac < 0.5 else hi:g}: its uncertainty is not "
                         "meaningful; widen the bounds")
    return notes


# ----------------------------------------------------------------------------
# the AC capacitance method
# ----------------------------------------------------------------------------
def capacitance_from_switch_frequency(f_switch, setup: DimensionalSetup, sigma_f=0.0) -> tuple:
    """(C_m, sigma) [F m-2] from the prolate-oblate switch frequency f_switch [Hz] (its standard
    deviation sigma_f): the quasi-spherical switch omega_c t_c of ``jaxves.theory.switch_frequency``
    (sigma_r, eps_r of ``setup``, no membrane conductance) with t_c = a C_m / sigma_e:
    C_m = omega_c t_c sigma_e / (2 pi a f_switch) (Salipante et al. 2012)."""
    f = float(f_switch)
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"f_switch must be a positive frequency in Hz, got {f_switch!r}")
    omega_tc = float(theory.switch_frequency(setup.sigma_r, setup.eps_r))
    if not math.isfinite(omega_tc):
        raise ValueError(f"no prolate-oblate switch for sigma_r = {setup.sigma_r:g}, eps_r = {setup.eps_r:g} "
                         "((1 + sigma_r)^2 >= 4 eps_r: prolate at every frequency)")
    c_m = omega_tc * setup.sigma_e / (2.0 * math.pi * setup.a * f)
    return c_m, c_m * float(sigma_f) / f


def switch_frequency_from_scan(frequencies, aspect_ratios, sigma=None) -> tuple:
    """(f_switch, sigma_f) [Hz] where steady aspect ratios measured at increasing frequencies [Hz] cross 1:
    a straight line AR = 1 + b (log f - log f_c) fitted by least squares through the two points on each
    side of the first sign change, with sigma_f from the fit's covariance (``sigma``: the noise of the
    aspect ratios, a number or per point; default estimated from the line's residuals, or 0 with 2 points)."""
    f = _vector("frequencies", frequencies)
    ar = _vector("aspect_ratios", aspect_ratios)
    if f.size != ar.size or f.size < 2 or np.any(np.diff(f) <= 0) or np.any(f <= 0):
        raise ValueError("switch_frequency_from_scan: frequencies must be positive, increasing, one per aspect ratio")
    sign = np.sign(ar - 1.0)
    change = np.nonzero(sign[:-1] * sign[1:] < 0)[0]
    if change.size == 0:
        raise ValueError("switch_frequency_from_scan: the aspect ratio does not cross 1 in the scan "
                         f"(all {'prolate' if sign[0] > 0 else 'oblate'}): widen the frequency range")
    i = int(change[0])
    sel = slice(max(i - 1, 0), min(i + 3, f.size))
    x, y = np.log(f[sel]), ar[sel] - 1.0
    a = np.stack([np.ones_like(x), x], axis=1)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    dof = x.size - 2
    if sigma is not None:
        s2 = float(np.mean(np.broadcast_to(np.asarray(sigma, dtype=float), f.shape)[sel] ** 2))
    else:
        s2 = float(np.sum((y - a @ coef) ** 2) / dof) if dof > 0 else 0.0
    cov = s2 * np.linalg.inv(a.T @ a)
    log_fc = -coef[0] / coef[1]
    grad = np.array([-1.0 / coef[1], coef[0] / coef[1] ** 2])
    f_c = math.exp(log_fc)
    return f_c, f_c * math.sqrt(float(grad @ cov @ grad))
