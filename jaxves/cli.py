"""Command-line interface: ``jaxves presets | init | run | plot | compare | sweep | fit``.

    jaxves presets [-v]
    jaxves init [FILE.toml] [--scene up|dc|bp|two-step|ac|exponential|waveform|poration|lab] [--overwrite]
    jaxves run PRESET_OR_CONFIG.toml_OR_RUN.nc --out DIR [--n N --dt DT --scheme S --t-end T
               --save-every S --name NAME --no-animation --overwrite]
    jaxves run --resume DIR   (continue the interrupted run in DIR, bitwise as if never stopped)
    jaxves plot RESULT.nc [--out DIR] [--no-animation]
    jaxves compare A.nc B.nc ... --out FILE.png [--labels A B ...]
    jaxves sweep --out FILE.nc [--config SWEEP.toml] [--pulse up|bp|dc --beta-range LO HI --width-range LO HI
                 --nbeta K --nwidth K --n N --dt DT --devices D --plot FILE.png ...]
    jaxves fit DATA.csv --config SETUP.toml --free kappa_b,C_m --out DIR [--signal S --sigma S --starts K
               --candidates K --bound NAME=LO:HI --n N --dt DT --overwrite]

``python -m jaxves`` is the same program. Exit codes: 0 success, 1 the run went
unstable or the figures failed (the data file is still written; for a sweep:
some members failed), 2 bad input (one line on stderr, no traceback), 130
interrupted (Ctrl-C; the data file holds what was computed).

Configuration files (TOML) have the sections [physics] or [dimensional],
[poration], [pulse], [numerics] and [run]; see docs/cli.md for every key. The valid values
of the physical and numerical parameters are those of ``jaxves.config``; quantity strings
('10 um', '100 us') are read by ``jaxves.quantities``. ``jaxves run`` stores the resolved
configuration in its data file (``spec_to_toml``), so ``jaxves run RUN.nc`` reruns it.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import numbers
import os
import pathlib
import re
import sys
import time
import tomllib
import warnings

import equinox as eqx
import numpy as np

from . import driver, inference, io, plot, poration, presets, pulses, quantities, runtime, shapes, sweep, waveforms
from ._atomic import replace_atomically
from ._checks import format_interval, in_range
from .config import (CHOICES, FIELD_TYPES, N_MULTIPLE, NUMERICS_FIELDS, PHYSICS_FIELDS, RANGES, Numerics, Physics,
                     field_problem)
from .progress import ProgressBar
from .units import UNITS, DimensionalSetup, kv_per_cm, seed_typical

__all__ = ["main", "ConfigError", "RunSpec", "load_config", "spec_from_config", "spec_from_preset",
           "spec_from_result", "spec_to_toml", "toml_value", "toml_text", "SCENES", "init_text", "auto_save_every"]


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


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_field(label, key, value, err=ConfigError):
    """``value`` checked as the Physics or Numerics field ``key`` (``config.field_problem``); floats as float."""
    problem = field_problem(key, value)
    if FIELD_TYPES[key] in (int, float) and not _is_number(value):
        problem = problem or "must be a number"  # one value, not a list
    if problem:
        raise err(f"{label} = {_show(value)} {problem}")
    return float(value) if FIELD_TYPES[key] is float else value


def _check_number(label, value, lo=-math.inf, hi=math.inf, lo_open=False, hi_open=False, err=ConfigError):
    """float(value) if value is a finite number in the range, else err naming label."""
    if not _is_number(value):
        raise err(f"{label} = {_show(value)} must be a number")
    if not in_range(value, lo, hi, lo_open, hi_open):
        raise err(f"{label} = {_show(value)} is outside the valid range {format_interval(lo, hi, lo_open, hi_open)}")
    return float(value)


def _check_choice(label, value, choices, err=ConfigError):
    if not isinstance(value, str):
        raise err(f"{label} = {_show(value)} must be a string, one of {', '.join(map(repr, choices))}")
    if value not in choices:
        raise err(f"{label} = {value!r} is not one of {', '.join(map(repr, choices))}")
    return value


_TM = re.compile(r"^\s*(?P<f>[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)?\s*\*?\s*t_m\s*(/\s*(?P<d>\d+\.?\d*|\.\d+))?\s*$")


def _parse_time(label, value, scales, lo=0.0, lo_open=True, err=ConfigError, unit=None):
    """A time in units of t_c: a number (t_c, or ``unit`` for the alias keys: 'us' for *_us), a
    multiple of t_m ('0.5 t_m', 't_m/2', '2*t_m'), or with a dimensional setup a quantity ('100 us',
    '5 ms'; ``jaxves.quantities``). scales: (t_m, t_c in seconds or None without a dimensional setup)."""
    t_m, t_c = scales
    match = _TM.match(value) if isinstance(value, str) else None
    if match:
        factor = float(match.group("f")) if match.group("f") else 1.0
        if match.group("d"):
            d = float(match.group("d"))
            if d == 0:
                raise err(f"{label} = {value!r} divides by zero")
            factor /= d
        v = factor * t_m
    elif isinstance(value, str) or unit is not None:
        if t_c is None:
            if unit is not None:
                raise err(f"{label} needs a [dimensional] section ({unit} are converted with t_c = a C_m / sigma_e)")
            raise err(f"{label} = {value!r} must be a number or a multiple of t_m such as \"0.5 t_m\" (a time in "
                      "seconds such as '100 us' needs a [dimensional] section)")
        try:
            v = quantities.to_si(label, value, unit or "s") / t_c
        except ValueError as e:
            raise err(str(e)) from None
    elif _is_number(value):
        v = float(value)
    else:
        raise err(f"{label} = {_show(value)} must be a number or a multiple of t_m such as \"0.5 t_m\"")
    if not in_range(v, lo, math.inf, lo_open):
        shown = _show(value) if v == value else f"{_show(value)} (= {v:g} t_c)"
        raise err(f"{label} = {shown} is outside the valid range {format_interval(lo, math.inf, lo_open)}")
    return v


def _check_name(label, value, err=ConfigError) -> str:
    if not isinstance(value, str) or not re.fullmatch(r"[A-Za-z0-9._+-]+", value):
        raise err(f"{label} = {_show(value)} must be a file name of letters, digits and . _ + -")
    return value


# --------------------------------------------------------------------------
# the run specification
# --------------------------------------------------------------------------
PULSE_PARAMS = {
    "dc": (),
    "unipolar": ("width",),
    "bipolar": ("d1", "d2"),
    "two_step": ("width1", "width2", "ratio"),
    "schedule": ("times", "amplitudes"),
}
_PULSE_TIMES = {"width", "d1", "d2", "width1", "width2", "times", "rise_time", "tau"}
#: smooth waveforms (jaxves.waveforms): required and optional keys of each kind (a waveform takes
#: a CSV file, or its samples inline as times and values)
WAVEFORM_PARAMS = {
    "ac": (("frequency",), ("width", "phase", "amplitude")),
    "exponential": (("tau",), ("amplitude",)),
    "waveform": ((), ("file", "times", "values")),
}
#: the keys of an AC frequency and the unit of a number under each (None: 1/t_c)
FREQUENCY_KEYS = {"frequency": None, "frequency_hz": "Hz", "frequency_khz": "kHz"}
RUN_KEYS = ("preset", "name", "t_end", "save_every", "shape_times", "start", "branch")
_RUN_TIMES = {"t_end", "save_every", "shape_times"}
#: keys of [poration]: enabled, the SI parameters of jaxves.poration.DEFAULTS and pore_conductivity
PORATION_KEYS = ("enabled", *poration.DEFAULTS, "pore_conductivity")
SECTIONS = ("physics", "dimensional", "poration", "pulse", "numerics", "run")


def _poration_unit(key: str) -> str:
    """The SI unit of a [poration] parameter (a conductivity for pore_conductivity)."""
    return poration.DEFAULTS[key][1] if key in poration.DEFAULTS else UNITS["sigma_e"]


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
    poration: dict | None = None  # the SI parameters of physics.poration ([poration]), None without pores
    source: str = ""
    expect: str = ""


def spec_from_preset(name: str) -> RunSpec:
    """The RunSpec of a preset (default numerics)."""
    p = presets.get(name)
    return RunSpec(name=p.name, physics=p.make_physics(), pulse=p.pulse, t_end=p.t_end, numerics=Numerics(),
                   shape_times=p.shape_times, start=p.start, branch=p.branch, preset=p.name,
                   source=f"preset {p.name}", expect=p.expect)


def _read_toml(path) -> dict:
    """The parsed TOML file ``path`` (ConfigError with a one-line message if it cannot be read)."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"file {path!r} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path!r} is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None


def load_config(path) -> RunSpec:
    """Read a TOML run configuration (ConfigError with a one-line message on any problem)."""
    path = os.fspath(path)
    stem = os.path.splitext(os.path.basename(path))[0]
    return spec_from_config(_read_toml(path), name=stem, source=path)


