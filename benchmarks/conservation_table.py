"""The seed's conservation table (paper.json conservation_table_beta4.6), recomputed.

DC field, nu = 0.9, chi = 0.02, beta = 4.6, sigma_r = 0.1, lam = 1, stress-free
start; no area or volume correction of any kind. Percent |A - A0|/A0 and
|V - V0|/V0 at t = t_m/10, t_m/2, t_m for several n at dt = 0.005 (SBDF2),
next to the seed's rows (dt = 1e-5).

Run: python benchmarks/conservation_table.py   (writes benchmarks/results/conservation.md)
"""
import json
import platform
import time
from datetime import date
from pathlib import Path

import numpy as np

import jaxves
from jaxves import pulses, runtime

runtime.configure(cache=False)  # float64, one OpenBLAS thread (the n = 48 step matrix is above its threading size)

SEED_ROWS = {100: ([0.02, 0.0031, 0.0092], [0.0491, 0.0467, 0.0524]),
             220: ([0.0041, 0.0006, 0.0019], [0.0089, 0.0098, 0.0101]),
             300: ([0.002, 0.0002, 0.0009], [0.0046, 0.0046, 0.0034])}


def run(n, dt):
    physics = jaxves.Physics(nu=0.9, chi=0.02, beta=4.6, sigma_r=0.1)
    t_m = float(physics.t_m)
    shape = jaxves.stress_free_shape(0.9, "prolate", n=max(n, 32))
    start = time.process_time()
    res = jaxves.simulate(shape, physics, pulses.dc(), t_m, jaxves.Numerics(n=n, dt=dt), save_every=t_m / 10)
    cpu = time.process_time() - start
    t = np.asarray(res.t)
    idx = [int(np.argmin(np.abs(t - f * t_m))) for f in (0.1, 0.5, 1.0)]
    dA = 100 * np.abs(np.asarray(res.area)[idx] / float(res.area[0]) - 1)
    dV = 100 * np.abs(np.asarray(res.volume)[idx] / float(res.volume[0]) - 1)
    return dA.tolist(), dV.tolist(), cpu


def main():
    rows = []
    for n, dt in [(32, 0.005), (48, 0.005), (64, 0.005), (32, 0.0025)]:
        dA, dV, cpu = run(n, dt)
        rows.append(dict(n=n, dt=dt, dA=dA, dV=dV, cpu_s=cpu))
        print(rows[-1], flush=True)
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    lines = ["# Conservation table (seed's beta = 4.6 case), no area/volume correction", "",
             f"Date {date.today()}, machine {platform.platform()} ({platform.processor() or 'cpu'}), "
             "command `python benchmarks/conservation_table.py`.", "",
             "| code | N (nodes) | dt | dA/A % at t_m/10, t_m/2, t_m | dV/V % at t_m/10, t_m/2, t_m | CPU s |",
             "|---|---|---|---|---|---|"]
    for n, (dA, dV) in SEED_ROWS.items():
        lines.append(f"| seed | {n} | 1e-5 | {', '.join(map(str, dA))} | {', '.join(map(str, dV))} | |")
    for r in rows:
        lines.append(f"| jaxves | {r['n'] + 1} | {r['dt']} | {', '.join(f'{x:.1e}' for x in r['dA'])} | "
                     f"{', '.join(f'{x:.1e}' for x in r['dV'])} | {r['cpu_s']:.0f} |")
    lines += ["", "Target (issue): |dA|/A <= 2e-4 % and |dV|/V <= 3e-4 % (ten times better than the seed's N = 300 row) with dt >= 1e-3."]
    (out / "conservation.md").write_text("\n".join(lines) + "\n")
    (out / "conservation.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
