"""Error-controlled steps against the fixed steps: work-precision on seed cases and random members
of the parameter box, and the achieved error against the requested tolerance.

Each case runs at n = 24 with fixed steps dt = 0.1, 0.05, 0.025, 0.0125 (``jaxves.simulate``: one
compiled program for every dt) and with ``Numerics(rtol=atol=tol, dt=0.5)`` for tol = 1e-4 ... 1e-7
(``jaxves.solve``: one compiled program for every tolerance); the error is the largest AR difference
at 41 times against fixed steps dt = 0.0025 at the same n; the cost the steps (attempts for the
adaptive runs) and the CPU time of a warm run (compile excluded: each path runs once before).

    python benchmarks/adaptive.py     # -> benchmarks/results/adaptive.{md,json,png}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import pulses  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import random_box  # noqa: E402

N = 24
FIXED = (0.1, 0.05, 0.025, 0.0125)
TOLERANCES = (1e-4, 1e-5, 1e-6, 1e-7)
REFERENCE_DT = 0.0025
SEED = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)


def cases():
    """(name, physics, pulse, t_end): two seed cases and three random members (random_box.sample)."""
    t_m = float(SEED.t_m)
    out = [("seed UP(t_m)", SEED, pulses.unipolar(t_m), 21.0),
           ("seed BP(t_m, t_m)", SEED, pulses.bipolar(t_m, t_m), 31.5)]
    for seed in (2, 5, 8):
        physics, pulse, t_end = random_box.build(random_box.sample(seed))
        out.append((f"random member {seed} ({pulse.describe()})", physics, pulse, t_end))
    return out


def fixed_run(physics, pulse, t_end, dt, ts):
    numerics = jaxves.Numerics(n=N, dt=dt, compile="optimised")  # one program for every dt, as the adaptive one
    t0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = jaxves.simulate(None, physics, pulse, t_end, numerics, save_every=t_end / (ts.size - 1), throw=False)
    cpu = time.process_time() - t0
    ar = np.array([float(res.shape_at(res.frame_index(t)).aspect_ratio) for t in ts])
    return ar, int(res.metadata["steps"]), cpu, int(res.status)


def adaptive_run(physics, pulse, t_end, tol, ts):
    numerics = jaxves.Numerics(n=N, dt=0.5, rtol=tol, atol=tol)
    shape = jaxves.initial_shape(float(physics.nu), N)
    t0 = time.process_time()
    sol = jaxves.solve(shape, physics, pulse, t_end, numerics, jaxves.SaveAt(ts=ts))
    ar = np.asarray(sol.ys["aspect_ratio"])
    return ar, int(sol.steps_taken) + int(sol.steps_rejected), time.process_time() - t0, int(sol.status), \
        int(sol.steps_rejected)


def main():
    rows = []
    for name, physics, pulse, t_end in cases():
        ts = np.linspace(0.0, t_end, 41)
        shape = jaxves.initial_shape(float(physics.nu), N)
        ref = jaxves.solve(shape, physics, pulse, t_end, jaxves.Numerics(n=N, dt=REFERENCE_DT), jaxves.SaveAt(ts=ts))
        ref_ar = np.asarray(ref.ys["aspect_ratio"])
        print(name, "reference", ref.message, flush=True)
        fixed_run(physics, pulse, t_end, FIXED[0], ts)  # compile
        adaptive_run(physics, pulse, t_end, TOLERANCES[0], ts)  # compile
        for dt in FIXED:
            ar, steps, cpu, status = fixed_run(physics, pulse, t_end, dt, ts)
            rows.append(dict(case=name, method="fixed", setting=dt, status=status, steps=steps, rejected=0, cpu=cpu,
                             error=float(np.max(np.abs(ar - ref_ar)))))
            print(rows[-1], flush=True)
        for tol in TOLERANCES:
            ar, steps, cpu, status, rejected = adaptive_run(physics, pulse, t_end, tol, ts)
            rows.append(dict(case=name, method="adaptive", setting=tol, status=status, steps=steps, rejected=rejected,
                             cpu=cpu, error=float(np.max(np.abs(ar - ref_ar)))))
            print(rows[-1], flush=True)
    write(rows)


def write(rows):
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    out = os.path.join(HERE, "results", "adaptive")
    with open(out + ".json", "w") as fh:
        json.dump(dict(date=stamp, machine=platform.node(), n=N, reference_dt=REFERENCE_DT, rows=rows), fh, indent=1)
    names = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names):
        for method, style in (("fixed", "o-"), ("adaptive", "s--")):
            sel = [r for r in rows if r["case"] == name and r["method"] == method and r["status"] == 0]
            ax.loglog([r["steps"] for r in sel], [max(r["error"], 1e-12) for r in sel], style, label=method)
        ax.set_title(name, fontsize=7)
        ax.set_xlabel("steps (attempts)")
    axes[0][0].set_ylabel("max AR error")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out + ".png", dpi=110)
    lines = [f"# Error-controlled against fixed steps ({stamp})", "",
             f"Command: `python benchmarks/adaptive.py` on {platform.node()} ({os.cpu_count()} cores). n = {N}; error: "
             f"largest AR difference at 41 times against fixed steps dt = {REFERENCE_DT} at the same n; fixed: "
             "`Numerics(dt=...)` (graded steps after switches); adaptive: `Numerics(rtol=tol, atol=tol, dt=0.5)`; "
             "steps: attempts (accepted + rejected); CPU: warm run, s. Figure: `adaptive.png`.", "",
             "| case | method | dt or tol | status | steps | rejected | error | error / tol | CPU s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ratio = f"{r['error'] / r['setting']:.0f}" if r["method"] == "adaptive" else ""
        lines.append(f"| {r['case']} | {r['method']} | {r['setting']:g} | {r['status']} | {r['steps']} | {r['rejected']} | "
                     f"{r['error']:.2e} | {ratio} | {r['cpu']:.2f} |")
    with open(out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