#: options of jaxves sweep that its configuration file's [sweep] section cannot set (where the run goes)
_SWEEP_COMMAND_ONLY = ("help", "config", "out", "plot", "quiet", "no_resume")


def sweep_defaults(path, parser) -> dict:
    """The [sweep] section of a sweep configuration, checked against the options of ``parser`` (the sweep
    subcommand's): its keys are the options' names with underscores (beta_range = [0.5, 4], nbeta = 8,
    pulse = "bp", n = 16, ...); command-line options given as well override them."""
    data = _read_toml(path)
    if set(data) != {"sweep"} or not isinstance(data["sweep"], dict):
        raise ConfigError(f"{path}: a sweep configuration has one section, [sweep] (found: "
                          f"{', '.join(map(repr, data)) or 'none'})")
    actions = {a.dest: a for a in parser._actions if a.dest not in _SWEEP_COMMAND_ONLY}
    for key, value in data["sweep"].items():
        if key not in actions:
            raise ConfigError(f"[sweep] unknown key {key!r} (valid keys: {', '.join(sorted(actions))})")
        action, label = actions[key], f"[sweep] {key}"
        if action.choices is not None:
            _check_choice(label, value, tuple(action.choices))
        elif action.nargs == 2:
            if not isinstance(value, list) or len(value) != 2:
                raise ConfigError(f"{label} = {_show(value)} must be a list of two numbers [LO, HI]")
            for v in value:
                _check_number(label, v)
        elif action.const is True and not isinstance(value, bool):  # a flag
            raise ConfigError(f"{label} = {_show(value)} must be true or false")
        elif action.type is int and (not isinstance(value, int) or isinstance(value, bool)):
            raise ConfigError(f"{label} = {_show(value)} must be an integer")
        elif action.type is float:
            _check_number(label, value)
    return dict(data["sweep"])


def spec_from_config(data: dict, name: str = "run", source: str = "") -> RunSpec:
    """RunSpec from a parsed TOML mapping (see the module docstring and docs/cli.md)."""
    for key, value in data.items():
        if key not in SECTIONS:
            if isinstance(value, dict):
                raise ConfigError(f"unknown section [{key}] (valid sections: {', '.join(f'[{s}]' for s in SECTIONS)})")
            raise ConfigError(f"key {key!r} is outside any section (put it under one of "
                              f"{', '.join(f'[{s}]' for s in SECTIONS)})")
        if not isinstance(value, dict):
            raise ConfigError(f"[{key}] must be a table (a [{key}] section), got {_show(value)}")
    run = data.get("run", {})
    for key in run:
        if key not in RUN_KEYS and not (key.endswith("_us") and key[:-3] in _RUN_TIMES):
            raise ConfigError(f"[run] unknown key {key!r} (valid keys: {', '.join(RUN_KEYS)})")
    base = _run_preset(run)
    physics, dimensional, pores = _read_physics(data, base)
    scales = _scales(physics, dimensional)
    pulse = _read_pulse(data["pulse"], scales, dimensional, source) if "pulse" in data else (
        base.pulse if base else pulses.dc())
    numerics = _read_numerics(data.get("numerics", {}))
    spec = RunSpec(name=name, physics=physics, pulse=pulse, t_end=0.0, numerics=numerics, dimensional=dimensional,
                   poration=pores, source=source)
    return _read_run(run, base, spec, scales)


def _scales(physics, dimensional) -> tuple:
    """(t_m, t_c in seconds or None): what times are converted with (``_parse_time``)."""
    return float(physics.t_m), dimensional.t_c if dimensional is not None else None


def _run_preset(run: dict):
    """The preset that [run] preset names (None if none)."""
    if "preset" not in run:
        return None
    if not isinstance(run["preset"], str):
        raise ConfigError(f"[run] preset = {_show(run['preset'])} must be a string (a preset name)")
    try:
        return presets.get(run["preset"])
    except KeyError as e:
        raise ConfigError(f"[run] preset: {e}") from None


def _strip_prefix(msg: str) -> str:
    for prefix in ("DimensionalSetup.from_dict: ", "DimensionalSetup: "):
        if msg.startswith(prefix):
            return msg[len(prefix):]
    return msg


def _read_physics(data: dict, base):
    """(Physics, DimensionalSetup or None, [poration] SI parameters or None) from [physics] or
    [dimensional] and [poration], on top of the preset's values or the defaults."""
    if base is not None:
        values = dict(base.physics)
        values.setdefault("conductance", 0.0)
    else:
        values = {key: getattr(Physics(), key) for key in PHYSICS_FIELDS}
    if "physics" in data and "dimensional" in data:
        raise ConfigError("give either [physics] (dimensionless) or [dimensional] (SI), not both")
    for key, value in data.get("physics", {}).items():
        if key not in PHYSICS_FIELDS:
            raise ConfigError(f"[physics] unknown key {key!r} (valid keys: {', '.join(PHYSICS_FIELDS)})")
        values[key] = _check_field(f"[physics] {key}", key, value)
    dimensional = None
    if "dimensional" in data:
        dim = dict(data["dimensional"])
        if "nu" in dim:
            values["nu"] = _check_field("[dimensional] nu", "nu", dim.pop("nu"))
        try:
            dimensional = DimensionalSetup.from_dict(dim)
        except ValueError as e:
            raise ConfigError(f"[dimensional] {_strip_prefix(str(e))}") from None
        derived = dimensional.to_physics(values["nu"])
        for key, value in derived.items():
            _check_field(f"[dimensional] gives {key}", key, value)
        values.update(derived)
    pores, model = _read_poration(data["poration"], dimensional) if "poration" in data else (None, None)
    try:
        return Physics(**values, poration=model), dimensional, pores
    except ValueError as e:
        raise ConfigError(f"[physics] {e}") from None


def _read_poration(sec: dict, dimensional):
    """(SI parameters, jaxves.Poration) of a [poration] section: poration.DEFAULTS with the keys
    given (numbers in the unit of DEFAULTS, or quantity strings); (None, None) for enabled = false
    (the values are checked all the same)."""
    if dimensional is None:
        raise ConfigError("[poration] needs a [dimensional] section: the pore model is dimensional "
                          "(volts, seconds, pores per m^2; jaxves.Poration)")
    for key in sec:
        if key not in PORATION_KEYS:
            raise ConfigError(f"[poration] unknown key {key!r} (valid keys: {', '.join(PORATION_KEYS)})")
    enabled = sec.get("enabled", True)
    if not isinstance(enabled, bool):
        raise ConfigError(f"[poration] enabled = {_show(enabled)} must be true or false")
    values = {key: value for key, (value, _, _) in poration.DEFAULTS.items()}
    try:
        values.update({key: quantities.to_si(f"[poration] {key}", value, _poration_unit(key))
                       for key, value in sec.items() if key != "enabled"})
    except ValueError as e:
        raise ConfigError(str(e)) from None
    try:
        model = poration.Poration(dimensional, **values)
    except ValueError as e:  # 'Poration alpha = -1.0 is outside ...': the parameter is the key
        raise ConfigError(f"[poration] {str(e).removeprefix('Poration ')}") from None
    return (values, model) if enabled else (None, None)


def _time_value(section: str, sec: dict, key: str, scales, lo=0.0, lo_open=True):
    """sec[key] or sec[key + '_us'] (a number in microseconds) as a time in t_c (``_parse_time``;
    a list element by element); None if absent."""
    us = key + "_us"
    if key in sec and us in sec:
        raise ConfigError(f"[{section}] give either {key} or {us}, not both")
    given, unit = (us, "us") if us in sec else (key, None)
    if given not in sec:
        return None
    value = sec[given]
    if isinstance(value, list):
        return [_parse_time(f"[{section}] {given}[{i}]", v, scales, lo, lo_open, unit=unit)
                for i, v in enumerate(value)]
    return _parse_time(f"[{section}] {given}", value, scales, lo, lo_open, unit=unit)


def _single_time(section: str, sec: dict, key: str, scales, lo=0.0, lo_open=True):
    """``_time_value`` of a key that takes one time, not a list."""
    value = _time_value(section, sec, key, scales, lo, lo_open)
    if isinstance(value, list):
        raise ConfigError(f"[{section}] {key} must be a single value, not a list")
    return value


def _number_list(label: str, value) -> list:
    """A non-empty list of finite numbers."""
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{label} = {_show(value)} must be a non-empty list of numbers")
    return [_check_number(f"{label}[{i}]", v) for i, v in enumerate(value)]


