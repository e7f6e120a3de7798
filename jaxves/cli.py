"""Command-line interface: ``jaxves presets | run | plot | compare | sweep``.

    jaxves presets [-v]
    jaxves run PRESET_OR_CONFIG.toml --out DIR [--n N --dt DT --scheme S --t-end T
               --save-every S --name NAME --no-animation]
    jaxves plot RESULT.nc [--out DIR] [--no-animation]
    jaxves compare A.nc B.nc ... --out FILE.png [--labels A B ...]
    jaxves sweep ...            (forwarded to jaxves.sweep.cli_main)

``python -m jaxves`` is the same program. Exit codes: 0 success, 1 the run went
unstable or the figures failed (the data file is still written), 2 bad input
(one line on stderr, no traceback), 130 interrupted (Ctrl-C; the data file holds
what was computed).

Configuration files (TOML) have the sections [physics] or [dimensional],
[pulse], [numerics] and [run]; see docs/cli.md for every key.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import sys
import time

__all__ = ["main", "ConfigError", "RunSpec", "load_config", "spec_from_config", "spec_from_preset",
           "spheroid_aspect_ratio", "auto_save_every", "ProgressBar"]


class ConfigError(ValueError):
    """A problem with a configuration file (printed as 'config error: ...', exit code 2)."""


class UsageError(ValueError):
    """A problem with the command line (printed as 'error: ...', exit code 2)."""


# --------------------------------------------------------------------------
# value checks with one-line messages naming the key
# --------------------------------------------------------------------------
def _show(value) -> str:
    """A config value as it reads in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e16:
        return repr(value)
    return str(value)


