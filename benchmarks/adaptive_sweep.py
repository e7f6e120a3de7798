"""Sweep throughput at equal accuracy: error-controlled steps against the phase map's fixed steps.

16 UP members (beta 0.8 ... 4 x width 2 ... 30, as benchmarks/speed.py section 4) at n = 24 to t = 44
on 2 host devices (``jaxves.runtime.use_host_devices``), run with

* fixed steps dt = 0.05 (the phase maps' setting),
* error-controlled steps, rtol = atol = 1e-6 and 1e-7, largest step 0.5,

each sweep twice (the second, compiled, gives simulations per hour of wall time), and a reference of
fixed steps dt = 0.0125 at the same n (time error 16x below dt = 0.05's for the second-order scheme).
Errors: the largest difference over the members of the saved aspect-ratio series (177 times) and of
the final aspect ratio from the reference's, and how many shape sequences match it.

    python benchmarks/adaptive_sweep.py     # -> benchmarks/results/adaptive_sweep.{md,json}
"""
from __future__ import annotations

from jaxves import runtime

runtime.use_host_devices(2)
runtime.configure(cache=False)

import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import pulses, sweep  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
GRID = dict(beta=np.linspace(0.8, 4.0, 4), width=np.linspace(2.0, 30.0, 4))
PHYSICS = jaxves.Physics(nu=0.9, chi=0.01, sigma_r=0.1)
T_END = 44.0
SETTINGS = {
    "fixed dt = 0.05": jaxves.Numerics(n=24, dt=0.05),
    "rtol = 1e-6": jaxves.Numerics(n=24, dt=0.5, rtol=1e-6, atol=1e-6, max_steps=20_000),
    "rtol = 1e-7": jaxves.Numerics(n=24, dt=0.5, rtol=1e-7, atol=1e-7, max_steps=20_000),
}
REFERENCE = jaxves.Numerics(n=24, dt=0.0125)


def run(numerics, folder, tag, repeats):
    """(dataset, [wall seconds of each sweep])."""
    walls = []
    for k in range(repeats):
        w0 = time.perf_counter()
        ds = sweep.run_sweep(PHYSICS, lambda width: pulses.unipolar(float(width)), GRID, T_END, numerics,
                             os.path.join(folder, f"{tag}-{k}.nc"), resume=False)
        walls.append(time.perf_counter() - w0)
    return ds, walls


def main():
    rows, record = [], {}
    with tempfile.TemporaryDirectory() as folder:
        ref, _ = run(REFERENCE, folder, "reference", 1)
        ref_series, ref_final = ref["aspect_ratio_series"].values, ref["final_aspect_ratio"].values
        for k, (name, numerics) in enumerate(SETTINGS.items()):
            ds, walls = run(numerics, folder, f"s{k}", 2)
            series_err = float(np.nanmax(np.abs(ds["aspect_ratio_series"].values - ref_series)))
            final_err = float(np.max(np.abs(ds["final_aspect_ratio"].values - ref_final)))
            same = int(np.sum(ds["sequence"].values == ref["sequence"].values))
            failed = int(np.sum(ds["status"].values != 0))
            steps = ds["steps"].values
            record[name] = dict(walls=walls, series_error=series_err, final_error=final_err, same_sequences=same,
                                failed=failed, steps_mean=float(steps.mean()), steps_max=int(steps.max()))
            rows.append([name, f"{steps.mean():.0f} / {steps.max()}", f"{walls[0]:.1f}", f"{walls[1]:.1f}",
                         f"{3600 * 16 / walls[1]:.0f}", f"{series_err:.1e}", f"{final_err:.1e}", f"{same} / 16",
                         str(failed)])
            print(rows[-1], flush=True)
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    lines = [f"# Sweep throughput at equal accuracy: error-controlled against fixed steps ({stamp})", "",
             f"Command: `python benchmarks/adaptive_sweep.py` on {platform.node()} ({os.cpu_count()} cores, "
             f"{platform.machine()}), {len(jax.devices())} host devices, jax {jax.__version__}. 16 UP members "
             "(beta 0.8-4 x width 2-30), nu = 0.9, chi = 0.01, sigma_r = 0.1, n = 24, t_end = 44; errors against "
             "fixed steps dt = 0.0125 at n = 24 (the time error only: the spatial error at n = 24 is common "
             "to all rows).", "",
             "| steps | steps per member, mean / max | first sweep wall s (compile + run) | second sweep wall s | "
             "simulations per hour | max AR series error | max final AR error | sequences as reference | "
             "failed |", "|---|---|---|---|---|---|---|---|---|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    stem = os.path.join(HERE, "results", "adaptive_sweep")
    with open(stem + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(stem + ".json", "w") as f:
        json.dump(dict(date=stamp, machine=platform.node(), results=record), f, indent=1)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