def _read_pulse(sec: dict, scales, dimensional=None, source: str = ""):
    """The Pulse of a [pulse] section (kind and its parameters, PULSE_PARAMS), or the drive of a
    smooth waveform (WAVEFORM_PARAMS)."""
    sec = dict(sec)
    kinds = tuple(PULSE_PARAMS) + tuple(WAVEFORM_PARAMS)
    if "kind" not in sec:
        raise ConfigError(f"[pulse] kind is required (one of {', '.join(kinds)})")
    kind = _check_choice("[pulse] kind", sec.pop("kind"), kinds)
    if kind in WAVEFORM_PARAMS:
        return _read_waveform(kind, sec, scales, dimensional, source)
    allowed = PULSE_PARAMS[kind] + ("rise_time",)
    valid = set(allowed) | {k + "_us" for k in allowed if k in _PULSE_TIMES}
    for key in sec:
        if key not in valid:
            raise ConfigError(f"[pulse] unknown key {key!r} for kind = {kind!r} "
                              f"(valid keys: kind, {', '.join(sorted(valid))})")
    values = {}
    for key in allowed:
        if key == "times":
            v = _time_value("pulse", sec, key, scales, lo=0.0, lo_open=False)
            if v is not None and not isinstance(v, list):
                raise ConfigError("[pulse] times must be a list such as [0, 5, 10]")
        elif key in _PULSE_TIMES:
            v = _single_time("pulse", sec, key, scales, lo=0.0, lo_open=False)
        elif key == "ratio":
            v = None if key not in sec else _check_number("[pulse] ratio", sec[key], 0.0)
        else:  # amplitudes
            v = None if key not in sec else _number_list("[pulse] amplitudes", sec[key])
        if v is None and key != "rise_time":
            raise ConfigError(f"[pulse] {key} is required for kind = {kind!r}")
        if v is not None:
            values[key] = v
    try:
        return getattr(pulses, kind)(**values)
    except ValueError as e:
        raise ConfigError(f"[pulse] {e}") from None


def _read_waveform(kind: str, sec: dict, scales, dimensional, source: str):
    """The drive of an ac, exponential or waveform [pulse] section: frequency in 1/t_c, in
    frequency_hz / frequency_khz or as a quantity ('2 kHz'), times as in ``_parse_time``, a
    recorded trace as a CSV file (``_read_trace``) or inline (times, and values in units of E0)."""
    required, optional = WAVEFORM_PARAMS[kind]
    valid = set(required + optional) | {k + "_us" for k in ("width", "tau") if k in required + optional}
    if kind == "ac":
        valid |= set(FREQUENCY_KEYS)
    for key in sec:
        if key not in valid:
            raise ConfigError(f"[pulse] unknown key {key!r} for kind = {kind!r} "
                              f"(valid keys: kind, {', '.join(sorted(valid))})")
    if kind == "waveform":
        return _read_samples(sec, scales, dimensional, source)
    values = {k: _check_number(f"[pulse] {k}", sec[k]) for k in ("phase", "amplitude") if k in sec}
    for key in ("width", "tau"):
        v = _single_time("pulse", sec, key, scales) if key in required + optional else None
        if v is not None:
            values[key] = v
    if kind == "ac":
        values["frequency"] = _frequency(sec, scales[1])
    if kind == "exponential" and "tau" not in values:
        raise ConfigError("[pulse] tau (or tau_us) is required for kind = 'exponential'")
    try:
        return getattr(pulses, kind)(**values)
    except ValueError as e:
        raise ConfigError(f"[pulse] {e}") from None


def _frequency(sec: dict, t_c) -> float:
    """The cyclic frequency in 1/t_c of an ac section: one of FREQUENCY_KEYS, a number in its unit
    or a quantity string ('2 kHz', converted with t_c)."""
    given = [k for k in FREQUENCY_KEYS if k in sec]
    if len(given) != 1:
        raise ConfigError(f"[pulse] give exactly one of {', '.join(FREQUENCY_KEYS)} for kind = 'ac' "
                          "(frequency: a number in 1/t_c or a quantity such as '2 kHz')")
    key = given[0]
    label, value, unit = f"[pulse] {key}", sec[key], FREQUENCY_KEYS[key]
    if unit is None and not isinstance(value, str):
        return _check_number(label, value, 0.0, lo_open=True)
    if t_c is None:
        shown = f"{label} = {value!r}" if isinstance(value, str) else label
        raise ConfigError(f"{shown} needs a [dimensional] section (Hz are converted with t_c = a C_m / sigma_e)")
    try:
        f = quantities.to_si(label, value, unit or "Hz") * t_c
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if not f > 0:
        raise ConfigError(f"{label} = {_show(value)} is outside the valid range (0, inf)")
    return f


def _read_samples(sec: dict, scales, dimensional, source: str):
    """A recorded waveform: [pulse] file (a CSV file, ``_read_trace``) or its samples inline, times
    (as ``_parse_time``) and values (units of E0)."""
    inline = [k for k in ("times", "values") if k in sec]
    if ("file" in sec) == bool(inline) or len(inline) == 1:
        raise ConfigError("[pulse] kind = 'waveform' takes either file (a CSV file: t or t_s, e or E_V_per_m) "
                          "or times and values (the samples inline)")
    if "file" in sec:
        if not isinstance(sec["file"], str):
            raise ConfigError(f"[pulse] file = {_show(sec['file'])} must be a string (a path)")
        path = os.path.join(os.path.dirname(source or "."), sec["file"])
        times, values = _read_trace(path, scales[1], dimensional)
    else:
        path = None
        times = _time_value("pulse", sec, "times", scales, lo=-math.inf)
        if not isinstance(times, list):
            raise ConfigError("[pulse] times must be a list such as [0, 5, 10]")
        values = _number_list("[pulse] values", sec["values"])
    try:
        return pulses.waveform(np.atleast_1d(times), np.atleast_1d(values))
    except ValueError as e:
        raise ConfigError(f"[pulse] file {path!r}: {e}" if path else f"[pulse] {e}") from None


def _read_trace(path: str, t_c, dimensional):
    """(times in t_c, values in E0) of a CSV file with a header: columns t (t_c) or t_s (s), and
    e (units of E0) or E_V_per_m (needs [dimensional] E0)."""
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except OSError:
        raise ConfigError(f"[pulse] file {path!r} cannot be read") from None
    names = data.dtype.names or ()
    if not ({"t", "t_s"} & set(names) and {"e", "E_V_per_m"} & set(names)):
        raise ConfigError(f"[pulse] file {path!r} needs a header with columns t or t_s, and e or E_V_per_m")
    if ("t_s" in names or "E_V_per_m" in names) and dimensional is None:
        raise ConfigError(f"[pulse] file {path!r} is in SI units (t_s, E_V_per_m): add a [dimensional] section")
    times = data["t"] if "t" in names else data["t_s"] / t_c
    values = data["e"] if "e" in names else data["E_V_per_m"] / dimensional.E0
    return np.atleast_1d(times), np.atleast_1d(values)


#: [numerics] keys of earlier versions (the configurations stored in their data files): key -> (the
#: field it became, its value for each old value); ``optimise = true`` compiled the optimised program
LEGACY_NUMERICS = {"optimise": ("compile", {True: "optimised", False: "quick"})}


def _read_numerics(sec: dict) -> Numerics:
    """The Numerics of a [numerics] section (any Numerics field, or a key of ``LEGACY_NUMERICS``; the rest
    default)."""
    values = {}
    for key, value in sec.items():
        if key in LEGACY_NUMERICS:
            field, meaning = LEGACY_NUMERICS[key]
            if not isinstance(value, bool) or field in sec:
                raise ConfigError(f"[numerics] {key} = {value!r} (a key of earlier versions, now {field}) must be "
                                  f"true or false, and not given with {field}")
            key, value = field, meaning[value]
        if key not in NUMERICS_FIELDS:
            raise ConfigError(f"[numerics] unknown key {key!r} (valid keys: {', '.join(NUMERICS_FIELDS)})")
        values[key] = _check_field(f"[numerics] {key}", key, value)
    try:
        return Numerics(**values)
    except ValueError as e:
        raise ConfigError(f"[numerics] {e}") from None


def _read_run(run: dict, base, spec: RunSpec, scales) -> RunSpec:
    """Complete ``spec`` from the [run] section (times, initial shape, name) and the preset ``base``."""
    t_end = _single_time("run", run, "t_end", scales)
    if t_end is None:
        if base is None:
            raise ConfigError("[run] t_end is required (or set [run] preset = NAME to start from a preset)")
        t_end = base.t_end
    save_every = _single_time("run", run, "save_every", scales)
    shape_times = _time_value("run", run, "shape_times", scales, lo=0.0, lo_open=False)
    if shape_times is not None and not isinstance(shape_times, list):
        raise ConfigError("[run] shape_times must be a list such as [0, 4.5, 10.5]")
    if shape_times is None and base is not None:
        shape_times = base.shape_times
    spec.t_end = float(t_end)
    spec.save_every = save_every
    spec.shape_times = tuple(shape_times) if shape_times is not None else None
    if base is not None:
        spec.preset, spec.expect, spec.start, spec.branch = base.name, base.expect, base.start, base.branch
    if "start" in run:
        spec.start = _check_choice("[run] start", run["start"], shapes.STARTS)
    if "branch" in run:
        spec.branch = _check_choice("[run] branch", run["branch"], shapes.BRANCHES)
    if "name" in run:
        spec.name = _check_name("[run] name", run["name"])
    return spec


