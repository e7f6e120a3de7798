"""Why runs stop: the resolution (curvature x node spacing, ``integrate.resolution``) at the stop of
runs that finer steps rescue and of runs that they do not, and whether the remedy each message names
works.

1. Time-step stops: BP(w, w) reversals with a short graded window (0.2) or dt = 0.1 at n = 24
   (benchmarks/results/reversal_steps.md: window 1 at dt = 0.05 completes them).
2. The members of ``random_box`` that stop at the default settings, rerun at n = 24, 32, 48 (dt = 0.05)
   until one completes: the stop time against n tells a resolution limit (it moves or goes away) from a
   singular event of the model (it converges).
3. The pole collapse of BP(3 t_m, 3 t_m) at beta = 4 (``pole_collapse.py``) with error-controlled steps
   (rtol = 1e-7) at n = 48, 64, 96.
4. The strongly deflated vesicle of ``extremes.py`` (nu = 0.7, DC, beta = 2) at n = 32 and 48, dt = 0.05 and
   0.0125, and with rtol = 1e-6.

    python benchmarks/stops.py      # -> benchmarks/results/stops.{md,json}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402


import jaxves  # noqa: E402
from jaxves import integrate, pulses  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import random_box  # noqa: E402

BOX_FAILURES = (2027, 2055, 2069, 2074)  # the members of `random_box.py --members 50` that stop


def stop_row(label, shape, physics, pulse, t_end, numerics):
    t0 = time.process_time()
    sol = jaxves.solve(shape, physics, pulse, t_end, numerics)
    return dict(case=label, n=numerics.n, dt=numerics.dt, rtol=numerics.rtol, status=int(sol.status),
                stop=float(sol.fail_time), resolution=float(integrate.resolution(sol.state.shape)),
                message=sol.message, cpu=time.process_time() - t0)


def main():
    rows = []
    for beta, width in ((3.0, 2.0), (4.0, 1.0), (4.0, 3.0)):
        physics = jaxves.Physics(nu=0.9, chi=0.01, beta=beta, sigma_r=0.1)
        w = width * float(physics.t_m)
        for label, numerics in (("window 0.2", jaxves.Numerics(n=24, dt=0.05, switch_window=0.2)),
                                ("dt 0.1", jaxves.Numerics(n=24, dt=0.1)),
                                ("window 1, dt 0.05", jaxves.Numerics(n=24, dt=0.05))):
            rows.append(stop_row(f"reversal beta {beta:g}, BP({width:g} t_m, {width:g} t_m), {label}",
                                 jaxves.initial_shape(0.9, 24), physics, pulses.bipolar(w, w), 2 * w + 2, numerics))
            print(rows[-1], flush=True)
    for seed in BOX_FAILURES:
        physics, pulse, t_end = random_box.build(random_box.sample(seed))
        for n in (24, 32, 48):
            rows.append(stop_row(f"random member {seed} ({pulse.describe()})", jaxves.initial_shape(float(physics.nu), n),
                                 physics, pulse, t_end, jaxves.Numerics(n=n, dt=0.05)))
            print(rows[-1], flush=True)
            if rows[-1]["status"] == 0:
                break
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=4.0, sigma_r=0.1)
    w = 3 * float(physics.t_m)
    for n in (48, 64, 96):
        rows.append(stop_row("pole collapse BP(3 t_m, 3 t_m), beta 4", jaxves.stress_free_shape(0.9, "prolate", n=32),
                             physics, pulses.bipolar(w, w), 32.5,
                             jaxves.Numerics(n=n, dt=0.5, rtol=1e-7, atol=1e-7, max_steps=200_000)))
        print(rows[-1], flush=True)
    physics = jaxves.Physics(nu=0.7, chi=0.01, beta=2.0, sigma_r=0.1)
    for numerics in (jaxves.Numerics(n=32, dt=0.05), jaxves.Numerics(n=32, dt=0.0125), jaxves.Numerics(n=48, dt=0.05),
                     jaxves.Numerics(n=32, dt=0.5, rtol=1e-6, atol=1e-6)):
        rows.append(stop_row("deflated nu 0.7, DC, beta 2", jaxves.stress_free_shape(0.7, "prolate", n=32), physics,
                             pulses.dc(), 44.0, numerics))
        print(rows[-1], flush=True)
    write(rows)


def write(rows):
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    out = os.path.join(HERE, "results", "stops")
    with open(out + ".json", "w") as fh:
        json.dump(dict(date=stamp, machine=platform.node(), rows=rows), fh, indent=1)
    lines = [f"# Why runs stop ({stamp})", "",
             f"Command: `python benchmarks/stops.py` on {platform.node()} ({os.cpu_count()} cores). Resolution: "
             "max over the nodes of curvature x node spacing of the last good state (`integrate.resolution`); a "
             f"drift stop above {integrate.RESOLUTION_LIMIT} is STATUS_RESOLUTION ({integrate.STATUS_RESOLUTION}: "
             "'increase n'), below it STATUS_AREA / STATUS_VOLUME (2, 3: 'reduce dt').", "",
             "| case | n | dt or rtol | status | stopped at | resolution | CPU s |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        step = f"rtol {r['rtol']:g}" if r["rtol"] else f"{r['dt']:g}"
        stop = f"{r['stop']:.4f}" if r["status"] else "completed"
        lines.append(f"| {r['case']} | {r['n']} | {step} | {r['status']} | {stop} | {r['resolution']:.2f} | {r['cpu']:.0f} |")
    with open(out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
