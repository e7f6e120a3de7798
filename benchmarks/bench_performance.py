"""Performance: compile versus run time of jaxves.simulate, and the cost of the seed's setting.

1. UP(t_m) at beta = 2 (preset up-tm) to t = 44 at the cheapest setting whose
   aspect ratio is within 1e-3 of the converged curve (read from
   benchmarks/results/work_precision.json, target 1e-3; --n/--dt/--scheme
   override): the first call of jaxves.simulate (compile + run) and a second,
   identical call (run only), CPU (time.process_time) and wall time each.
2. The seed's setting, N = 220 elements and dt = 1e-5: n must be a multiple
   of 4 in jaxves, so n = 224; a few hundred steps (--seed-steps) timed on a
   second call give the cost per unit simulated time, compared with ours.
3. Time per step against n (dt irrelevant), second calls, and the effect of
   multi-threaded OpenBLAS on this shared machine (subprocesses with
   OPENBLAS_NUM_THREADS unset and = 1; see jaxves.runtime.limit_blas_threads).

    python benchmarks/bench_performance.py      # writes benchmarks/results/performance.md (+ .json)
"""
from __future__ import annotations

import os
import sys

if "--child" not in sys.argv:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy/scipy load OpenBLAS

import jax  # noqa: E402

from jaxves import runtime  # noqa: E402

runtime.limit_xla_threads()  # single-threaded XLA CPU kernels, as the other benchmarks (before any computation)
jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import presets  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")


def timed(fn):
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def simulate(shape, physics, pulse, t_end, n, dt, scheme, save_every=None, **numerics):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return jaxves.simulate(shape, physics, pulse, t_end,
                               numerics=jaxves.Numerics(n=n, dt=dt, scheme=scheme, compile="optimised", **numerics),
                               save_every=save_every, throw=False)


def per_step(n, steps, dt=0.05):
    """(compile+run, run) CPU and wall seconds per step of a DC beta = 2 run of ``steps`` steps (second call)."""
    p = presets.get("dc-beta2")
    shape = jaxves.stress_free_shape(0.9, "prolate", n=64)  # simulate resamples it to n
    physics = p.make_physics()
    t_end = steps * dt
    first, c1, w1 = timed(lambda: simulate(shape, physics, p.pulse, t_end, n, dt, "sbdf2", save_every=dt))
    second, c2, w2 = timed(lambda: simulate(shape, physics, p.pulse, t_end, n, dt, "sbdf2", save_every=dt))
    assert np.array_equal(np.asarray(first.aspect_ratio), np.asarray(second.aspect_ratio))
    k = len(second.t) - 1
    return dict(n=n, steps=k, first_cpu=c1, first_wall=w1, cpu_per_step=c2 / k, wall_per_step=w2 / k,
                status=second.message)


def child(args):
    """Subprocess entry: per-step cost at one n in the inherited environment; prints JSON."""
    print(json.dumps(per_step(args.child_n, args.child_steps)))


def child_end_to_end(args):
    """Subprocess entry: what a user's fresh process pays for UP(t_m) (stress-free start, first
    simulate), with the persistent compilation cache of $JAXVES_CACHE_DIR; prints JSON."""
    cache = runtime.enable_compilation_cache()
    p = presets.get("up-tm")
    shape, sf_cpu, sf_wall = timed(lambda: jaxves.stress_free_shape(0.9, "prolate", n=max(args.child_n, 32)))
    res, c, w = timed(lambda: simulate(shape, p.make_physics(), p.pulse, p.t_end, args.child_n, args.child_dt,
                                       args.child_scheme))
    print(json.dumps(dict(cache=cache, stress_free_cpu=sf_cpu, stress_free_wall=sf_wall, simulate_cpu=c,
                          simulate_wall=w, total_wall=sf_wall + w, final_ar=float(res.aspect_ratio[-1]))))


def end_to_end(n, dt, scheme):
    """Fresh processes: cache off, then an empty cache (cold: compiles and stores), then the same cache (warm)."""
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, cache in (("no cache", "off"), ("cold cache", tmp), ("warm cache", tmp)):
            env = dict(os.environ, JAXVES_CACHE_DIR=cache)
            w0 = time.perf_counter()
            proc = subprocess.run([sys.executable, __file__, "--child-e2e", "--child-n", str(n), "--child-dt", str(dt),
                                   "--child-scheme", scheme], env=env, capture_output=True, text=True)
            process_wall = time.perf_counter() - w0
            try:
                r = json.loads(proc.stdout.strip().splitlines()[-1])
            except (IndexError, json.JSONDecodeError):
                r = dict(error=proc.stderr[-500:])
            r.update(label=label, process_wall=process_wall)
            rows.append(r)
    return rows