def spec_from_result(path: str) -> RunSpec:
    """The RunSpec of a data file written by ``jaxves run``: the configuration it stores in its
    ``config_toml`` attribute (``spec_to_toml``)."""
    _, info = _load_or_fail(path)
    text = info["attrs"].get("config_toml")
    if not text:
        raise UsageError(f"{path} stores no configuration (attribute config_toml): only files written by 'jaxves run' "
                         "can be rerun (a file saved from Python with jaxves.io.save cannot)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{path}: its config_toml attribute is not valid TOML ({e})") from None
    return spec_from_config(data, name=os.path.splitext(os.path.basename(path))[0], source=f"rerun of {path}")


def resolve_target(target: str) -> RunSpec:
    """RunSpec of a preset name, a TOML configuration file or a data file (.nc) of an earlier run: a
    preset wins unless the target is an existing file or ends with .toml or .nc (a folder named like a
    preset, e.g. --out up-2tm, does not shadow it)."""
    if target.lower().endswith(".nc"):
        return spec_from_result(target)
    if os.path.isfile(target) or target.lower().endswith(".toml"):
        return load_config(target)
    try:
        return spec_from_preset(target)
    except KeyError as e:
        if os.path.exists(target):
            return load_config(target)  # a folder: says so
        raise UsageError(f"{target!r} is neither a config file nor a preset: {e}") from None


def apply_options(spec: RunSpec, args) -> RunSpec:
    """Command-line overrides (--n, --dt, --scheme, --t-end, --save-every, --name)."""
    changes = {key: _check_field(f"--{key}", key, getattr(args, key), err=UsageError)
               for key in ("n", "dt", "scheme") if getattr(args, key) is not None}
    if changes:
        try:
            spec.numerics = Numerics(**{**{key: getattr(spec.numerics, key) for key in NUMERICS_FIELDS}, **changes})
        except ValueError as e:
            raise UsageError(str(e)) from None
    scales = _scales(spec.physics, spec.dimensional)
    if args.t_end is not None:
        spec.t_end = _parse_time("--t-end", _maybe_number(args.t_end), scales, err=UsageError)
    if args.save_every is not None:
        spec.save_every = _parse_time("--save-every", _maybe_number(args.save_every), scales, err=UsageError)
    if args.name is not None:
        spec.name = _check_name("--name", args.name, err=UsageError)
    return spec


def _maybe_number(text: str):
    try:
        return float(text)
    except ValueError:
        return text


# --------------------------------------------------------------------------
# helpers of the run
# --------------------------------------------------------------------------
def initial_shape(spec: RunSpec):
    """The initial Shape of a run (``shapes.initial_shape`` at the spec's nu, n, start and branch)."""
    return shapes.initial_shape(float(spec.physics.nu), spec.numerics.n, spec.start, spec.branch)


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


def _drift(values):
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
    t_reached = float(np.asarray(result.t)[-1])
    a_max, a_end = _drift(result.area)
    v_max, v_end = _drift(result.volume)
    ar = float(np.asarray(result.aspect_ratio)[-1])
    pr = float(np.asarray(result.pole_ratio)[-1])
    num = spec.numerics
    text = (f"{spec.name}: {spec.pulse.describe()}, {_physics_text(spec.physics)}; {spec.start} {spec.branch} start; "
            f"n = {num.n}, dt = {num.dt:g} ({num.scheme}, {result.metadata.get('field_model', 'resolved')} field model). ")
    if spec.dimensional is not None:
        d = spec.dimensional
        text += (f"Dimensional setup: t_c = {d.t_c:.4g} s, E0 = {d.E0 / kv_per_cm(1.0):.4g} kV/cm, "
                 f"E0 a = {d.potential_scale:.4g} V. ")
    steps = len(np.asarray(result.t)) - 1
    text += f"Reached t = {t_reached:.4g} of {spec.t_end:g} in {wall:.1f} s wall time ({steps} steps). "
    if result.status != 0:
        text += f"The run went unstable: {result.message}. "
    elif result.warning:
        text += f"Warning: {result.warning}. "
    text += (f"Transition sequence {result.sequence or '-'}; final shape {result.final_shape_kind} with aspect ratio "
             f"{ar:.4f}")
    if abs(pr - ar) > 1e-3:
        text += f" (pole-to-pole length / diameter {pr:.4f})"
    text += (f". Area drift max {a_max:.2g} % (final {a_end:.2g} %), volume drift max {v_max:.2g} % "
             f"(final {v_end:.2g} %).")
    if spec.physics.poration is not None:
        fraction = np.asarray(result.pore_fraction)
        k = int(np.nanargmax(fraction))
        text += (f" Peak pore fraction {fraction[k]:.3g} at t = {float(np.asarray(result.t)[k]):.4g} (resting "
                 f"{float(spec.physics.poration.pore_area):.3g}).")
    if spec.expect:
        text += f" The seed reports: {spec.expect}."
    return text


def _save_kwargs(spec: RunSpec):
    """io.save's arguments for a run: the spec, and as attributes the initial shape, the shape times,
    the resolved configuration (``config_toml``, which reruns it)."""
    attrs = {"start": spec.start, "branch": spec.branch, "source": spec.source, "name": spec.name,
             "config_toml": spec_to_toml(spec)}
    if spec.shape_times is not None:
        attrs["shape_times"] = [float(t) for t in spec.shape_times]
    if spec.expect:
        attrs["expect"] = spec.expect
    return dict(physics=spec.physics, numerics=spec.numerics, pulse=spec.pulse, preset=spec.preset,
                dimensional=spec.dimensional, attrs=attrs)


