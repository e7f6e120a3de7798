"""Peak memory of one gradient of a simulation versus the number of time steps.

For each number of steps N the gradient of the final aspect ratio with respect
to a pulse width and beta (UP(t_end/2), n=16, dt=0.01, t_end = 0.01 N) is
compiled three ways:

* reverse mode, steps checkpointed in groups (design.experiment default:
  checkpoint_every = round(sqrt(N)), so the tape holds ~ 2 sqrt(N) states);
* reverse mode without checkpointing (checkpoint_every = N: one group, the tape holds all N steps);
* forward mode (jacfwd, two tangents: no tape at all).

The memory is XLA's own account of the compiled program
(``jax.jit(g).lower(...).compile().memory_analysis()``: temp_size_in_bytes is
the scratch memory the gradient needs beyond its inputs and outputs). Each
configuration runs in a fresh subprocess, which also records its peak RSS
(ru_maxrss) after compiling and, for N <= --run-up-to, the rise of its resident
memory while the gradient executes once (and the wall time of that execution).

Usage:
    python benchmarks/bench_gradient_memory.py                     # 100 400 1600 6400
    python benchmarks/bench_gradient_memory.py --steps 100 400 --run-up-to 400
Writes benchmarks/results/gradient_memory.md (raw rows in an HTML comment at its end).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODES = ("reverse-checkpoint", "reverse-plain", "forward")


def _child(steps: int, mode: str, n: int, execute: bool) -> dict:
    import resource

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import jaxves
    from jaxves import design, pulses

    dt = 0.01
    t_end = dt * steps
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    pulse = pulses.unipolar(t_end / 2)
    shape = jaxves.stress_free_shape(0.9, "prolate", n=32)
    exp = design.experiment(physics, pulse, t_end, jaxves.Numerics(n=n, dt=dt), shape=shape,
                            checkpoint_every=None if mode == "reverse-checkpoint" else steps)
    assert exp.total_steps == steps, exp.n_steps

    def final_ar(p):
        ph = jaxves.Physics(nu=0.9, chi=0.01, beta=p["beta"], sigma_r=0.1)
        return design.final_aspect_ratio(exp.run(ph, pulses.unipolar(p["width"])))

    g = design.value_and_grad(final_ar, mode="forward" if mode == "forward" else "reverse", jit=False)
    params = {"width": jnp.asarray(t_end / 2), "beta": jnp.asarray(2.0)}
    t0 = time.perf_counter()
    compiled = jax.jit(g).lower(params).compile()
    compile_s = time.perf_counter() - t0
    ma = compiled.memory_analysis()
    out = dict(steps=steps, mode=mode, n=n, steps_per_frame=exp.checkpoint_every,
               frames=-(-steps // exp.checkpoint_every), compile_s=compile_s,
               temp_bytes=int(ma.temp_size_in_bytes), argument_bytes=int(ma.argument_size_in_bytes),
               output_bytes=int(ma.output_size_in_bytes),
               rss_after_compile_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    if execute:
        import threading

        def rss_mb():
            with open("/proc/self/statm") as fh:
                return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

        peak, done = [rss_mb()], threading.Event()
        base = peak[0]

        def sample():
            while not done.is_set():
                peak[0] = max(peak[0], rss_mb())
                time.sleep(0.005)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        t0 = time.perf_counter()
        value, grad = jax.block_until_ready(compiled(params))
        out["run_s"] = time.perf_counter() - t0
        done.set()
        sampler.join()
        out["rss_run_increase_mb"] = max(peak[0], rss_mb()) - base
        out["value"] = float(value)
        out["grad"] = {k: float(v) for k, v in grad.items()}
    return out


def _mb(b):
    return f"{b / 2**20:.1f}"


def _table(rows) -> str:
    lines = ["| steps | mode | steps/frame | XLA temp [MiB] | RSS rise during the run [MiB] | run [s] | compile [s] | peak RSS incl. compile [MiB] |",
             "|---:|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        run = r.get("run_s")
        lines.append(f"| {r['steps']} | {r['mode']} | {r['steps_per_frame']} | {_mb(r['temp_bytes'])} | "
                     + (f"{r['rss_run_increase_mb']:.0f} | {run:.1f}" if run is not None else "- | -")
                     + f" | {r['compile_s']:.0f} | {r['rss_after_compile_mb']:.0f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, nargs="+", default=[100, 400, 1600, 6400])
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--run-up-to", type=int, default=400, help="also execute gradients with at most this many steps")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "gradient_memory.md"))
    ap.add_argument("--child", nargs=4, metavar=("STEPS", "MODE", "N", "EXECUTE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        steps, mode, n, execute = args.child
        print("RESULT " + json.dumps(_child(int(steps), mode, int(n), execute == "1")), flush=True)
        return
    rows = []
    start = time.perf_counter()
    for steps in args.steps:
        for mode in args.modes:
            cmd = [sys.executable, __file__, "--child", str(steps), mode, str(args.n),
                   "1" if steps <= args.run_up_to else "0"]
            proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
            line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
            if proc.returncode or not line:
                print(proc.stdout[-2000:], proc.stderr[-4000:], file=sys.stderr)
                raise SystemExit(f"child failed: {cmd}")
            row = json.loads(line[0][7:])
            rows.append(row)
            print(f"steps={steps:5d} {mode:19s} temp={_mb(row['temp_bytes']):>8s} MiB  "
                  f"rss={row['rss_after_compile_mb']:.0f} MiB  compile={row['compile_s']:.0f} s"
                  + (f"  run={row['run_s']:.1f} s" if "run_s" in row else ""), flush=True)
    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            names = [ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")]
        cpu = f"{names[0]} ({len(names)} logical CPUs visible)" if names else cpu
    except OSError:
        pass
    by = {(r["steps"], r["mode"]): r for r in rows}
    growth = []
    for mode in args.modes:
        s0, s1 = min(args.steps), max(args.steps)
        if (s0, mode) in by and (s1, mode) in by and s1 > s0:
            growth.append(f"{mode}: x{by[(s1, mode)]['temp_bytes'] / max(by[(s0, mode)]['temp_bytes'], 1):.1f} "
                          f"for x{s1 / s0:.0f} steps")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = f"""# Gradient memory versus number of steps

