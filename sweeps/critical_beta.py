"""Critical field strength beta_c of the POP transition in a DC field, by batched bisection.

Seed parameters: nu = 0.9, chi = 0.01, sigma_r = 0.1, lam = 1, stress-free
prolate start, DC field, t_end = 44; the seed reports beta_c = 1.01.

Below beta_c the vesicle stays prolate (sequence 'P'); above it goes oblate
and back (POP). beta_c is the root of f(beta) = min_t ratio(t; beta) - 1 for
two definitions of the ratio (they differ near beta_c, where the poles dimple
deeply):

* ``aspect``: total height over diameter, (max z - min z) / (2 max r)
  (``scalars['aspect_ratio']``, jaxves.geometry.aspect_ratio, the package's default; the key ``beta_c``);
* ``pole``: pole-to-pole length over diameter (``scalars['pole_ratio']``);
  pole <= aspect, so its beta_c is lower.

Each round evaluates ``--points`` betas in one batched call (jaxves.sweep with
a fixed chunk size, so one compiled program per resolution): at the first
resolution round 1 spans the initial bracket (ends included); at the others
each definition starts with ``points / 2`` betas across its previous beta_c
+- ``--window`` (moved if the root is not inside). Later rounds put
``points / 2`` equally spaced betas inside each definition's current bracket,
which shrinks by a factor points / 2 + 1 per round, until both are narrower
than ``--tol``. The final value is the secant (linear)
interpolation of f between the bracket ends; the bracket half-width bounds
the bisection error. This is repeated at several (n, dt) for convergence.

    python sweeps/critical_beta.py                                    # default resolutions
    python sweeps/critical_beta.py --resolutions 16:0.1 16:0.05 --rounds 3

Writes sweeps/results/critical_beta.json (``beta_c``: aspect-ratio definition at
the finest resolution, plus every resolution's brackets, evaluations and
timings) and critical_beta.md; the sweep files of each round go to
sweeps/results/critical_beta_runs/.
"""
from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import io, pulses, sweep  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
DEFINITIONS = {"aspect": "min_aspect_ratio", "pole": "min_pole_ratio"}
SEED_BETA_C = 1.01


def parse_resolution(text: str):
    n, dt = text.split(":")
    return int(n), float(dt)


def bracket_of(evals: dict, key: str):
    """(lo, f_lo, hi, f_hi, monotone) from {beta: {'aspect': f, 'pole': f}}: the first + to - sign change."""
    betas = sorted(b for b, v in evals.items() if np.isfinite(v[key]))
    f = np.asarray([evals[b][key] for b in betas])
    if len(betas) == 0:
        return None
    neg = np.nonzero(f < 0)[0]
    if neg.size == 0 or neg[0] == 0:
        return None
    k = int(neg[0])
    changes = int(np.sum(np.diff(np.sign(f)) != 0))
    return betas[k - 1], float(f[k - 1]), betas[k], float(f[k]), changes == 1


def secant(lo, f_lo, hi, f_hi):
    return lo + (hi - lo) * f_lo / (f_lo - f_hi)


def window_points(evals: dict, key: str, window, half: int):
    """Next betas for one definition: inside its bracket if there is one, else across a shifted window."""
    br = bracket_of(evals, key)
    if br is not None:
        return list(np.linspace(br[0], br[2], half + 2)[1:-1]), window
    lo, hi = window
    done = [b for b, v in evals.items() if np.isfinite(v[key])]
    inside = [b for b in done if lo - 1e-12 <= b <= hi + 1e-12]
    if inside:  # evaluated without a sign change: move the window towards the root
        span = hi - lo
        above = all(evals[b][key] > 0 for b in inside)  # still prolate throughout: the root is higher
        lo, hi = (hi, hi + 2 * span) if above else (max(1e-3, lo - 2 * span), lo)
    return list(np.linspace(lo, hi, half)), (lo, hi)


