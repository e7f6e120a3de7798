"""Validation of jaxves against the seed paper's cases (every preset, to its end time).

    python -m jaxves.validate                      # all presets, n=32 dt=0.05, rerun at n=64 dt=0.025
    python -m jaxves.validate --cases dc-beta2 up-tm --fine-n 0   # a subset, no fine rerun
    python -m jaxves.validate --n 16 --t-end 2 --cases dc-beta2 --out /tmp/v   # quick smoke run

For every preset the run is checked against what the seed reports
(the outcomes the seed paper reports, tests/data/paper.json) and repeated at a finer resolution
(--fine-n, --fine-dt) to tell whether the outcome (transition sequence, final
shape kind) and the final aspect ratio (to --ar-tol) are converged. A case is
PASS when the coarse run agrees with the seed, and FINDING otherwise (with the
fine run as evidence: a disagreement that persists under refinement is a
finding about the model/method, one that disappears is a resolution effect).
Nothing is tuned.

Output (in --out, default benchmarks/results/validation): report.md (the
table, per-case checks, conservation table, beta=4.6 start comparison),
summary.json (every metric), arvst.png (aspect ratio versus time of the six
beta=2 pulses, as the seed's Fig. arvst; arvst_fine.png the same at the fine
resolution), <case>_shapes.png (shape montage at the preset's shape_times),
and for the beta=4.6 pair the aspect ratio, TMP and Maxwell-stress figures of
both starts. Figures come from :mod:`jaxves.plot`.

Like every entry point this module switches float64 on when run as a script;
imported as a library (``run_validation``) it requires float64 to be enabled
by the caller.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import sys
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from . import plot, presets, shapes
from ._checks import require_x64
from .config import SCHEMES, Numerics, Physics
from .driver import simulate
from .runtime import enable_compilation_cache, limit_blas_threads, limit_xla_threads

DEFAULT_OUT = os.path.join("benchmarks", "results", "validation")
START_PAIR = ("dc-beta4.6-stressfree", "dc-beta4.6-spheroid")  # the two starts of DC beta = 4.6
BETA2_PULSES = ("dc-beta2", "up-half-tm", "bp-half-tm", "up-tm", "bp-tm", "up-2tm")
SEED_CONSERVATION_N220 = dict(dA=(0.0041, 0.0006, 0.0019), dV=(0.0089, 0.0098, 0.0101))  # percent


# --------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------
def physics_of(preset):
    """jaxves.Physics with array leaves, so that every preset shares one compiled program per (n, dt)."""
    return Physics(**{k: jnp.asarray(float(v), dtype=jnp.float64) for k, v in preset.physics.items()})


def initial_shape(preset, n):
    """The preset's initial shape (``shapes.initial_shape``: stress-free or spheroid at nu, on its branch)."""
    return shapes.initial_shape(float(preset.physics["nu"]), n, preset.start, preset.branch)


def run_case(preset, n, dt, scheme="sbdf2", t_end=None, save_every=0.05):
    """Simulate a preset; returns (Result, cpu seconds, wall seconds)."""
    t_end = preset.t_end if t_end is None else min(float(t_end), preset.t_end)
    shape = initial_shape(preset, n)
    numerics = Numerics(n=n, dt=dt, scheme=scheme, compile="optimised")  # one program for every case (warm_up)
    c0, w0 = time.process_time(), time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = simulate(shape, physics_of(preset), preset.pulse, t_end, numerics=numerics,
                          save_every=max(save_every, dt), throw=False)
    return result, time.process_time() - c0, time.perf_counter() - w0


def warm_up(n, dt, scheme="sbdf2", save_every=0.05):
    """Compile the (n, dt) program once on a short DC run; returns (cpu, wall) seconds."""
    p = presets.get("dc-beta2")
    spf = max(1, int(round(max(save_every, dt) / dt)))
    _, cpu, wall = run_case(p, n, dt, scheme, t_end=25 * spf * dt, save_every=save_every)
    return cpu, wall


# --------------------------------------------------------------------------
# metrics and checks
# --------------------------------------------------------------------------
def _at(result, time_):
    t = np.asarray(result.t, dtype=float)
    return int(np.argmin(np.abs(t - time_)))


def last_crossing_time(result, below=True):
    """Time of the last crossing of AR = 1 (downwards if below) or nan."""
    t = np.asarray(result.t, dtype=float)
    ar = np.asarray(result.aspect_ratio, dtype=float)
    s = ar < 1.0 if below else ar > 1.0
    idx = np.nonzero(s[1:] & ~s[:-1])[0]
    return float(t[idx[-1] + 1]) if idx.size else float("nan")


