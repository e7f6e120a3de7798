"""Optimised programs on 512-bit vectors (AVX-512) against XLA's default 256 bits: step time, compile, results.

``jaxves.compilation.options`` compiles every optimised program with ``compilation.WIDE``
(--xla_cpu_prefer_vector_width=512) on a CPU with AVX-512. This benchmark compiles the same programs
both ways in one process (pinned to one core, single-threaded XLA kernels and OpenBLAS, no
compilation cache) and times them interleaved (default, wide, default, wide, ...):

1. the time step (``integrate.make_step``, the step ``jaxves.solve`` runs) of UP(t_m)'s physics,
   field on, dt = 0.05, 400 steps in one compiled ``lax.scan``: CPU ms per step (median over the
   rounds) and CPU seconds of lowering + compiling the program (the two compiles alternate which
   goes first), on the mirror path at n = 16, 24, 32, 48 and on the general path at n = 32;
2. the ring kernels and layer operators alone (``quadrature.layer_operators``, mirror, n = 32),
   200 evaluations in one compiled loop;
3. a whole run: ``jaxves.solve`` of UP(t_m) at n = 24, dt = 0.05 to t = 44, in two fresh processes,
   one with $JAXVES_VECTOR_BITS = 256 (XLA's default): its aspect ratio at 89 times compared.

Ratios are wide / default within a round, medians over the rounds.

    python benchmarks/vector_width.py        # -> benchmarks/results/vector_width.{md,json}
"""
from __future__ import annotations

import os
import sys

if __name__ == "__main__" and "--child" not in sys.argv:
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

from jaxves import runtime  # noqa: E402

runtime.limit_xla_threads()
runtime.configure(cache=False)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import compilation, integrate, presets, quadrature  # noqa: E402
from jaxves.geometry import Shape  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
SETTINGS = {"default": None, "wide": compilation.WIDE}
STEP_CASES = ((16, "mirror"), (24, "mirror"), (32, "mirror"), (48, "mirror"), (32, "none"))
STEPS = 400
KERNEL_CALLS = 200
RUN_TIMES = 89
PRESET = presets.get("up-tm")


def step_program(n: int, symmetry: str):
    """(fn, argument): STEPS steps of the UP(t_m) physics, field on, from the stress-free nu = 0.9 shape."""
    physics = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.float64), PRESET.make_physics())
    stepper = integrate.make_step(physics, jaxves.Numerics(n=n, dt=0.05, symmetry=symmetry))

    def run(state):
        return jax.lax.scan(lambda s, _: (stepper(s, jnp.asarray(0.05), jnp.asarray(1.0))[0], None),
                            state, None, length=STEPS)[0]

    return run, integrate.initial_state(jaxves.stress_free_shape(0.9, "prolate", n=n))


def kernel_program(n: int = 32):
    rule = quadrature.rule(n)

    def kernels(s):
        def body(i, acc):
            ops = quadrature.layer_operators(rule, Shape(s.r * (1.0 + 1e-9 * i), s.z), mirror=True)
            return acc + sum(jnp.sum(x) for x in jax.tree.leaves(ops))
        return jax.lax.fori_loop(0, KERNEL_CALLS, body, 0.0)

    return kernels, jaxves.stress_free_shape(0.9, "prolate", n=n)


def compare(fn, arg, per: int, rounds: int, wide_first: bool) -> dict:
    """Compile fn both ways (CPU s) and time them interleaved over ``rounds`` (CPU ms per ``per``)."""
    order = ["wide", "default"] if wide_first else ["default", "wide"]
    compiled, compile_s, outputs = {}, {}, {}
    for name in order:
        c0 = time.process_time()
        compiled[name] = jax.jit(fn, compiler_options=SETTINGS[name]).lower(arg).compile()
        compile_s[name] = time.process_time() - c0
        outputs[name] = jax.block_until_ready(compiled[name](arg))
    times = {name: [] for name in SETTINGS}
    for _ in range(rounds):
        for name in SETTINGS:
            t0 = time.process_time()
            jax.block_until_ready(compiled[name](arg))
            times[name].append((time.process_time() - t0) * 1e3 / per)
    ratios = np.array(times["wide"]) / np.array(times["default"])
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree.leaves(outputs["default"]),
                                                              jax.tree.leaves(outputs["wide"])))
    return dict(ms={k: float(np.median(v)) for k, v in times.items()}, ratio=float(np.median(ratios)),
                compile_s=compile_s, max_diff=diff)


