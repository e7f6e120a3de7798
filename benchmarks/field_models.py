"""When is the period-averaged AC model accurate? Averaged against resolved runs, the 'auto' bound,
and the steps per period of the resolved model.

For AC fields e(t) = sin(2 pi f t) from the stress-free start (n = 16), the aspect ratio of
``Numerics(field_model="averaged")`` (dt = 0.05) is compared with the resolved model
(``numerics.steps_per_scale`` = 32 steps per period, dt <= 0.05) at 61 times to t_end over
field strengths, bending rigidities, conductivity and permittivity ratios and reduced volumes.
The error is reported against the bound of ``jaxves.fieldmodel`` (beta |T| / omega with |T| the
largest 2-omega traction on the initial shape, ``electric.oscillating_tractions``): the ratio
K = error / (beta |T| / omega) is the constant that bound needs (``fieldmodel.RIPPLE_FACTOR``
must be at least its maximum), and the 'auto' choice at field_tolerance = 1e-3 is checked
(averaged chosen => error <= 1e-3). A second table measures the default steps per period:
the resolved model at 8-64 steps per period against 128.

    python benchmarks/field_models.py     # -> benchmarks/results/field_models.{md,json}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import dataclasses  # noqa: E402
import datetime  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import fieldmodel, pulses  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
BASE = dict(nu=0.9, eps_r=1.0)
CASES = [dict(BASE, beta=b, chi=c, sigma_r=s) for b, c, s in itertools.product((1.0, 4.0), (0.01, 0.1), (0.1, 1.0))]
CASES += [dict(BASE, beta=2.0, chi=0.01, sigma_r=s) for s in (0.01, 10.0)]
CASES += [dict(BASE, beta=2.0, chi=0.01, sigma_r=0.1, eps_r=e) for e in (0.5, 2.0)]
CASES += [dict(nu=0.7, eps_r=1.0, beta=2.0, chi=0.01, sigma_r=0.1), dict(BASE, beta=2.0, chi=0.01, sigma_r=1.0, eps_r=2.0)]
FREQUENCIES = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
T_END = 6.0
TOLERANCE = 1e-3


def run(physics, f, numerics):
    """(aspect ratio at 61 times, CPU seconds) of one run."""
    shape = jaxves.initial_shape(float(physics.nu), numerics.n)
    t0 = time.process_time()
    res = jaxves.simulate(shape, physics, pulses.ac(f), T_END, numerics, save_every=T_END / 60)
    return np.interp(np.linspace(0, T_END, 61), res.t, res.aspect_ratio), time.process_time() - t0


def model_rows():
    numerics = {m: jaxves.Numerics(n=16, dt=0.05, field_model=m, compile="optimised") for m in ("averaged", "resolved")}
    rows = []
    for case, f in itertools.product(CASES, FREQUENCIES):
        physics = jaxves.Physics(**case)
        ar_avg, cpu_avg = run(physics, f, numerics["averaged"])
        ar_res, cpu_res = run(physics, f, numerics["resolved"])
        error = float(np.max(np.abs(ar_avg - ar_res)))
        shape = jaxves.initial_shape(case["nu"], 16)
        scale = fieldmodel.ripple_bound(shape, physics, f) / fieldmodel.RIPPLE_FACTOR
        auto = fieldmodel.choose(shape, physics, pulses.ac(f), T_END,
                                 jaxves.Numerics(n=16, field_tolerance=TOLERANCE))
        rows.append(dict(case, frequency=f, error=error, k=error / scale, bound=fieldmodel.RIPPLE_FACTOR * scale,
                         auto=auto, cpu_averaged=cpu_avg, cpu_resolved=cpu_res))
        print(rows[-1], flush=True)
    return rows


def period_rows():
    """Resolved AR error against steps per period (reference 128), sigma_r = 0.1, beta = 2."""
    physics = jaxves.Physics(beta=2.0, sigma_r=0.1)
    rows = []
    for f in (1.0, 4.0):
        base = jaxves.Numerics(n=16, dt=0.05, field_model="resolved", compile="optimised")
        ref, _ = run(physics, f, dataclasses.replace(base, steps_per_scale=128))
        for k in (8, 16, 32, 64):
            ar, cpu = run(physics, f, dataclasses.replace(base, steps_per_scale=k))
            rows.append(dict(frequency=f, steps_per_period=k, error=float(np.max(np.abs(ar - ref))), cpu=cpu))
            print(rows[-1], flush=True)
    return rows


def main():
    run(jaxves.Physics(), 1.0, jaxves.Numerics(n=16, dt=0.05, field_model="averaged", compile="optimised"))  # compile once
    rows, periods = model_rows(), period_rows()
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    out = os.path.join(HERE, "results", "field_models")
    with open(out + ".json", "w") as fh:
        json.dump(dict(date=stamp, machine=platform.node(), rows=rows, steps_per_period=periods), fh, indent=1)
    chosen = [r for r in rows if r["auto"] == "averaged"]
    saved = sum(r["cpu_resolved"] for r in chosen) / max(1e-9, sum(r["cpu_averaged"] for r in chosen))
    lines = [f"# Averaged against resolved AC model ({stamp})", "",
             f"Command: `python benchmarks/field_models.py` on {platform.node()} ({os.cpu_count()} cores). "
             f"n = 16, stress-free start, e = sin(2 pi f t), t_end = {T_END}; error = max over 61 times "
             "of |AR_averaged - AR_resolved|; K = error / (beta |T| / omega), |T| the largest 2-omega traction "
             "on the initial shape; bound = RIPPLE_FACTOR beta |T| / omega; auto = the choice of "
             f"`Numerics(field_model='auto', field_tolerance={TOLERANCE:g})`; CPU s without compile.", "",
             f"Largest K: {max(r['k'] for r in rows):.3f}; where the bound is <= 1e-2 (the range of the choice): "
             f"{max(r['k'] for r in rows if r['bound'] <= 1e-2):.3f} (RIPPLE_FACTOR = {fieldmodel.RIPPLE_FACTOR}); "
             f"error <= bound in {sum(r['error'] <= r['bound'] for r in rows)} of {len(rows)} runs; "
             f"'auto' chose averaged in {len(chosen)} runs, largest error there "
             f"{max([r['error'] for r in chosen], default=float('nan')):.2e}, CPU resolved / averaged there "
             f"{saved:.1f}x.", "",
             "| nu | beta | chi | sigma_r | eps_r | f | error | bound | K | auto | CPU averaged | CPU resolved |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['nu']:g} | {r['beta']:g} | {r['chi']:g} | {r['sigma_r']:g} | {r['eps_r']:g} | "
                     f"{r['frequency']:g} | {r['error']:.2e} | {r['bound']:.2e} | {r['k']:.3f} | {r['auto']} | "
                     f"{r['cpu_averaged']:.2f} | {r['cpu_resolved']:.2f} |")
    lines += ["", "## Steps per period of the resolved model (sigma_r = 0.1, beta = 2; reference 128)", "",
              "| f | steps per period | max AR error | CPU s |", "|---|---|---|---|"]
    lines += [f"| {r['frequency']:g} | {r['steps_per_period']} | {r['error']:.2e} | {r['cpu']:.2f} |" for r in periods]
    with open(out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
