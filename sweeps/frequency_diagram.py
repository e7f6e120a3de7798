"""Steady shape of a vesicle against the frequency of an AC field, with the period-averaged model.

For each conductivity ratio sigma_r the steady aspect ratio (at t_end, checked against
0.8 t_end) is computed for log-spaced frequencies in one ``jax.vmap`` of ``jaxves.solve``
over the frequency (``Numerics(field_model="averaged")``: the steps follow the shape, not
the period, so every member takes the same steps). Frequencies are cyclic, in units of
1 / t_c (t_c = a C_m / sigma_e); the axis also shows omega t_m (t_m = 1/2 + 1/sigma_r,
the membrane charging time of a sphere), around which the membrane stops following the field.

    python sweeps/frequency_diagram.py          # -> sweeps/results/frequency_diagram.{json,md,png}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure()

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import jaxves  # noqa: E402
from jaxves import pulses  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
SIGMA_R = (0.1, 0.5, 2.0, 10.0)


def steady_aspect_ratios(sigma_r, freqs, args):
    """(AR at t_end, AR at 0.8 t_end, final pole TMP amplitude) for every frequency (one vmap)."""
    numerics = jaxves.Numerics(n=args.n, dt=args.dt, field_model="averaged")
    shape = jaxves.initial_shape(args.nu, args.n)
    template = pulses.ac(1.0)
    n_steps = jaxves.plan_steps(jaxves.solver.field_drive(template, numerics)[0], args.t_end, numerics)
    ts = jnp.array([0.8 * args.t_end, args.t_end])

    def one(f):
        physics = jaxves.Physics(nu=args.nu, chi=args.chi, beta=args.beta, sigma_r=sigma_r, eps_r=args.eps_r)
        sol = jaxves.solve(shape, physics, pulses.ac(f), args.t_end, numerics, jaxves.SaveAt(ts=ts), n_steps=n_steps)
        return sol.ys["aspect_ratio"], sol.ys["tmp_pole"][-1], sol.status

    ar, tmp, status = jax.jit(jax.vmap(one))(jnp.asarray(freqs))
    return np.asarray(ar[:, 1]), np.asarray(ar[:, 0]), np.asarray(tmp), np.asarray(status)


def figure(rows, path):
    fig = Figure(figsize=(6.0, 3.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for row in rows:
        ax.semilogx(row["frequency"], row["aspect_ratio"], marker="o", ms=3, label=f"sigma_r = {row['sigma_r']:g}")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.text(ax.get_xlim()[0], 1.0, " prolate ", va="bottom", fontsize=8, color="0.4")
    ax.text(ax.get_xlim()[0], 1.0, " oblate ", va="top", fontsize=8, color="0.4")
    ax.set_xlabel("AC frequency f (units of 1 / t_c)")
    ax.set_ylabel("steady aspect ratio")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=160)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nu", type=float, default=0.9)
    ap.add_argument("--beta", type=float, default=4.0)
    ap.add_argument("--chi", type=float, default=0.01)
    ap.add_argument("--eps-r", type=float, default=1.0)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--dt", type=float, default=0.1)
    ap.add_argument("--t-end", type=float, default=40.0)
    ap.add_argument("--points", type=int, default=13)
    ap.add_argument("--f-range", type=float, nargs=2, default=(1e-3, 1e2))
    ap.add_argument("--out", default=os.path.join(HERE, "results", "frequency_diagram"))
    args = ap.parse_args(argv)
    freqs = np.geomspace(*args.f_range, args.points)
    rows = []
    for sigma_r in SIGMA_R:
        t0 = time.perf_counter()
        ar, ar_early, tmp, status = steady_aspect_ratios(sigma_r, freqs, args)
        rows.append(dict(sigma_r=sigma_r, frequency=freqs.tolist(), aspect_ratio=ar.tolist(),
                         steady_change=np.abs(ar - ar_early).tolist(), tmp_pole_amplitude=tmp.tolist(),
                         status=status.tolist(), seconds=time.perf_counter() - t0,
                         omega_t_m=(2 * np.pi * freqs * (0.5 + 1 / sigma_r)).tolist()))
        print(f"sigma_r = {sigma_r:g}: {rows[-1]['seconds']:.1f} s, AR {np.round(ar, 4).tolist()}", flush=True)
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    command = "python sweeps/frequency_diagram.py " + " ".join(sys.argv[1:] if argv is None else argv)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out + ".json", "w") as f:
        json.dump(dict(date=stamp, command=command, machine=platform.node(), settings=vars(args), rows=rows), f, indent=1)
    figure(rows, args.out + ".png")
    lines = [f"# Steady aspect ratio against AC frequency ({stamp})", "",
             f"Command: `{command.strip()}` on {platform.node()} ({os.cpu_count()} cores); averaged field model, "
             f"nu = {args.nu}, beta = {args.beta}, chi = {args.chi}, eps_r = {args.eps_r}, stress-free prolate start, "
             f"n = {args.n}, dt = {args.dt}, t_end = {args.t_end}. 'change' = |AR(t_end) - AR(0.8 t_end)| "
             "(how steady the shape is).", "",
             "| f (1/t_c) | " + " | ".join(f"AR, sigma_r = {r['sigma_r']:g} | change" for r in rows) + " |",
             "|---" * (1 + 2 * len(rows)) + "|"]
    for i, fr in enumerate(freqs):
        lines.append(f"| {fr:.3g} | " + " | ".join(f"{r['aspect_ratio'][i]:.4f} | {r['steady_change'][i]:.1e}"
                                                    for r in rows) + " |")
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
