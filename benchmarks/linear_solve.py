"""The step's tension-constrained Stokes solve: LAPACK's LU (what the step does) against alternatives.

The system is the one a time step of UP(t_m) solves (``integrate.Stepper._move``):

    [[A, -M T], [Div, 0]] [u; zeta] = [M f; 0],   A = I - (dt / gamma) M J,

with V velocity and T tension unknowns (general path V = 2 (n+1), T = n+1; mirror path
V = n+1, T = n/2 + 1). It is captured from one step of the field-on stress-free shape (the
step run eagerly, ``jnp.linalg.solve`` recorded). Solvers, each compiled alone:

1. ``jnp.linalg.solve``: LAPACK getrf + getrs through XLA's CPU custom calls (the step's);
2. ``lineax.linear_solve`` with ``lineax.LU()`` (lineax comes with optimistix);
3. the Schur complement on the tension block: with C = -M T, LU of A, y = A^{-1} C and
   u0 = A^{-1} M f (T + 1 right-hand sides), the T x T system (Div y) zeta = Div u0, then
   u = u0 - y zeta;
4. ``jax.scipy.linalg.lu_factor`` + ``lu_solve`` (the same LAPACK calls, spelt apart).

Timing: ``SOLVES`` solves in one compiled loop, the matrix scaled by (1 + 1e-12 i) in solve i
so that no factorisation is hoisted out of the loop; one core (the process pinned, single-threaded
XLA and OpenBLAS), the solvers taking turns over ``ROUNDS`` rounds, the median kept. Accuracy: the
solution's difference from numpy's ``linalg.solve`` relative to its size.

    python benchmarks/linear_solve.py     # -> benchmarks/results/linear_solve.{md,json}
"""
from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

from jaxves import runtime  # noqa: E402

runtime.limit_xla_threads()
runtime.configure(cache=False)

import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import lineax  # noqa: E402
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import integrate, presets  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = ((24, "mirror"), (32, "mirror"), (32, "none"), (64, "none"))
SOLVES = 200
ROUNDS = 7


