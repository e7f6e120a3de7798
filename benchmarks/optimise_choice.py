"""When the optimised stepping program pays for its longer compile: the break-even number of steps.

For each n, simulate's first chunk of UP(t_m) (dt = 0.05, 200 steps, the mirror path:
``compile_profile.first_chunk``) is compiled optimised (``compilation.options(False)``) and quick
(``compilation.QUICK``, ``Numerics(optimise=False)``), each ``COMPILES`` times taking turns (JAX's
caches cleared before each, the fastest kept), and each program runs the chunk ``ROUNDS`` (5) times,
taking turns (wall time on this machine's cores, as a user's run; the fastest kept). The
optimised program pays off after

    break-even steps = (optimised compile - quick compile) / (quick step - optimised step),

the run length below which ``Numerics(optimise=False)`` gives a single run's result sooner (docs/speed.md).

    python benchmarks/optimise_choice.py     # -> benchmarks/results/optimise_choice.{md,json}
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys

from compile_profile import CHUNK, ROUNDS, first_chunk, options_tried  # configures float64, no compilation cache

import jax  # noqa: E402
import numpy as np  # noqa: E402

from jaxves import compilation, solver  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
NS = (16, 24, 32, 48)
COMPILES = 2
#: the two programs, as ``compile_profile.options_tried`` takes them (None: the optimised options)
OPTION_SETS = (("optimised", None), ("quick", compilation.QUICK))


def measure(n: int) -> dict:
    """Compile seconds and ms per step of both programs at n, and the break-even steps."""
    inputs = first_chunk(n=n)
    tried = options_tried(solver.advance.lower(*inputs), inputs, OPTION_SETS, COMPILES)
    compile_s = {label: tried[label]["compile"] for label, _ in OPTION_SETS}
    step_ms = {label: tried[label]["step_ms"] for label, _ in OPTION_SETS}
    saving = step_ms["quick"] - step_ms["optimised"]
    extra = compile_s["optimised"] - compile_s["quick"]
    return dict(compile_s=compile_s, step_ms=step_ms,
                break_even_steps=extra / (1e-3 * saving) if saving > 0 else np.inf)


def report(results: dict, command: str) -> str:
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    lines = ["# When the optimised stepping program pays off", "",
             f"Command: `{command}` on {platform.node()} ({os.cpu_count()} cores, {platform.machine()}), {stamp}; "
             f"jax {jax.__version__}. simulate's first chunk of UP(t_m) (dt = 0.05, {CHUNK} steps, mirror path), "
             f"compiled {COMPILES} times per option set and run {ROUNDS} times, taking turns, the fastest kept "
             "(wall seconds).", "",
             "| n | optimised compile s | quick compile s | optimised ms/step | quick ms/step | quick / optimised step "
             "| break-even steps |",
             "|---|---|---|---|---|---|---|"]
    for n, r in results.items():
        c, s, b = r["compile_s"], r["step_ms"], r["break_even_steps"]
        lines.append(f"| {n} | {c['optimised']:.2f} | {c['quick']:.2f} | {s['optimised']:.3f} | {s['quick']:.3f} | "
                     f"{s['quick'] / s['optimised']:.2f} | {b:.0f} |")
    lines += ["", "A run of fewer steps than the break-even reaches its result sooner with the quick program "
              "(its longer steps cost less than the optimised compile); a longer run, or a program used again "
              "(a sweep, a fit, a notebook's reruns), sooner with the optimised one."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ns", type=int, nargs="+", default=list(NS))
    parser.add_argument("--out", default=os.path.join(HERE, "results", "optimise_choice"))
    args = parser.parse_args(argv)
    command = "python benchmarks/optimise_choice.py " + " ".join(sys.argv[1:] if argv is None else argv)
    results = {}
    for n in args.ns:
        results[str(n)] = measure(n)
        print(n, json.dumps(results[str(n)]), flush=True)
    with open(args.out + ".json", "w") as fh:
        json.dump(dict(command=command, results=results), fh, indent=1)
    with open(args.out + ".md", "w") as fh:
        fh.write(report(results, command))
    print(report(results, command))


if __name__ == "__main__":
    main()