# --------------------------------------------------------------------------
# the configuration as TOML text: stored in a run's data file (reruns), written by jaxves init
# --------------------------------------------------------------------------
def toml_value(value) -> str:
    """One TOML value: a boolean, integer, float (the shortest text that reads back to the same
    float, 'nan' and 'inf' included), string or list of them."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return _float_text(float(value))
    if isinstance(value, str):  # a TOML basic string: JSON's escapes are TOML's, but for DEL
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(map(toml_value, value)) + "]"
    raise TypeError(f"no TOML value for {type(value).__name__} {value!r}")


def _float_text(x: float) -> str:
    """The shorter of repr(x) and the shortest exact scientific form ('1e+09' for 1000000000.0)."""
    if not math.isfinite(x):
        return repr(x)
    sci = next(t for t in (f"{x:.{p}e}" for p in range(17)) if float(t) == x)
    return min(repr(x), sci, key=len)


def toml_text(sections: dict, note=None) -> str:
    """TOML text of {section: {key: value}}; ``note(section, key)`` (None: no notes) gives a
    comment after each value, ``note(section, None)`` one above each section."""
    lines = []
    for section, values in sections.items():
        if lines:
            lines.append("")
        if note is not None:
            lines.append(f"# {note(section, None)}")
        lines.append(f"[{section}]")
        for key, value in values.items():
            line = f"{key} = {toml_value(value)}"
            lines.append(f"{line:<26}  # {note(section, key)}" if note is not None else line)
    return "\n".join(lines) + "\n"


def _dimensional_keys(setup, nu=0.9) -> dict:
    """The [dimensional] section of a DimensionalSetup and a reduced volume (SI numbers)."""
    return {"nu": nu, **{key: value for key, value in setup.to_dict().items() if value is not None}}


def spec_to_toml(spec: RunSpec, notes: bool = False) -> str:
    """TOML text from which ``spec_from_config`` builds a RunSpec equal to ``spec`` (every value
    given, floats exactly): ``jaxves run`` stores it in the data file (``jaxves run FILE.nc`` reruns
    it), ``jaxves init`` writes it with notes. ValueError for a field no [pulse] section describes."""
    if spec.dimensional is None:
        sections = {"physics": {key: float(getattr(spec.physics, key)) for key in PHYSICS_FIELDS}}
    else:
        sections = {"dimensional": _dimensional_keys(spec.dimensional, float(spec.physics.nu))}
        if spec.poration is not None:
            sections["poration"] = {"enabled": True, **spec.poration}
    sections["pulse"] = pulse_section(spec.pulse, _scales(spec.physics, spec.dimensional))
    sections["numerics"] = {key: getattr(spec.numerics, key) for key in NUMERICS_FIELDS}
    run = {"preset": spec.preset, "name": spec.name, "t_end": spec.t_end, "save_every": spec.save_every,
           "shape_times": None if spec.shape_times is None else list(spec.shape_times), "start": spec.start,
           "branch": spec.branch}
    sections["run"] = {key: value for key, value in run.items() if value is not None}
    return toml_text(sections, _note if notes else None)


def pulse_section(pulse, scales) -> dict:
    """The [pulse] keys (times in t_c) that ``_read_pulse`` builds ``pulse`` from: a pulse of
    ``jaxves.pulses``, or an ac, exponential or recorded-waveform drive; ValueError for another drive."""
    keys = _drive_keys(pulse) if isinstance(pulse, waveforms.Drive) else _pulse_keys(pulse)
    try:
        same = bool(eqx.tree_equal(_read_pulse(keys, scales), pulse))
    except ConfigError:
        same = False
    if not same:
        raise ValueError(f"the field {pulse.describe()} has no [pulse] section (a [pulse] kind is one pulse "
                         f"of jaxves.pulses: {', '.join(PULSE_PARAMS)}, or pulses.ac, pulses.exponential, "
                         "pulses.waveform)")
    return keys


def _pulse_keys(pulse) -> dict:
    s, lv = (np.asarray(x, dtype=float).tolist() for x in (pulse.switch_times, pulse.levels))
    keys = {"unipolar": lambda: {"width": s[0]},
            "bipolar": lambda: {"d1": s[0], "d2": _width(s[0], s[1])},
            "two_step": lambda: {"width1": s[0], "width2": _width(s[0], s[1]), "ratio": lv[1] ** 2},
            "schedule": lambda: {"times": [0.0, *s], "amplitudes": lv}}.get(pulse.kind, dict)
    return {"kind": pulse.kind, **keys(), "rise_time": pulse.rise_time}


def _width(start: float, end: float) -> float:
    """w with start + w == end in floating point (end - start can miss it by an ulp)."""
    w = end - start
    for _ in range(4):
        if start + w == end:
            break
        w = float(np.nextafter(w, math.inf if start + w < end else -math.inf))
    return w


def _drive_keys(drive) -> dict:
    """The [pulse] keys of a product of a carrier (sine, decay or samples), an envelope pulse and
    a constant (``waveforms.to_spec``); no kind for any other drive."""
    def factors(spec):
        return factors(spec["a"]) + factors(spec["b"]) if spec.get("op") == "*" else [spec]

    parts = {}
    for spec in factors(waveforms.to_spec(drive)):
        name = next(iter(spec)) if len(spec) == 1 else "sum"
        parts.setdefault(name, []).append(spec.get(name))
    keys = {}
    carriers = {"sine": lambda f: {"kind": "ac", "frequency": f["frequency"], "phase": f["phase"]},
                "decay": lambda f: {"kind": "exponential", "tau": f["tau"]},
                "sampled": lambda f: {"kind": "waveform", "times": f["times"], "values": f["values"]}}
    for name, carrier in carriers.items():
        for fields in parts.get(name, ()):
            keys.update(carrier(fields))
    for envelope in parts.get("pulse", ()):
        if envelope["kind"] == "unipolar":
            keys["width"] = envelope["switch_times"][0]
    for constant in parts.get("constant", ()):
        keys["amplitude"] = constant["c"]
    return keys


# --------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------
def cmd_presets(args) -> int:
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


#: the checkpoint of a run next to its data file (``jaxves.checkpoint``; removed when the run ends)
CHECKPOINT_SUFFIX = ".checkpoint.npz"


def resumable(folder: str) -> tuple:
    """(RunSpec, data file) of the interrupted run in ``folder``: its one checkpoint NAME.checkpoint.npz and
    the partial data file NAME.nc, whose stored configuration gives the spec."""
    try:
        names = sorted(f[: -len(CHECKPOINT_SUFFIX)] for f in os.listdir(folder) if f.endswith(CHECKPOINT_SUFFIX))
    except OSError as e:
        raise UsageError(f"--resume {folder!r}: cannot read the folder ({e.strerror})") from None
    if len(names) != 1:
        found = f"several ({', '.join(names)})" if names else "none"
        raise UsageError(f"--resume {folder!r}: needs exactly one interrupted run (a NAME{CHECKPOINT_SUFFIX} "
                         f"file), found {found}")
    nc = os.path.join(folder, names[0] + ".nc")
    if not os.path.isfile(nc):
        raise UsageError(f"--resume {folder!r}: the checkpoint has no data file {nc} (it holds the configuration)")
    return spec_from_result(nc), nc


def cmd_run(args) -> int:
    if (args.target is None) == (args.resume is None):
        raise UsageError("give a preset, a config file or a data file to run, or --resume DIR, one of them")
    if args.resume is not None:
        changed = [key for key in ("n", "dt", "scheme", "t_end", "save_every", "name", "out")
                   if getattr(args, key, None) is not None]
        if changed:
            raise UsageError(f"--resume continues the run as it was started: drop {', '.join('--' + k.replace('_', '-') for k in changed)}")
        spec, nc = resumable(args.resume)
        args.out = args.resume
    else:
        if args.out is None:
            raise UsageError("--out DIR is required")
        spec = apply_options(resolve_target(args.target), args)
        nc = os.path.join(args.out, spec.name + ".nc")
        if os.path.exists(nc) and not args.overwrite:
            raise UsageError(f"{nc} exists; pass --overwrite to replace it (or --name / --out for another file)")
    checkpoint = os.path.join(args.out, spec.name + CHECKPOINT_SUFFIX)
    if spec.save_every is None:
        keys = list(spec.shape_times or ()) + [t for t, _ in spec.pulse.marks(spec.t_end)]
        spec.save_every = auto_save_every(spec.t_end, spec.numerics.dt, keys)
    try:
        shape = initial_shape(spec)
    except ValueError as e:
        raise UsageError(f"cannot build the initial {spec.start} shape: {e}") from None
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {args.out!r}: cannot create the folder ({e.strerror})") from None
    if args.resume is None:  # a stale file from an earlier run would pass for this one's if interrupted early
        for stale in (nc, checkpoint):
            if os.path.exists(stale):
                os.unlink(stale)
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
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a failure is reported in the summary instead
            result = driver.simulate(shape, spec.physics, spec.pulse, spec.t_end, spec.numerics, spec.save_every,
                                     throw=False, progress=progress, frames_per_chunk=frames_per_chunk,
                                     on_chunk=on_chunk,
                                     # error-controlled steps keep the partial data file but not a checkpoint
                                     checkpoint=None if spec.numerics.adaptive else checkpoint)
    except KeyboardInterrupt:
        progress.close()
        if saved:
            print(f"interrupted at t = {saved['t']:.4g} of {spec.t_end:g}: {nc} holds the run up to there "
                  f"(draw it with: jaxves plot {nc}; continue it with: jaxves run --resume {args.out})", file=err)
        else:
            print("interrupted before the first chunk finished: no data file was written", file=err)
        return 130
    wall = time.monotonic() - started
    progress.close()
    io.save(result, nc, **save_kwargs)
    files = [nc]
    rc = 0 if result.status == 0 else 1
    try:
        figs = plot.save_all(result, args.out, spec.name, pulse=spec.pulse, dimensional=spec.dimensional,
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


def load_fit_config(path) -> RunSpec:
    """The RunSpec of a fit's configuration: a run configuration whose [run] t_end may be left out (a fit
    runs to its last data time)."""
    data = _read_toml(path)
    data.setdefault("run", {}).setdefault("t_end", 1.0)
    return spec_from_config(data, name="fit", source=os.fspath(path))


def _fit_inputs(args):
    """(Measurement, Setting, free names, bounds) of ``jaxves fit``'s arguments (ConfigError/UsageError)."""
    spec = apply_options(load_fit_config(args.config), args)
    if spec.dimensional is None:
        raise ConfigError(f"{args.config}: a fit needs the known setup in SI units: a [dimensional] section")
    if spec.poration is not None:
        raise ConfigError(f"{args.config}: fits with [poration] are not supported; drop the section")
    try:
        data = inference.Measurement.from_csv(args.data, signal=args.signal)
        if args.sigma is not None:
            data = dataclasses.replace(data, sigma=quantities.to_si("--sigma", args.sigma,
                                                                     inference.SIGNALS[data.signal][0]))
    except (OSError, ValueError) as e:
        raise UsageError(f"data file: {e}") from None
    setup = spec.dimensional
    pulse = waveforms.stretch_time(spec.pulse, setup.t_c)  # the config's times (t_c) in seconds
    setting = inference.Setting(setup=setup, nu=float(spec.physics.nu), pulse=pulse, numerics=spec.numerics,
                                start=spec.start, branch=spec.branch)
    free = [name.strip() for name in args.free.split(",") if name.strip()]
    bounds = {}
    for item in args.bound or ():
        name, _, rng = item.partition("=")
        lo, _, hi = rng.partition(":")
        name = inference.FREE_ALIASES.get(name.strip(), name.strip())
        if name not in inference.FREE or not lo or not hi:
            raise UsageError(f"--bound {item!r}: expected NAME=LO:HI with NAME one of {', '.join(inference.FREE)}")
        try:
            bounds[name] = tuple(quantities.to_si(f"--bound {name}", _maybe_number(v.strip()), inference.FREE[name])
                                 for v in (lo, hi))
        except ValueError as e:
            raise UsageError(str(e)) from None
    return data, setting, free, bounds