def metrics(result, cpu, wall):
    ar = np.asarray(result.aspect_ratio, dtype=float)
    area = np.asarray(result.area, dtype=float)
    vol = np.asarray(result.volume, dtype=float)
    t = np.asarray(result.t, dtype=float)
    i_min = int(np.nanargmin(ar))
    return dict(
        sequence=result.sequence, final_kind=result.final_shape_kind, t_last=float(t[-1]),
        final_ar=float(ar[-1]), final_pole_ratio=float(np.asarray(result.pole_ratio)[-1]),
        min_ar=float(ar[i_min]), t_min_ar=float(t[i_min]), max_ar=float(np.nanmax(ar)),
        max_dA=float(np.nanmax(np.abs(area / area[0] - 1.0))), max_dV=float(np.nanmax(np.abs(vol / vol[0] - 1.0))),
        final_dA=float(area[-1] / area[0] - 1.0), final_dV=float(vol[-1] / vol[0] - 1.0),
        status=int(result.status), message=result.message, cpu=cpu, wall=wall, steps=int(t.size - 1),
        last_oblate_crossing=last_crossing_time(result, below=True),
        **_largest_jump("dA", area, t), **_largest_jump("dV", vol, t),
    )


def _largest_jump(key, values, t):
    """The largest single-step relative change of ``values`` and the time of that step."""
    if values.size < 2:
        return {f"step_{key}": 0.0, f"t_step_{key}": float("nan")}
    jumps = np.abs(np.diff(values)) / abs(values[0])
    i = int(np.nanargmax(jumps))
    return {f"step_{key}": float(jumps[i]), f"t_step_{key}": float(t[i + 1])}


def _ar_at(result, time_):
    return float(np.asarray(result.aspect_ratio)[_at(result, time_)])


def check(name, result, preset):
    """(ok, text) of the seed's statement for this case; ok is None where the seed gives no testable outcome."""
    if result.status != 0:
        return False, f"run stopped: {result.message}"
    seq, kind = result.sequence, result.final_shape_kind
    t_end = float(np.asarray(result.t)[-1])
    if name == "dc-beta0.75":
        ok = "O" not in seq and kind == "prolate"
        return ok, f"never oblate: sequence {seq}, min AR {np.min(result.aspect_ratio):.4f}"
    if name == "dc-beta2":
        return seq == "POP" and kind == "prolate", f"POP ending prolate: sequence {seq}, final {kind}"
    if name in ("up-half-tm", "bp-half-tm", "two-step-early"):
        return kind == "oblate", f"final oblate: final {kind} (sequence {seq})"
    if name == "up-tm":
        i = _at(result, 10.5)
        ar, pr = float(result.aspect_ratio[i]), float(result.pole_ratio[i])
        return kind == "oblate", (f"final oblate: final {kind} (sequence {seq}); at t=10.5 AR {ar:.4f}, "
                                  f"pole-to-pole/diameter {pr:.4f} (pole dimple depth {ar - pr:.3f} diameters)")
    if name == "bp-tm":
        ar11 = _ar_at(result, 11.0) if t_end >= 11.0 else float("nan")
        return kind == "oblate" and ar11 < 1.0, f"oblate at t=11 (AR {ar11:.4f}) and final {kind} (sequence {seq})"
    if name == "up-2tm":
        ar21 = _ar_at(result, 21.0) if t_end >= 21.0 else float("nan")
        return (seq == "POPO" and kind == "oblate" and ar21 > 1.0,
                f"POPO, prolate at t=21 (AR {ar21:.4f}), final oblate: sequence {seq}, final {kind}")
    if name == "two-step-late":
        return kind == "prolate", f"final prolate: final {kind} (sequence {seq})"
    if name == "sigma10-up-tm":
        return seq == "P", f"prolate throughout: sequence {seq}, min AR {np.min(result.aspect_ratio):.4f}"
    if name.startswith("dc-beta4.6"):
        return None, f"run to t={t_end:g}: sequence {seq}, final {kind} (start comparison below)"
    if name == "conservation-beta4.6":
        d = conservation_rows(result, preset)
        ok = all(a <= s for a, s in zip(d["dA"], SEED_CONSERVATION_N220["dA"])) and all(
            v <= s for v, s in zip(d["dV"], SEED_CONSERVATION_N220["dV"]))
        txt = ", ".join(f"t={tt:.4g}: {a:.4f}/{v:.4f}" for tt, a, v in zip(d["t"], d["dA"], d["dV"]))
        return ok, f"|dA|/A / |dV|/V in % ({txt}) vs seed N=220: {SEED_CONSERVATION_N220}"
    return None, ""