def whole_run() -> list:
    """The aspect ratio of UP(t_m) at n = 24, dt = 0.05 at RUN_TIMES times (this process's setting)."""
    sol = jaxves.solve(jaxves.stress_free_shape(0.9, "prolate", n=24), PRESET.make_physics(), PRESET.pulse, 44.0,
                       jaxves.Numerics(n=24, dt=0.05), jaxves.SaveAt(ts=np.linspace(0.0, 44.0, RUN_TIMES)))
    return dict(aspect_ratio=np.asarray(sol.ys["aspect_ratio"]).tolist(), status=int(sol.status),
                bits=compilation.cpu_vector_bits())


def run_child(bits: str | None) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    env.pop(compilation.VECTOR_BITS_ENV, None)
    if bits is not None:
        env[compilation.VECTOR_BITS_ENV] = bits
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), "--child"], env=env, capture_output=True,
                          text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode or not lines:
        raise RuntimeError(f"the whole run failed:\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            return next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), "?")
    except OSError:
        return "?"


def report(results, runs, rounds, command) -> str:
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    lines = [f"# Optimised programs on 512-bit vectors against XLA's default 256 ({stamp})", "",
             f"Command: `{command}` on {platform.node()} ({_cpu_name()}, {os.cpu_count()} cores, {platform.machine()}), "
             f"jax {jax.__version__}; one process pinned to one core, single-threaded XLA kernels and OpenBLAS, no "
             f"compilation cache. Wide: compiler options {compilation.WIDE} (`jaxves.compilation.options` on this CPU: "
             f"{compilation.cpu_vector_bits()} bits). Each program compiled both ways and timed interleaved over "
             f"{rounds} rounds: medians; ratio = wide / default within a round.", "",
             f"## 1. The time step (UP(t_m) physics, field on, dt = 0.05, {STEPS} steps in one scan)", "",
             "| n | path | default ms / step | wide ms / step | ratio | default compile s | wide compile s | "
             "largest state difference |", "|---|---|---|---|---|---|---|---|"]
    for (n, symmetry), r in zip(STEP_CASES, results["steps"]):
        lines.append(f"| {n} | {'mirror' if symmetry == 'mirror' else 'general'} | {r['ms']['default']:.3f} | "
                     f"{r['ms']['wide']:.3f} | {r['ratio']:.2f} | {r['compile_s']['default']:.2f} | "
                     f"{r['compile_s']['wide']:.2f} | {r['max_diff']:.1e} |")
    k = results["kernels"]
    lines += ["", "The compiles alternate which setting goes first (n = 16: wide first).", "",
              f"## 2. Ring kernels and layer operators (mirror, n = 32, {KERNEL_CALLS} evaluations in one loop)", "",
              "| default ms | wide ms | ratio | default compile s | wide compile s |", "|---|---|---|---|---|",
              f"| {k['ms']['default']:.3f} | {k['ms']['wide']:.3f} | {k['ratio']:.2f} | {k['compile_s']['default']:.2f} | "
              f"{k['compile_s']['wide']:.2f} |", ""]
    d, w = np.array(runs["default"]["aspect_ratio"]), np.array(runs["wide"]["aspect_ratio"])
    lines += ["## 3. A whole run: `jaxves.solve`, UP(t_m), n = 24, dt = 0.05, to t = 44", "",
              f"Two fresh processes ({runs['default']['bits']} and {runs['wide']['bits']} bits): the aspect ratio at "
              f"{RUN_TIMES} times differs by at most {np.max(np.abs(w - d)):.1e} (final {d[-1]:.10f} / {w[-1]:.10f}); "
              f"status {runs['default']['status']} / {runs['wide']['status']}.", ""]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--child", action="store_true", help="the whole run of section 3 (internal)")
    parser.add_argument("--out", default=os.path.join(HERE, "results", "vector_width"))
    args = parser.parse_args(argv)
    if args.child:
        print("RESULT " + json.dumps(whole_run()))
        return 0
    results = dict(steps=[])
    for index, case in enumerate(STEP_CASES):
        fn, arg = step_program(*case)
        results["steps"].append(compare(fn, arg, STEPS, args.rounds, wide_first=index % 2 == 0))
        print(case, results["steps"][-1], flush=True)
    results["kernels"] = compare(*kernel_program(), KERNEL_CALLS, args.rounds, wide_first=False)
    runs = dict(default=run_child("256"), wide=run_child(None))
    command = "python benchmarks/vector_width.py" + (f" --rounds {args.rounds}" if args.rounds != 9 else "")
    text = report(results, runs, args.rounds, command)
    with open(args.out + ".md", "w") as fh:
        fh.write(text)
    with open(args.out + ".json", "w") as fh:
        json.dump(dict(date=datetime.datetime.now().isoformat(timespec="seconds"), machine=platform.node(),
                       results=results, runs=runs), fh, indent=1)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
