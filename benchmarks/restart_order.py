"""Temporal order of SBDF2 through a pulse switch (UP(t_m), beta = 2, n = 16, t_end = 20).

Self-convergence of max_t |AR(t) - AR_ref(t)| against dt = 0.003125.
Run: python benchmarks/restart_order.py   (writes benchmarks/results/restart_order.md)
"""
import platform
from datetime import date
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import geometry, pulses  # noqa: E402


def main():
    shape = geometry.with_resolution(jaxves.stress_free_shape(0.9, "prolate", n=32), 16)
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    runs = {}
    for dt in (0.1, 0.05, 0.025, 0.0125, 0.003125):
        res = jaxves.simulate(shape, physics, pulses.unipolar(10.5), 20.0, jaxves.Numerics(n=16, dt=dt), save_every=0.5)
        runs[dt] = (np.asarray(res.t), np.asarray(res.aspect_ratio))
    t_ref, ar_ref = runs.pop(0.003125)
    lines = ["# SBDF2 order through a pulse switch", "",
             f"Date {date.today()}, {platform.platform()}, command `python benchmarks/restart_order.py`.", "",
             "| dt | max AR error | order |", "|---|---|---|"]
    previous = None
    for dt, (t, ar) in runs.items():
        err = float(np.max(np.abs(ar - np.interp(t, t_ref, ar_ref))))
        order = "" if previous is None else f"{np.log2(previous / err):.2f}"
        lines.append(f"| {dt} | {err:.2e} | {order} |")
        previous = err
    out = Path(__file__).parent / "results" / "restart_order.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