def fitted_spec(report, setting, measurement, name: str) -> RunSpec:
    """The RunSpec of the fitted run: the setup at the estimates, the pulse in t_c, to the last data time."""
    x = {k: v for k, (v, _) in report.estimates.items()}
    setup = inference.setup_at(setting, x)
    t0 = x.get("t0", 0.0)
    physics = Physics(**setup.to_physics(x.get("nu", setting.nu)))
    return RunSpec(name=name, physics=physics, pulse=waveforms.stretch_time(setting.pulse, 1.0 / setup.t_c),
                   t_end=(float(measurement.times[-1]) - t0) / setup.t_c, numerics=setting.numerics,
                   start=setting.start, branch=setting.branch, dimensional=setup, source="jaxves fit")


def cmd_fit(args) -> int:
    data, setting, free, bounds = _fit_inputs(args)
    out_json = os.path.join(args.out, "fit.json")
    if os.path.exists(out_json) and not args.overwrite:
        raise UsageError(f"{out_json} exists; pass --overwrite to replace it (or --out for another folder)")
    err = sys.stderr
    print(f"jaxves fit {args.data}: {data.size} points of {data.signal}, free {', '.join(free)}, "
          f"n = {setting.numerics.n}, dt = {setting.numerics.dt:g}; the first iteration includes compilation",
          file=err)
    try:
        with warnings.catch_warnings(record=True):
            report = inference.fit(data, setting, free, bounds=bounds or None, starts=args.starts,
                                   candidates=args.candidates, seed=args.seed)
    except ValueError as e:
        raise UsageError(str(e)) from None
    os.makedirs(args.out, exist_ok=True)
    spec = fitted_spec(report, setting, data, "fit")
    t0 = report.estimates.get("t0", (0.0, 0.0))[0]
    result = driver.simulate(initial_shape(spec), spec.physics, spec.pulse, spec.t_end, spec.numerics,
                             auto_save_every(spec.t_end, spec.numerics.dt), throw=False)
    nc = os.path.join(args.out, "fit.nc")
    io.save(result, nc, **_save_kwargs(spec))
    curve = (np.asarray(result.t) * spec.dimensional.t_c + t0,
             inference.signal_values(data.signal, np.asarray(result.aspect_ratio), np.asarray(result.tmp_pole),
                                     spec.dimensional))
    png = plot.fit_figure(report, data, os.path.join(args.out, "fit.png"), curve=curve)
    record = report.to_json() | {"data": os.path.abspath(args.data), "config": os.path.abspath(args.config),
                                 "signal": data.signal, "points": data.size,
                                 "numerics": {"n": setting.numerics.n, "dt": setting.numerics.dt}}
    replace_atomically(out_json, lambda tmp: pathlib.Path(tmp).write_text(json.dumps(record, indent=2) + "\n"))
    for name, (value, sigma) in report.estimates.items():
        print(f"{name} = {value:.6g} +- {sigma:.3g} {inference.FREE[name]}")
    print(f"chi2 = {report.chi2:.4g} for {report.dof} degrees of freedom; {report.simulations} simulations in "
          f"{report.wall_time:.1f} s")
    for note in report.warnings:
        print(f"warning: {note}", file=err)
    print("Files: " + ", ".join([out_json, png, nc]))
    return 0 if report.converged and result.status == 0 else 1


#: the scenes of jaxves init: name -> (what it shows, the configuration it writes out in full)
SCENES = {
    "up": ("UP(2 t_m), a unipolar pulse at beta = 2: prolate-oblate-prolate-oblate (the seed's preset up-2tm)",
           {"run": {"preset": "up-2tm"}}),
    "dc": ("a DC field at beta = 2, above the critical strength: prolate-oblate-prolate (preset dc-beta2)",
           {"run": {"preset": "dc-beta2"}}),
    "bp": ("BP(t_m, t_m), a bipolar pulse at beta = 2: final oblate (preset bp-tm)", {"run": {"preset": "bp-tm"}}),
    "two-step": ("a two-step pulse, beta 2 until t = 17 then 0.7 until t = 21: final prolate (preset two-step-late)",
                 {"run": {"preset": "two-step-late"}}),
    "ac": ("a burst of an AC field: frequency 0.2 / t_c (period 5 t_c, below the charging rate 1 / t_m) for 20 t_c",
           {"pulse": {"kind": "ac", "frequency": 0.2, "width": 20.0}, "numerics": {"n": 24, "dt": 0.05},
            "run": {"t_end": 40.0}}),
    "exponential": ("a capacitor discharge e(t) = exp(-t / 5) at beta = 2.5",
                    {"physics": {"beta": 2.5}, "pulse": {"kind": "exponential", "tau": 5.0},
                     "numerics": {"n": 24, "dt": 0.05}, "run": {"t_end": 30.0}}),
    "waveform": ("a recorded field trace, its samples inline (times in t_c, field in E0): a pulse with slow edges",
                 {"pulse": {"kind": "waveform", "times": [0.0, 0.5, 1.0, 10.0, 10.5, 11.0],
                            "values": [0.0, 0.8, 1.0, 1.0, 0.2, 0.0]},
                  "numerics": {"n": 24, "dt": 0.05}, "run": {"t_end": 20.0}}),
    "poration": ("electroporation of a giant vesicle (a = 10 um, sigma_e = 1e-4 S/m) by a 10.5 ms pulse of "
                 "1 kV/cm (docs/poration.md)",
                 {"dimensional": _dimensional_keys(seed_typical(sigma_e=1e-4, E0=kv_per_cm(1.0))
                                                   .replace(kappa_b=1e-17)),
                  "poration": {"enabled": True}, "pulse": {"kind": "unipolar", "width": 10.5},
                  "numerics": {"n": 24, "dt": 0.01}, "run": {"t_end": 14.0}}),
    "lab": ("BP(t_m, t_m) in laboratory units: the seed's typical experiment with kappa_b = 1e-18 J and "
            "0.168 kV/cm (chi = 0.01, beta = 1.999, t_c = 10 ms)",
            {"dimensional": _dimensional_keys(seed_typical(E0=kv_per_cm(0.168)).replace(kappa_b=1e-18)),
             "run": {"preset": "bp-tm"}}),
}


def init_text(scene: str, path: str) -> str:
    """The commented configuration ``jaxves init --scene SCENE PATH`` writes (the scene in full)."""
    description, data = SCENES[scene]
    spec = spec_from_config(data, name=_check_name("FILE", os.path.splitext(os.path.basename(path))[0],
                                                   err=UsageError))
    header = (f"# {description}\n"
              f"# Written by 'jaxves init --scene {scene}'; run it with: jaxves run {path} --out runs\n"
              f"# Times are in t_c = a C_m / sigma_e, or multiples of t_m ('0.5 t_m'), or with [dimensional]\n"
              f"# quantities ('100 us'); every key: docs/cli.md.\n\n")
    return header + spec_to_toml(spec, notes=True)


def cmd_init(args) -> int:
    """``jaxves init``: write a commented starting configuration (refuses to replace a file unless --overwrite)."""
    path = args.file or f"{args.scene}.toml"
    text = init_text(args.scene, path)
    try:
        with open(path, "w" if args.overwrite else "x", encoding="utf-8") as f:
            f.write(text)
    except FileExistsError:
        raise UsageError(f"{path} exists; pass --overwrite to replace it") from None
    except OSError as e:
        raise UsageError(f"cannot write {path!r} ({e.strerror or e})") from None
    print(f"wrote {path}: {SCENES[args.scene][0]}; run it with: jaxves run {path} --out runs")
    return 0


def _load_or_fail(path):
    try:
        return io.load(path)
    except FileNotFoundError:
        raise UsageError(f"no such file: {path!r}") from None
    except (ValueError, OSError, KeyError) as e:
        raise UsageError(f"{path}: cannot read a jaxves result ({e})") from None


def _shape_times(info):
    attrs = info.get("attrs", {})
    if "shape_times" in attrs:
        return [float(t) for t in np.atleast_1d(attrs["shape_times"])]
    if info.get("preset"):
        try:
            return list(presets.get(info["preset"]).shape_times)
        except KeyError:
            return None
    return None


def cmd_plot(args) -> int:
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


