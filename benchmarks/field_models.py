"""When is the period-averaged AC model accurate? Averaged against resolved runs over the frequency.

For AC fields e(t) = sin(2 pi f t) from the stress-free prolate start (nu = 0.9, n = 16), the
aspect ratio of ``Numerics(field_model="averaged")`` (dt = 0.05) is compared with the resolved
model (``numerics.steps_per_scale`` = 32 steps per period, dt <= 0.05) at 61 times to t_end,
for field strengths, bending rigidities and conductivity ratios that set the three rates a
period competes with: the hydrodynamic rate beta, the bending rate chi and the charging rate
1 / t_m. The error is reported against omega / max(beta, chi, 1/t_m). Measured: it is the
start-up transient of the charging (the averaged model starts steady-periodic), about
C(sigma_r) beta / omega with C = 0.08 at sigma_r = 0.1 and 1.5e-3 at sigma_r = 1: the data for
an automatic choice of the model. Both models run through ``jaxves.simulate``
(one compiled chunk per model for every frequency); the CPU time of each run excludes compile.

    python benchmarks/field_models.py     # -> benchmarks/results/field_models.{md,json}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import datetime  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import pulses  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = [dict(beta=b, chi=c, sigma_r=s) for b, c, s in itertools.product((1.0, 4.0), (0.01, 0.1), (0.1, 1.0))]
FREQUENCIES = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
T_END = 6.0


def run(physics, f, model):
    """(aspect ratio at 61 times, CPU seconds) of one run."""
    numerics = jaxves.Numerics(n=16, dt=0.05, field_model=model)
    shape = jaxves.initial_shape(0.9, 16)
    t0 = time.process_time()
    res = jaxves.simulate(shape, physics, pulses.ac(f), T_END, numerics, save_every=T_END / 60)
    return np.interp(np.linspace(0, T_END, 61), res.t, res.aspect_ratio), time.process_time() - t0


def main():
    run(jaxves.Physics(), 1.0, "averaged")  # compile both chunks once
    run(jaxves.Physics(), 1.0, "resolved")
    rows = []
    for case, f in itertools.product(CASES, FREQUENCIES):
        physics = jaxves.Physics(**case)
        ar_avg, cpu_avg = run(physics, f, "averaged")
        ar_res, cpu_res = run(physics, f, "resolved")
        rate = max(case["beta"], case["chi"], 1.0 / float(physics.t_m))
        rows.append(dict(case, frequency=f, omega_over_rate=2 * np.pi * f / rate,
                         error=float(np.max(np.abs(ar_avg - ar_res))), cpu_averaged=cpu_avg, cpu_resolved=cpu_res))
        print(rows[-1], flush=True)
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    out = os.path.join(HERE, "results", "field_models")
    with open(out + ".json", "w") as fh:
        json.dump(dict(date=stamp, machine=platform.node(), rows=rows), fh, indent=1)
    lines = [f"# Averaged against resolved AC model ({stamp})", "",
             f"Command: `python benchmarks/field_models.py` on {platform.node()} ({os.cpu_count()} cores). "
             f"nu = 0.9, n = 16, stress-free start, e = sin(2 pi f t), t_end = {T_END}; error = max over 61 times "
             "of |AR_averaged - AR_resolved|; rate = max(beta, chi, 1/t_m); CPU s without compile.", "",
             "| beta | chi | sigma_r | f | omega / rate | error | CPU averaged | CPU resolved |", "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: r["omega_over_rate"]):
        lines.append(f"| {r['beta']:g} | {r['chi']:g} | {r['sigma_r']:g} | {r['frequency']:g} | "
                     f"{r['omega_over_rate']:.3g} | {r['error']:.2e} | {r['cpu_averaged']:.2f} | {r['cpu_resolved']:.2f} |")
    with open(out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
