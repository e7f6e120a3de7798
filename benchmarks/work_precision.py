"""Work-precision of the time stepper: error against a converged reference versus CPU time.

Cases: UP(t_m) at beta = 2 (preset up-tm, t_end 44) and DC at beta = 4.6,
chi = 0.02 (preset conservation-beta4.6, t_end = t_m = 10.5), both from the
stress-free start. Grid: n in {16, 24, 32, 48} x dt in {0.2, 0.1, 0.05,
0.025, 0.0125} x scheme in {sbdf1, sbdf2}; sbdf2 also at dt = 0.00625,
0.003125, 0.0015625 for n in {24, 32} (--ext-dts, --ext-ns). The step restarts
with SBDF1 by itself where the field level jumps (before that, sbdf2 was only
first order for UP(t_m): measured slope 0.97 of the max AR error;
benchmarks/restart_order.py).

Reference: a Richardson extrapolation X_ref = X(h/2) + (X(h/2) - X(h))/(2^p - 1)
of two sbdf2 runs at n = 32 (--ref-n), h = 0.00125 (--ref-dt), p = 1
(--richardson-order): safe whether or not a first-order term is present, but
with sbdf2 now second order it leaves 2/3 of the correction as error (1.2e-5
in max AR for the DC case, 1.2e-6 for UP(t_m)); p = 2 removes it. The brief's reference (n = 64, dt = 0.005,
sbdf2) is checked against it: its temporal error (2e-4 in max AR for the
DC beta = 4.6 case) is too large for the 1e-4 target. Also reported:
|X(h/2) - X_ref| (size of the correction) and n = 32 against n = 64 at
dt = 0.005 (spatial error of the reference).
Errors: max over time of |AR - AR_ref| (reference interpolated linearly
onto each run's step times), |final AR - ref|, max over time of
|TMP_pole - ref|, and max |dA/A|, |dV/V| over the run.

Temporal order: least-squares slope of log(error) against log(dt) at n = 32
(spatially converged at these errors) against the reference, and pairwise.

Cost: CPU time (time.process_time) of the runs without compile. Every run
goes through ``jaxves.simulate`` (the core of ``jaxves.solve``); its compiled
chunk depends on n and the scheme, not on dt (``integrate.make_step`` drops the
step-planning fields of Numerics from the compiled step), so one compile per
(n, scheme) serves every dt and both cases. Dominated runs are skipped: sbdf1 at n >= 48 once its
error predicted from the previous (twice larger) dt by first order exceeds
three times the sbdf2 error at the same n and dt (equal cost per step, so
sbdf1 would cost twice as much for a larger error).

    python benchmarks/work_precision.py            # writes benchmarks/results/work_precision.{png,md,json}
    python benchmarks/work_precision.py --quick    # n 16/24, 3 dt values, short t_end, to /tmp

OpenBLAS is limited to one thread (see jaxves.runtime.limit_blas_threads), and so is XLA's CPU
thread pool (set JAXVES_XLA_THREADS=1 to keep the default pool): with the default two-thread pool on
this shared two-core machine the pool threads busy-wait, and a run's CPU time was seen to grow 4x.
"""
from __future__ import annotations

import os

from jaxves import runtime