def conservation_rows(result, preset):
    t_m = preset.t_m
    times = (t_m / 10, t_m / 2, t_m)
    area = np.asarray(result.area, dtype=float)
    vol = np.asarray(result.volume, dtype=float)
    idx = [_at(result, tt) for tt in times]
    return dict(t=list(times), dA=[100 * abs(area[i] / area[0] - 1) for i in idx],
                dV=[100 * abs(vol[i] / vol[0] - 1) for i in idx])


def converged(coarse: dict, fine: dict, tol: float):
    same_outcome = coarse["sequence"] == fine["sequence"] and coarse["final_kind"] == fine["final_kind"]
    dar = abs(coarse["final_ar"] - fine["final_ar"])
    return same_outcome, dar, same_outcome and dar < tol


def compare_ar(res_a, res_b):
    """max over common times |AR_a - AR_b| (b interpolated onto a's times)."""
    ta, tb = np.asarray(res_a.t, float), np.asarray(res_b.t, float)
    hi = min(ta[-1], tb[-1])
    m = ta <= hi + 1e-12
    return float(np.max(np.abs(np.asarray(res_a.aspect_ratio)[m] - np.interp(ta[m], tb, np.asarray(res_b.aspect_ratio)))))


# --------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------
LABELS = {"dc-beta2": "DC", "up-half-tm": "UP($t_m/2$)", "bp-half-tm": "BP($t_m/2$, $t_m/2$)",
          "up-tm": "UP($t_m$)", "bp-tm": "BP($t_m$, $t_m$)", "up-2tm": "UP($2t_m$)"}


def _save(fig, path):
    fig.savefig(path, dpi=150, bbox_inches="tight")
    return os.path.basename(path)


def figures(out, results, presets_, fine_results=None, resolution=""):
    files = {}
    for tag, res_set in (("", results), ("_fine", fine_results or {})):
        beta2 = {f"{LABELS[k]} ({res_set[k].sequence})": res_set[k] for k in BETA2_PULSES if k in res_set}
        if beta2:
            pulses_ = {f"{LABELS[k]} ({res_set[k].sequence})": presets_[k].pulse for k in BETA2_PULSES if k in res_set}
            res_txt = resolution if not tag else "fine resolution"
            fig = plot.aspect_ratio_vs_time(beta2, pulses=pulses_,
                                            title=rf"$\beta=2$, $\sigma_r=0.1$: aspect ratio vs time ({res_txt})")
            files[f"arvst{tag}"] = _save(fig, os.path.join(out, f"arvst{tag}.png"))
    for name, res in results.items():
        p = presets_[name]
        fig = plot.shape_montage(res, times=p.shape_times, pulse=p.pulse,
                                 title=f"{name}: {p.pulse.describe()}, sequence {res.sequence} ({resolution})")
        files[f"{name}_shapes"] = _save(fig, os.path.join(out, f"{name}_shapes.png"))
        fine = (fine_results or {}).get(name)
        if res.status != 0 and fine is not None:  # the coarse run stopped: show the fine one too
            fig = plot.shape_montage(fine, times=p.shape_times, pulse=p.pulse,
                                     title=f"{name}: {p.pulse.describe()}, sequence {fine.sequence} (fine resolution)")
            files[f"{name}_shapes_fine"] = _save(fig, os.path.join(out, f"{name}_shapes_fine.png"))
    pair = [k for k in START_PAIR if k in results]
    if len(pair) == 2:
        fig = plot.aspect_ratio_vs_time({f"{k.split('-')[-1]} start ({results[k].sequence})": results[k] for k in pair},
                                        pole_ratio=True,
                                        title=r"DC $\beta=4.6$, $\chi=0.02$: stress-free vs spheroid start")
        files["beta4.6_aspect_ratio"] = _save(fig, os.path.join(out, "beta4.6_aspect_ratio.png"))
        for k in pair:
            p = presets_[k]
            times = [t for t in p.shape_times if t <= 10.0]
            fig = plot.tmp_along_arclength(results[k], times, pulse=p.pulse, title=f"{k}: transmembrane potential")
            files[f"{k}_tmp"] = _save(fig, os.path.join(out, f"{k}_tmp.png"))
            fig = plot.stresses_along_arclength(results[k], times, pulse=p.pulse, title=f"{k}: Maxwell stresses")
            files[f"{k}_stresses"] = _save(fig, os.path.join(out, f"{k}_stresses.png"))
    return files