def _num(x) -> str:
    return "inf" if x == math.inf else ("-inf" if x == -math.inf else f"{x:g}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_number(label, value, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False, err=ConfigError):
    """float(value) if value is a number in the range, else err naming label."""
    if not _is_number(value):
        raise err(f"{label} = {_show(value)} must be a number")
    v = float(value)
    bad = (math.isnan(v) or (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi)
           or math.isinf(v))
    if bad:
        interval = f"{'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open or hi == math.inf else ']'}"
        raise err(f"{label} = {_show(value)} is outside the valid range {interval}")
    return v


def _check_int(label, value, lo=-math.inf, hi=math.inf, err=ConfigError):
    if not isinstance(value, int) or isinstance(value, bool):
        raise err(f"{label} = {_show(value)} must be an integer")
    if not lo <= value <= hi:
        raise err(f"{label} = {value} is outside the valid range [{_num(lo)}, {_num(hi)}]")
    return value


def _check_choice(label, value, choices, err=ConfigError):
    if not isinstance(value, str):
        raise err(f"{label} = {_show(value)} must be a string, one of {', '.join(map(repr, choices))}")
    if value not in choices:
        raise err(f"{label} = {value!r} is not one of {', '.join(map(repr, choices))}")
    return value


def _check_bool(label, value, err=ConfigError):
    if not isinstance(value, bool):
        raise err(f"{label} = {_show(value)} must be true or false")
    return value


def _check_n(label, value, err=ConfigError):
    _check_int(label, value, 8, err=err)
    if value % 4:
        raise err(f"{label} = {value} must be a multiple of 4 (and >= 8)")
    return value


def _check_nodes_per_panel(label, value, err=ConfigError):
    _check_int(label, value, 1, 4, err=err)
    if value not in (1, 2, 4):
        raise err(f"{label} = {value} is not one of 1, 2, 4")
    return value


_TM = re.compile(r"^\s*(?P<f>[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)?\s*\*?\s*t_m\s*(/\s*(?P<d>\d+\.?\d*|\.\d+))?\s*$")


def _parse_time(label, value, t_m, lo=0.0, lo_open=True, err=ConfigError):
    """A time given as a number (units of t_c) or as a multiple of t_m ('0.5 t_m', 't_m/2', '2*t_m')."""
    if isinstance(value, str):
        m = _TM.match(value)
        if not m:
            raise err(f"{label} = {value!r} must be a number or a multiple of t_m such as \"0.5 t_m\"")
        factor = float(m.group("f")) if m.group("f") else 1.0
        if m.group("d"):
            d = float(m.group("d"))
            if d == 0:
                raise err(f"{label} = {value!r} divides by zero")
            factor /= d
        v = factor * t_m
        if not (v > lo if lo_open else v >= lo):
            raise err(f"{label} = {value!r} (= {v:g}) is outside the valid range "
                      f"{'(' if lo_open else '['}{_num(lo)}, inf)")
        return v
    if not _is_number(value):
        raise err(f"{label} = {_show(value)} must be a number or a multiple of t_m such as \"0.5 t_m\"")
    return _check_number(label, value, lo, lo_open=lo_open, err=err)


# --------------------------------------------------------------------------
# the run specification
# --------------------------------------------------------------------------
PHYSICS_RANGES = {  # key -> (lo, hi, lo_open, hi_open), as jaxves.Physics checks them
    "nu": (0.0, 1.0, True, True),
    "chi": (0.0, math.inf, True, False),
    "beta": (0.0, math.inf, False, False),
    "sigma_r": (0.0, math.inf, True, False),
    "lam": (0.0, math.inf, True, False),
    "eps_r": (0.0, math.inf, True, False),
    "conductance": (0.0, math.inf, False, False),
}
PULSE_PARAMS = {
    "dc": (),
    "unipolar": ("width",),
    "bipolar": ("d1", "d2"),
    "two_step": ("width1", "width2", "ratio"),
    "schedule": ("times", "amplitudes"),
}
_PULSE_TIMES = {"width", "d1", "d2", "width1", "width2", "times", "rise_time"}
RUN_KEYS = ("preset", "name", "t_end", "save_every", "shape_times", "start", "branch")
_RUN_TIMES = {"t_end", "save_every", "shape_times"}
SECTIONS = ("physics", "dimensional", "pulse", "numerics", "run")
STARTS = ("stress-free", "spheroid")
BRANCHES = ("prolate", "oblate")


@dataclasses.dataclass
class RunSpec:
    """Everything ``jaxves run`` needs: built from a preset, a TOML file and command-line options."""

    name: str
    physics: object  # jaxves.Physics
    pulse: object  # jaxves.pulses.Pulse
    t_end: float
    numerics: object  # jaxves.Numerics
    save_every: float | None = None
    shape_times: tuple | None = None
    start: str = "stress-free"
    branch: str = "prolate"
    preset: str | None = None
    dimensional: object = None  # jaxves.units.DimensionalSetup
    source: str = ""
    expect: str = ""


def spec_from_preset(name: str) -> RunSpec:
    """The RunSpec of a preset (default numerics)."""
    from . import presets
    from .config import Numerics

    p = presets.get(name)
    return RunSpec(name=p.name, physics=p.make_physics(), pulse=p.pulse, t_end=p.t_end, numerics=Numerics(),
                   shape_times=p.shape_times, start=p.start, branch=p.branch, preset=p.name,
                   source=f"preset {p.name}", expect=p.expect)


def load_config(path) -> RunSpec:
    """Read a TOML run configuration (ConfigError with a one-line message on any problem)."""
    import tomllib

    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"file {path!r} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path!r} is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    stem = os.path.splitext(os.path.basename(path))[0]
    return spec_from_config(data, name=stem, source=path)


def _strip_prefix(msg: str) -> str:
    for prefix in ("DimensionalSetup.from_dict: ", "DimensionalSetup: "):
        if msg.startswith(prefix):
            return msg[len(prefix):]
    return msg


def spec_from_config(data: dict, name: str = "run", source: str = "") -> RunSpec:
    """RunSpec from a parsed TOML mapping (see the module docstring and docs/cli.md)."""
    from . import presets, pulses
    from .config import Numerics, Physics
    from .units import DimensionalSetup

    for key, value in data.items():
        if key not in SECTIONS:
            if isinstance(value, dict):
                raise ConfigError(f"unknown section [{key}] (valid sections: {', '.join(f'[{s}]' for s in SECTIONS)})")
            raise ConfigError(f"key {key!r} is outside any section (put it under one of "
                              f"{', '.join(f'[{s}]' for s in SECTIONS)})")
        if not isinstance(value, dict):
            raise ConfigError(f"[{key}] must be a table (a [{key}] section), got {_show(value)}")
    run = dict(data.get("run", {}))
    for key in run:
        if key not in RUN_KEYS and not (key.endswith("_us") and key[:-3] in _RUN_TIMES):
            raise ConfigError(f"[run] unknown key {key!r} (valid keys: {', '.join(RUN_KEYS)})")

    base = None
    if "preset" in run:
        preset_name = run["preset"]
        if not isinstance(preset_name, str):
            raise ConfigError(f"[run] preset = {_show(preset_name)} must be a string (a preset name)")
        try:
            base = presets.get(preset_name)
        except KeyError as e:
            raise ConfigError(f"[run] preset: {e}") from None
    if base is not None:
        physics = dict(base.physics)
        physics.setdefault("conductance", 0.0)
    else:
        physics = {f.name: getattr(Physics(), f.name) for f in dataclasses.fields(Physics)}

    if "physics" in data and "dimensional" in data:
        raise ConfigError("give either [physics] (dimensionless) or [dimensional] (SI), not both")
    for key, value in data.get("physics", {}).items():
        if key not in PHYSICS_RANGES:
            raise ConfigError(f"[physics] unknown key {key!r} (valid keys: {', '.join(PHYSICS_RANGES)})")
        lo, hi, lo_open, hi_open = PHYSICS_RANGES[key]
        physics[key] = _check_number(f"[physics] {key}", value, lo, hi, lo_open, hi_open)

    dimensional = None
    if "dimensional" in data:
        dim = dict(data["dimensional"])
        if "nu" in dim:
            lo, hi, lo_open, hi_open = PHYSICS_RANGES["nu"]
            physics["nu"] = _check_number("[dimensional] nu", dim.pop("nu"), lo, hi, lo_open, hi_open)
        for key, value in dim.items():
            if not _is_number(value) and not isinstance(value, list):
                raise ConfigError(f"[dimensional] {key} = {_show(value)} must be a number")
        try:
            dimensional = DimensionalSetup.from_dict(dim)
        except ValueError as e:
            raise ConfigError(f"[dimensional] {_strip_prefix(str(e))}") from None
        physics.update(dimensional.to_physics(physics["nu"]))
        for key in ("chi", "beta", "sigma_r", "lam", "eps_r"):
            lo, hi, lo_open, hi_open = PHYSICS_RANGES[key]
            _check_number(f"[dimensional] gives {key}", physics[key], lo, hi, lo_open, hi_open)
    try:
        physics_obj = Physics(**physics)
    except ValueError as e:
        raise ConfigError(f"[physics] {e}") from None
    t_m = float(physics_obj.t_m)
    t_c = dimensional.t_c if dimensional is not None else None

    def time_value(section, sec, key, lo=0.0, lo_open=True):
        """sec[key] (units of t_c or t_m multiple) or sec[key + '_us'] (microseconds); None if absent."""
        us = key + "_us"
        if key in sec and us in sec:
            raise ConfigError(f"[{section}] give either {key} or {us}, not both")
        if us in sec:
            if t_c is None:
                raise ConfigError(f"[{section}] {us} needs a [dimensional] section (microseconds are converted with t_c)")
            value = sec[us]
            if isinstance(value, list):
                return [_check_number(f"[{section}] {us}[{i}]", v, lo, lo_open=lo_open) * 1e-6 / t_c
                        for i, v in enumerate(value)]
            return _check_number(f"[{section}] {us}", value, lo, lo_open=lo_open) * 1e-6 / t_c
        if key not in sec:
            return None
        value = sec[key]
        if isinstance(value, list):
            return [_parse_time(f"[{section}] {key}[{i}]", v, t_m, lo, lo_open) for i, v in enumerate(value)]
        return _parse_time(f"[{section}] {key}", value, t_m, lo, lo_open)

    # [pulse]
    if "pulse" in data:
        sec = dict(data["pulse"])
        if "kind" not in sec:
            raise ConfigError(f"[pulse] kind is required (one of {', '.join(PULSE_PARAMS)})")
        kind = _check_choice("[pulse] kind", sec.pop("kind"), tuple(PULSE_PARAMS))
        allowed = PULSE_PARAMS[kind] + ("rise_time",)
        valid = set(allowed) | {k + "_us" for k in allowed if k in _PULSE_TIMES}
        for key in sec:
            if key not in valid:
                raise ConfigError(f"[pulse] unknown key {key!r} for kind = {kind!r} "
                                  f"(valid keys: kind, {', '.join(sorted(valid))})")
        values = {}
        for key in allowed:
            if key in _PULSE_TIMES:
                if key == "times":
                    v = time_value("pulse", sec, key, lo=0.0, lo_open=False)
                    if v is not None and not isinstance(v, list):
                        raise ConfigError("[pulse] times must be a list such as [0, 5, 10]")
                else:
                    v = time_value("pulse", sec, key, lo=0.0, lo_open=False)
                    if isinstance(v, list):
                        raise ConfigError(f"[pulse] {key} must be a single value, not a list")
            elif key == "ratio":
                v = None if key not in sec else _check_number("[pulse] ratio", sec[key], 0.0)
            else:  # amplitudes
                v = sec.get(key)
                if v is not None:
                    if not isinstance(v, list) or not v:
                        raise ConfigError(f"[pulse] amplitudes = {_show(v)} must be a non-empty list of numbers")
                    v = [_check_number(f"[pulse] amplitudes[{i}]", a) for i, a in enumerate(v)]
            if v is None and key != "rise_time":
                raise ConfigError(f"[pulse] {key} is required for kind = {kind!r}")
            if v is not None:
                values[key] = v
        try:
            pulse = getattr(pulses, kind)(**values)
        except ValueError as e:
            raise ConfigError(f"[pulse] {e}") from None
    elif base is not None:
        pulse = base.pulse
    else:
        pulse = pulses.dc()

    # [numerics]
    numerics_kwargs = {}
    checks = {
        "n": lambda lab, v: _check_n(lab, v),
        "dt": lambda lab, v: _check_number(lab, v, 0.0, 1.0, lo_open=True),
        "scheme": lambda lab, v: _check_choice(lab, v, ("sbdf1", "sbdf2")),
        "panel_order": lambda lab, v: _check_int(lab, v, 4, 64),
        "nodes_per_panel": _check_nodes_per_panel,
        "reparametrize": _check_bool,
        "filter_strength": lambda lab, v: _check_number(lab, v, 0.0, 100.0),
        "max_area_drift": lambda lab, v: _check_number(lab, v, 0.0, 1.0, lo_open=True),
        "max_volume_drift": lambda lab, v: _check_number(lab, v, 0.0, 1.0, lo_open=True),
        "switch_start": lambda lab, v: _check_number(lab, v, 0.0, 1.0),
        "switch_window": lambda lab, v: _check_number(lab, v, 0.0, 1e3),
        "symmetry": lambda lab, v: _check_choice(lab, v, ("auto", "mirror", "none")),
    }
    for key, value in data.get("numerics", {}).items():
        if key not in checks:
            raise ConfigError(f"[numerics] unknown key {key!r} (valid keys: {', '.join(checks)})")
        checked = checks[key](f"[numerics] {key}", value)
        numerics_kwargs[key] = checked
    try:
        numerics = Numerics(**numerics_kwargs)
    except ValueError as e:
        raise ConfigError(f"[numerics] {e}") from None

    # [run]
    t_end = time_value("run", run, "t_end")
    if t_end is None:
        if base is None:
            raise ConfigError("[run] t_end is required (or set [run] preset = NAME to start from a preset)")
        t_end = base.t_end
    if isinstance(t_end, list):
        raise ConfigError("[run] t_end must be a single value, not a list")
    save_every = time_value("run", run, "save_every")
    if isinstance(save_every, list):
        raise ConfigError("[run] save_every must be a single value, not a list")
    shape_times = time_value("run", run, "shape_times", lo=0.0, lo_open=False)
    if shape_times is not None and not isinstance(shape_times, list):
        raise ConfigError("[run] shape_times must be a list such as [0, 4.5, 10.5]")
    if shape_times is None and base is not None:
        shape_times = base.shape_times
    start = _check_choice("[run] start", run["start"], STARTS) if "start" in run else (base.start if base else "stress-free")
    branch = _check_choice("[run] branch", run["branch"], BRANCHES) if "branch" in run else (base.branch if base else "prolate")
    if "name" in run:
        rname = run["name"]
        if not isinstance(rname, str) or not re.fullmatch(r"[A-Za-z0-9._+-]+", rname):
            raise ConfigError(f"[run] name = {_show(rname)} must be a file name of letters, digits and . _ + -")
        name = rname
    return RunSpec(name=name, physics=physics_obj, pulse=pulse, t_end=float(t_end), numerics=numerics,
                   save_every=save_every, shape_times=tuple(shape_times) if shape_times is not None else None,
                   start=start, branch=branch, preset=base.name if base else None, dimensional=dimensional,
                   source=source, expect=base.expect if base else "")


def resolve_target(target: str) -> RunSpec:
    """RunSpec of a preset name or a TOML configuration file."""
    if os.path.exists(target) or target.lower().endswith(".toml"):
        return load_config(target)
    try:
        return spec_from_preset(target)
    except KeyError as e:
        raise UsageError(f"{target!r} is neither a config file nor a preset: {e}") from None


def apply_options(spec: RunSpec, args) -> RunSpec:
    """Command-line overrides (--n, --dt, --scheme, --t-end, --save-every, --name)."""
    from .config import Numerics

    changes = {}
    if args.n is not None:
        changes["n"] = _check_n("--n", args.n, err=UsageError)
    if args.dt is not None:
        changes["dt"] = _check_number("--dt", args.dt, 0.0, 1.0, lo_open=True, err=UsageError)
    if args.scheme is not None:
        changes["scheme"] = args.scheme
    if changes:
        spec.numerics = Numerics(**{**{f.name: getattr(spec.numerics, f.name)
                                       for f in dataclasses.fields(spec.numerics)}, **changes})
    t_m = float(spec.physics.t_m)
    if args.t_end is not None:
        spec.t_end = _parse_time("--t-end", _maybe_number(args.t_end), t_m, err=UsageError)
    if args.save_every is not None:
        spec.save_every = _parse_time("--save-every", _maybe_number(args.save_every), t_m, err=UsageError)
    if args.name is not None:
        if not re.fullmatch(r"[A-Za-z0-9._+-]+", args.name):
            raise UsageError(f"--name = {args.name!r} must be a file name of letters, digits and . _ + -")
        spec.name = args.name
    return spec


def _maybe_number(text: str):
    try:
        return float(text)
    except ValueError:
        return text


# --------------------------------------------------------------------------
# helpers of the run
# --------------------------------------------------------------------------
def _spheroid_nu(q: float) -> float:
    """Reduced volume of a spheroid with axial/equatorial semi-axis ratio q (closed form)."""
    if abs(q - 1.0) < 1e-12:
        return 1.0
    if q > 1.0:
        e = math.sqrt(1.0 - 1.0 / q**2)
        area = 2.0 * math.pi * (1.0 + q * math.asin(e) / e)
    else:
        e = math.sqrt(1.0 - q**2)
        area = 2.0 * math.pi * (1.0 + (1.0 - e**2) * math.atanh(e) / e)
    return 3.0 * math.sqrt(4.0 * math.pi) * (4.0 / 3.0 * math.pi * q) / area**1.5


def spheroid_aspect_ratio(nu: float, branch: str = "prolate") -> float:
    """Aspect ratio q of the spheroid with reduced volume nu (q > 1 prolate, q < 1 oblate), by bisection.

    nu(q) falls monotonically away from the sphere (q = 1) on both sides; the
    bisection runs in log q over [0, log 20] or [log 0.05, 0] (nu >= 0.33...).
    """
    if not 0.0 < nu < 1.0:
        raise ValueError(f"nu = {nu} is outside the valid range (0, 1)")
    lo, hi = (0.0, math.log(20.0)) if branch == "prolate" else (math.log(0.05), 0.0)
    if min(_spheroid_nu(math.exp(lo)), _spheroid_nu(math.exp(hi))) > nu:
        raise ValueError(f"no {branch} spheroid with aspect ratio in [0.05, 20] has reduced volume nu = {nu}")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        far = _spheroid_nu(math.exp(mid)) < nu  # mid is further from the sphere than the answer
        if branch == "prolate":
            lo, hi = (lo, mid) if far else (mid, hi)
        else:
            lo, hi = (mid, hi) if far else (lo, mid)
        if hi - lo < 1e-15:
            break
    return math.exp(0.5 * (lo + hi))


def initial_shape(spec: RunSpec):
    """The initial Shape of a run (stress-free or spheroid, on the spec's branch, at physics.nu)."""
    from . import geometry, shapes

    nu = float(spec.physics.nu)
    n = max(spec.numerics.n, 32)
    if spec.start == "stress-free":
        return shapes.stress_free_shape(nu, spec.branch, n=n)
    return geometry.spheroid(spheroid_aspect_ratio(nu, spec.branch), n=n)


def auto_save_every(t_end: float, dt: float, key_times=()) -> float:
    """A frame interval: a round multiple of dt, at most max(t_end/100, dt), that divides the
    key times (shape times, pulse switches) so that frames land on them; else the largest round one."""
    candidates = (2.0, 1.0, 0.5, 0.25, 0.2, 0.1, 0.05, 0.025, 0.02, 0.01, 0.005, 0.0025, 0.002, 0.001,
                  5e-4, 2.5e-4, 2e-4, 1e-4)
    target = max(t_end / 100.0, dt)

    def divides(c, x):
        k = x / c
        return abs(k - round(k)) < 1e-6 * max(1.0, abs(k))

    usable = [c for c in candidates if dt * (1 - 1e-9) <= c <= target * (1 + 1e-9) and divides(dt, c)]
    for c in usable:
        if all(divides(c, t) for t in key_times if 0.0 < t <= t_end):
            return c
    return usable[0] if usable else max(dt, t_end / 200.0)


def _fmt_duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class ProgressBar:
    """Progress of a run in simulated time, for simulate(progress=...): bar, elapsed time and ETA.

    The ETA uses the rate measured after the first chunk (which includes compilation).
    On a terminal the line is redrawn in place; otherwise one line per update.
    """

    def __init__(self, t_end: float, stream=None, width: int = 28):
        self.t_end = float(t_end)
        self.stream = stream
        self.width = width
        self.started = time.monotonic()
        self.first = None
        self.last_t = 0.0
        self.calls = 0
        self.drawn = False

    def _out(self):
        return self.stream if self.stream is not None else sys.stderr

    def update(self, t_done, t_end=None):
        t_end = self.t_end if t_end is None else float(t_end)
        now = time.monotonic()
        self.calls += 1
        self.last_t = float(t_done)
        if self.first is None:
            self.first = (now, float(t_done))
            eta = math.inf
        else:
            dt_wall, dt_sim = now - self.first[0], float(t_done) - self.first[1]
            eta = dt_wall / dt_sim * (t_end - float(t_done)) if dt_sim > 0 else math.inf
        frac = min(1.0, max(0.0, float(t_done) / t_end)) if t_end > 0 else 1.0
        filled = int(round(self.width * frac))
        line = (f"[{'#' * filled}{'.' * (self.width - filled)}] t = {float(t_done):8.3f} / {t_end:g} t_c "
                f"{100 * frac:5.1f}%  elapsed {_fmt_duration(now - self.started)}  ETA {_fmt_duration(eta)}")
        out = self._out()
        if getattr(out, "isatty", lambda: False)():
            out.write("\r" + line)
            self.drawn = True
        else:
            out.write(line + "\n")
        out.flush()

    def __call__(self, t_done, t_end=None):
        self.update(t_done, t_end)

    def close(self):
        if self.drawn:
            self._out().write("\n")
            self._out().flush()
            self.drawn = False


def _drift(values):
    import numpy as np

    v = np.asarray(values, dtype=float)
    rel = np.abs(v / v[0] - 1.0) * 100.0
    return float(np.nanmax(rel)), float(rel[-1])


def _physics_text(physics) -> str:
    parts = [f"{k} = {float(getattr(physics, k)):g}" for k in ("beta", "sigma_r", "chi", "nu", "lam", "eps_r")]
    if float(physics.conductance):
        parts.append(f"conductance = {float(physics.conductance):g}")
    return ", ".join(parts)


def summary(spec: RunSpec, result, wall: float) -> str:
    """One paragraph describing a finished (or failed) run."""
    import numpy as np

    t_reached = float(np.asarray(result.t)[-1])
    a_max, a_end = _drift(result.area)
    v_max, v_end = _drift(result.volume)
    ar = float(np.asarray(result.aspect_ratio)[-1])
    pr = float(np.asarray(result.pole_ratio)[-1])
    num = spec.numerics
    text = (f"{spec.name}: {spec.pulse.describe()}, {_physics_text(spec.physics)}; {spec.start} {spec.branch} start; "
            f"n = {num.n}, dt = {num.dt:g} ({num.scheme}). ")
    if spec.dimensional is not None:
        d = spec.dimensional
        text += (f"Dimensional setup: t_c = {d.t_c:.4g} s, E0 = {d.E0 / 1e5:.4g} kV/cm, "
                 f"E0 a = {d.potential_scale:.4g} V. ")
    steps = len(np.asarray(result.t)) - 1
    text += f"Reached t = {t_reached:.4g} of {spec.t_end:g} in {wall:.1f} s wall time ({steps} steps). "
    if result.status != 0:
        text += f"The run went unstable: {result.message}. "
    text += (f"Transition sequence {result.sequence or '-'}; final shape {result.final_shape_kind} with aspect ratio "
             f"{ar:.4f}")
    if abs(pr - ar) > 1e-3:
        text += f" (pole-to-pole length / diameter {pr:.4f})"
    text += (f". Area drift max {a_max:.2g} % (final {a_end:.2g} %), volume drift max {v_max:.2g} % "
             f"(final {v_end:.2g} %).")
    if spec.expect:
        text += f" The seed reports: {spec.expect}."
    return text


def _save_kwargs(spec: RunSpec):
    attrs = {"start": spec.start, "branch": spec.branch, "source": spec.source, "name": spec.name}
    if spec.shape_times is not None:
        attrs["shape_times"] = [float(t) for t in spec.shape_times]
    if spec.expect:
        attrs["expect"] = spec.expect
    return dict(physics=spec.physics, numerics=spec.numerics, pulse=spec.pulse, preset=spec.preset,
                dimensional=spec.dimensional, attrs=attrs)


# --------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------
def cmd_presets(args) -> int:
    from . import presets

    rows = []
    for name in presets.names():
        p = presets.get(name)
        ph = p.physics
        rows.append([name, p.pulse.describe(), f"{ph['beta']:g}", f"{ph['sigma_r']:g}", f"{ph['chi']:g}",
                     f"{ph['nu']:g}", f"{ph['lam']:g}", f"{ph['eps_r']:g}", f"{p.t_m:g}", f"{p.t_end:g}",
                     p.start, p.branch, p.expect])
    header = ["name", "pulse", "beta", "sigma_r", "chi", "nu", "lam", "eps_r", "t_m", "t_end", "start", "branch",
              "seed reports"]
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header) - 1)]

    def fmt(row):
        return "  ".join(c.ljust(w) for c, w in zip(row[:-1], widths)) + "  " + row[-1]

    print(fmt(header))
    print(fmt(["-" * w for w in widths] + ["-" * 12]))
    for p_name, row in zip(presets.names(), rows):
        print(fmt(row))
        if args.verbose:
            p = presets.get(p_name)
            print(f"    {p.description}; shapes at t = {', '.join(f'{t:g}' for t in p.shape_times)}")
    print("\nTimes in units of t_c = a C_m / sigma_e; t_m = 1/2 + 1/sigma_r. "
          "Run one with: jaxves run NAME --out DIR")
    return 0


