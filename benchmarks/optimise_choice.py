"""When the optimised stepping program pays for its longer compile: the break-even number of steps.

For each n, simulate's first chunk of UP(t_m) (dt = 0.05, 200 steps: ``compile_profile.first_chunk``),
on the mirror path (what symmetric starts take) and on the general path (symmetry 'none'), is compiled
optimised (``compilation.options(False)``) and quick (``compilation.QUICK``, ``Numerics(compile="quick")``),
each ``COMPILES`` times taking turns (JAX's
caches cleared before each, the fastest kept), and each program runs the chunk ``ROUNDS`` (5) times,
taking turns (wall time on this machine's cores, as a user's run; the fastest kept). The
optimised program pays off after

    break-even steps = (optimised compile - quick compile) / (quick step - optimised step),

the run length below which the quick program gives a single run's result sooner: the table of
``jaxves.compilation.BREAK_EVEN_STEPS``, by which ``Numerics(compile="auto")`` chooses (docs/speed.md).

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
#: (n, symmetry) of the measured chunks: the mirror and the general path over n
CASES = tuple((n, symmetry) for symmetry in ("mirror", "none") for n in (16, 24, 32, 48, 64))
COMPILES = 2
#: the two programs, as ``compile_profile.options_tried`` takes them (None: the optimised options)
OPTION_SETS = (("optimised", None), ("quick", compilation.QUICK))


def measure(n: int, symmetry: str) -> dict:
    """Compile seconds and ms per step of both programs at n on the ``symmetry`` path, and the break-even
    steps."""
    inputs = first_chunk(n=n, symmetry=symmetry)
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
             f"jax {jax.__version__}. simulate's first chunk of UP(t_m) (dt = 0.05, {CHUNK} steps; path: mirror "
             "(what symmetric starts take) or general (symmetry 'none')), "
             f"compiled {COMPILES} times per option set and run {ROUNDS} times, taking turns, the fastest kept "
             "(wall seconds).", "",
             "| n | path | optimised compile s | quick compile s | optimised ms/step | quick ms/step "
             "| quick / optimised step | break-even steps |",
             "|---|---|---|---|---|---|---|---|"]
    for key, r in results.items():
        c, s, b = r["compile_s"], r["step_ms"], r["break_even_steps"]
        n, symmetry = key.split("-")
        lines.append(f"| {n} | {dict(mirror='mirror', none='general')[symmetry]} | {c['optimised']:.2f} | {c['quick']:.2f} | {s['optimised']:.3f} | {s['quick']:.3f} | "
                     f"{s['quick'] / s['optimised']:.2f} | {b:.0f} |")
    lines += ["", "A run of fewer steps than the break-even reaches its result sooner with the quick program "
              "(its longer steps cost less than the optimised compile); a longer run, or a program used again "
              "(a sweep, a fit, a notebook's reruns), sooner with the optimised one."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=[f"{n}-{symmetry}" for n, symmetry in CASES],
                        help="n-symmetry, e.g. 32-mirror 32-none")
    parser.add_argument("--out", default=os.path.join(HERE, "results", "optimise_choice"))
    args = parser.parse_args(argv)
    command = "python benchmarks/optimise_choice.py " + " ".join(sys.argv[1:] if argv is None else argv)
    results = {}
    for key in args.cases:
        n, symmetry = key.split("-")
        results[key] = measure(int(n), symmetry)
        print(key, json.dumps(results[key]), flush=True)
    with open(args.out + ".json", "w") as fh:
        json.dump(dict(command=command, results=results), fh, indent=1)
    with open(args.out + ".md", "w") as fh:
        fh.write(report(results, command))
    print(report(results, command))


if __name__ == "__main__":
    main()
