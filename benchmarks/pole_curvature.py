"""The pole collapse near its stop: the mean curvature at the pole, the largest |H|, z at the pole, the
largest radius and the smallest tension at times approaching t* (BP(3 t_m, 3 t_m), beta = 4; the stop
time of benchmarks/stops.py), with error-controlled steps (rtol = 1e-7) at n = 64 and 96: whether the
shape converges in n up to the stop.

    python benchmarks/pole_curvature.py      # -> benchmarks/results/pole_curvature.md
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import datetime  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import pulses  # noqa: E402
from jaxves.geometry import Shape, geometry  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TIMES = np.unique(np.concatenate([np.linspace(31.5, 31.85, 8), 31.88 - np.geomspace(0.03, 2e-4, 12)]))


def rows(n):
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=4.0, sigma_r=0.1)
    width = 3 * float(physics.t_m)
    sol = jaxves.solve(jaxves.stress_free_shape(0.9, "prolate", n=32), physics, pulses.bipolar(width, width), 31.9,
                       jaxves.Numerics(n=n, dt=0.5, rtol=1e-7, atol=1e-7), jaxves.SaveAt(frames=TIMES))
    out = []
    for k, t in enumerate(TIMES):
        r, z = np.asarray(sol.frames["r"][k]), np.asarray(sol.frames["z"][k])
        if not np.isfinite(r).all():
            break
        curvature = np.asarray(geometry(Shape(r, z)).H)
        out.append((t, curvature[0], np.abs(curvature).max(), z[0], r.max(), float(np.min(sol.frames["tension"][k]))))
    return sol.message, out


def main():
    lines = [f"# The pole collapse near its stop ({datetime.datetime.now().isoformat(timespec='seconds')})", "",
             f"Command: `python benchmarks/pole_curvature.py` on {platform.node()}. BP(3 t_m, 3 t_m), beta = 4, "
             "rtol = atol = 1e-7; H: mean curvature (H_pole at the north pole), z_pole, r_max, the smallest tension.", ""]
    for n in (64, 96):
        message, table = rows(n)
        lines += [f"## n = {n}: {message}", "", "| t | H_pole | max abs H | z_pole | r_max | min tension |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {t:.5f} | {h:+.3f} | {m:.2f} | {z:.4f} | {r:.3f} | {s:.1f} |" for t, h, m, z, r, s in table]
        lines.append("")
        print("\n".join(lines), flush=True)
    with open(os.path.join(HERE, "results", "pole_curvature.md"), "w") as fh:
        fh.write("\n".join(lines))


if __name__ == "__main__":
    main()