# float64, one OpenBLAS thread, single-threaded XLA CPU pool (robust CPU timings on a shared machine)
runtime.configure(cache=False, xla_single_thread=True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import presets, validate  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
CASES = {"UP(t_m) beta=2": "up-tm", "DC beta=4.6 chi=0.02": "conservation-beta4.6"}
STEPS_PER_CHUNK = 100


def run_fixed(shape, physics, pulse, t_end, n, dt, scheme, rtol=0.0):
    """Per-step t, AR, TMP at the north pole, area, volume of a run (dict of numpy arrays), CPU and wall time
    (rtol > 0: error-controlled steps, rtol = atol, dt the largest step)."""
    numerics = jaxves.Numerics(n=n, dt=dt, scheme=scheme, rtol=rtol, atol=rtol if rtol else jaxves.Numerics.atol,
                               compile="optimised")  # one program per (n, scheme) for every dt: warm CPU times
    c0, w0 = time.process_time(), time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a failed run is reported in the table
        res = jaxves.simulate(shape, physics, pulse, t_end, numerics, save_every=t_end, throw=False,
                              steps_per_chunk=STEPS_PER_CHUNK)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    out = {k: np.asarray(getattr(res, k)) for k in ("t", "aspect_ratio", "tmp_pole", "area", "volume")}
    if res.status:
        out["message"] = res.message
    out.update(status=res.status, cpu=cpu, wall=wall, steps=res.metadata.get("steps", len(out["t"]) - 1))
    return out


def richardson(fine, coarse, order):
    """X_ref = X(h/2) + (X(h/2) - X(h)) / (2^order - 1) on the coarse run's times."""
    t = coarse["t"]
    ref = {"t": t}
    for k in ("aspect_ratio", "tmp_pole"):
        xf = np.interp(t, fine["t"], fine[k])
        ref[k] = xf + (xf - coarse[k]) / (2.0**order - 1.0)
    return ref


def errors(run, ref):
    if run["status"]:
        return dict(ar_err=math.nan, final_ar_err=math.nan, tmp_err=math.nan,
                    area_drift=float(np.max(np.abs(run["area"] / run["area"][0] - 1))),
                    volume_drift=float(np.max(np.abs(run["volume"] / run["volume"][0] - 1))))
    t = run["t"]
    ar_ref = np.interp(t, ref["t"], ref["aspect_ratio"])
    tmp_ref = np.interp(t, ref["t"], ref["tmp_pole"])
    return dict(ar_err=float(np.max(np.abs(run["aspect_ratio"] - ar_ref))),
                final_ar_err=float(abs(run["aspect_ratio"][-1] - ref["aspect_ratio"][-1])),
                tmp_err=float(np.max(np.abs(run["tmp_pole"] - tmp_ref))),
                area_drift=float(np.max(np.abs(run["area"] / run["area"][0] - 1))),
                volume_drift=float(np.max(np.abs(run["volume"] / run["volume"][0] - 1))))


def slope(dts, errs):
    dts, errs = np.asarray(dts, float), np.asarray(errs, float)
    ok = np.isfinite(errs) & (errs > 0)
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(dts[ok]), np.log(errs[ok]), 1)[0])


