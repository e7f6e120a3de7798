"""Smooth waveforms against closed forms, and the averaged AC model against resolved runs.

1. A sphere at rest (beta = 0, sigma_r = 1, t_m = 1.5, n = 16) charges under sin(2 pi 0.1 t) and
   exp(-t / 3): the pole TMP at 20 times in [0.5, 10] against Schwan's law (the closed forms of
   tests/test_waveforms.py) at dt = 0.04 and 0.02, the observed order, and the Richardson
   extrapolation of the two.
2. The aspect ratio of the averaged model (dt = 0.05) against the resolved one (32 steps per
   period) for sigma_r = 0.1, beta = 2, n = 16, at 61 times to t = 6: the largest difference, when
   it happens, and the difference at t = 6, for f = 1, 2, 4, 8 / t_c.

    python benchmarks/waveform_convergence.py    # -> benchmarks/results/waveform_convergence.md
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

HERE = os.path.dirname(os.path.abspath(__file__))
T_M = 1.5


def sphere_tmp(pulse, dt, ts):
    physics = jaxves.Physics(nu=0.99, chi=1.0, beta=0.0, sigma_r=1.0)
    numerics = jaxves.Numerics(n=16, dt=dt, steps_per_scale=4)  # dt, not the waveform, sets the step
    return np.asarray(jaxves.solve(jaxves.sphere(16), physics, pulse, 10.0, numerics, jaxves.SaveAt(ts=ts)).ys["tmp_pole"])


def closed_form_rows():
    ts = np.linspace(0.5, 10.0, 20)
    w = 2 * np.pi * 0.1
    cases = {
        "ac, f = 0.1": (pulses.ac(0.1), 1.5 * (np.sin(w * ts) - w * T_M * np.cos(w * ts) + w * T_M * np.exp(-ts / T_M))
                        / (1 + (w * T_M) ** 2)),
        "exponential, tau = 3": (pulses.exponential(3.0), 1.5 * 3.0 / (3.0 - T_M) * (np.exp(-ts / 3.0) - np.exp(-ts / T_M))),
    }
    rows = []
    for name, (pulse, exact) in cases.items():
        coarse, fine = (sphere_tmp(pulse, dt, ts) for dt in (0.04, 0.02))
        e_c, e_f = np.max(np.abs(coarse - exact)), np.max(np.abs(fine - exact))
        rows.append(f"| {name} | {e_c:.2e} | {e_f:.2e} | {np.log2(e_c / e_f):.2f} | "
                    f"{np.max(np.abs(fine + (fine - coarse) / 3 - exact)):.2e} |")
    return rows


def averaged_rows():
    shape = jaxves.initial_shape(0.9, 16)
    physics = jaxves.Physics(beta=2.0, sigma_r=0.1)
    ts = np.linspace(0, 6, 61)
    rows = []
    for f in (1.0, 2.0, 4.0, 8.0):
        ar = [np.asarray(jaxves.solve(shape, physics, pulses.ac(f), 6.0, jaxves.Numerics(n=16, dt=0.05, field_model=m),
                                      jaxves.SaveAt(ts=ts)).ys["aspect_ratio"]) for m in ("averaged", "resolved")]
        d = np.abs(ar[0] - ar[1])
        rows.append(f"| {f:g} | {d.max():.2e} | {ts[d.argmax()]:.1f} | {d[-1]:.1e} |")
    return rows


def main():
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    lines = [f"# Waveforms against closed forms; averaged against resolved AC model ({stamp})", "",
             f"Command: `python benchmarks/waveform_convergence.py` on {platform.node()} ({os.cpu_count()} cores).", "",
             "## Pole TMP of a sphere at rest against Schwan's law (max over 20 times)", "",
             "| waveform | error dt = 0.04 | error dt = 0.02 | order | Richardson |", "|---|---|---|---|---|",
             *closed_form_rows(), "",
             "## Aspect ratio, averaged (dt = 0.05) against resolved (32 steps per period), sigma_r = 0.1, beta = 2", "",
             "| f (1/t_c) | max difference | at t | difference at t = 6 |", "|---|---|---|---|", *averaged_rows()]
    out = os.path.join(HERE, "results", "waveform_convergence.md")
    with open(out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
