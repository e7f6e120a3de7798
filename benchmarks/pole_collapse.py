"""Pole collapse after a strong field reversal: the pole-to-pole ratio against resolution.

BP(3 t_m, 3 t_m) at beta = 4 (seed parameters otherwise): 0.1-0.4 time units
after the reversal at t = 31.5 the poles rush inward. This script runs the
case to t = 32.5 at several (n, dt) and tabulates the pole-to-pole length over
the diameter at fixed times, the status and the stop time, to show where the
resolutions agree and where the finer ones stop.

    python benchmarks/pole_collapse.py     # -> benchmarks/results/pole_collapse.md
"""
from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import pulses, runtime  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TIMES = (31.6, 31.7, 31.8, 31.85, 31.9, 32.0, 32.5)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settings", nargs="*", default=["24:0.05", "32:0.05", "32:0.025", "32:0.0125", "48:0.0125",
                                                      "32:tol1e-6", "32:tol1e-7", "48:tol1e-7", "64:tol1e-7"],
                    help="n:dt pairs, or n:tolX for error-controlled steps rtol = atol = X (largest step 0.5)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "pole_collapse.md"))
    args = ap.parse_args(argv)
    threads = runtime.configure(cache=False)["blas"]
    shape = jaxves.stress_free_shape(0.9, "prolate", n=32)
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=4.0, sigma_r=0.1)
    width = 3 * float(physics.t_m)
    rows = []
    for spec in args.settings:
        n, step = int(spec.split(":")[0]), spec.split(":")[1]
        tol = float(step[3:]) if step.startswith("tol") else 0.0
        dt = 0.5 if tol else float(step)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = jaxves.simulate(shape, physics, pulses.bipolar(width, width), 32.5,
                                  jaxves.Numerics(n=n, dt=dt, rtol=tol, atol=tol or 1e-6), throw=False, save_every=0.01)
        ratios = [float(np.interp(t, res.t, res.pole_ratio)) if t <= res.t[-1] + 1e-12 else float("nan")
                  for t in TIMES]
        after = np.asarray(res.frame_t) > width
        min_tension = float(np.nanmin(np.asarray(res.tension)[after])) if after.any() else float("nan")
        late = np.asarray(res.t) > width
        smallest = float(np.min(np.diff(res.t)[late[1:]])) if late[1:].any() else float("nan")
        rows.append((n, step, res.status, res.fail_time, ratios, min_tension, res.t.size - 1, smallest))
        print(spec, res.message, " ".join(f"{v:.3f}" for v in ratios), flush=True)
    lines = ["# Pole collapse after a strong reversal (BP(3 t_m, 3 t_m), beta = 4)", "",
             f"{datetime.datetime.now().isoformat(timespec='seconds')}, {platform.platform()}, {threads}. "
             f"Command: `python {' '.join(['benchmarks/pole_collapse.py'] + sys.argv[1:])}`. Reversal at t = 31.5; "
             "pole-to-pole length over the diameter at the times below (nan: after the run stopped).", "",
             "| n | dt or tol | status | stopped at | steps | smallest step after the reversal | "
             "min tension after the reversal | " + " | ".join(f"t = {t}" for t in TIMES) + " |",
             "|---|---|---|---|---|---|---|" + "---|" * len(TIMES)]
    for n, step, status, fail, ratios, min_tension, steps, smallest in rows:
        stop = f"{fail:.4f}" if status else "-"
        lines.append(f"| {n} | {step} | {status} | {stop} | {steps} | {smallest:.2e} | {min_tension:.1f} | "
                     + " | ".join(f"{v:.3f}" for v in ratios) + " |")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