def cmd_sweep(args) -> int:
    """``jaxves sweep``: a batched map over beta (and the pulse width), saved after every chunk (resumable)."""
    values = {key: _check_field(f"--{key.replace('_', '-')}", key, getattr(args, key), err=UsageError)
              for key in _SWEEP_PHYSICS + _SWEEP_NUMERICS}
    for option in ("nbeta", "nwidth", "devices"):
        if getattr(args, option) is not None and getattr(args, option) < 1:
            raise UsageError(f"--{option} = {getattr(args, option)} must be >= 1")
    try:
        physics = Physics(beta=1.0, **{key: values[key] for key in _SWEEP_PHYSICS})
        numerics = Numerics(**{key: values[key] for key in _SWEEP_NUMERICS})
    except ValueError as e:
        raise UsageError(str(e)) from None
    try:
        devices = runtime.use_host_devices(args.devices)  # before the first computation
    except ValueError as e:  # a bad $JAXVES_HOST_DEVICES
        raise UsageError(str(e)) from None
    t_m = float(physics.t_m)
    grid = {"beta": np.linspace(*args.beta_range, args.nbeta)}
    if args.pulse == "dc":
        make_pulse, label = pulses.dc, "DC"
    else:
        label, make_pulse = sweep.PULSE_FAMILIES[args.pulse]
        lo, hi = args.width_range if args.width_range is not None else sweep.MAP_WIDTH_TM
        scale = t_m if args.width_in_tm or args.width_range is None else 1.0
        grid["width"] = np.linspace(lo * scale, hi * scale, args.nwidth)
    if not args.quiet:
        print(f"jaxves sweep {label}: {args.nbeta} beta{'' if args.pulse == 'dc' else f' x {args.nwidth} widths'}, "
              f"n = {numerics.n}, dt = {numerics.dt:g}, t_end = {args.t_end:g}; {devices}", file=sys.stderr)
    try:
        ds = sweep.run_sweep(physics, make_pulse, grid, args.t_end, numerics, args.out, chunk_size=args.chunk_size,
                             resume=not args.no_resume, batching=args.batching, progress=not args.quiet,
                             attrs={"pulse_type": args.pulse, "pulse_label": label})
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt:
        print(f"interrupted; rerun the same command to resume {args.out}", file=sys.stderr)
        return 130
    seqs, counts = np.unique(np.asarray(ds["sequence"].values, dtype=str), return_counts=True)
    failed = int(np.sum(ds["status"].values != 0))
    sharpened = int(np.sum(sweep.needs_refinement(ds) & (ds["status"].values == 0)))
    print(f"wrote {args.out}: {ds.sizes['member']} members, {failed} failed, {sharpened} completed through a shape "
          "sharpened to about one node spacing (under-resolved: jaxves.sweep.refine_stops reruns them); sequences "
          + ", ".join(f"{s}: {c}" for s, c in zip(seqs, counts)))
    if args.plot and args.pulse != "dc":
        plot.pulse_phase_maps(ds, label, t_m).savefig(args.plot, dpi=150)
        print(f"wrote {args.plot}")
    return 1 if failed else 0


_SWEEP_PHYSICS = ("nu", "chi", "sigma_r", "lam")
_SWEEP_NUMERICS = ("n", "dt", "scheme", "switch_start", "switch_window", "rtol", "atol")
#: what each Physics and Numerics field is (option help, the notes of jaxves init; jaxves.config has the details)
_FIELD_HELP = {
    "nu": "reduced volume 3 sqrt(4 pi) V / A^(3/2)",
    "chi": "bending rigidity C_m kappa_b / (sigma_e mu_e a^2)",
    "beta": "field strength a C_m eps_e eps0 E0^2 / (sigma_e mu_e)",
    "sigma_r": "conductivity ratio sigma_i / sigma_e",
    "lam": "viscosity ratio mu_i / mu_e",
    "eps_r": "permittivity ratio eps_i / eps_e",
    "conductance": "membrane conductance g (d phi_m/dt = E_n - g phi_m)",
    "n": f"intervals of the generating curve (a multiple of {N_MULTIPLE})",
    "dt": "time step (units of t_c)",
    "scheme": "time-stepping scheme",
    "panel_order": "Gauss-Legendre points per quadrature panel",
    "nodes_per_panel": "node intervals per quadrature panel",
    "reparametrize": "relabel the nodes to equal arclength when their spacing gets uneven",
    "reparametrize_threshold": "relative unevenness of the spacing that relabels",
    "filter_strength": "exponential filter of the shape each step (0: none)",
    "max_area_drift": "relative area drift that stops a run as unstable",
    "max_volume_drift": "relative volume drift that stops a run as unstable",
    "switch_start": "first step after every switch of the field, as a fraction of dt (graded up to dt; 0: none)",
    "switch_window": "time over which the graded steps after a switch grow to dt (0: equal steps)",
    "symmetry": "mirror-symmetric fast path for up-down symmetric shapes",
    "steps_per_scale": "steps per period, decay time or sample spacing of a smooth waveform",
    "field_model": "resolved field, period-averaged AC field, or auto (averaged where its error bound allows)",
    "field_tolerance": "aspect-ratio error the auto field model accepts from the averaged model",
    "rtol": "error-controlled steps where > 0: relative local error per step (dt is then the largest step)",
    "atol": "absolute local error per step of the error-controlled steps",
    "max_steps": "attempted steps an error-controlled run may take",
    "compile": "how the stepping program is compiled (quick, unoptimised: shorter compiles, slower steps; auto: "
               "the shortest measured compile plus steps for the planned steps)",
}
_DIMENSIONAL_HELP = {
    "nu": "reduced volume", "a": "equivalent radius (3 V / 4 pi)^(1/3)", "mu_e": "outer viscosity",
    "mu_i": "inner viscosity (default mu_e)", "sigma_e": "outer conductivity", "sigma_i": "inner conductivity",
    "eps_e": "outer relative permittivity", "eps_i": "inner relative permittivity",
    "C_m": "membrane capacitance", "kappa_b": "bending modulus", "E0": "field amplitude",
}
_TIME = "t_c, a multiple of t_m, or with [dimensional] a time such as '5 ms'"
_KEY_HELP = {
    ("dimensional", None): "the experiment in SI units (a number) or quantity strings ('10 um'); "
                           "beta, chi, sigma_r, lam, eps_r follow",
    ("physics", None): "the dimensionless groups of the seed model",
    ("poration", None): "the asymptotic pore model (jaxves.Poration, docs/poration.md): SI numbers or quantity strings",
    ("poration", "enabled"): "false: no pores",
    ("poration", "pore_conductivity"): f"conductivity inside a pore [{UNITS['sigma_e']}] "
                                       "(default: the log mean of sigma_i and sigma_e)",
    ("pulse", None): "the applied field e(t) E0",
    ("pulse", "kind"): " | ".join((*PULSE_PARAMS, *WAVEFORM_PARAMS)),
    ("pulse", "width"): f"pulse width ({_TIME})",
    ("pulse", "d1"): f"positive part ({_TIME})",
    ("pulse", "d2"): f"reversed part ({_TIME})",
    ("pulse", "width1"): f"first, full step ({_TIME})",
    ("pulse", "width2"): f"second step ({_TIME})",
    ("pulse", "ratio"): "beta2 / beta1 of the second step",
    ("pulse", "times"): f"the times from 0 ({_TIME})",
    ("pulse", "amplitudes"): "field levels in units of E0, one per interval",
    ("pulse", "rise_time"): f"linear ramp at each switch ({_TIME})",
    ("pulse", "frequency"): "cyclic frequency in 1/t_c, or with [dimensional] '2 kHz'",
    ("pulse", "phase"): "phase of the sine (rad)",
    ("pulse", "amplitude"): "peak field in units of E0",
    ("pulse", "tau"): f"decay time ({_TIME})",
    ("pulse", "values"): "the field at those times in units of E0",
    ("numerics", None): "discretisation and time stepping (every field of jaxves.Numerics)",
    ("run", None): "times, initial shape and name of the run",
    ("run", "preset"): "the seed's case this starts from (jaxves presets)",
    ("run", "name"): "base name of the output files",
    ("run", "t_end"): f"end time ({_TIME})",
    ("run", "save_every"): "time between saved frames",
    ("run", "shape_times"): "times of the shape, TMP and stress figures",
    ("run", "start"): " | ".join(shapes.STARTS),
    ("run", "branch"): " | ".join(shapes.BRANCHES),
}


def _field_note(key: str) -> str:
    """What a Physics or Numerics field is and its valid values."""
    if key in CHOICES:
        return f"{_FIELD_HELP[key]}: {' | '.join(map(str, CHOICES[key]))}"
    if FIELD_TYPES[key] is bool:
        return f"{_FIELD_HELP[key]}: true or false"
    return f"{_FIELD_HELP[key]}, in {format_interval(*RANGES[key])}"


def _note(section: str, key: str | None) -> str:
    """The comment jaxves init writes after a key (key None: above the section)."""
    if key is not None and section in ("physics", "numerics"):
        return _field_note(key)
    if key is not None and section == "dimensional":
        return f"{_DIMENSIONAL_HELP[key]} [{UNITS.get(key, '1')}]"
    if section == "poration" and key in poration.DEFAULTS:
        return f"{poration.DEFAULTS[key][2]} [{poration.DEFAULTS[key][1]}]"
    return _KEY_HELP[section, key]


def _field_option(parser, key, default=None):
    """Option --key for the Physics/Numerics field ``key``: its type or choices, its valid range in the help."""
    if key in CHOICES:
        kind = dict(choices=CHOICES[key])
        text = _FIELD_HELP[key]
    else:
        kind = dict(type=FIELD_TYPES[key])
        text = _field_note(key)
    if default is not None:
        text += f" (default {default})"
    parser.add_argument("--" + key.replace("_", "-"), dest=key, default=default, help=text, **kind)