def solve(n, dt, args, physics, run_dir, guess=None):
    """Batched bisection at one resolution; returns the record of the rounds.

    guess: {definition: beta_c} from another resolution; the first round then
    spans guess +- args.window for each definition instead of args.bracket.
    """
    numerics = jaxves.Numerics(n=n, dt=dt)
    evals = {}  # beta -> {'aspect': f, 'pole': f, 'status': s, 'sequence': ..}
    rounds = []
    started = time.time()
    half = args.points // 2
    if guess:
        windows = {k: (guess[k] - args.window, guess[k] + args.window) for k in DEFINITIONS}
    else:
        windows = {k: tuple(args.bracket) for k in DEFINITIONS}
    record = dict(n=n, dt=dt, rounds=rounds, initial_windows={k: list(v) for k, v in windows.items()})
    for r in range(args.rounds):
        if r == 0 and not guess:
            betas = np.linspace(*args.bracket, args.points)
        else:
            betas = []
            for key in DEFINITIONS:
                pts, windows[key] = window_points(evals, key, windows[key], half)
                betas += pts
            betas = np.asarray(betas)
        t0 = time.time()
        path = os.path.join(run_dir, f"critical_beta_n{n}_dt{dt:g}_round{r}.nc")
        resumed = os.path.exists(path) and int(io.load_sweep(path).attrs.get("complete", 0)) == 1
        ds = sweep.run_sweep(physics, pulses.dc, {"beta": betas}, args.t_end, numerics, path,
                             product=False, chunk_size=args.points, resume=True)
        seconds = time.time() - t0
        for i, b in enumerate(betas):
            ok = int(ds["status"][i]) == 0
            evals[float(b)] = dict(
                aspect=float(ds["min_aspect_ratio"][i]) - 1.0 if ok else np.nan,
                pole=float(ds["min_pole_ratio"][i]) - 1.0 if ok else np.nan,
                status=int(ds["status"][i]), sequence=str(ds["sequence"][i].values),
                sequence_pole=str(ds["sequence_pole"][i].values))
        state = {}
        for key in DEFINITIONS:
            br = bracket_of(evals, key)
            state[key] = None if br is None else dict(lo=br[0], hi=br[2], f_lo=br[1], f_hi=br[3], monotone=br[4],
                                                      estimate=secant(*br[:4]))
        rounds.append(dict(betas=[float(b) for b in betas], seconds=round(seconds, 1), resumed=resumed, brackets=state,
                           failed=int(np.sum(ds["status"].values != 0))))
        print(f"n={n} dt={dt:g} round {r}: {len(betas)} betas in {seconds:.0f} s; "
              + "; ".join(f"{k}: " + ("no bracket" if v is None else f"[{v['lo']:.5f}, {v['hi']:.5f}] -> "
                                       f"{v['estimate']:.5f}") for k, v in state.items()), flush=True)
        if all(v is not None and v["hi"] - v["lo"] < args.tol for v in state.values()):
            break
    for key in DEFINITIONS:
        b = rounds[-1]["brackets"][key]
        record[f"beta_c_{key}"] = None if b is None else b["estimate"]
        record[f"bracket_{key}"] = None if b is None else [b["lo"], b["hi"]]
    record["evaluations"] = {f"{b:.6f}": v for b, v in sorted(evals.items())}
    record["seconds"] = round(time.time() - started, 1)
    record["resumed"] = all(r["resumed"] for r in rounds)  # read back from an earlier run: seconds is not its cost
    return record


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--resolutions", type=parse_resolution, nargs="+",
                   default=[(16, 0.1), (16, 0.05), (16, 0.025), (24, 0.05), (32, 0.05), (32, 0.025)],
                   help="N:DT pairs (the last one is the reported beta_c)")
    p.add_argument("--best", type=parse_resolution, default=None, help="resolution of the reported beta_c "
                                                                       "(default: the last of --resolutions)")
    p.add_argument("--bracket", nargs=2, type=float, default=(0.7, 1.3))
    p.add_argument("--points", type=int, default=8, help="betas per round (one batched call)")
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--window", type=float, default=0.03,
                   help="after the first resolution, start each definition at its previous beta_c +- window")
    p.add_argument("--tol", type=float, default=5e-3, help="stop when both brackets are narrower")
    p.add_argument("--t-end", type=float, default=44.0)
    p.add_argument("--out-dir", default=os.path.join(HERE, "results"))
    args = p.parse_args(argv)
    if args.points < 4 or args.points % 2:
        p.error("--points must be even and >= 4")
    run_dir = os.path.join(args.out_dir, "critical_beta_runs")
    os.makedirs(run_dir, exist_ok=True)
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=1.0, sigma_r=0.1, lam=1.0)
    started = time.time()
    records, guess = [], None
    for n, dt in args.resolutions:
        rec = solve(n, dt, args, physics, run_dir, guess)
        records.append(rec)
        if rec["beta_c_aspect"] is not None and rec["beta_c_pole"] is not None:
            guess = {"aspect": rec["beta_c_aspect"], "pole": rec["beta_c_pole"]}
    best_res = tuple(args.best) if args.best else tuple(args.resolutions[-1])
    best = next(r for r in records if (r["n"], r["dt"]) == best_res)
    out = dict(
        beta_c=best["beta_c_aspect"], beta_c_pole=best["beta_c_pole"],
        definition="root of min_t aspect_ratio(t) - 1, aspect_ratio = (max z - min z) / (2 max r) "
                   "(beta_c_pole: pole-to-pole length / (2 max r))",
        best_resolution=dict(n=best_res[0], dt=best_res[1]), bracket=best["bracket_aspect"],
        bracket_pole=best["bracket_pole"], seed_beta_c=SEED_BETA_C,
        setup=dict(nu=0.9, chi=0.01, sigma_r=0.1, lam=1.0, pulse="DC", t_end=args.t_end,
                   start="stress-free prolate", scheme="sbdf2"),
        method=f"batched bisection: {args.points} betas per round in one batched call ({args.points // 2} per "
               f"definition after the first round), up to {args.rounds} rounds or brackets < {args.tol}, secant "
               f"interpolation in the final bracket; later resolutions start from the previous beta_c +- {args.window}",
        convergence=[dict(n=r["n"], dt=r["dt"], beta_c_aspect=r["beta_c_aspect"], beta_c_pole=r["beta_c_pole"],
                          bracket_aspect=r["bracket_aspect"], bracket_pole=r["bracket_pole"], seconds=r["seconds"],
                          resumed=r["resumed"])
                     for r in records],
        runs=records, date=datetime.datetime.now().isoformat(timespec="seconds"), machine=platform.node(),
        command="python sweeps/critical_beta.py " + " ".join(sys.argv[1:] if argv is None else argv),
        total_seconds=round(time.time() - started, 1))
    out.update(richardson(out["convergence"], best_res))
    with open(os.path.join(args.out_dir, "critical_beta.json"), "w") as f:
        json.dump(out, f, indent=1)
    with open(os.path.join(args.out_dir, "critical_beta.md"), "w") as f:
        f.write(markdown(out))
    print(json.dumps(out["convergence"], indent=1))
    print(f"beta_c = {out['beta_c']:.5f} (aspect), {out['beta_c_pole']:.5f} (pole); seed {SEED_BETA_C}")
    return 0