Date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}
Machine: {cpu}, {platform.system()} {platform.release()}, Python {platform.python_version()}, jax {jax.__version__}, backend {jax.default_backend()}
Command: `python benchmarks/bench_gradient_memory.py {' '.join(argv if argv is not None else sys.argv[1:])}`
Total time: {time.perf_counter() - start:.0f} s

Gradient of the final aspect ratio w.r.t. (UP width, beta), n = {args.n}, dt = 0.01,
t_end = 0.01 * steps, UP(t_end/2), nu = 0.9, chi = 0.01, beta = 2, sigma_r = 0.1.
XLA temp = `memory_analysis().temp_size_in_bytes` of the compiled gradient
(scratch beyond inputs/outputs, the tape included). "RSS rise during the run":
resident memory sampled every 5 ms while the compiled gradient executes, minus
the resident memory just before (only for steps <= {args.run_up_to}; pages of
the temp allocation that are never touched do not count). "peak RSS incl.
compile" is the process's ru_maxrss after compiling, dominated by the compiler.

{_table(rows)}

Growth from {min(args.steps)} to {max(args.steps)} steps: {'; '.join(growth)}.

Reading: without checkpointing the reverse-mode tape stores every step and the
scratch memory grows linearly with the number of steps; with the checkpointed
frame loop (steps_per_frame = round(sqrt(steps))) it grows like
frames + steps_per_frame ~ 2 sqrt(steps); forward mode keeps no tape and its
memory does not depend on the number of steps.

<!-- raw rows: {json.dumps(rows)} -->
"""
    out.write_text(text)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