def build_parser(sweep_config=None) -> argparse.ArgumentParser:
    """The parser of every command; ``sweep_config``: a sweep configuration whose [sweep] section gives the
    defaults of the sweep command's options (``sweep_defaults``)."""
    parser = argparse.ArgumentParser(
        prog="jaxves",
        description="Electrohydrodynamics of deflated lipid vesicles in pulsed DC fields (JAX, float64).",
        epilog="Times are in units of t_c = a C_m / sigma_e; 'jaxves COMMAND --help' for each command.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("presets", help="list the seed paper's cases and their parameters")
    p.add_argument("-v", "--verbose", action="store_true", help="also print each description and shape times")
    p = sub.add_parser("init", help="write a commented starting configuration (a TOML file) of a scene",
                       description="Write a commented TOML configuration that 'jaxves run' runs as it is.")
    p.add_argument("file", nargs="?", metavar="FILE.toml", help="the file to write (default: SCENE.toml)")
    p.add_argument("--scene", choices=tuple(SCENES), default="up",
                   help="; ".join(f"{name}: {text}" for name, (text, _) in SCENES.items()) + " (default up)")
    p.add_argument("--overwrite", action="store_true", help="replace FILE if it exists (default: refuse)")
    p = sub.add_parser("run", help="run a preset or a TOML configuration; write data, figures and animation",
                       description="Run a preset or a TOML configuration; write DIR/NAME.nc, the figures "
                                   "NAME_shapes.png, _aspect_ratio.png, _tmp.png, _stresses.png and NAME_shapes.gif.")
    p.add_argument("target", metavar="PRESET_OR_CONFIG", nargs="?",
                   help="a preset name (see 'jaxves presets'), a .toml file, or the .nc file of a run to rerun")
    p.add_argument("--out", metavar="DIR", help="output folder (created if needed; required unless --resume)")
    p.add_argument("--resume", metavar="DIR", help="continue the interrupted run in DIR from its checkpoint "
                                                   "(bitwise identical to an uninterrupted run)")
    for key in ("n", "dt", "scheme"):
        _field_option(p, key)
    p.add_argument("--t-end", dest="t_end", metavar="T", help="end time (number, or a multiple of t_m like '2 t_m')")
    p.add_argument("--save-every", dest="save_every", metavar="S",
                   help="simulated time between saved frames (default: a round value that hits the shape times)")
    p.add_argument("--name", help="base name of the output files (default: preset name or config file name)")
    p.add_argument("--no-animation", action="store_true", help="skip the GIF animation")
    p.add_argument("--overwrite", action="store_true", help="replace DIR/NAME.nc if it exists (default: refuse)")
    p = sub.add_parser("plot", help="redraw all figures of a result file")
    p.add_argument("result", metavar="RESULT.nc")
    p.add_argument("--out", metavar="DIR", help="output folder (default: the file's folder)")
    p.add_argument("--no-animation", action="store_true", help="skip the GIF animation")
    p = sub.add_parser("compare", help="aspect ratio against time of several runs on one plot")
    p.add_argument("results", nargs="+", metavar="RESULT.nc")
    p.add_argument("--out", required=True, metavar="FILE.png", help="output figure (png, pdf, svg)")
    p.add_argument("--labels", nargs="+", metavar="LABEL", help="legend labels, one per file")
    _fit_parser(sub)
    p = _sweep_parser(sub)
    if sweep_config is not None:
        p.set_defaults(**sweep_defaults(sweep_config, p))
    return parser


def _fit_parser(sub):
    p = sub.add_parser(
        "fit", help="fit membrane properties to a measured time series (jaxves.inference)",
        description="Least-squares fit (Levenberg-Marquardt on the exact Jacobian) of free physical parameters to "
                    "a CSV of aspect ratio (or deformation, or pole TMP) against time; writes DIR/fit.json "
                    "(estimates with sigma in SI, correlations, misfit, simulations), DIR/fit.png and DIR/fit.nc.",
        epilog="Example: jaxves fit ar.csv --config examples/up-2tm-lab.toml --free kappa_b,C_m --out fit")
    p.add_argument("data", metavar="DATA.csv", help="header with a time column naming its unit (t_s, 't [ms]'), "
                                                   "a signal column (aspect_ratio, deformation, 'tmp_pole [V]'), "
                                                   "optionally sigma")
    p.add_argument("--config", required=True, metavar="SETUP.toml",
                   help="the known setup ([dimensional]: the start values of the free parameters), pulse, numerics")
    p.add_argument("--free", required=True, metavar="NAMES",
                   help=f"comma-separated free parameters: {', '.join(inference.FREE)}")
    p.add_argument("--signal", choices=tuple(inference.SIGNALS), help="the column to fit (where several are present)")
    p.add_argument("--sigma", metavar="S", help="noise level of every point (default: the CSV's sigma column, "
                                                 "else estimated from the residuals)")
    p.add_argument("--bound", action="append", metavar="NAME=LO:HI",
                   help="bounds of a free parameter in SI or as quantities ('kappa_b=1e-19:1e-17'); default a "
                        "factor 10 around the start")
    p.add_argument("--candidates", type=int, default=None,
                   help="points of a Latin hypercube in the bounds whose misfit is computed before the fit "
                        "(default 4 per free parameter; 0: none)")
    p.add_argument("--starts", type=int, default=2,
                   help="Levenberg-Marquardt runs from the lowest-misfit start and candidates (default 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the candidates")
    for key in ("n", "dt", "scheme"):
        _field_option(p, key)
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--overwrite", action="store_true", help="replace DIR/fit.json if it exists")
    p.set_defaults(t_end=None, save_every=None, name=None)  # the run options that apply_options reads
    return p


def _sweep_parser(sub):
    p = sub.add_parser(
        "sweep", help="batched phase maps over field strength and pulse width (jaxves.sweep)",
        description="Batched sweep over field strength beta and pulse width: transition sequence and final "
                    "shape per member, saved to a NetCDF file after every chunk (resumable).",
        epilog="Times in units of t_c; widths are absolute with --width-range unless --width-in-tm. Example: "
               "jaxves sweep --pulse bp --nbeta 8 --nwidth 8 --out phase_bp.nc --plot phase_bp.png")
    p.add_argument("--pulse", choices=tuple(sweep.PULSE_FAMILIES) + ("dc",), default="up",
                   help="UP(width), BP(width, width), or DC (no width axis); default up")
    p.add_argument("--beta-range", nargs=2, type=float, default=sweep.MAP_BETA, metavar=("LO", "HI"),
                   help=f"field strengths (default {sweep.MAP_BETA[0]:g} {sweep.MAP_BETA[1]:g})")
    p.add_argument("--width-range", nargs=2, type=float, metavar=("LO", "HI"),
                   help=f"pulse widths (default {sweep.MAP_WIDTH_TM[0]:g} to {sweep.MAP_WIDTH_TM[1]:g} t_m)")
    p.add_argument("--width-in-tm", action="store_true", help="--width-range is in units of t_m")
    p.add_argument("--nbeta", type=int, default=sweep.MAP_POINTS, help=f"default {sweep.MAP_POINTS}")
    p.add_argument("--nwidth", type=int, default=sweep.MAP_POINTS, help=f"default {sweep.MAP_POINTS}")
    _field_option(p, "n", sweep.MAP_N)
    _field_option(p, "dt", sweep.MAP_DT)
    for key in _SWEEP_NUMERICS[2:]:
        _field_option(p, key, getattr(Numerics, key))
    p.add_argument("--t-end", type=float, default=sweep.MAP_T_END, dest="t_end",
                   help=f"end time (default {sweep.MAP_T_END:g})")
    for key in _SWEEP_PHYSICS:
        _field_option(p, key, getattr(Physics, key))
    p.add_argument("--branch", choices=shapes.BRANCHES, default=shapes.BRANCHES[0],
                   help="branch of the stress-free initial shape")
    p.add_argument("--devices", type=int, metavar="D",
                   help=f"CPU devices to shard the members over (default ${runtime.HOST_DEVICES_ENV}, else one "
                        f"per core: {os.cpu_count()})")
    p.add_argument("--chunk-size", type=int, default=None, dest="chunk_size")
    p.add_argument("--batching", choices=sweep.BATCHINGS, default="auto")
    p.add_argument("--no-resume", action="store_true", help="start again even if --out exists")
    p.add_argument("--plot", metavar="FILE.png", help="also draw the maps of the sequence and the final shape")
    p.add_argument("--out", required=True, metavar="FILE.nc")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--config", metavar="SWEEP.toml",
                   help="a [sweep] section setting any of these options (examples/phase-map-bp.toml); "
                        "options given here override it")
    return p


def main(argv=None) -> int:
    """Entry point of ``jaxves`` and ``python -m jaxves``; returns the exit code."""
    runtime.configure()  # float64, one OpenBLAS thread, persistent compilation cache
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2, message already printed)
        return int(e.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    commands = {"presets": cmd_presets, "init": cmd_init, "run": cmd_run, "plot": cmd_plot, "compare": cmd_compare,
                "sweep": cmd_sweep, "fit": cmd_fit}
    try:
        if args.command == "sweep" and args.config is not None:  # its file gives the defaults; options win
            args = build_parser(sweep_config=args.config).parse_args(argv)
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
