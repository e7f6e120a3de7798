"""Does a run that completes flag where it passed a singular event under-resolved? The largest curvature x
node spacing over the steps (``State.peak_resolution``; ``integrate.sharpened`` above
``integrate.SHARPENED_LIMIT``) at the phase-map resolution (n = 24, dt = 0.05, to t = 44), for

1. the 12 BP(w, w) members of the n = 32 map whose stop converges at n = 48 and 64 (the pole collapse,
   sweeps/results/phase_summary_n32.md), which the n = 24 map completes;
2. BP members that complete in the n = 32 map (a seeded sample of the others), with the n = 32 map's final
   aspect ratio and sequence beside the n = 24 run's;
3. UP(w) members of the n = 24 map (a seeded sample: the UP map completes and agrees with its n = 32 checks).

A criterion that tells them apart flags every member of 1, the members of 2 whose n = 24 result differs from
n = 32, and none of the others. 4. The seed presets (jaxves.presets) at the default Numerics (n = 32,
dt = 0.01) and at n = 48, dt = 0.005: converged cases, which no criterion may flag.

    python benchmarks/sharpening.py      # -> benchmarks/results/sharpening.{md,json}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import integrate, sweep  # noqa: E402
from jaxves.io import load_sweep  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SAMPLE = {"bp": 48, "up": 24}  # members per comparison group
SEED = 17
DIFFER = 0.02  # relative difference of the final aspect ratio from the n = 32 map's counted as a different result


def collapse_points():
    """(beta, width / t_m) of the converged stops of the refined n = 32 BP map."""
    with open(os.path.join(ROOT, "sweeps", "results", "phase_summary_n32.json")) as f:
        members = json.load(f)["pulses"]["bp"]["refined"]["members"]
    return [(m["beta"], m["width_over_tm"]) for m in members if m["outcome"] == "converged stop"]


def other_points(key, exclude, rng):
    """A seeded sample of the n = 24 map's members of family ``key`` that complete in the n = 32 map too."""
    beta = np.linspace(*sweep.MAP_BETA, sweep.MAP_POINTS)
    width = np.linspace(*sweep.MAP_WIDTH_TM, sweep.MAP_POINTS)
    grid = [(b, w) for b in beta for w in width if w > 0]
    if key == "bp":
        with open(os.path.join(ROOT, "sweeps", "results", "phase_summary_n32.json")) as f:
            stopped = {(m["beta"], m["width_over_tm"]) for m in json.load(f)["pulses"]["bp"]["refined"]["members"]}
        exclude = set(exclude) | stopped
    grid = [p for p in grid if not any(np.isclose(p, q).all() for q in exclude)]
    return [grid[i] for i in rng.choice(len(grid), SAMPLE[key], replace=False)]


def run_group(key, points, physics, numerics, workdir):
    _, make_pulse = sweep.PULSE_FAMILIES[key]
    t_m = float(physics.t_m)
    grid = {"beta": np.asarray([p[0] for p in points]), "width": np.asarray([p[1] * t_m for p in points])}
    t0 = time.time()
    ds = sweep.run_points(physics, make_pulse, grid, sweep.MAP_T_END, numerics,
                          os.path.join(workdir, f"{key}_{len(points)}.nc"))
    rows = [dict(beta=float(b), width_over_tm=float(w), status=int(s), peak=float(p), peak_time=float(tp),
                 sequence=str(q), final_aspect_ratio=float(ar))
            for b, w, s, p, tp, q, ar in zip(grid["beta"], grid["width"] / t_m, ds["status"].values,
                                             ds["peak_resolution"].values, ds["peak_time"].values,
                                             ds["sequence"].values, ds["final_aspect_ratio"].values)]
    if key == "bp":
        finer = load_sweep(os.path.join(ROOT, "sweeps", "results", "phase_bp_n32.nc"))
        for row in rows:
            j = int(np.argmin(np.abs(finer["beta"].values - row["beta"])
                              + np.abs(finer["width"].values / t_m - row["width_over_tm"])))
            row.update(status_n32=int(finer["status"][j]), sequence_n32=str(finer["sequence"][j].values),
                       aspect_ratio_n32=float(finer["final_aspect_ratio"][j]))
    return rows, time.time() - t0


def differs(row) -> bool:
    """The n = 24 run's result is not the n = 32 map's: another sequence, the final aspect ratio off by more than
    DIFFER (the map resolution's own error in long BP runs reaches ~1.5 %), or n = 32 stops there."""
    return (row["status_n32"] != 0 or row["sequence"] != row["sequence_n32"]
            or abs(row["final_aspect_ratio"] / row["aspect_ratio_n32"] - 1) > DIFFER)


def main():
    rng = np.random.default_rng(SEED)
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1, lam=1.0)
    numerics = jaxves.Numerics(n=sweep.MAP_N, dt=sweep.MAP_DT)
    collapse = collapse_points()
    groups = {"BP, converged stop at n = 32-64": ("bp", collapse),
              "BP, completes in the n = 32 map": ("bp", other_points("bp", collapse, rng)),
              "UP": ("up", other_points("up", [], rng))}
    results = {}
    with tempfile.TemporaryDirectory() as workdir:
        for label, (key, points) in groups.items():
            rows, seconds = run_group(key, points, physics, numerics, workdir)
            peaks = np.asarray([r["peak"] for r in rows])
            flagged = peaks > integrate.SHARPENED_LIMIT
            results[label] = dict(rows=rows, seconds=round(seconds, 1), flagged=int(np.sum(flagged)),
                                  completed=int(sum(r["status"] == 0 for r in rows)),
                                  peak_min=float(peaks.min()), peak_max=float(peaks.max()),
                                  peak_max_unflagged=float(np.max(peaks[~flagged])) if np.any(~flagged) else np.nan)
            if key == "bp":
                results[label]["differ_from_n32"] = [bool(differs(r)) for r in rows]
                unflagged = [r for r, f in zip(rows, flagged) if not f and r["status"] == 0]
                results[label]["largest_unflagged_difference"] = max(
                    (abs(r["final_aspect_ratio"] / r["aspect_ratio_n32"] - 1) for r in unflagged), default=np.nan)
            print(label, {k: v for k, v in results[label].items() if k != "rows"}, flush=True)
    write(results, preset_rows())


