"""The seed paper's cases as named presets.

Every case of ``tests/data/paper.json`` (the seed's figures) is available under
its short name, plus the conservation-table case.  The numbers are copied
here so that the package works without the shared reference folder; a test
checks them against paper.json.

Common parameters (seed, Sec. III): nu = 0.9, lam = 1, eps_r = 1, chi = 0.01,
sigma_r = 0.1 (t_m = 1/2 + 1/sigma_r = 10.5), prolate stress-free start,
unless a preset says otherwise.

t_end choices
-------------
* paper.json's t_end where it gives one (44 for the DC and UP/BP cases);
* otherwise max(shape_times) when the seed's last shape is a finite time
  (sigma10-up-tm: 18; dc-beta4.6-*: 44);
* two-step-late: the seed's caption lists shapes at t = 32 and at t = infinity
  (the final metastable shape), so max(shape_times) = 32 would stop before the
  final state; we use 44, as for every other case, which leaves 23 time units
  of relaxation after the field ends at t = 21 (as up-2tm, also off at 21);
* two-step-early: caption ends at 12 and infinity; 44 for the same reason.
* conservation-beta4.6: t_m = 10.5 (the table's last time).

Presets are built on demand by :func:`get` (each call returns a fresh object,
so mutating ``preset.physics`` never leaks); building one needs float64
enabled, as every jaxves entry point does.
"""
from __future__ import annotations

import dataclasses
import difflib
from typing import Callable

from . import pulses
from .pulses import Pulse
from .shapes import BRANCHES, STARTS

__all__ = ["Preset", "UnknownPresetError", "get", "names", "table", "all_presets"]


class UnknownPresetError(KeyError):
    """Raised by :func:`get` for a name that is not a preset (a KeyError with a readable message)."""

    def __str__(self):  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