def fit(sel):
    """err = C dt^p over the smaller half of the dts of a series (asymptotic regime); cost per unit 1/dt."""
    sel = [r for r in sel if r["ar_err"] > 0]
    if len(sel) < 2:
        return None
    tail = sel[-max(2, len(sel) // 2):]
    d = np.log([r["dt"] for r in tail])
    e = np.log([r["ar_err"] for r in tail])
    p, logc = np.polyfit(d, e, 1)
    cost = float(np.median([r["cpu"] * r["dt"] for r in tail]))  # CPU s x dt (cost ~ 1/dt)
    return dict(p=float(p), C=float(np.exp(logc)), cpu_per_unit_dt=cost, n=tail[0]["n"],
                dts=[r["dt"] for r in tail])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ns", type=int, nargs="*", default=[16, 24, 32, 48])
    ap.add_argument("--dts", type=float, nargs="*", default=[0.2, 0.1, 0.05, 0.025, 0.0125])
    ap.add_argument("--schemes", nargs="*", default=["sbdf1", "sbdf2"])
    ap.add_argument("--ext-dts", type=float, nargs="*", default=[0.00625, 0.003125, 0.0015625])
    ap.add_argument("--ext-ns", type=int, nargs="*", default=[24, 32])
    ap.add_argument("--rtols", type=float, nargs="*", default=[1e-4, 1e-5, 1e-6, 1e-7],
                    help="error-controlled runs (rtol = atol, largest step --adaptive-dt), scheme 'adaptive'")
    ap.add_argument("--rtol-ns", type=int, nargs="*", default=[24, 32])
    ap.add_argument("--adaptive-dt", type=float, default=0.5)
    ap.add_argument("--ref-n", type=int, default=32)
    ap.add_argument("--ref-dt", type=float, default=0.00125, help="Richardson from ref-dt and ref-dt/2")
    ap.add_argument("--richardson-order", type=float, default=1.0,
                    help="assumed order of the reference runs' error; 1 removes a first-order term if present "
                         "(the committed results); 2 is exact for sbdf2 since the restart at switches")
    ap.add_argument("--check-n", type=int, default=64, help="the brief's reference, checked against ours")
    ap.add_argument("--check-dt", type=float, default=0.005)
    ap.add_argument("--order-n", type=int, default=32)
    ap.add_argument("--t-end-cap", type=float, default=None, help="cap the end times (quick runs)")
    ap.add_argument("--quick", action="store_true", help="tiny grid to /tmp/work_precision (smoke run)")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--replot", action="store_true", help="rewrite the .md and .png from the .json in --out (no runs)")
    args = ap.parse_args(argv)
    if args.replot:
        return replot(args)
    if args.quick:
        args.ns, args.dts, args.ref_n, args.ref_dt = [16, 24], [0.2, 0.1, 0.05], 24, 0.0125
        args.ext_dts, args.ext_ns, args.check_n, args.check_dt = [0.025], [24], 32, 0.025
        args.order_n, args.t_end_cap, args.out = 24, 12.0, "/tmp/work_precision"
        args.rtols, args.rtol_ns = [1e-4], [24]
    os.makedirs(args.out, exist_ok=True)
    log = lambda s: print(s, flush=True)  # noqa: E731
    load = os.getloadavg()
    started = datetime.datetime.now().isoformat(timespec="seconds")
    cpu_start, wall_start = time.process_time(), time.perf_counter()

    cases = {}
    for label, name in CASES.items():
        p = presets.get(name)
        t_end = p.t_end if args.t_end_cap is None else min(p.t_end, args.t_end_cap)
        cases[label] = dict(preset=p, physics=validate.physics_of(p), pulse=p.pulse, t_end=t_end,
                            shape=validate.initial_shape(p, 64))
    first = next(iter(cases.values()))

    compile_cost = {}

    def warm(n, scheme, rtol, label):
        # the fixed-step program serves both cases; the error-controlled one compiles per pulse kind
        program = (n, f"adaptive {cases[label]['preset'].name}" if rtol else scheme)
        if program not in compile_cost:
            c = cases[label] if rtol else first
            r = run_fixed(c["shape"], c["physics"], c["pulse"], STEPS_PER_CHUNK * 0.01, n, 0.01, scheme, rtol)
            compile_cost[program] = (r["cpu"], r["wall"])
            log(f"compile n={n} {program[1]}: {r['cpu']:.1f} s CPU, {r['wall']:.1f} s wall")

    def run(label, n, dt, scheme, rtol=0.0):
        warm(n, scheme, rtol, label)
        c = cases[label]
        r = run_fixed(c["shape"], c["physics"], c["pulse"], c["t_end"], n, dt, scheme, rtol)
        log(f"  {label:<22} n={n:<3} dt={dt:<9g} {scheme} rtol={rtol:g}: {r['steps']} steps, {r['cpu']:.1f} s CPU, "
            f"{r['wall']:.1f} s wall" + (f"  [{r['message']}]" if r["status"] else ""))
        return r

    # references: Richardson from (ref_n, ref_dt) and (ref_n, ref_dt / 2); checks
    refs, ref_checks = {}, {}
    for label in cases:
        coarse = run(label, args.ref_n, args.ref_dt, "sbdf2")
        fine = run(label, args.ref_n, args.ref_dt / 2, "sbdf2")
        refs[label] = richardson(fine, coarse, args.richardson_order)
        ref_checks[(label, f"correction |X(h/2) - X_ref|, n={args.ref_n}, h/2={args.ref_dt / 2:g}")] = dict(
            n=args.ref_n, dt=args.ref_dt / 2, **errors(fine, refs[label]), cpu=fine["cpu"])
        brief = run(label, args.check_n, args.check_dt, "sbdf2")
        ref_checks[(label, f"brief's reference n={args.check_n}, dt={args.check_dt:g} vs X_ref")] = dict(
            n=args.check_n, dt=args.check_dt, **errors(brief, refs[label]), cpu=brief["cpu"])
        same_dt = run(label, args.ref_n, args.check_dt, "sbdf2")
        ref_checks[(label, f"spatial: n={args.ref_n} vs n={args.check_n} at dt={args.check_dt:g}")] = dict(
            n=args.ref_n, dt=args.check_dt, **errors(same_dt, brief), cpu=same_dt["cpu"])

    plan = []  # (n, dt, scheme)
    for n in sorted(args.ns):
        for dt in sorted(args.dts, reverse=True):
            for scheme in sorted(args.schemes, key=lambda s_: s_ != "sbdf2"):  # sbdf2 first
                plan.append((n, dt, scheme))
        if n in args.ext_ns:
            plan += [(n, dt, "sbdf2") for dt in sorted(args.ext_dts, reverse=True)]

    rows = []
    for label in cases:
        ref = refs[label]
        for n, dt, scheme in plan:
            row = dict(case=label, n=n, dt=dt, scheme=scheme)
            prev = [r for r in rows if r["case"] == label and r["n"] == n and r["scheme"] == scheme
                    and abs(r["dt"] - 2 * dt) < 1e-12 and not r.get("skipped")]
            same2 = [r for r in rows if r["case"] == label and r["n"] == n and r["scheme"] == "sbdf2"
                     and abs(r["dt"] - dt) < 1e-12 and not r.get("skipped")]
            if (scheme == "sbdf1" and n >= 48 and prev and same2 and math.isfinite(prev[0]["ar_err"])
                    and math.isfinite(same2[0]["ar_err"]) and prev[0]["ar_err"] / 2 > 3 * same2[0]["ar_err"]):
                row.update(skipped=True, reason=f"dominated: predicted sbdf1 error {prev[0]['ar_err'] / 2:.2g} "
                                                f"> 3 x sbdf2 error {same2[0]['ar_err']:.2g} at equal cost")
                log(f"  skip {label} n={n} dt={dt} {scheme}: {row['reason']}")
                rows.append(row)
                continue
            r = run(label, n, dt, scheme)
            row.update(errors(r, ref), cpu=r["cpu"], wall=r["wall"], steps=r["steps"], status=r["status"],
                       message=r.get("message", "ok"))
            rows.append(row)
        for n in sorted(args.rtol_ns):
            for rtol in sorted(args.rtols, reverse=True):
                r = run(label, n, args.adaptive_dt, "sbdf2", rtol)
                rows.append(dict(case=label, n=n, dt=args.adaptive_dt, scheme="adaptive", rtol=rtol,
                                 **errors(r, ref), cpu=r["cpu"], wall=r["wall"], steps=r["steps"], status=r["status"],
                                 message=r.get("message", "ok")))

    # orders at order_n against the reference
    orders = {}
    for label in cases:
        for scheme in args.schemes:
            sel = sorted([r for r in rows if r["case"] == label and r["scheme"] == scheme and r["n"] == args.order_n
                          and not r.get("skipped") and r["status"] == 0], key=lambda r: -r["dt"])
            if not sel:
                continue
            dts_ = [r["dt"] for r in sel]
            orders[(label, scheme)] = dict(
                ar=slope(dts_, [r["ar_err"] for r in sel]),
                final=slope(dts_, [r["final_ar_err"] for r in sel]),
                tmp=slope(dts_, [r["tmp_err"] for r in sel]),
                dts=dts_,
                pairwise=[(r1["dt"], r2["dt"], math.log(r1["ar_err"] / r2["ar_err"]) / math.log(r1["dt"] / r2["dt"]))
                          for r1, r2 in zip(sel, sel[1:]) if r1["ar_err"] > 0 and r2["ar_err"] > 0],
                fit=fit(sel),
            )

    # cheapest settings per target; where none reaches it, an estimate from the fit at order_n
    targets = {}
    for label in cases:
        for tol in (1e-2, 1e-3, 1e-4):
            ok = [r for r in rows if r["case"] == label and not r.get("skipped") and r["status"] == 0
                  and r["ar_err"] <= tol]
            best = min(ok, key=lambda r: r["cpu"]) if ok else None
            est = {}
            for scheme in ("sbdf2",):
                f = orders.get((label, scheme), {}).get("fit")
                if f:
                    dt_need = (tol / f["C"]) ** (1.0 / f["p"])
                    est[scheme] = dict(dt=dt_need, cpu=f["cpu_per_unit_dt"] / dt_need, p=f["p"], C=f["C"])
            targets[(label, tol)] = dict(best=best, estimate=est)

    total_cpu, total_wall = time.process_time() - cpu_start, time.perf_counter() - wall_start
    meta = dict(date=started, machine=f"{platform.platform()}, {os.cpu_count()} CPUs",
                load_average_at_start=load, command="python benchmarks/work_precision.py " + " ".join(sys.argv[1:]),
                blas=f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
                     f"XLA_FLAGS='{os.environ.get('XLA_FLAGS', '')}'",
                reference=dict(n=args.ref_n, dt=args.ref_dt / 2, coarse_dt=args.ref_dt, scheme="sbdf2",
                               order=args.richardson_order,
                               method=f"Richardson X(h/2) + (X(h/2) - X(h))/(2^{args.richardson_order:g} - 1)"),
                t_end={k: c["t_end"] for k, c in cases.items()},
                compile={f"n={n} {s}": v for (n, s), v in compile_cost.items()},
                total_cpu_s=total_cpu, total_wall_s=total_wall)
    with open(os.path.join(args.out, "work_precision.json"), "w") as fh:
        json.dump(dict(meta=meta, rows=rows,
                       orders={f"{k[0]} | {k[1]}": v for k, v in orders.items()},
                       targets={f"{k[0]} | {k[1]:g}": v for k, v in targets.items()},
                       reference_checks={f"{k[0]} | {k[1]}": v for k, v in ref_checks.items()}),
                  fh, indent=1, default=float)
    figure(rows, cases, args, os.path.join(args.out, "work_precision.png"))
    write_md(rows, orders, targets, ref_checks, meta, args, os.path.join(args.out, "work_precision.md"))
    log(f"total {total_cpu:.0f} s CPU, {total_wall:.0f} s wall; wrote {args.out}/work_precision.*")


def replot(args):
    with open(os.path.join(args.out, "work_precision.json")) as fh:
        data = json.load(fh)
    split = lambda k: tuple(k.split(" | ", 1))  # noqa: E731
    orders = {split(k): v for k, v in data["orders"].items()}
    targets = {(split(k)[0], float(split(k)[1])): v for k, v in data["targets"].items()}
    ref_checks = {split(k): v for k, v in data["reference_checks"].items()}
    cases = {k: dict(t_end=v) for k, v in data["meta"]["t_end"].items()}
    figure(data["rows"], cases, args, os.path.join(args.out, "work_precision.png"))
    write_md(data["rows"], orders, targets, ref_checks, data["meta"], args, os.path.join(args.out, "work_precision.md"))
    print(f"rewrote {args.out}/work_precision.md and .png from the json")


def figure(rows, cases, args, path):
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from jaxves import plot

    with matplotlib.rc_context(plot.STYLE):
        fig = Figure(figsize=(9.5, 6.8), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(2, len(cases), squeeze=False)
        styles = (("sbdf1", "--", "s", None), ("sbdf2", "-", "o", None), ("adaptive", ":", "^", None))
        for j, label in enumerate(cases):
            for i, (key, name) in enumerate((("ar_err", r"max$_t$ |AR $-$ AR$_{ref}$|"),
                                            ("tmp_err", r"max$_t$ |TMP$_{pole}$ $-$ ref|"))):
                ax = axes[i, j]
                for k, n in enumerate(sorted(args.ns)):
                    for scheme, ls, mk, colour in styles:
                        sel = sorted([r for r in rows if r["case"] == label and r["n"] == n and r["scheme"] == scheme
                                      and not r.get("skipped") and r["status"] == 0], key=lambda r: r["cpu"])
                        if sel:
                            ax.loglog([r["cpu"] for r in sel], [max(r[key], 1e-16) for r in sel], ls=ls, marker=mk,
                                      ms=3.5, color=colour or f"C{sorted(args.ns).index(n)}",
                                      label=f"n={n} {scheme}")
                if key == "ar_err":
                    for tol in (1e-2, 1e-3, 1e-4):
                        ax.axhline(tol, color="0.75", lw=0.6, zorder=0)
                ax.set_xlabel("CPU time of the run (s, compile excluded)")
                ax.set_ylabel(name)
                ax.set_title(f"{label}, t_end={cases[label]['t_end']:g}", loc="left")
                ax.grid(True, which="major", lw=0.3, color="0.85")
            axes[0, j].legend(ncol=2, fontsize=6)
        fig.suptitle(f"jaxves work-precision; reference: Richardson from n={args.ref_n}, dt={args.ref_dt:g} and "
                     f"{args.ref_dt / 2:g}; dt from 0.2 down and rtol = atol from 1e-4 down, left to right",
                     fontsize=9)
        fig.savefig(path, dpi=150)


def _e(x):
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.2e}"


def write_md(rows, orders, targets, ref_checks, meta, args, path):
    L = ["# Work-precision of jaxves", "",
         f"Generated {meta['date']} by `{meta['command']}`.",
         f"Machine: {meta['machine']}, load average at start {meta['load_average_at_start'][0]:.2f}; "
         f"{meta['blas']}. Total {meta['total_cpu_s']:.0f} s CPU, {meta['total_wall_s']:.0f} s wall.", "",
         f"Reference: {meta['reference'].get('method', 'Richardson 2 X(h/2) - X(h)')} of sbdf2 runs at n = "
         f"{meta['reference']['n']}, h = {meta['reference'].get('coarse_dt', args.ref_dt):g} "
         "(the n = 64, dt = 0.005 run has a temporal error of 2e-4 in the DC case, too large for the 1e-4 target; "
         "see 'Accuracy of the reference'). Errors: max over time of "
         "|AR - AR_ref| (reference interpolated onto the run's step times), |final AR - ref|, max over time of "
         "|TMP_pole - ref|; drifts are max over the run of |A/A0 - 1|, |V/V0 - 1|. CPU = time.process_time of the "
         "run, compile excluded (runs through jaxves.simulate; one compiled program per (n, scheme), reused for "
         "every dt and both cases; the error-controlled program compiles once per n and pulse kind, its drive being "
         "part of the program's structure). The step restarts with SBDF1 where the level jumps; before that, sbdf2 was "
         "first order here (slope 0.97 of the max AR error for UP(t_m)). End times: "
         + ", ".join(f"{k}: {v:g}" for k, v in meta["t_end"].items()) + ".", "",
         "## Cheapest settings for a target max |AR - AR_ref|", "",
         "| case | target | n | dt | scheme | CPU s | max AR err | final AR err | TMP err | max dA/A | max dV/V |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (label, tol), t in targets.items():
        r = t["best"]
        est = "; ".join(f"{s_}: dt ~ {e['dt']:.2g}, ~{e['cpu']:.3g} s CPU (fit C dt^p, p = {e['p']:.2f})"
                        for s_, e in t["estimate"].items())
        if r is None:
            L.append(f"| {label} | {tol:g} | not reached in the grid | | | | | | | | estimate at n = {args.order_n}: {est} |")
        else:
            scheme = f"adaptive, rtol = {r['rtol']:g}" if r["scheme"] == "adaptive" else r["scheme"]
            L.append(f"| {label} | {tol:g} | {r['n']} | {r['dt']:g} | {scheme} | {r['cpu']:.2f} | {_e(r['ar_err'])} | "
                     f"{_e(r['final_ar_err'])} | {_e(r['tmp_err'])} | {_e(r['area_drift'])} | {_e(r['volume_drift'])} |")
    L += ["", "## Temporal convergence order", "",
          f"At n = {args.order_n} (spatially converged at these error levels, see the spatial check), against the "
          "reference: least-squares slope of log(error) vs log(dt) over all dt of the series, the fit C dt^p over its "
          "smaller half (asymptotic), and pairwise slopes of the max AR error.", "",
          "| case | scheme | dt range | order, max AR err | order, final AR | order, TMP | asymptotic fit (max AR err) | "
          "pairwise (max AR err) |", "|---|---|---|---|---|---|---|---|"]
    for (label, scheme), o in orders.items():
        pw = ", ".join(f"{a:g}->{b:g}: {p:.2f}" for a, b, p in o["pairwise"])
        f = o["fit"]
        ft = f"p = {f['p']:.2f}, C = {f['C']:.3g}" if f else "n/a"
        L.append(f"| {label} | {scheme} | {max(o['dts']):g} - {min(o['dts']):g} | {o['ar']:.2f} | {o['final']:.2f} | "
                 f"{o['tmp']:.2f} | {ft} | {pw} |")
    adaptive = [r for r in rows if r["scheme"] == "adaptive"]
    if adaptive:
        L += ["", "## Error-controlled steps: achieved against requested", "",
              "rtol = atol (the local error per step, RMS over the nodes of the shape and the TMP, jaxves.adaptive), "
              "largest step dt; the achieved error is the max over time of |AR - AR_ref| (a global error).", "",
              "| case | n | rtol | accepted steps | CPU s | max AR err | max AR err / rtol | status |",
              "|---|---|---|---|---|---|---|---|"]
        for r in adaptive:
            ratio = r["ar_err"] / r["rtol"] if math.isfinite(r["ar_err"]) else math.nan
            L.append(f"| {r['case']} | {r['n']} | {r['rtol']:g} | {r['steps']} | {r['cpu']:.2f} | {_e(r['ar_err'])} | "
                     f"{ratio:.3g} | {r['message']} |")
    L += ["", "## Accuracy of the reference", "",
          "| case | check | max AR err | final AR err | TMP err | CPU s |", "|---|---|---|---|---|---|"]
    for (label, tag), r in ref_checks.items():
        L.append(f"| {label} | {tag.replace('|', chr(92) + '|')} | {_e(r['ar_err'])} | {_e(r['final_ar_err'])} | {_e(r['tmp_err'])} | {r['cpu']:.1f} |")
    L += ["", "## All runs", "",
          "| case | n | dt | scheme | steps | CPU s | max AR err | final AR err | TMP err | max dA/A | max dV/V | status |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("skipped"):
            L.append(f"| {r['case']} | {r['n']} | {r['dt']:g} | {r['scheme']} | | | skipped: {r['reason']} | | | | | |")
        else:
            scheme = f"adaptive, rtol = atol = {r['rtol']:g}" if r["scheme"] == "adaptive" else r["scheme"]
            L.append(f"| {r['case']} | {r['n']} | {r['dt']:g} | {scheme} | {r['steps']} | {r['cpu']:.2f} | "
                     f"{_e(r['ar_err'])} | {_e(r['final_ar_err'])} | {_e(r['tmp_err'])} | {_e(r['area_drift'])} | "
                     f"{_e(r['volume_drift'])} | {r['message']} |")
    L += ["", "Compile (CPU s, wall s) per program: "
          + ", ".join(f"{k}: {v[0]:.1f}/{v[1]:.1f}" for k, v in meta["compile"].items()), "",
          "![work-precision](work_precision.png)"]
    with open(path, "w") as fh:
        fh.write("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