def cmd_run(args) -> int:
    from . import io, plot
    from .integrate import simulate

    spec = apply_options(resolve_target(args.target), args)
    if spec.save_every is None:
        keys = list(spec.shape_times or ()) + [t for t, _ in spec.pulse.marks(spec.t_end)]
        spec.save_every = auto_save_every(spec.t_end, spec.numerics.dt, keys)
    try:
        shape = initial_shape(spec)
    except ValueError as e:
        raise UsageError(f"cannot build the initial {spec.start} shape: {e}") from None
    out = args.out
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {out!r}: cannot create the folder ({e.strerror})") from None
    nc = os.path.join(out, spec.name + ".nc")
    if os.path.exists(nc):
        os.unlink(nc)  # a stale file from an earlier run would pass for this one's if interrupted early
    frames = math.ceil(spec.t_end / spec.save_every)
    frames_per_chunk = max(1, min(25, math.ceil(frames / 10)))
    err = sys.stderr
    print(f"jaxves run {spec.name} ({spec.source}): {spec.pulse.describe()}, {_physics_text(spec.physics)}, "
          f"t_end = {spec.t_end:g}, n = {spec.numerics.n}, dt = {spec.numerics.dt:g}, frames every "
          f"{spec.save_every:g}; the first chunk includes compilation", file=err)
    progress = ProgressBar(spec.t_end)
    saved = {}
    save_kwargs = _save_kwargs(spec)

    def on_chunk(partial):
        io.save(partial, nc, **save_kwargs)
        saved["t"] = float(partial.t[-1])

    started = time.monotonic()
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a failure is reported in the summary instead
            result = simulate(shape, spec.physics, spec.pulse, spec.t_end, spec.numerics, spec.save_every,
                              throw=False, progress=progress, frames_per_chunk=frames_per_chunk,
                              on_chunk=on_chunk)
    except KeyboardInterrupt:
        progress.close()
        if saved:
            print(f"interrupted at t = {saved['t']:.4g} of {spec.t_end:g}: {nc} holds the run up to there "
                  f"(draw it with: jaxves plot {nc})", file=err)
        else:
            print("interrupted before the first chunk finished: no data file was written", file=err)
        return 130
    wall = time.monotonic() - started
    progress.close()
    io.save(result, nc, **save_kwargs)
    files = [nc]
    rc = 0 if result.status == 0 else 1
    try:
        figs = plot.save_all(result, out, spec.name, pulse=spec.pulse, dimensional=spec.dimensional,
                             times=spec.shape_times, animation=not args.no_animation, title=spec.name)
        files += list(figs.values())
    except KeyboardInterrupt:
        print(f"interrupted while drawing the figures; the data file {nc} is complete "
              f"(draw them with: jaxves plot {nc})", file=err)
        return 130
    except Exception as e:  # the data are safe: report and go on
        print(f"error: drawing the figures failed ({type(e).__name__}: {e}); the data file {nc} is complete "
              f"(retry with: jaxves plot {nc})", file=err)
        rc = 1
    print(summary(spec, result, wall))
    print("Files: " + ", ".join(files))
    return rc