def preset_rows():
    """The peak of every preset with a piecewise-constant pulse at the default Numerics and at n = 48."""
    from jaxves import presets

    rows = []
    for n, dt in ((32, 0.01), (48, 0.005)):
        for name in presets.names():
            p = presets.get(name)
            if p.pulse.kind == "ac":
                continue
            physics = jaxves.Physics(**p.physics)
            sol = jaxves.solve(jaxves.initial_shape(float(physics.nu), n, p.start, p.branch), physics, p.pulse,
                               p.t_end, jaxves.Numerics(n=n, dt=dt), jaxves.SaveAt(ts=[p.t_end]))
            rows.append(dict(preset=name, n=n, dt=dt, status=int(sol.status), peak=float(sol.state.peak_resolution),
                             peak_time=float(sol.state.peak_time), final_aspect_ratio=float(sol.ys["aspect_ratio"][-1])))
            print(rows[-1], flush=True)
    return rows


def write(results, presets_):
    out = os.path.join(HERE, "results")
    meta = dict(date=datetime.datetime.now().isoformat(timespec="seconds"), machine=platform.node(),
                cpu_count=os.cpu_count(), command="python benchmarks/sharpening.py",
                resolution=dict(n=sweep.MAP_N, dt=sweep.MAP_DT, t_end=sweep.MAP_T_END),
                limit=integrate.SHARPENED_LIMIT)
    with open(os.path.join(out, "sharpening.json"), "w") as f:
        json.dump(dict(meta, groups=results, presets=presets_), f, indent=1)
    lines = ["# Sharpened completions: the largest curvature x node spacing of runs at the phase-map resolution", "",
             f"{meta['date']}, {meta['machine']} ({meta['cpu_count']} cores), `{meta['command']}`; n = "
             f"{sweep.MAP_N}, dt = {sweep.MAP_DT}, t_end = {sweep.MAP_T_END}, physics of the phase maps "
             f"(nu = 0.9, chi = 0.01, sigma_r = 0.1, lam = 1); flagged: peak above integrate.SHARPENED_LIMIT = "
             f"{integrate.SHARPENED_LIMIT}.", "",
             f"Differs: the n = 24 run's sequence is not the n = 32 map's, its final aspect ratio is off by more than "
             f"{DIFFER:.0%}, or the n = 32 map stops there. Largest unflagged: the largest peak below the limit, and "
             "the largest relative difference of the final aspect ratio from the n = 32 map among the unflagged "
             "completed members.", "",
             "| group | members | completed at n = 24 | flagged | differ from n = 32 | flagged and differ | peak min | "
             "peak max | largest unflagged peak, AR difference | seconds |", "|---|---|---|---|---|---|---|---|---|---|"]
    for label, r in results.items():
        differ = r.get("differ_from_n32")
        both = "" if differ is None else sum(d and x["peak"] > meta["limit"] for d, x in zip(differ, r["rows"]))
        lines.append(f"| {label} | {len(r['rows'])} | {r['completed']} | {r['flagged']} | "
                     f"{'' if differ is None else sum(differ)} | {both} | {r['peak_min']:.3f} | {r['peak_max']:.3f} | "
                     f"{r['peak_max_unflagged']:.3f}"
                     + (f", {r['largest_unflagged_difference']:.2%}" if "largest_unflagged_difference" in r else "")
                     + f" | {r['seconds']} |")
    for label, r in results.items():
        lines += ["", f"## {label}", "", "| beta | w / t_m | status | peak | at t | sequence | final AR | n = 32: "
                  "status, sequence, final AR |", "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {x['beta']:.3f} | {x['width_over_tm']:.3f} | {x['status']} | {x['peak']:.3f} | "
                  f"{x['peak_time']:.2f} | {x['sequence']} | {x['final_aspect_ratio']:.4f} | "
                  + (f"{x['status_n32']}, {x['sequence_n32']}, {x['aspect_ratio_n32']:.4f} |" if "status_n32" in x else "|")
                  for x in r["rows"]]
    peaks = {n: [x["peak"] for x in presets_ if x["n"] == n] for n in (32, 48)}
    lines += ["", "## Seed presets", "",
              f"Peak at n = 32, dt = 0.01 (the default Numerics): {min(peaks[32]):.3f}-{max(peaks[32]):.3f}; at n = 48, "
              f"dt = 0.005: {min(peaks[48]):.3f}-{max(peaks[48]):.3f} (none flagged: "
              f"{sum(p > integrate.SHARPENED_LIMIT for p in peaks[32] + peaks[48])}).", "",
              "| preset | n | status | peak | at t | final AR |", "|---|---|---|---|---|---|"]
    lines += [f"| {x['preset']} | {x['n']} | {x['status']} | {x['peak']:.3f} | {x['peak_time']:.2f} | "
              f"{x['final_aspect_ratio']:.5f} |" for x in presets_]
    with open(os.path.join(out, "sharpening.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