def richardson(convergence, best_res):
    """dt -> 0 extrapolation (SBDF2: order 2) from the best n at dt and 2 dt, if both were run."""
    n, dt = best_res
    by = {(c["n"], c["dt"]): c for c in convergence}
    coarse = by.get((n, 2 * dt))
    if coarse is None:
        return {}
    fine = by[(n, dt)]
    out = {}
    for key in DEFINITIONS:
        a, b = fine[f"beta_c_{key}"], coarse[f"beta_c_{key}"]
        if a is not None and b is not None:
            out[f"beta_c_{key}_dt0"] = a + (a - b) / 3.0
    return {"richardson_dt0": dict(n=n, dts=[dt, 2 * dt], order=2, **out)} if out else {}


def markdown(o) -> str:
    lines = [f"# Critical beta of the POP transition (DC) — {o['date']}", "",
             f"Command `{o['command']}` on {o['machine']}, total {o['total_seconds']:.0f} s. "
             f"Setup: {o['setup']}. Method: {o['method']}.", "",
             f"**beta_c = {o['beta_c']:.4f}** (total-height aspect ratio; n = {o['best_resolution']['n']}, "
             f"dt = {o['best_resolution']['dt']}), beta_c(pole-to-pole) = {o['beta_c_pole']:.4f}; "
             f"seed: {o['seed_beta_c']}.", "",
             "| n | dt | beta_c (aspect) | bracket | beta_c (pole) | bracket | seconds |", "|---|---|---|---|---|---|---|"]
    for c in o["convergence"]:
        def fmt(x):
            return "—" if x is None else f"{x:.5f}"

        def fb(b):
            return "—" if b is None else f"[{b[0]:.5f}, {b[1]:.5f}]"

        secs = f"{c['seconds']:.0f}" + (" (resumed from files)" if c.get("resumed") else "")
        lines.append(f"| {c['n']} | {c['dt']:g} | {fmt(c['beta_c_aspect'])} | {fb(c['bracket_aspect'])} | "
                     f"{fmt(c['beta_c_pole'])} | {fb(c['bracket_pole'])} | {secs} |")
    if "richardson_dt0" in o:
        r = o["richardson_dt0"]
        lines += ["", f"Richardson extrapolation dt -> 0 (order 2, n = {r['n']}, dt = {r['dts']}): aspect "
                      f"{r.get('beta_c_aspect_dt0', float('nan')):.5f}, pole {r.get('beta_c_pole_dt0', float('nan')):.5f}."]
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
