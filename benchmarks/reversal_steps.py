"""Graded steps after a switch: how fine must the steps be after a field reversal?

After the reversal of a bipolar pulse BP(w, w) (or the switch-off of a charged
membrane) the tension turns strongly negative for about one time unit, and a
too coarse step lets the area drift past numerics.max_area_drift (1 %): the run
stops. This benchmark runs 12 BP(w, w) pulses (beta in {1.5, 2, 3, 4}, w in
{1, 2, 3} t_m, the seed's parameters, t_end = 44) at n = 24 for several
time steps and windows of the graded steps (Numerics.switch_window: the steps grow
from dt/20 to dt over this time), plus a reference at dt = 0.025, and reports per setting: how many runs complete,
their transition sequences against the reference, the largest area drift and
the CPU time.

    python benchmarks/reversal_steps.py            # -> benchmarks/results/reversal_steps.{md,json}
    python benchmarks/reversal_steps.py --n 16 --settings 0.1:0.5 0.1:1.0
"""
from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import pulses  # noqa: E402
from jaxves.runtime import limit_blas_threads  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
BETAS = (1.5, 2.0, 3.0, 4.0)
WIDTHS = (1.0, 2.0, 3.0)  # in units of t_m


def run_case(shape, beta, width, numerics):
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=beta, sigma_r=0.1)
    w = width * float(physics.t_m)
    start = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = jaxves.simulate(shape, physics, pulses.bipolar(w, w), 44.0, numerics, throw=False)
    return dict(beta=beta, width_tm=width, status=res.status, fail_time=res.fail_time, sequence=res.sequence,
                final_ar=float(res.aspect_ratio[-1]), max_area_drift=float(np.max(np.abs(res.area / res.area[0] - 1))),
                steps=res.metadata["steps"], cpu_s=time.process_time() - start)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--settings", nargs="*", default=["0.05:0.2", "0.05:0.5", "0.05:1.0", "0.1:1.0"],
                    help="dt:switch_window pairs")
    ap.add_argument("--ref-dt", type=float, default=0.025)
    ap.add_argument("--ref-window", type=float, default=1.0)
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    args = ap.parse_args(argv)
    threads = limit_blas_threads()
    shape = jaxves.stress_free_shape(0.9, "prolate", n=32)
    settings = [tuple(float(v) for v in x.split(":")) for x in args.settings] + [(args.ref_dt, args.ref_window)]
    rows = {}
    for dt, window in settings:
        numerics = jaxves.Numerics(n=args.n, dt=dt, switch_window=window)
        run_case(shape, BETAS[0], WIDTHS[0], numerics)  # compile outside the timings
        rows[f"dt={dt} window={window}"] = [run_case(shape, b, w, numerics) for b in BETAS for w in WIDTHS]
        print(f"dt={dt} window={window}: {sum(r['status'] == 0 for r in rows[f'dt={dt} window={window}'])}/12 complete",
              flush=True)
    ref = rows[f"dt={args.ref_dt} window={args.ref_window}"]
    summary = {}
    for key, runs in rows.items():
        done = [(r, q) for r, q in zip(runs, ref) if r["status"] == 0 and q["status"] == 0]
        summary[key] = dict(
            complete=sum(r["status"] == 0 for r in runs), same_sequence=sum(r["sequence"] == q["sequence"] for r, q in done),
            compared=len(done), max_area_drift_completed=max((r["max_area_drift"] for r, _ in done), default=float("nan")),
            cpu_s=sum(r["cpu_s"] for r in runs), steps_per_run=int(np.mean([r["steps"] for r in runs])))
    meta = dict(date=datetime.datetime.now().isoformat(timespec="seconds"), machine=platform.platform(),
                processor=platform.processor() or platform.machine(), cpus=os.cpu_count(), blas_threads=threads,
                command="python " + " ".join(["benchmarks/reversal_steps.py"] + sys.argv[1:]), n=args.n)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "reversal_steps.json"), "w") as fh:
        json.dump(dict(meta=meta, summary=summary, runs=rows), fh, indent=1)
    lines = [
        "# Graded steps after a field reversal (BP(w, w), seed parameters, t_end = 44)", "",
        f"{meta['date']}, {meta['machine']}, {meta['cpus']} CPUs, OpenBLAS threads: {threads}. "
        f"Command: `{meta['command']}`. n = {args.n}; 12 pulses: beta in {list(BETAS)}, w in {list(WIDTHS)} t_m. "
        f"Reference: dt = {args.ref_dt}, window {args.ref_window}. CPU s: the 12 runs, compile excluded.", "",
        "| setting | complete | same sequence as reference | max dA/A (completed) | steps per run | CPU s |",
        "|---|---|---|---|---|---|",
    ]
    for key, s in summary.items():
        lines.append(f"| {key} | {s['complete']}/12 | {s['same_sequence']}/{s['compared']} | "
                     f"{s['max_area_drift_completed']:.1e} | {s['steps_per_run']} | {s['cpu_s']:.1f} |")
    lines += ["", "Per run (status 0 = completed; otherwise the time the run stopped):", "",
              "| beta | w/t_m | " + " | ".join(rows) + " |", "|---|---|" + "---|" * len(rows)]
    for i, (b, w) in enumerate((b, w) for b in BETAS for w in WIDTHS):
        cells = [f"{r[i]['sequence']} {r[i]['final_ar']:.3f}" if r[i]["status"] == 0 else f"stopped t={r[i]['fail_time']:.2f}"
                 for r in rows.values()]
        lines.append(f"| {b} | {w} | " + " | ".join(cells) + " |")
    with open(os.path.join(args.out, "reversal_steps.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