def _load_or_fail(path):
    from . import io

    try:
        return io.load(path)
    except FileNotFoundError:
        raise UsageError(f"no such file: {path!r}") from None
    except (ValueError, OSError, KeyError) as e:
        raise UsageError(f"{path}: cannot read a jaxves result ({e})") from None


def _shape_times(info):
    import numpy as np

    attrs = info.get("attrs", {})
    if "shape_times" in attrs:
        return [float(t) for t in np.atleast_1d(attrs["shape_times"])]
    if info.get("preset"):
        from . import presets

        try:
            return list(presets.get(info["preset"]).shape_times)
        except KeyError:
            return None
    return None


def cmd_plot(args) -> int:
    from . import plot

    result, info = _load_or_fail(args.result)
    out = args.out or os.path.dirname(os.path.abspath(args.result))
    name = os.path.splitext(os.path.basename(args.result))[0]
    try:
        figs = plot.save_all(result, out, name, pulse=info["pulse"], dimensional=info["dimensional"],
                             times=_shape_times(info), animation=not args.no_animation,
                             title=info.get("attrs", {}).get("name") or info.get("preset") or name)
    except OSError as e:
        raise UsageError(f"cannot write the figures into {out!r} ({e.strerror or e})") from None
    state = "complete" if info["complete"] else f"partial, up to t = {info['t_reached']:.4g} of {info['t_end']:g}"
    print(f"{args.result} ({state}; sequence {result.sequence}): " + ", ".join(figs.values()))
    return 0