def cheapest_setting(tol=1e-3, case="UP(t_m) beta=2"):
    """The cheapest (CPU) work-precision run of ``case`` with max |AR - AR_ref| <= tol that
    jaxves.simulate can reproduce (sbdf1/sbdf2; 'sbdf2-restart' is not a simulate option)."""
    path = os.path.join(RESULTS, "work_precision.json")
    with open(path) as fh:
        data = json.load(fh)
    ok = [r for r in data["rows"] if r["case"] == case and not r.get("skipped") and r["status"] == 0
          and r["scheme"] in jaxves.config.SCHEMES and r["ar_err"] <= tol]
    if not ok:
        raise SystemExit(f"{path}: no sbdf1/sbdf2 setting reaches {tol:g} for {case}; pass --n/--dt/--scheme")
    row = min(ok, key=lambda r: r["cpu"])
    return row["n"], row["dt"], row["scheme"], row, data["meta"]["reference"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int)
    ap.add_argument("--dt", type=float)
    ap.add_argument("--scheme")
    ap.add_argument("--seed-n", type=int, default=224, help="220 is not a multiple of 4")
    ap.add_argument("--seed-dt", type=float, default=1e-5)
    ap.add_argument("--seed-steps", type=int, default=300)
    ap.add_argument("--step-ns", type=int, nargs="*", default=[16, 32, 48, 64, 128])
    ap.add_argument("--blas-n", type=int, default=48)
    ap.add_argument("--out", default=RESULTS)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--child-n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--child-steps", type=int, default=100, help=argparse.SUPPRESS)
    ap.add_argument("--child-e2e", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--child-dt", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--child-scheme", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args)
    if args.child_e2e:
        return child_end_to_end(args)

    load = os.getloadavg()
    date = datetime.datetime.now().isoformat(timespec="seconds")
    command = "python benchmarks/bench_performance.py " + " ".join(sys.argv[1:])
    log = lambda s: print(s, flush=True)  # noqa: E731
    source = "command line"
    wp_row, ref = None, None
    if args.n is None:
        n, dt, scheme, wp_row, ref = cheapest_setting()
        source = "work_precision.json (cheapest run with max |AR - AR_ref| <= 1e-3)"
    else:
        n, dt, scheme = args.n, args.dt or 0.05, args.scheme or "sbdf2"
    if args.n is not None and (args.dt is None or args.scheme is None):
        raise SystemExit("give --n, --dt and --scheme together")

    p = presets.get("up-tm")
    physics = p.make_physics()
    shape, sf_cpu, sf_wall = timed(lambda: jaxves.stress_free_shape(0.9, "prolate", n=max(n, 32)))
    log(f"stress-free shape: {sf_cpu:.1f} s CPU, {sf_wall:.1f} s wall")
    first, c1, w1 = timed(lambda: simulate(shape, physics, p.pulse, p.t_end, n, dt, scheme))
    log(f"up-tm n={n} dt={dt} {scheme}: first call {c1:.1f} s CPU / {w1:.1f} s wall")
    second, c2, w2 = timed(lambda: simulate(shape, physics, p.pulse, p.t_end, n, dt, scheme))
    log(f"  second call {c2:.2f} s CPU / {w2:.2f} s wall; sequence {second.sequence}, final AR "
        f"{float(second.aspect_ratio[-1]):.4f}")
    same = bool(np.array_equal(np.asarray(first.aspect_ratio), np.asarray(second.aspect_ratio)))
    steps = len(second.t) - 1
    ours = dict(n=n, dt=dt, scheme=scheme, steps=steps, first_cpu=c1, first_wall=w1, second_cpu=c2, second_wall=w2,
                compile_cpu=c1 - c2, compile_wall=w1 - w2, cpu_per_time=c2 / p.t_end, wall_per_time=w2 / p.t_end,
                sequence=second.sequence, final_ar=float(second.aspect_ratio[-1]), identical=same,
                stress_free_cpu=sf_cpu, stress_free_wall=sf_wall)

    # a user's fresh process, with and without the persistent compilation cache
    e2e = end_to_end(n, dt, scheme)
    for r in e2e:
        log(f"fresh process, {r['label']}: " + (f"stress-free {r['stress_free_wall']:.1f} s + simulate "
            f"{r['simulate_wall']:.1f} s = {r['total_wall']:.1f} s wall (process {r['process_wall']:.1f} s)"
            if "total_wall" in r else r.get("error", "")))

    # the seed's setting
    sn, sdt, k = args.seed_n, args.seed_dt, args.seed_steps
    sshape = jaxves.stress_free_shape(0.9, "prolate", n=64)  # simulate resamples it to n = 224
    t_seed = k * sdt
    # equal steps of the seed's dt (switch_window = 0): the graded window after t = 0 would make the steps of
    # this 0.003 time-unit run dt/20, and the cost per unit time is what is compared
    s1, sc1, sw1 = timed(lambda: simulate(sshape, physics, p.pulse, t_seed, sn, sdt, "sbdf2", save_every=t_seed / 10,
                                          switch_window=0.0))
    log(f"seed setting n={sn} dt={sdt}: first call ({k} steps) {sc1:.1f} s CPU / {sw1:.1f} s wall")
    s2, sc2, sw2 = timed(lambda: simulate(sshape, physics, p.pulse, t_seed, sn, sdt, "sbdf2", save_every=t_seed / 10,
                                          switch_window=0.0))
    ks = len(s2.t) - 1
    log(f"  second call {sc2:.2f} s CPU / {sw2:.2f} s wall ({ks} steps, {s2.message})")
    seed = dict(n=sn, dt=sdt, steps=ks, first_cpu=sc1, first_wall=sw1, second_cpu=sc2, second_wall=sw2,
                cpu_per_step=sc2 / ks, wall_per_step=sw2 / ks, cpu_per_time=sc2 / (ks * sdt),
                wall_per_time=sw2 / (ks * sdt), status=s2.message,
                projected_cpu_44=sc2 / (ks * sdt) * 44.0)

    # per-step cost against n
    steps_table = []
    for nn in args.step_ns:
        r = per_step(nn, 100)
        steps_table.append(r)
        log(f"per step n={nn}: {1e3 * r['cpu_per_step']:.2f} ms CPU, {1e3 * r['wall_per_step']:.2f} ms wall")

    # OpenBLAS threads
    blas = []
    for label, env_value in (("default (unset)", None), ("1", "1")):
        env = dict(os.environ)
        env.pop("OPENBLAS_NUM_THREADS", None)
        if env_value is not None:
            env["OPENBLAS_NUM_THREADS"] = env_value
        proc = subprocess.run([sys.executable, __file__, "--child", "--child-n", str(args.blas_n)], env=env,
                              capture_output=True, text=True)
        try:
            r = json.loads(proc.stdout.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            r = dict(error=proc.stderr[-500:])
        r["openblas_threads"] = label
        blas.append(r)
        if "cpu_per_step" in r:
            log(f"n={args.blas_n} OPENBLAS_NUM_THREADS={label}: {1e3 * r['cpu_per_step']:.1f} ms CPU/step, "
                f"{1e3 * r['wall_per_step']:.1f} ms wall/step")

    data = dict(date=date, machine=dict(platform=platform.platform(), processor=platform.processor(),
                                        cpu_count=os.cpu_count(), load_average_at_start=load,
                                        jax=jax.__version__, blas=f"OPENBLAS_NUM_THREADS="
                                                                   f"{os.environ.get('OPENBLAS_NUM_THREADS')}, XLA_FLAGS='"
                                                                   f"{os.environ.get('XLA_FLAGS', '')}'"),
                command=command, setting_source=source, work_precision_row=wp_row, reference=ref,
                ours=ours, end_to_end=e2e, seed=seed, per_step=steps_table, openblas=blas,
                ratio_cpu_per_time=seed["cpu_per_time"] / ours["cpu_per_time"],
                ratio_wall_per_time=seed["wall_per_time"] / ours["wall_per_time"])
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "performance.json"), "w") as fh:
        json.dump(data, fh, indent=1, default=float)
    write_md(data, os.path.join(args.out, "performance.md"))
    log(f"ratio seed/ours per unit simulated time: {data['ratio_cpu_per_time']:.3g} (CPU), "
        f"{data['ratio_wall_per_time']:.3g} (wall)")


