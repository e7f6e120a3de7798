"""Which compile of the stepping program gives a run's result soonest: compile times and step times.

For each n, simulate's first chunk of UP(t_m) (dt = 0.05, 200 steps: ``compile_profile.first_chunk``),
on the mirror path (what symmetric starts take) and on the general path (symmetry 'none'), is compiled
in each of ``jaxves.compilation.COMPILES`` (optimised, quick: ``QUICK``, unoptimised: ``UNOPTIMISED``),
each ``COMPILES`` times taking turns (JAX's caches cleared before each, the fastest kept), and each
program runs the chunk ``ROUNDS`` (5) times, taking turns (wall time on this machine's cores, as a
user's run; the fastest kept). A run of s steps takes about compile + s x step with each, and one
compile pays off against a quicker one after

    break-even steps = (its compile - the quicker compile) / (the quicker step - its step).

The measured table is ``jaxves.compilation.COSTS``, by which ``Numerics(compile="auto")`` chooses
(docs/speed.md).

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
COMPILES = 3
#: the programs, as ``compile_profile.options_tried`` takes them (None: the optimised options)
OPTION_SETS = (("optimised", None), ("quick", compilation.QUICK), ("unoptimised", compilation.UNOPTIMISED))


def break_even(compile_s: dict, step_ms: dict, slower: str, quicker: str) -> float:
    """Steps after which the ``slower`` compile's shorter steps pay for it against ``quicker``'s."""
    saving = step_ms[quicker] - step_ms[slower]
    return (compile_s[slower] - compile_s[quicker]) / (1e-3 * saving) if saving > 0 else np.inf


def measure(n: int, symmetry: str) -> dict:
    """Compile seconds and ms per step of each program at n on the ``symmetry`` path, and the break-even
    steps of the optimised against the quick and of the quick against the unoptimised program."""
    inputs = first_chunk(n=n, symmetry=symmetry)
    tried = options_tried(solver.advance.lower(*inputs), inputs, OPTION_SETS, COMPILES)
    compile_s = {label: tried[label]["compile"] for label, _ in OPTION_SETS}
    step_ms = {label: tried[label]["step_ms"] for label, _ in OPTION_SETS}
    return dict(compile_s=compile_s, step_ms=step_ms,
                break_even_steps=dict(optimised=break_even(compile_s, step_ms, "optimised", "quick"),
                                      quick=break_even(compile_s, step_ms, "quick", "unoptimised")))


def report(results: dict, command: str) -> str:
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    labels = [label for label, _ in OPTION_SETS]
    lines = ["# Which compile of the stepping program gives the result soonest", "",
             f"Command: `{command}` on {platform.node()} ({os.cpu_count()} cores, {platform.machine()}), {stamp}; "
             f"jax {jax.__version__}. simulate's first chunk of UP(t_m) (dt = 0.05, {CHUNK} steps; path: mirror "
             "(what symmetric starts take) or general (symmetry 'none')), compiled "
             f"{COMPILES} times per option set and run {ROUNDS} times, taking turns, the fastest kept "
             "(wall seconds). Break-even: the steps after which the optimised program's shorter steps pay for "
             "its compile against the quick one's, and the quick against the unoptimised.", "",
             "| n | path | " + " | ".join(f"{c} compile s" for c in labels) + " | "
             + " | ".join(f"{c} ms/step" for c in labels) + " | break-even optimised / quick | "
             "break-even quick / unoptimised |",
             "|---|---|" + "---|" * (2 * len(labels) + 2)]
    for key, r in results.items():
        c, s, b = r["compile_s"], r["step_ms"], r["break_even_steps"]
        n, symmetry = key.split("-")
        lines.append(f"| {n} | {dict(mirror='mirror', none='general')[symmetry]} | "
                     + " | ".join(f"{c[label]:.2f}" for label in labels) + " | "
                     + " | ".join(f"{s[label]:.3f}" for label in labels)
                     + f" | {b['optimised']:.0f} | {b['quick']:.0f} |")
    lines += ["", "A run of s steps takes about compile + s x step: the unoptimised program gives the result "
              "soonest below the quick one's break-even, the optimised above its own, the quick between (a "
              "program used again, by a sweep, a fit or a notebook's reruns, pays its compile once)."]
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