@dataclasses.dataclass(frozen=True)
class Preset:
    """One simulation case.

    physics: kwargs for jaxves.Physics: dict(nu, chi, beta, sigma_r, lam, eps_r).
    pulse: the applied field's amplitude schedule (jaxves.pulses.Pulse).
    t_end: dimensionless end time of the run.
    shape_times: times at which the seed shows shapes (for plots/checks).
    branch: stress-free branch of the initial shape ('prolate' or 'oblate').
    start: 'stress-free' (minimum-bending-energy shape at nu) or 'spheroid'
        (a spheroid of the same reduced volume).
    expect: what the seed reports for this case.
    """

    name: str
    description: str
    physics: dict
    pulse: Pulse
    t_end: float
    shape_times: tuple
    branch: str = "prolate"
    start: str = "stress-free"
    expect: str = ""

    def __post_init__(self):
        if self.branch not in BRANCHES:
            raise ValueError(f"Preset {self.name}: branch must be one of {BRANCHES}, got {self.branch!r}")
        if self.start not in STARTS:
            raise ValueError(f"Preset {self.name}: start must be one of {STARTS}, got {self.start!r}")
        missing = {"nu", "chi", "beta", "sigma_r", "lam", "eps_r"} - set(self.physics)
        if missing:
            raise ValueError(f"Preset {self.name}: physics lacks {sorted(missing)}")
        object.__setattr__(self, "shape_times", tuple(float(t) for t in self.shape_times))
        object.__setattr__(self, "t_end", float(self.t_end))
        if not self.t_end > 0:
            raise ValueError(f"Preset {self.name}: t_end must be > 0, got {self.t_end}")

    @property
    def t_m(self) -> float:
        """Membrane charging time 1/2 + 1/sigma_r."""
        return 0.5 + 1.0 / self.physics["sigma_r"]

    def make_physics(self):
        """jaxves.Physics(**self.physics) (imported lazily)."""
        from .config import Physics

        return Physics(**self.physics)

    def replace(self, **changes) -> "Preset":
        """Copy with fields changed; physics=dict(...) entries are merged into the
        preset's physics (e.g. ``p.replace(physics={'beta': 3.0})``)."""
        if "physics" in changes:
            changes["physics"] = {**self.physics, **changes["physics"]}
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-friendly summary (pulse as describe() plus its switch times and levels)."""
        return dict(
            name=self.name,
            description=self.description,
            physics=dict(self.physics),
            pulse=self.pulse.describe(),
            switch_times=[float(x) for x in self.pulse.switch_times],
            levels=[float(x) for x in self.pulse.levels],
            rise_time=self.pulse.rise_time,
            t_end=self.t_end,
            shape_times=list(self.shape_times),
            branch=self.branch,
            start=self.start,
            expect=self.expect,
        )

    def summary(self) -> str:
        """One line: name, pulse, parameters, t_end, start, expectation."""
        p = self.physics
        return (
            f"{self.name:<22} {self.pulse.describe():<26} beta={p['beta']:<4g} "
            f"sigma_r={p['sigma_r']:<4g} chi={p['chi']:<5g} nu={p['nu']:<4g} "
            f"t_end={self.t_end:<5g} start={self.start:<11} | {self.expect}"
        )


def _physics(beta, sigma_r=0.1, chi=0.01, nu=0.9, lam=1.0, eps_r=1.0) -> dict:
    return dict(nu=nu, chi=chi, beta=beta, sigma_r=sigma_r, lam=lam, eps_r=eps_r)


def _tm(sigma_r):
    return 0.5 + 1.0 / sigma_r


# name -> zero-argument factory; order = paper.json order, then extras.
_FACTORIES: dict[str, Callable[[], Preset]] = {}


def _register(name, description, physics, pulse_fn, t_end, shape_times, expect,
              branch="prolate", start="stress-free"):
    def make():
        return Preset(name=name, description=description, physics=dict(physics),
                      pulse=pulse_fn(), t_end=t_end, shape_times=tuple(shape_times),
                      branch=branch, start=start, expect=expect)

    _FACTORIES[name] = make


_T_M = _tm(0.1)  # 10.5

_register("dc-beta0.75", "DC field, beta = 0.75 < beta_c = 1.01 (seed Fig. shapesCa0p75)",
          _physics(0.75), pulses.dc, 44.0, (0, 3, 7, 12, 44),
          "aspect ratio dips then recovers; never oblate; final prolate")
_register("dc-beta2", "DC field, beta = 2 > beta_c (seed Fig. shapesCa2p0)",
          _physics(2.0), pulses.dc, 44.0, (0, 2.5, 4.2, 10.5, 13, 44),
          "POP; final prolate")
_register("up-half-tm", "unipolar pulse UP(t_m/2) = UP(5.25), beta = 2 (seed Fig. bp, row 2)",
          _physics(2.0), lambda: pulses.unipolar(_T_M / 2), 44.0, (4.2, 5.25, 6.0, 44),
          "final oblate")
_register("bp-half-tm", "bipolar pulse BP(t_m/2, t_m/2) = BP(5.25, 5.25), beta = 2 (seed Fig. bp, row 3)",
          _physics(2.0), lambda: pulses.bipolar(_T_M / 2, _T_M / 2), 44.0, (4.2, 5.25, 10.5, 44),
          "final oblate, reached sooner than UP(t_m)")
_register("up-tm", "unipolar pulse UP(t_m) = UP(10.5), beta = 2 (seed Fig. bp, row 4)",
          _physics(2.0), lambda: pulses.unipolar(_T_M), 44.0, (4.2, 10.5, 11.0, 44),
          "equatorial torus-like shape at t=10.5; final oblate")
_register("bp-tm", "bipolar pulse BP(t_m, t_m) = BP(10.5, 10.5), beta = 2",
          _physics(2.0), lambda: pulses.bipolar(_T_M, _T_M), 44.0,
          (0, 4.5, 10.5, 11.0, 21.0, 22.0, 44),
          "oblate at t=11, oblate-cylinder at t=21; final oblate")
_register("up-2tm", "unipolar pulse UP(2 t_m) = UP(21), beta = 2",
          _physics(2.0), lambda: pulses.unipolar(2 * _T_M), 44.0,
          (0, 4.5, 10.5, 15.0, 21.0, 25.0, 44),
          "POPO: prolate at pulse end t=21, final oblate")
_register("two-step-late",
          "two-step pulse: beta 2 until t=17, beta 0.7 until t=21, then off (seed Fig. fieldshift, top)",
          _physics(2.0), lambda: pulses.two_step(17.0, 4.0, 0.7 / 2.0), 44.0,
          (0, 2.5, 4.2, 10.5, 17, 21, 32),
          "final prolate")
_register("two-step-early",
          "two-step pulse: beta 2 until t=3, beta 0.7 until t=10.5, then off (seed Fig. fieldshift, bottom)",
          _physics(2.0), lambda: pulses.two_step(3.0, _T_M - 3.0, 0.7 / 2.0), 44.0,
          (0, 1.5, 3.0, 4.2, 7, 10.5, 12),
          "final oblate")
_register("sigma10-up-tm", "UP(t_m) with sigma_r = 10 (t_m = 0.6), beta = 2 (seed Fig. sigma_r = 10)",
          _physics(2.0, sigma_r=10.0), lambda: pulses.unipolar(_tm(10.0)), 18.0,
          (0, 0.6, 0.65, 1.0, 18.0),
          "prolate throughout; final prolate")
_register("dc-beta4.6-stressfree",
          "DC field, beta = 4.6, chi = 0.02, stress-free start (seed Fig. shapesCa4p6, bottom row)",
          _physics(4.6, chi=0.02), pulses.dc, 44.0, (0, 1.2, 2.2, 3.0, 10.0, 44.0),
          "differs visibly from the spheroid start (shapes, TMP, stresses)", start="stress-free")
_register("dc-beta4.6-spheroid",
          "DC field, beta = 4.6, chi = 0.02, start from a prolate spheroid with nu = 0.9 "
          "(seed Fig. shapesCa4p6, top row)",
          _physics(4.6, chi=0.02), pulses.dc, 44.0, (0, 1.2, 2.2, 3.0, 10.0, 44.0),
          "differs visibly from the stress-free start (shapes, TMP, stresses)", start="spheroid")
_register("conservation-beta4.6",
          "conservation table case: DC, beta = 4.6, chi = 0.02, stress-free start, to t = t_m",
          _physics(4.6, chi=0.02), pulses.dc, _T_M, (0, _T_M / 10, _T_M / 2, _T_M),
          "area/volume drift at t_m/10, t_m/2, t_m below the seed's N=220, dt=1e-5 values: "
          "|dA|/A = 0.0041, 0.0006, 0.0019 %, |dV|/V = 0.0089, 0.0098, 0.0101 %")

# paper.json case name -> preset names (dc-beta4.6-start has two starts)
PAPER_CASES = {name: (name,) for name in _FACTORIES if not name.startswith(("dc-beta4.6", "conservation"))}
PAPER_CASES["dc-beta4.6-start"] = ("dc-beta4.6-stressfree", "dc-beta4.6-spheroid")


def names() -> tuple:
    """All preset names, in the seed's order."""
    return tuple(_FACTORIES)


def get(name: str) -> Preset:
    """A fresh Preset by name; UnknownPresetError (a KeyError) lists the valid names."""
    if isinstance(name, Preset):
        return name
    try:
        factory = _FACTORIES[name]
    except (KeyError, TypeError):
        hint = ""
        if name == "dc-beta4.6-start":
            hint = " (this paper case has two presets: 'dc-beta4.6-stressfree' and 'dc-beta4.6-spheroid')"
        else:
            close = difflib.get_close_matches(str(name), _FACTORIES, n=3)
            if close:
                hint = f" (did you mean {', '.join(repr(c) for c in close)}?)"
        raise UnknownPresetError(
            f"unknown preset {name!r}{hint}; valid names: {', '.join(_FACTORIES)}"
        ) from None
    return factory()


def all_presets() -> dict:
    """{name: Preset} for every preset."""
    return {n: get(n) for n in _FACTORIES}


def table() -> str:
    """Printable summary, one line per preset."""
    return "\n".join(get(n).summary() for n in _FACTORIES)
