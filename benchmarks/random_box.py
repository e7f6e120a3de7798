"""Random members of the whole parameter box at full length, with the default numerics.

A seeded sampler (``sample``) draws chi 1e-3..1, beta 0.3..10, sigma_r 0.01..100, lam 0.1..10,
eps_r 0.5..2 (log-uniform), nu 0.7..0.99 (uniform) and a pulse (DC, UP, BP or two-step, widths up
to 3 t_m); each member runs with ``jaxves.simulate`` to t = max(44, 4 t_m) at n = 24, dt = 0.05
(the phase maps' setting), and every completed member is rerun at n = 32, dt = 0.025: the
completion rate, the agreement of the final aspect ratio and of the transition sequence, the
stop messages of the failures and the cost.

    python benchmarks/random_box.py --members 50     # -> benchmarks/results/random_box.{md,json}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import integrate, pulses  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
LOG_UNIFORM = {"chi": (1e-3, 1.0), "beta": (0.3, 10.0), "sigma_r": (0.01, 100.0), "lam": (0.1, 10.0),
               "eps_r": (0.5, 2.0)}
NU = (0.7, 0.99)
KINDS = ("dc", "unipolar", "bipolar", "two_step")


def sample(seed: int) -> dict:
    """One member of the box: physics values and a pulse description (kind, widths in t_m, ratio)."""
    rng = np.random.default_rng(seed)
    member = {k: float(np.exp(rng.uniform(np.log(lo), np.log(hi)))) for k, (lo, hi) in LOG_UNIFORM.items()}
    member["nu"] = float(rng.uniform(*NU))
    member["kind"] = KINDS[int(rng.integers(len(KINDS)))]
    member["widths"] = [float(w) for w in rng.uniform(0.1, 3.0, 2)]
    member["ratio"] = float(rng.uniform(0.1, 0.9))
    return member


def build(member):
    """(Physics, Pulse, t_end) of a member."""
    physics = jaxves.Physics(**{k: member[k] for k in ("nu", "chi", "beta", "sigma_r", "lam", "eps_r")})
    t_m = float(physics.t_m)
    w1, w2 = (w * t_m for w in member["widths"])
    pulse = {"dc": lambda: pulses.dc(), "unipolar": lambda: pulses.unipolar(w1),
             "bipolar": lambda: pulses.bipolar(w1, w2),
             "two_step": lambda: pulses.two_step(w1, w2, member["ratio"])}[member["kind"]]()
    return physics, pulse, max(44.0, 4.0 * t_m)


def run(member, n, dt, rtol=0.0):
    physics, pulse, t_end = build(member)
    t0 = time.process_time()
    numerics = jaxves.Numerics(n=n, dt=dt, rtol=rtol, atol=rtol or 1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = jaxves.simulate(None, physics, pulse, t_end, numerics, save_every=t_end / 20, throw=False)
    return dict(status=int(res.status), message=res.message, t_reached=float(res.t[-1]), t_end=t_end,
                final_ar=float(res.aspect_ratio[-1]), sequence=res.sequence, peak=res.peak_resolution,
                sharpened=bool(res.warning), cpu=time.process_time() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=50)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--rtol", type=float, default=0.0,
                    help="error-controlled steps at n = 24 with this rtol = atol and largest step 0.5 "
                         "instead of dt = 0.05 (the finer rerun stays n = 32, dt = 0.025)")
    ap.add_argument("--out", default=None, help="output stem (default results/random_box, or "
                                                 "results/random_box_adaptive with --rtol)")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = os.path.join(HERE, "results", "random_box_adaptive" if args.rtol else "random_box")
    coarse = (24, 0.5, args.rtol) if args.rtol else (24, 0.05)
    rows = []
    for k in range(args.members):
        member = sample(args.seed + k)
        row = dict(member, seed=args.seed + k, coarse=run(member, *coarse))
        if row["coarse"]["status"] == 0:
            row["fine"] = run(member, 32, 0.025)
        rows.append(row)
        print(json.dumps(row), flush=True)
    done = [r for r in rows if r["coarse"]["status"] == 0]
    checked = [r for r in done if r["fine"]["status"] == 0]
    agree = [r for r in checked if abs(r["coarse"]["final_ar"] - r["fine"]["final_ar"]) <= 1e-2
             and r["coarse"]["sequence"] == r["fine"]["sequence"]]
    flagged = [r for r in done if r["coarse"]["sharpened"]]
    flagged_disagreeing = [r for r in flagged if r in checked and r not in agree]
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    command = "python benchmarks/random_box.py " + " ".join(sys.argv[1:] if argv is None else argv)
    with open(args.out + ".json", "w") as fh:
        json.dump(dict(date=stamp, command=command.strip(), machine=platform.node(), rows=rows), fh, indent=1)
    lines = [f"# Random members of the parameter box ({stamp})", "",
             f"Command: `{command.strip()}` on {platform.node()} ({os.cpu_count()} cores). Box: chi, beta, sigma_r, "
             "lam, eps_r log-uniform in [1e-3, 1], [0.3, 10], [0.01, 100], [0.1, 10], [0.5, 2]; nu uniform in "
             "[0.7, 0.99]; DC/UP/BP/two-step with widths 0.1-3 t_m; t_end = max(44, 4 t_m); n = 24, "
             + (f"error-controlled steps rtol = atol = {args.rtol:g} (largest step 0.5), " if args.rtol else "dt = 0.05, ")
             + "completed members rerun at n = 32, dt = 0.025 ('agree': final AR within 1e-2 and the same sequence).", "",
             f"Completed {len(done)} of {len(rows)}; fine rerun completed {len(checked)}, agreeing {len(agree)}; "
             f"flagged as sharpened (peak curvature x node spacing above integrate.SHARPENED_LIMIT = "
             f"{integrate.SHARPENED_LIMIT}: under-resolved) {len(flagged)} of the completed, {len(flagged_disagreeing)} "
             f"of the {len(checked) - len(agree)} that disagree; "
             f"CPU {sum(r['coarse']['cpu'] for r in rows):.0f} s coarse, "
             f"{sum(r['fine']['cpu'] for r in done):.0f} s fine.", "",
             "| seed | chi | beta | sigma_r | lam | eps_r | nu | pulse | t_end | status | t reached | AR | seq | "
             "peak | fine AR | fine seq | fine peak | message |", "|" + "---|" * 18]
    for r in rows:
        c, f = r["coarse"], r.get("fine", {})
        lines.append(f"| {r['seed']} | {r['chi']:.3g} | {r['beta']:.3g} | {r['sigma_r']:.3g} | {r['lam']:.3g} | "
                     f"{r['eps_r']:.3g} | {r['nu']:.3f} | {r['kind']} | {c['t_end']:.0f} | {c['status']} | "
                     f"{c['t_reached']:.4g} | {c['final_ar']:.4f} | {c['sequence']} | {c['peak']:.3f} | "
                     f"{f.get('final_ar', float('nan')):.4f} | {f.get('sequence', '')} | "
                     f"{f.get('peak', float('nan')):.3f} | "
                     f"{'' if c['status'] == 0 else c['message'][:60]} |")
    with open(args.out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines[:8]))


if __name__ == "__main__":
    main()