# --------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------
def _f(x, fmt="{:.4f}"):
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def _machine():
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return (f"{platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
            f"load average at start {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


def _table_row(r):
    """The line of one case in the report's table."""
    c, f = r["coarse"], r.get("fine")
    if f is None:
        conv = "n/a"
    elif r["converged"] is None:
        conv = "n/a (a run stopped)"
    else:
        conv = "yes" if r["converged"] else f"no ({'outcome' if not r['same_outcome'] else 'dAR'} {r['dar']:.3g})"
    verdict = "-" if r["ok"] is None else ("PASS" if r["ok"] else "FINDING")
    return (f"| {r['name']} | {r['expect']} | {c['sequence']} | {c['final_kind']} | {c['final_ar']:.4f} | "
            f"{c['min_ar']:.4f} | {c['max_dA']:.2e} | {c['max_dV']:.2e} | {c['cpu']:.1f} | {c['wall']:.1f} | "
            f"{f['sequence'] if f else 'n/a'} | {_f(f['final_ar']) if f else 'n/a'} | {conv} | {verdict} |")


def write_report(out, rows, settings, files, extra_sections):
    lines = [
        "# jaxves validation against the seed paper",
        "",
        f"Generated {settings['date']} by `{settings['command']}`.",
        f"Machine: {settings['machine']}; threads: {settings['blas']}.",
        "",
        f"Coarse runs: n = {settings['n']}, dt = {settings['dt']}, {settings['scheme']}; "
        + (f"fine reruns: n = {settings['fine_n']}, dt = {settings['fine_dt']}. "
           if settings.get("fine_n") else "no fine reruns. ")
        + "Compile (first call of each program, a short warm-up run; CPU/wall s): "
        + ", ".join(f"{k}: {v[0]:.1f}/{v[1]:.1f}" for k, v in settings["compile"].items()) + ".",
        "All presets share one compiled program per resolution (Physics with array leaves), so the CPU/wall "
        "times below are run times without compile. Wall time is inflated by other jobs on the machine; CPU "
        "time (time.process_time, all threads of this process) is the better cost measure.",
        "",
        "Columns: sequence = prolate/oblate phases from AR = (z_max - z_min)/(2 r_max) crossing 1 "
        "(hysteresis 1e-3); final AR at the preset's t_end; max |dA/A|, |dV/V| over the whole run; "
        "'fine' columns at the fine resolution; 'conv.' = same sequence and final kind and "
        f"|final AR - fine final AR| < {settings['ar_tol']:g}; verdict PASS = the coarse run agrees with the seed, "
        "FINDING = it does not (see Findings), '-' = no testable outcome in the seed.",
        "",
        "| case | expected (seed) | sequence | final shape | final AR | min AR | max \\|dA/A\\| | max \\|dV/V\\| "
        "| CPU s | wall s | fine sequence | fine final AR | conv. | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_table_row(r) for r in rows]
    lines += ["", "## Per-case checks", ""]
    for r in rows:
        lines.append(f"- **{r['name']}** ({r['description']}): coarse: {r['check']}"
                     + (f"; fine: {r['fine_check']}" if r.get("fine_check") else "")
                     + "".join(f"; n={rr['n']}, dt={rr['dt']}: {rr['check']}" for rr in r.get("refine", {}).values()))
    for title, body in extra_sections:
        lines += ["", f"## {title}", "", *body]
    lines += ["", "## Figures", ""]
    for key, fname in files.items():
        lines.append(f"- `{fname}`" + (f": {key}" if key != fname.removesuffix('.png') else ""))
        if key in ("arvst", "arvst_fine", "beta4.6_aspect_ratio"):
            lines.append(f"\n  ![{key}]({fname})\n")
    with open(os.path.join(out, "report.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")


# --------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------
def _refine_plan(n, dt, fine_n, fine_dt):
    """Extra resolutions for the cases that disagree with the seed or do not converge:
    the coarse n at the fine dt (separates n from dt) and the fine n at half the fine dt."""
    return [("refine-dt", n, fine_dt), ("refine-both", fine_n, fine_dt / 2)]


def run_validation(cases=None, n=32, dt=0.05, scheme="sbdf2", fine_n=64, fine_dt=0.025, out=DEFAULT_OUT,
                   t_end=None, ar_tol=1e-2, make_figures=True, log=print, command=None, blas=None, refine=True):
    """Run the presets in ``cases`` (default all), write report.md/summary.json/figures to ``out``.

    t_end caps every preset's end time (for quick runs). fine_n = 0 (or None) skips the reruns.
    refine: rerun the cases that disagree with the seed, stop, or do not converge at two more
    resolutions (:func:`_refine_plan`) as evidence. Returns the list of per-case rows (dicts).
    """
    require_x64()
    cases = list(cases or presets.names())
    os.makedirs(out, exist_ok=True)
    settings = _settings(command, blas, n=n, dt=dt, scheme=scheme, fine_n=fine_n or None,
                         fine_dt=fine_dt if fine_n else None, ar_tol=ar_tol, t_end_cap=t_end)
    runs = _Runs({c: presets.get(c) for c in cases}, scheme, t_end, settings, log)
    resolutions = [("coarse", n, dt)] + ([("fine", fine_n, fine_dt)] if fine_n else [])
    for level, nn, dd in resolutions:
        runs.run_level(level, nn, dd, cases)
    rows = [_case_row(c, runs, ar_tol) for c in cases]
    pair_rows = _judge_start_pair(rows, runs)
    refine_levels = _refine(rows, runs, resolutions, _refine_plan(n, dt, fine_n, fine_dt)) if refine and fine_n else []
    sections = _report_sections(rows, runs, resolutions, refine_levels, pair_rows, ar_tol)
    files = {}
    if make_figures:
        files = figures(out, runs.results["coarse"], runs.presets, runs.results["fine"] or None,
                        resolution=f"n={n}, dt={dt}")
    write_report(out, rows, settings, files, sections)
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump(dict(settings=settings, rows=rows), fh, indent=1, default=float)
    log(f"wrote {os.path.join(out, 'report.md')}")
    return rows


def _settings(command, blas, **options):
    """The report's settings: date, machine, command, the ``options`` (in their order), BLAS threads."""
    return dict(date=datetime.datetime.now().isoformat(timespec="seconds"), machine=_machine(),
                command=command or "jaxves.validate.run_validation", **options,
                blas=blas or f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")


@dataclasses.dataclass
class _Runs:
    """The runs of the cases: Results and metrics by level ('coarse', 'fine', 'refine-...'), then case."""

    presets: dict  # case name -> Preset
    scheme: str
    t_end: float | None  # cap of every preset's end time
    settings: dict  # the report's settings (compile times are added per resolution)
    log: object
    results: dict = dataclasses.field(default_factory=lambda: {"coarse": {}, "fine": {}})
    metric: dict = dataclasses.field(default_factory=lambda: {"coarse": {}, "fine": {}})

    def run_level(self, level, n, dt, cases):
        """Run ``cases`` at (n, dt) as ``level`` after one warm-up (compile) run; logs a line per case."""
        for c in cases:  # initial shapes first (their solver has its own compile)
            initial_shape(self.presets[c], n)
        cpu, wall = warm_up(n, dt, self.scheme)
        self.settings.setdefault("compile", {}).setdefault(f"n={n} dt={dt}", (cpu, wall))
        self.log(f"[{level}] n={n} dt={dt}: compile/warm-up {cpu:.1f} s CPU, {wall:.1f} s wall")
        self.results.setdefault(level, {})
        self.metric.setdefault(level, {})
        for c in cases:
            res, cpu, wall = run_case(self.presets[c], n, dt, self.scheme, t_end=self.t_end)
            self.results[level][c] = res
            m = self.metric[level][c] = metrics(res, cpu, wall)
            self.log(f"[{level}] {c:<22} {m['sequence']:<6} {m['final_kind']:<8} AR {m['final_ar']:.4f} "
                     f"min {m['min_ar']:.4f} dA {m['max_dA']:.1e} dV {m['max_dV']:.1e} cpu {cpu:.1f} s "
                     f"wall {wall:.1f} s" + ("" if res.status == 0 else f"  [{res.message}]"))


def _case_row(name, runs, ar_tol):
    """One case's row: the seed check of the coarse run and, with a fine run, its check and the convergence."""
    p = runs.presets[name]
    coarse = runs.metric["coarse"][name]
    ok, text = check(name, runs.results["coarse"][name], p)
    row = dict(name=name, description=p.description, expect=p.expect, ok=ok, check=text, coarse=coarse)
    if name in runs.results["fine"]:
        fine = runs.metric["fine"][name]
        fok, ftext = check(name, runs.results["fine"][name], p)
        same, dar, conv = converged(coarse, fine, ar_tol)
        stopped = coarse["status"] or fine["status"]
        row.update(fine=fine, fine_ok=fok, fine_check=ftext, same_outcome=same, dar=dar,
                   converged=None if stopped else conv,
                   max_ar_diff=compare_ar(runs.results["coarse"][name], runs.results["fine"][name]))
    return row


def _judge_start_pair(rows, runs):
    """The beta = 4.6 start differences by level; 'visibly different' (> 0.02 in AR) decides the pair's verdict."""
    if not all(k in runs.presets for k in START_PAIR):
        return {}
    pair_rows = {level: start_difference(res[START_PAIR[0]], res[START_PAIR[1]], runs.presets[START_PAIR[0]])
                 for level, res in runs.results.items() if all(k in res for k in START_PAIR)}
    d = pair_rows["coarse"]
    for r in rows:
        if r["name"] in START_PAIR:
            r["ok"] = bool(d["max_diff"] > 0.02)
            r["check"] += f"; max |AR_sf - AR_sph| = {d['max_diff']:.3f} at t = {d['t_max']:.2f} (visible if > 0.02)"
    return pair_rows


def _needs_refinement(row):
    """Whether a case disagrees with the seed, does not converge, or stopped at either resolution."""
    return (row["ok"] is False or row.get("converged") is False or row["coarse"]["status"]
            or row.get("fine", {}).get("status"))


def _refine(rows, runs, resolutions, plan):
    """Rerun the cases that need it at the resolutions of ``plan`` not run yet; their checks go to row['refine'].

    Returns the levels run, as (level, n, dt)."""
    todo = [r["name"] for r in rows if _needs_refinement(r)]
    if not todo:
        return []
    levels = []
    for level, nn, dd in plan:
        if any(nn == n0 and dd == d0 for _, n0, d0 in resolutions + levels):
            continue
        runs.run_level(level, nn, dd, todo)
        levels.append((level, nn, dd))
    for r in rows:
        if r["name"] in todo:
            r["refine"] = {}
            for level, nn, dd in levels:
                rok, rtext = check(r["name"], runs.results[level][r["name"]], runs.presets[r["name"]])
                r["refine"][level] = dict(n=nn, dt=dd, ok=rok, check=rtext, **runs.metric[level][r["name"]])
    return levels


# --------------------------------------------------------------------------
# report sections (title, lines) after the table and the per-case checks
# --------------------------------------------------------------------------
def _report_sections(rows, runs, resolutions, refine_levels, pair_rows, ar_tol):
    """The report's extra sections, each where its cases were run."""
    all_levels = resolutions + refine_levels
    sections = [("Findings", _findings(rows, resolutions, ar_tol))]
    if "two-step-late" in runs.presets:
        sections.append(("Two-step late switch versus UP(2 t_m)", _two_step_lines(runs.results, all_levels)))
    if "conservation-beta4.6" in runs.presets:
        sections.append(("Conservation table (seed Table I)", _conservation_lines(runs, all_levels)))
    if pair_rows:
        sections.append(("DC beta = 4.6: stress-free versus spheroid start", _start_pair_lines(pair_rows, resolutions)))
    beta2 = [c for c in BETA2_PULSES if c in runs.presets]
    if beta2:
        sections.append(("Settling times of the beta = 2 pulses", _settling_lines(runs.results, beta2, resolutions)))
    if "max_ar_diff" in (rows[0] if rows else {}):
        _, fine_n, fine_dt = resolutions[1]
        sections.append((f"Max |AR(t) - AR(t) at n={fine_n}, dt={fine_dt}| over the run", [
            "| case | max over t |", "|---|---|",
            *[f"| {r['name']} | {r['max_ar_diff']:.3g} |" for r in rows if "max_ar_diff" in r]]))
    sections.append(("Largest one-step area and volume jumps", _jump_lines(rows, runs.metric, resolutions)))
    return sections


def _findings(rows, resolutions, ar_tol):
    """One line per case that disagrees with the seed, stops, or does not converge (with the evidence)."""
    body = []
    for r in rows:
        evidence = "; ".join(_evidence(r, resolutions))
        if r["ok"] is False or r["coarse"]["status"]:
            body.append(f"- **{r['name']}** (seed: {r['expect']}): {_disagreement(r)}. Evidence: {evidence}.")
        elif r.get("converged") is False:
            body.append(f"- **{r['name']}** agrees with the seed but the final AR is not converged to "
                        f"{ar_tol:g}: {evidence} (max |AR diff| over time {r['max_ar_diff']:.3g}).")
    return body or ["None: every testable seed outcome is reproduced, and converged."]


def _evidence(row, resolutions):
    """A case's checks at every resolution run, and its largest one-step jumps where they exceed 1e-4."""
    checks = {"coarse": row["check"], "fine": row.get("fine_check")}
    ev = [f"n={nn}, dt={dd}: {checks[level]}" for level, nn, dd in resolutions]
    for rr in row.get("refine", {}).values():
        ev.append(f"n={rr['n']}, dt={rr['dt']}: {rr['check']} (max dA/A {rr['max_dA']:.1e}, "
                  f"max dV/V {rr['max_dV']:.1e}, final AR {rr['final_ar']:.4f})")
    for level, nn, dd in resolutions:
        m_ = row.get(level)
        if m_ and (m_["step_dA"] > 1e-4 or m_["step_dV"] > 1e-4):
            ev.append(f"largest one-step jumps at n={nn}, dt={dd}: |dA/A| {m_['step_dA']:.1e} at t = "
                      f"{m_['t_step_dA']:.4g}, |dV/V| {m_['step_dV']:.1e} at t = {m_['t_step_dV']:.4g}")
    return ev


def _disagreement(row):
    """Verdict of a case whose coarse run disagrees with the seed or stops, from the checks at all resolutions."""
    oks = [row["ok"], row.get("fine_ok")] + [rr["ok"] for rr in row.get("refine", {}).values()]
    if all(o is False for o in oks if o is not None):
        return "disagrees with the seed at every resolution tried"
    if oks[-1] is True:
        return "agrees with the seed once resolved: the default setting (coarse) is not enough for this case"
    return "depends on the resolution (not converged)"


def _two_step_lines(results, levels):
    lines = ["Seed: the two-step pulse (beta 2 until t = 17, beta 0.7 until t = 21, then off) ends prolate, "
             "while UP(2 t_m) = UP(21) at beta = 2 ends oblate (POPO). Both runs here, at every resolution:", "",
             "| run | AR(17) | AR(21) | TMP pole (21) | last crossing to oblate | sequence | final AR |",
             "|---|---|---|---|---|---|---|"]
    for level, nn, dd in levels:
        for c in ("two-step-late", "up-2tm"):
            if c in results.get(level, {}):
                res = results[level][c]
                lines.append(f"| {c}, n={nn}, dt={dd} | {_ar_at(res, 17):.4f} | {_ar_at(res, 21):.4f} | "
                             f"{float(np.asarray(res.tmp_pole)[_at(res, 21)]):.4f} | "
                             f"{_f(last_crossing_time(res), '{:.2f}')} | {res.sequence} | "
                             f"{float(res.aspect_ratio[-1]):.4f} |")
    return lines


def _conservation_lines(runs, levels):
    lines = ["Percent |A - A0|/A0 and |V - V0|/V0 at t = t_m/10, t_m/2, t_m (beta = 4.6, chi = 0.02, DC, "
             "stress-free start).", "",
             "| run | dA % (t_m/10, t_m/2, t_m) | dV % (t_m/10, t_m/2, t_m) | steps |", "|---|---|---|---|",
             f"| seed N=220, dt=1e-5 | {', '.join(map(str, SEED_CONSERVATION_N220['dA']))} | "
             f"{', '.join(map(str, SEED_CONSERVATION_N220['dV']))} | 1050000 |"]
    for level, nn, dd in levels:
        if "conservation-beta4.6" in runs.results.get(level, {}):
            res = runs.results[level]["conservation-beta4.6"]
            d = conservation_rows(res, runs.presets["conservation-beta4.6"])
            lines.append(f"| jaxves n={nn}, dt={dd} | {', '.join(f'{x:.2g}' for x in d['dA'])} | "
                         f"{', '.join(f'{x:.2g}' for x in d['dV'])} | {len(res.t) - 1} |")
    return lines


def _start_pair_lines(pair_rows, resolutions):
    lines = ["Seed: the spheroid start and the stress-free start give visibly different shapes, TMP and "
             "stresses. Differences (stress-free vs spheroid) on common times:", "",
             "| resolution | max over t of \\|AR_sf - AR_sph\\| (at t) | AR at shape times sf / sph | "
             "max \\|TMP_pole diff\\| |", "|---|---|---|---|"]
    for level, nn, dd in resolutions:
        if level in pair_rows:
            d = pair_rows[level]
            lines.append(f"| n={nn}, dt={dd} | {d['max_diff']:.3f} (t={d['t_max']:.2f}) | {d['at']} | {d['tmp']:.3f} |")
    return lines


def _per_resolution_header(resolutions, columns):
    """Header of a table with a case column and two columns per resolution (``columns``: uses {nn}, {dd})."""
    return ["| case | " + " | ".join(columns.format(nn=nn, dd=dd) for _, nn, dd in resolutions) + " |",
            "|---|" + "---|---|" * len(resolutions)]


def _settling_lines(results, beta2, resolutions):
    lines = ["The seed says BP(t_m/2, t_m/2) reaches its final oblate shape sooner than UP(t_m), and that "
             "bipolar pulses hasten the approach to the metastable oblate shape. Two measures: the time of the "
             "last crossing to oblate (from then on AR < 1), and the settling time = last time with "
             "|AR(t) - AR(t_end)| > 0.01.", "",
             *_per_resolution_header(resolutions, "n={nn}, dt={dd}: last crossing to oblate | settling time")]
    for c in beta2:
        cells = []
        for level, _, _ in resolutions:
            res = results[level][c]
            flag = "" if res.status == 0 else " (stopped)"
            cells.append(f"{_f(last_crossing_time(res), '{:.2f}')}{flag} | {settling_time(res):.2f}{flag}")
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return lines


def _jump_lines(rows, metric, resolutions):
    lines = ["Largest single-step relative change of area and volume (and the time of that step); pulse switches "
             "(field off, reversal) are where the drift concentrates.", "",
             *_per_resolution_header(resolutions, "n={nn}, dt={dd}: dA/A (t) | dV/V (t)")]
    for r in rows:
        cells = []
        for level, _, _ in resolutions:
            m_ = metric[level][r["name"]]
            cells.append(f"{m_['step_dA']:.1e} ({m_['t_step_dA']:.4g}) | {m_['step_dV']:.1e} ({m_['t_step_dV']:.4g})")
        lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    return lines


def settling_time(result, tol=0.01):
    t = np.asarray(result.t, float)
    ar = np.asarray(result.aspect_ratio, float)
    far = np.nonzero(np.abs(ar - ar[-1]) > tol)[0]
    return float(t[far[-1] + 1]) if far.size and far[-1] + 1 < t.size else (float(t[0]) if not far.size else float("nan"))


def start_difference(a, b, preset):
    """max |AR_a - AR_b| over common times, AR at the shape times, max |TMP_pole difference|."""
    ta = np.asarray(a.t, float)
    tb = np.asarray(b.t, float)
    diff = np.abs(np.asarray(a.aspect_ratio, float) - np.interp(ta, tb, np.asarray(b.aspect_ratio, float)))
    i = int(np.argmax(diff))
    tmp = float(np.max(np.abs(np.asarray(a.tmp_pole, float) - np.interp(ta, tb, np.asarray(b.tmp_pole, float)))))
    at = "; ".join(f"t={t:g}: {_ar_at(a, t):.3f}/{_ar_at(b, t):.3f}" for t in preset.shape_times if t <= ta[-1])
    return dict(max_diff=float(diff[i]), t_max=float(ta[i]), at=at, tmp=tmp)


def main(argv=None):
    blas = limit_blas_threads() + "; " + limit_xla_threads()
    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    ap = argparse.ArgumentParser(prog="python -m jaxves.validate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--dt", type=float, default=0.05)
    ap.add_argument("--scheme", default="sbdf2", choices=SCHEMES)
    ap.add_argument("--fine-n", type=int, default=64, help="0 skips the fine reruns")
    ap.add_argument("--fine-dt", type=float, default=0.025)
    ap.add_argument("--out", default=DEFAULT_OUT)
    ap.add_argument("--cases", nargs="*", default=None, help=f"preset names (default all: {' '.join(presets.names())})")
    ap.add_argument("--t-end", type=float, default=None, help="cap every preset's end time (quick runs)")
    ap.add_argument("--ar-tol", type=float, default=1e-2)
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--no-refine", action="store_true", help="no extra reruns of the findings")
    args = ap.parse_args(argv)
    for c in args.cases or ():
        presets.get(c)  # readable error for unknown names
    rows = run_validation(args.cases, args.n, args.dt, args.scheme, args.fine_n, args.fine_dt, args.out,
                          args.t_end, args.ar_tol, not args.no_figures, blas=blas, refine=not args.no_refine,
                          log=lambda s: print(s, flush=True),
                          command="python -m jaxves.validate " + " ".join(sys.argv[1:] if argv is None else argv))
    return 0 if all(r["ok"] is not False for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
