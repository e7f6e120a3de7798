"""Compile and run time of the solver before and after the move to ``jaxves.solve``, side by side.

Runs the same measurement in fresh Python processes (no persistent compilation
cache) against two source trees: the commit before the solver API (``--before``,
a git worktree; default: made at BEFORE_COMMIT in /tmp) and this tree. Each
process measures, with the API that both trees share:

  fresh      Python start to the result of simulate(UP(t_m), n = 32, dt = 0.05, t_end = 21)
  first      the first simulate call of the process (compile + run)
  second     a second identical call (run only), and per step
  grad       first and second call of design.value_and_grad (reverse mode, d AR_final / d beta)
             for UP(t_m), n = 16, dt = 0.1, t_end = 10

    python benchmarks/solve_before_after.py     # -> benchmarks/results/solve_before_after.md
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
BEFORE_COMMIT = "28aac5e"

PROBE = r"""
import json, os, sys, time
start = float(sys.argv[1])
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)
import jaxves
from jaxves import design, pulses
out = {}
shape = jaxves.stress_free_shape(0.9, "prolate", n=32)
physics = jaxves.Physics(beta=2.0)
num = jaxves.Numerics(n=32, dt=0.05)
t0 = time.perf_counter()
res = jaxves.simulate(shape, physics, pulses.unipolar(physics.t_m), 21.0, num)
out["first_s"] = time.perf_counter() - t0
out["fresh_s"] = time.time() - start
t0 = time.perf_counter()
res = jaxves.simulate(shape, physics, pulses.unipolar(physics.t_m), 21.0, num)
out["second_s"] = time.perf_counter() - t0
out["steps"] = int(res.t.size - 1)
out["final_ar"] = float(res.aspect_ratio[-1])
exp = design.experiment(physics, pulses.unipolar(10.5), 10.0, jaxves.Numerics(n=16, dt=0.1))
f = design.objective(exp, lambda p: (jaxves.Physics(beta=p["beta"]), pulses.unipolar(10.5)), design.final_aspect_ratio)
vg = design.value_and_grad(f, mode="reverse", has_aux=True)
for key in ("grad_first_s", "grad_second_s"):
    t0 = time.perf_counter()
    (value, _), grad = vg({"beta": 2.0})
    jax.block_until_ready(grad)
    out[key] = time.perf_counter() - t0
out["grad"] = float(grad["beta"])
print("RESULT " + json.dumps(out))
"""


def measure(tree: str) -> dict:
    env = dict(os.environ, PYTHONPATH=tree, JAXVES_CACHE_DIR="off", OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-c", PROBE, repr(time.time())], env=env, cwd="/tmp",
                          capture_output=True, text=True, check=True)
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="/tmp/jaxves-before-solve")
    ap.add_argument("--repeats", type=int, default=2, help="fresh processes per tree (the best is reported)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "solve_before_after"))
    args = ap.parse_args(argv)
    if not os.path.isdir(args.before):
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", args.before, BEFORE_COMMIT], check=True)
    trees = {"before (scan driver, " + BEFORE_COMMIT + ")": args.before, "after (jaxves.solve core)": ROOT}
    rows = {}
    for label, tree in trees.items():  # alternate the trees so that load on the machine hits both alike
        rows[label] = []
    for _ in range(args.repeats):
        for label, tree in trees.items():
            rows[label].append(measure(tree))
            print(label, rows[label][-1], flush=True)
    best = {label: {k: min(r[k] for r in runs) if k.endswith("_s") else runs[0][k] for k in runs[0]}
            for label, runs in rows.items()}
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    command = "python benchmarks/solve_before_after.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [f"# Solver before and after jaxves.solve ({stamp})", "",
             f"Command: `{command.strip()}` on {platform.node()} ({os.cpu_count()} cores, "
             f"{platform.processor() or platform.machine()}); fresh processes, no compilation cache, one "
             f"OpenBLAS thread; best of {args.repeats} per tree, the trees alternated. Wall seconds.", "",
             "| tree | fresh process | first simulate | second simulate | per step (ms) | grad first | grad second | final AR | dAR/dbeta |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, b in best.items():
        lines.append(f"| {label} | {b['fresh_s']:.2f} | {b['first_s']:.2f} | {b['second_s']:.2f} | "
                     f"{1e3 * b['second_s'] / b['steps']:.2f} | {b['grad_first_s']:.2f} | {b['grad_second_s']:.2f} | "
                     f"{b['final_ar']:.12f} | {b['grad']:.10f} |")
    (a, b) = best.values()
    lines += ["", "Ratios after / before: " + ", ".join(
        f"{k[:-2]} {b[k] / a[k]:.2f}" for k in ("fresh_s", "first_s", "second_s", "grad_first_s", "grad_second_s"))]
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(args.out + ".json", "w") as f:
        json.dump(dict(date=stamp, command=command, runs=rows), f, indent=1)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
