"""Robustness at the edges of the parameter space.

Each case changes one thing from the seed's baseline (nu 0.9, chi 0.01,
beta 2, sigma_r 0.1, lam 1, eps_r 1, DC field, stress-free prolate start)
and runs at n = 32, dt = 0.05 (sbdf2) to full length, t = max(44, 4 t_m). A case is fine when
it either runs to the end with area and volume drift inside the documented
tolerance, or stops with a clear Result.message. The documented tolerance is
Numerics.max_area_drift = max_volume_drift = 1e-2 (a run past it stops); the
table also marks drifts above 1e-3.

    python benchmarks/extremes.py       # writes benchmarks/results/extremes.md (+ .json)
"""
from __future__ import annotations

import os

from jaxves import runtime

# float64, one OpenBLAS thread, single-threaded XLA CPU pool (robust CPU timings on a shared machine)
runtime.configure(cache=False, xla_single_thread=True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import pulses  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
BASE = dict(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1, lam=1.0, eps_r=1.0)
TOL, WARN = 1e-2, 1e-3

# name -> (physics changes, pulse factory, note[, numerics overrides]); each runs to t = max(44, 4 t_m)
CASES = {
    "chi=0.001": (dict(chi=0.001), pulses.dc, "10x softer than the seed's lower limit"),
    "chi=1": (dict(chi=1.0), pulses.dc, "stiff membrane, bending time 1"),
    "beta=5": (dict(beta=5.0), pulses.dc, ""),
    "beta=10": (dict(beta=10.0), pulses.dc, ""),
    "beta=10, dt=0.0125": (dict(beta=10.0), pulses.dc, "the message's remedy: smaller dt", dict(dt=0.0125)),
    "beta=10, n=48": (dict(beta=10.0), pulses.dc, "the message's other remedy: larger n", dict(n=48)),
    "nu=0.7": (dict(nu=0.7), pulses.dc, "strongly deflated"),
    "nu=0.99": (dict(nu=0.99), pulses.dc, "nearly spherical"),
    "sigma_r=0.01": (dict(sigma_r=0.01), pulses.dc, "t_m = 100.5"),
    "sigma_r=100": (dict(sigma_r=100.0), pulses.dc, "t_m = 0.51"),
    "lam=0.1": (dict(lam=0.1), pulses.dc, "double layer on"),
    "lam=10": (dict(lam=10.0), pulses.dc, "double layer on"),
    "eps_r=2": (dict(eps_r=2.0), pulses.dc, ""),
    "UP(0.1)": (dict(), lambda: pulses.unipolar(0.1), "very short pulse (two steps at dt = 0.05)"),
    "UP(40)": (dict(), lambda: pulses.unipolar(40.0), "very long pulse"),
    "BP(0.1,0.1)": (dict(), lambda: pulses.bipolar(0.1, 0.1), "very short bipolar pulse"),
}


def run(name, n, dt, scheme):
    changes, pulse_fn, note, *over = CASES[name]
    n, dt = (over[0].get("n", n), over[0].get("dt", dt)) if over else (n, dt)
    params = {**BASE, **changes}
    physics = jaxves.Physics(**{k: jnp.asarray(v, dtype=jnp.float64) for k, v in params.items()})
    t_end = max(44.0, 4.0 * float(physics.t_m))  # full length: the relaxation after the pulse included
    c0, w0 = time.process_time(), time.perf_counter()
    row = dict(case=name, note=note, t_end=t_end, physics=params, n=n, dt=dt, scheme=scheme)
    try:
        shape = jaxves.stress_free_shape(params["nu"], "prolate", n=max(n, 32))
        c_shape = time.process_time() - c0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = jaxves.simulate(shape, physics, pulse_fn(), t_end, numerics=jaxves.Numerics(n=n, dt=dt, scheme=scheme),
                                  throw=False)
        area, vol = np.asarray(res.area), np.asarray(res.volume)
        row.update(status=res.status, message=res.message, t_last=float(res.t[-1]),
                   sequence=res.sequence, final_ar=float(res.aspect_ratio[-1]),
                   min_ar=float(np.min(res.aspect_ratio)), max_ar=float(np.max(res.aspect_ratio)),
                   dA=float(np.max(np.abs(area / area[0] - 1))), dV=float(np.max(np.abs(vol / vol[0] - 1))),
                   shape_cpu=c_shape)
    except Exception as exc:  # an exception is a failure mode too: record it
        row.update(status=-1, message=f"exception {type(exc).__name__}: {exc}", t_last=float("nan"),
                   traceback=traceback.format_exc()[-2000:])
    row.update(cpu=time.process_time() - c0, wall=time.perf_counter() - w0)
    if row["status"] == 0:
        drift = max(row["dA"], row["dV"])
        row["outcome"] = "ran to end" + (", drift > 1e-3" if drift > WARN else "")
        row["fine"] = drift <= TOL
    elif row["status"] > 0:
        row["outcome"] = f"stopped at t = {row['t_last']:.4g}"
        row["fine"] = bool(row["message"]) and row["message"] != "ok"
    else:
        row["outcome"] = "exception"
        row["fine"] = False
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--dt", type=float, default=0.05)
    ap.add_argument("--scheme", default="sbdf2")
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    args = ap.parse_args(argv)
    load = os.getloadavg()
    date = datetime.datetime.now().isoformat(timespec="seconds")
    rows = []
    for name in args.cases:
        r = run(name, args.n, args.dt, args.scheme)
        rows.append(r)
        print(f"{name:<14} {r['outcome']:<28} {r['message'][:90]:<90} "
              f"dA {r.get('dA', float('nan')):.1e} dV {r.get('dV', float('nan')):.1e} cpu {r['cpu']:.1f} s",
              flush=True)
    os.makedirs(args.out, exist_ok=True)
    meta = dict(date=date, machine=f"{platform.platform()}, {os.cpu_count()} CPUs", load_average_at_start=load,
                command="python benchmarks/extremes.py " + " ".join(sys.argv[1:] if argv is None else argv),
                blas=f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
                     f"XLA_FLAGS='{os.environ.get('XLA_FLAGS', '')}'")
    with open(os.path.join(args.out, "extremes.json"), "w") as fh:
        json.dump(dict(meta=meta, rows=rows), fh, indent=1, default=float)
    L = ["# jaxves at the edges of the parameter space", "",
         f"Generated {date} by `{meta['command']}` on {meta['machine']} (load average at start "
         f"{load[0]:.2f}; {meta['blas']}).", "",
         f"Baseline: {', '.join(f'{k} = {v:g}' for k, v in BASE.items())}, DC field, stress-free prolate start; "
         f"n = {args.n}, dt = {args.dt}, {args.scheme} unless the table says otherwise. Each case changes one thing. Fine = ran to the end with "
         f"max |dA/A| and |dV/V| below the documented stop threshold (Numerics.max_area_drift = max_volume_drift "
         f"= {TOL:g}), or stopped with a clear Result.message. CPU includes the stress-free shape solve and any "
         "compile (cases share one compiled program per (n, dt) and viscosity-ratio path).", "",
         "| case | note | n, dt | t_end | outcome | message | sequence | AR min / final | max \\|dA/A\\| | max \\|dV/V\\| | "
         "CPU s | fine |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ar = f"{r['min_ar']:.3f} / {r['final_ar']:.3f}" if "min_ar" in r else ""
        L.append(f"| {r['case']} | {r['note']} | {r['n']}, {r['dt']:g} | {r['t_end']:g} | {r['outcome']} | {r['message']} | "
                 f"{r.get('sequence', '')} | {ar} | {r.get('dA', float('nan')):.1e} | {r.get('dV', float('nan')):.1e} | "
                 f"{r['cpu']:.1f} | {'yes' if r['fine'] else 'NO'} |")
    bad = [r for r in rows if not r["fine"]]
    L += ["", f"{len(rows) - len(bad)} of {len(rows)} cases fine."
          + ("" if not bad else " Not fine: " + ", ".join(r["case"] for r in bad) + ".")]
    with open(os.path.join(args.out, "extremes.md"), "w") as fh:
        fh.write("\n".join(L) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