def write_md(d, path):
    o, s, m = d["ours"], d["seed"], d["machine"]
    L = ["# jaxves performance", "",
         f"- Date: {d['date']}",
         f"- Machine: {m['platform']}, {m['processor'] or 'x86_64'}, {m['cpu_count']} CPUs (shared with other jobs), "
         f"load average at start {m['load_average_at_start'][0]:.2f} {m['load_average_at_start'][1]:.2f} "
         f"{m['load_average_at_start'][2]:.2f}; JAX {m['jax']} on CPU, float64; {m['blas']}",
         f"- Command: `{d['command']}`",
         "- CPU = time.process_time of this process (all threads); wall = time.perf_counter. On this shared 2-core "
         "machine wall time is inflated by the other jobs, CPU time is the better cost measure.", "",
         "## UP(t_m), beta = 2, to t = 44", "",
         f"Setting: n = {o['n']}, dt = {o['dt']}, {o['scheme']} ({o['steps']} steps), from {d['setting_source']}"
         + (f": max |AR - AR_ref| = {d['work_precision_row']['ar_err']:.2e}, final AR error "
            f"{d['work_precision_row']['final_ar_err']:.2e} against the work-precision reference "
            f"({d['reference']['method']}, n = {d['reference']['n']}, h = {d['reference']['coarse_dt']:g})"
            if d.get("work_precision_row") else "") + ".", "",
         "| call | CPU s | wall s |", "|---|---|---|",
         f"| stress-free initial shape (n = {max(o['n'], 32)}, its own solver and compile) | "
         f"{o['stress_free_cpu']:.2f} | {o['stress_free_wall']:.2f} |",
         f"| first simulate (compile + run) | {o['first_cpu']:.2f} | {o['first_wall']:.2f} |",
         f"| second simulate (run only) | {o['second_cpu']:.2f} | {o['second_wall']:.2f} |",
         f"| compile (difference) | {o['compile_cpu']:.2f} | {o['compile_wall']:.2f} |", "",
         f"Result: sequence {o['sequence']}, final AR {o['final_ar']:.4f}; the two calls are "
         f"{'bitwise identical' if o['identical'] else 'NOT identical'}. Cost per unit simulated time "
         f"{o['cpu_per_time']:.3g} s CPU ({o['wall_per_time']:.3g} s wall).", "",
         "## A user's fresh process (stress-free start + first simulate), persistent compilation cache", "",
         "Entry points (CLI, scripts) turn on JAX's persistent compilation cache (jaxves.runtime; "
         "$JAXVES_CACHE_DIR, default ~/.cache/jaxves/jax). Fresh Python processes, one after the other: without "
         "the cache, with an empty cache (compiles and stores), and again with the filled cache. 'process' "
         "includes the Python and JAX start-up and the imports.", "",
         "| process | stress-free shape s | first simulate s | sum s | whole process s |", "|---|---|---|---|---|"]
    for r in d.get("end_to_end", []):
        if "total_wall" in r:
            L.append(f"| {r['label']} | {r['stress_free_wall']:.2f} | {r['simulate_wall']:.2f} | "
                     f"{r['total_wall']:.2f} | {r['process_wall']:.2f} |")
        else:
            L.append(f"| {r['label']} | failed: {r.get('error', '')[:200]} | | | |")
    L += ["",
         "## The seed's setting (N = 220 elements, dt = 1e-5)", "",
         f"jaxves needs n to be a multiple of 4: n = {s['n']}, dt = {s['dt']:g}, sbdf2; {s['steps']} steps timed "
         f"on the second call ({s['status']}); first call {s['first_cpu']:.1f} s CPU / {s['first_wall']:.1f} s wall.", "",
         "| setting | CPU s per step | CPU s per unit time | wall s per unit time | projected CPU for t = 44 |",
         "|---|---|---|---|---|",
         f"| seed: n = {s['n']}, dt = {s['dt']:g} | {s['cpu_per_step']:.3g} | {s['cpu_per_time']:.3g} | "
         f"{s['wall_per_time']:.3g} | {s['projected_cpu_44']:.3g} s ({s['projected_cpu_44'] / 86400:.2f} days) |",
         f"| ours: n = {o['n']}, dt = {o['dt']}, {o['scheme']} | {o['second_cpu'] / o['steps']:.3g} | "
         f"{o['cpu_per_time']:.3g} | {o['wall_per_time']:.3g} | {o['second_cpu']:.3g} s |", "",
         f"**Ratio seed setting / ours per unit simulated time: {d['ratio_cpu_per_time']:.3g} (CPU), "
         f"{d['ratio_wall_per_time']:.3g} (wall).**", "",
         "## Time per step against n (DC beta = 2, 100 steps, second call)", "",
         "| n | first call CPU s (compile + 100 steps) | CPU ms / step | wall ms / step |", "|---|---|---|---|"]
    for r in d["per_step"]:
        L.append(f"| {r['n']} | {r['first_cpu']:.1f} | {1e3 * r['cpu_per_step']:.2f} | {1e3 * r['wall_per_step']:.2f} |")
    L += ["", "## Multi-threaded OpenBLAS on a shared machine", "",
          "The dense step solve (LU of the 3(n+1) system) goes to scipy's OpenBLAS through jaxlib. With the default "
          "thread count the OpenBLAS workers busy-wait for the shared cores once the matrix is larger than ~144 "
          "(n >= 48); one thread avoids that. Same run (DC beta = 2, 100 steps, second call) in subprocesses:", "",
          "| OPENBLAS_NUM_THREADS | n | CPU ms / step | wall ms / step |", "|---|---|---|---|"]
    for r in d["openblas"]:
        if "cpu_per_step" in r:
            L.append(f"| {r['openblas_threads']} | {r['n']} | {1e3 * r['cpu_per_step']:.2f} | {1e3 * r['wall_per_step']:.2f} |")
        else:
            L.append(f"| {r['openblas_threads']} | | failed: {r.get('error', '')[:200]} | |")
    with open(path, "w") as fh:
        fh.write("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