def captured_system(n: int, symmetry: str):
    """(system, rhs, V) of the Stokes solve in one step of UP(t_m)'s physics, field on, at n."""
    preset = presets.get("up-tm")
    physics = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.float64), preset.make_physics())
    numerics = jaxves.Numerics(n=n, dt=0.05, symmetry=symmetry)
    stepper = integrate.make_step(physics, numerics)
    state = integrate.initial_state(jaxves.stress_free_shape(0.9, "prolate", n=n))
    seen = []
    solve = jnp.linalg.solve

    def recording(a, b):
        if not isinstance(a, jax.core.Tracer):  # solves inside the step's own compiled pieces are not the Stokes solve
            seen.append((np.asarray(a), np.asarray(b)))
        return solve(a, b)

    jnp.linalg.solve = recording
    try:
        stepper(state, 0.05, 1.0)  # eagerly: the step's own solves see concrete arrays
    finally:
        jnp.linalg.solve = solve
    system, rhs = seen[-1]  # the Stokes solve is the step's last
    n1 = n + 1
    velocity = n1 if numerics.symmetry == "mirror" else 2 * n1
    assert system.shape[0] == velocity + ((n // 2 + 1) if numerics.symmetry == "mirror" else n1)
    return system, rhs, velocity


def schur(system, rhs, velocity: int):
    """[u; zeta] by the Schur complement on the tension block (module docstring, solver 3)."""
    a, coupling = system[:velocity, :velocity], system[:velocity, velocity:]
    divergence = system[velocity:, :velocity]
    lu = jax.scipy.linalg.lu_factor(a)
    solved = jax.scipy.linalg.lu_solve(lu, jnp.concatenate([coupling, rhs[:velocity, None]], axis=1))
    y, u0 = solved[:, :-1], solved[:, -1]
    zeta = jnp.linalg.solve(divergence @ y, divergence @ u0 - rhs[velocity:])  # Div u = rhs's tension rows
    return jnp.concatenate([u0 - y @ zeta, zeta])


def solvers(velocity: int) -> dict:
    return {
        "jnp.linalg.solve (the step's)": jnp.linalg.solve,
        "lineax LU": lambda a, b: lineax.linear_solve(lineax.MatrixLinearOperator(a), b, lineax.LU()).value,
        "Schur complement on the tension block": lambda a, b: schur(a, b, velocity),
        "jax.scipy lu_factor + lu_solve": lambda a, b: jax.scipy.linalg.lu_solve(jax.scipy.linalg.lu_factor(a), b),
    }


def looped(solve):
    """SOLVES solves of (1 + 1e-12 i) a x = b in one compiled loop; returns the last solution."""
    @jax.jit
    def run(a, b):
        def body(i, x):
            return solve(a * (1.0 + 1e-12 * i), b)
        return jax.lax.fori_loop(0, SOLVES, body, jnp.zeros_like(b))
    return run


def measure_case(n: int, symmetry: str) -> dict:
    system, rhs, velocity = captured_system(n, symmetry)
    exact = np.linalg.solve(system, rhs)
    a, b = jnp.asarray(system), jnp.asarray(rhs)
    ways = solvers(velocity)
    programs = {label: looped(solve) for label, solve in ways.items()}
    errors = {}
    for label, program in programs.items():
        errors[label] = float(np.max(np.abs(np.asarray(ways[label](a, b)) - exact)) / np.max(np.abs(exact)))
        jax.block_until_ready(program(a, b))  # compile
    times = {label: [] for label in programs}
    for _ in range(ROUNDS):
        for label, program in programs.items():
            start = time.process_time()
            jax.block_until_ready(program(a, b))
            times[label].append(1e6 * (time.process_time() - start) / SOLVES)
    return dict(n=n, symmetry=symmetry, unknowns=int(system.shape[0]), velocity=velocity,
                us=dict((label, float(np.median(t))) for label, t in times.items()), error=errors)


def report(cases, command) -> str:
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    labels = list(cases[0]["us"])
    lines = ["# The step's Stokes solve: LU against alternatives", "",
             f"Command: `{command}` on {platform.node()} ({os.cpu_count()} cores, {platform.machine()}), {stamp}; "
             f"one core, CPU microseconds per solve (median of {ROUNDS} rounds of {SOLVES} solves in one compiled "
             "loop); in brackets the solution's largest difference from numpy's, relative to its largest entry.", "",
             "| n, path | unknowns (velocity + tension) | " + " | ".join(labels) + " |",
             "|---" * (len(labels) + 2) + "|"]
    for c in cases:
        base = c["us"][labels[0]]
        cells = [f"{c['us'][k]:.1f} ({c['us'][k] / base:.2f}x) [{c['error'][k]:.0e}]" for k in labels]
        lines.append(f"| {c['n']}, {c['symmetry']} | {c['unknowns']} ({c['velocity']} + {c['unknowns'] - c['velocity']}) | "
                     + " | ".join(cells) + " |")
    lines += ["", "The Schur complement needs more operations here, not fewer: the tension block has half as many "
              "unknowns as the velocity block (V = 2 T) and couples to all of them, so factorising A (V^3 / 3 = "
              "2.7 T^3) and solving for its T + 1 right-hand sides (2 V^2 T = 8 T^3) cost more than the whole LU of "
              "V + T unknowns ((V + T)^3 / 3 = 9 T^3). lineax's LU calls the same LAPACK routines. The step keeps "
              "jnp.linalg.solve; at these sizes the solve is a few per cent of a step (benchmarks/results/speed.md, "
              "section 3)."]
    return "\n".join(lines) + "\n"


def main():
    cases = [measure_case(n, symmetry) for n, symmetry in CASES]
    command = "python benchmarks/linear_solve.py"
    text = report(cases, command)
    out = os.path.join(HERE, "results", "linear_solve")
    with open(out + ".md", "w") as fh:
        fh.write(text)
    with open(out + ".json", "w") as fh:
        json.dump(dict(date=datetime.datetime.now().isoformat(timespec="seconds"), machine=platform.node(),
                       command=command, cases=cases), fh, indent=1)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