def cmd_compare(args) -> int:
    from . import plot

    if args.labels is not None and len(args.labels) != len(args.results):
        raise UsageError(f"--labels gives {len(args.labels)} labels for {len(args.results)} files")
    results, pulses_ = {}, {}
    for k, path in enumerate(args.results):
        result, info = _load_or_fail(path)
        if args.labels is not None:
            label = args.labels[k]
        else:
            stem = info.get("attrs", {}).get("name") or info.get("preset") or os.path.splitext(os.path.basename(path))[0]
            label = f"{stem}: {info['pulse_description']} ({result.sequence})"
        if label in results:
            label = f"{label} [{k + 1}]"
        results[label], pulses_[label] = result, info["pulse"]
    fig = plot.aspect_ratio_vs_time(results, pulses=pulses_)
    folder = os.path.dirname(os.path.abspath(args.out))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {args.out!r}: cannot create its folder ({e.strerror})") from None
    fig.savefig(args.out, dpi=200, bbox_inches="tight", pad_inches=0.04)
    print(f"wrote {args.out} ({len(results)} runs)")
    return 0


def cmd_sweep(argv) -> int:
    """Forward to jaxves.sweep.cli_main(argv) (imported lazily)."""
    import importlib

    try:
        module = importlib.import_module("jaxves.sweep")
    except ModuleNotFoundError as e:
        if e.name in ("jaxves.sweep",):
            print("jaxves sweep: not available yet (the module jaxves.sweep does not exist)", file=sys.stderr)
            return 2
        raise
    entry = getattr(module, "cli_main", None)
    if entry is None:
        print("jaxves sweep: not available yet (jaxves.sweep has no cli_main(argv))", file=sys.stderr)
        return 2
    rc = entry(list(argv))
    return int(rc or 0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxves",
        description="Electrohydrodynamics of deflated lipid vesicles in pulsed DC fields (JAX, float64).",
        epilog="Times are in units of t_c = a C_m / sigma_e; 'jaxves COMMAND --help' for each command.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("presets", help="list the seed paper's cases and their parameters")
    p.add_argument("-v", "--verbose", action="store_true", help="also print each description and shape times")
    p = sub.add_parser("run", help="run a preset or a TOML configuration; write data, figures and animation",
                       description="Run a preset or a TOML configuration; write DIR/NAME.nc, the figures "
                                   "NAME_shapes.png, _aspect_ratio.png, _tmp.png, _stresses.png and NAME_shapes.gif.")
    p.add_argument("target", metavar="PRESET_OR_CONFIG", help="a preset name (see 'jaxves presets') or a .toml file")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if needed)")
    p.add_argument("--n", type=int, help="number of intervals of the generating curve (multiple of 4, >= 8)")
    p.add_argument("--dt", type=float, help="time step (units of t_c)")
    p.add_argument("--scheme", choices=("sbdf1", "sbdf2"), help="time-stepping scheme")
    p.add_argument("--t-end", dest="t_end", metavar="T", help="end time (number, or a multiple of t_m like '2 t_m')")
    p.add_argument("--save-every", dest="save_every", metavar="S",
                   help="simulated time between saved frames (default: a round value that hits the shape times)")
    p.add_argument("--name", help="base name of the output files (default: preset name or config file name)")
    p.add_argument("--no-animation", action="store_true", help="skip the GIF animation")
    p = sub.add_parser("plot", help="redraw all figures of a result file")
    p.add_argument("result", metavar="RESULT.nc")
    p.add_argument("--out", metavar="DIR", help="output folder (default: the file's folder)")
    p.add_argument("--no-animation", action="store_true", help="skip the GIF animation")
    p = sub.add_parser("compare", help="aspect ratio against time of several runs on one plot")
    p.add_argument("results", nargs="+", metavar="RESULT.nc")
    p.add_argument("--out", required=True, metavar="FILE.png", help="output figure (png, pdf, svg)")
    p.add_argument("--labels", nargs="+", metavar="LABEL", help="legend labels, one per file")
    sub.add_parser("sweep", help="parameter sweeps and phase diagrams (jaxves.sweep)", add_help=False)
    return parser


def main(argv=None) -> int:
    """Entry point of ``jaxves`` and ``python -m jaxves``; returns the exit code."""
    from . import runtime

    runtime.configure()  # float64, one OpenBLAS thread, persistent compilation cache
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "sweep":
        return cmd_sweep(argv[1:])
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2, message already printed)
        return int(e.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    commands = {"presets": cmd_presets, "run": cmd_run, "plot": cmd_plot, "compare": cmd_compare}
    try:
        return commands[args.command](args)
    except ConfigError as e:
        print(f"config error: {e}", file=sys.stderr)
        return 2
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
