"""Time per operator assembly and electric solve versus n (compile time separately).

Run: python benchmarks/bench_operators.py   (writes benchmarks/results/operators.md)
CPU time (time.process_time) is reported next to wall time: on a shared
machine wall time is inflated by other processes.
"""
import os
import platform
import time
from datetime import date
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jaxves  # noqa: E402
from jaxves import electric, quadrature  # noqa: E402


def _timed(fn, *args, repeat):
    t0, c0 = time.perf_counter(), time.process_time()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_wall, compile_cpu = time.perf_counter() - t0, time.process_time() - c0
    jax.block_until_ready(compiled(*args))
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(repeat):
        out = compiled(*args)
    jax.block_until_ready(out)
    return compile_wall, compile_cpu, (time.perf_counter() - t0) / repeat, (time.process_time() - c0) / repeat


def main():
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    rows = []
    for n in (32, 64, 128, 256):
        shape = jaxves.stress_free_shape(0.9, "prolate", n=n)
        rule = quadrature.rule(n)
        phi = 0.5 * shape.z
        repeat = max(3, 2000 // n)
        assembly = _timed(lambda s: quadrature.layer_operators(rule, s), shape, repeat=repeat)
        solve = _timed(lambda s, p: electric.fields(s, p, 1.0, physics, electric.operator(s, physics, rule)).tau_n,
                       shape, phi, repeat=repeat)
        rows.append((n, rule.alpha.shape[0], assembly, solve))
        print(rows[-1], flush=True)
    lines = ["# Operator assembly and electric solve versus n", "",
             f"Date {date.today()}; machine {platform.platform()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; "
             "command `python benchmarks/bench_operators.py`.", "",
             "Assembly = Laplace single + double layer and Stokes single layer from one kernel evaluation "
             "(quadrature.layer_operators); electric = assembly + dense solve + fields and tractions.", "",
             "| n (nodes n+1) | quadrature points | assembly compile s (wall/CPU) | assembly ms (wall/CPU) | "
             "electric compile s | electric ms (wall/CPU) |", "|---|---|---|---|---|---|"]
    for n, q, a, e in rows:
        lines.append(f"| {n} | {q} | {a[0]:.2f} / {a[1]:.2f} | {1e3 * a[2]:.2f} / {1e3 * a[3]:.2f} | "
                     f"{e[0]:.2f} / {e[1]:.2f} | {1e3 * e[2]:.2f} / {1e3 * e[3]:.2f} |")
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / "operators.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
