"""Sweep throughput: simulations per hour versus batch size, against a serial loop.

Members: UP(w) pulses at the seed's parameters (nu 0.9, chi 0.01, sigma_r 0.1,
t_end 44), betas and widths spread over the phase diagram, at the phase-diagram
resolution. For each batch size B in --batches the same compiled program
that ``jaxves.sweep.run_sweep`` uses runs B members in one call, with
``lax.map`` and with ``vmap`` over the members (timed on the second call,
compile reported separately); the serial reference calls the compiled
single-member program once per member, in a Python loop. Optionally
(--host-devices 2) a subprocess repeats the largest batch sharded over K forced
host devices (XLA_FLAGS=--xla_force_host_platform_device_count=K).

    python benchmarks/bench_sweep.py                     # writes benchmarks/results/sweep.md
    python benchmarks/bench_sweep.py --batches 1 2 --t-end 4 --out /tmp/x.md   # quick
"""
from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import integrate, pulses, sweep  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def members(count, t_end, dt, n):
    """Inputs (r0, z0, physics, dts, levels, restarts) of `count` UP members, all padded to one step count."""
    rng = np.random.default_rng(0)
    betas = rng.uniform(0.5, 4.0, count)
    widths = rng.uniform(0.0, 31.5, count)
    ps = [pulses.unipolar(float(w)) for w in widths]
    numerics = jaxves.Numerics(n=n, dt=dt)
    sched = [sweep.member_schedule(p, t_end, numerics) for p in ps]
    length = max(s[3] for s in sched)
    sched = [sweep.member_schedule(p, t_end, numerics, length) for p in ps]
    shape = jaxves.shapes.stress_free_shape(0.9, "prolate", n=n)
    physics = jaxves.Physics(nu=jnp.full(count, 0.9), chi=jnp.full(count, 0.01), beta=jnp.asarray(betas),
                             sigma_r=jnp.full(count, 0.1), lam=jnp.ones(count), eps_r=jnp.ones(count),
                             conductance=jnp.zeros(count))
    r0 = np.tile(np.asarray(shape.r), (count, 1))
    z0 = np.tile(np.asarray(shape.z), (count, 1))
    return (r0, z0, physics, *(np.stack([s[k] for s in sched]) for k in range(3)))


def take(inputs, idx):
    return jax.tree.map(lambda x: x[np.asarray(idx)], inputs)


def timed(fn, x):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(x))
    return time.perf_counter() - t0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    p.add_argument("--n", type=int, default=24)
    p.add_argument("--dt", type=float, default=0.05)
    p.add_argument("--t-end", type=float, default=44.0)
    p.add_argument("--modes", nargs="+", default=["map", "vmap"], choices=["map", "vmap"])
    p.add_argument("--host-devices", type=int, default=2, help="also time the largest batch sharded over this "
                                                               "many forced host devices (0: skip)")
    p.add_argument("--out", default=os.path.join(HERE, "results", "sweep.md"))
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    # as run_sweep: the mirror-symmetric path for the (symmetric) stress-free start
    # (compiled optimised, as run_sweep compiles a sweep of many members: one program for every batch)
    numerics = integrate.resolve_symmetry(jaxves.shapes.stress_free_shape(0.9, "prolate", n=args.n),
                                          jaxves.Numerics(n=args.n, dt=args.dt, compile="optimised"))
    biggest = max(args.batches)
    data = members(biggest, args.t_end, args.dt, args.n)
    steps = data[3].shape[1]

    if args.child:  # sharded run in a subprocess with forced host devices
        fn, sharding = sweep._batched_fn(numerics, True, args.t_end, "map", tuple(jax.devices()))
        x = sweep._to_devices(data, sharding, len(jax.devices()))
        compile_s = timed(fn, x)
        run_s = timed(fn, x)
        print(json.dumps(dict(devices=len(jax.devices()), batch=biggest, compile_s=compile_s, run_s=run_s)))
        return 0

    rows = []
    fn1, _ = sweep._batched_fn(numerics, True, args.t_end, "map", tuple(jax.devices()[:1]))
    first = take(data, [0])
    serial_compile = timed(fn1, first)
    serial_times = []
    for i in range(biggest):
        serial_times.append(timed(fn1, take(data, [i])))
    serial_times = np.asarray(serial_times)
    print(f"serial: compile {serial_compile:.1f} s, {serial_times.mean():.2f} s per member", flush=True)
    for mode in args.modes:
        fn, _ = sweep._batched_fn(numerics, True, args.t_end, mode, tuple(jax.devices()[:1]))
        for b in args.batches:
            x = take(data, range(b))
            compile_s = timed(fn, x)
            run_s = timed(fn, x)
            serial_s = float(serial_times[:b].sum())
            rows.append(dict(mode=mode, batch=b, compile_s=compile_s, run_s=run_s, per_member_s=run_s / b,
                             sims_per_hour=3600 * b / run_s, serial_s=serial_s,
                             serial_sims_per_hour=3600 * b / serial_s, speedup=serial_s / run_s))
            print(f"{mode} B={b}: compile+first {compile_s:.1f} s, run {run_s:.2f} s, "
                  f"{3600 * b / run_s:.0f} sims/h (serial {3600 * b / serial_s:.0f})", flush=True)
    sharded = None
    if args.host_devices > 1:
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={args.host_devices}",
                   JAX_PLATFORMS="cpu")
        cmd = [sys.executable, os.path.abspath(__file__), "--child", "--batches", str(biggest), "--n", str(args.n),
               "--dt", str(args.dt), "--t-end", str(args.t_end)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if out.returncode == 0:
            sharded = json.loads(out.stdout.strip().splitlines()[-1])
            sharded["sims_per_hour"] = 3600 * sharded["batch"] / sharded["run_s"]
            print(f"sharded over {sharded['devices']} host devices: {sharded['sims_per_hour']:.0f} sims/h", flush=True)
        else:
            print(out.stderr[-2000:], file=sys.stderr)
    write(args, rows, serial_compile, serial_times, steps, sharded)
    return 0


def write(args, rows, serial_compile, serial_times, steps, sharded):
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    lines = [
        "# Sweep throughput (jaxves.sweep)", "",
        f"- date: {datetime.datetime.now().isoformat(timespec='seconds')}",
        f"- machine: {platform.node()}, {cpu}, {os.cpu_count()} cores (shared with other jobs; load average "
        f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at the end), jax {jax.__version__}, "
        f"devices {jax.devices()}",
        f"- command: `python benchmarks/bench_sweep.py {' '.join(sys.argv[1:])}`",
        f"- members: UP(w) at nu 0.9, chi 0.01, sigma_r 0.1, random beta in [0.5, 4] and w in [0, 31.5]; "
        f"n = {args.n}, dt = {args.dt}, t_end = {args.t_end} ({steps} steps per member, padded)",
        "",
        f"Serial loop (compiled single-member program called per member): compile {serial_compile:.1f} s, "
        f"{serial_times.mean():.2f} s per member ({serial_times.min():.2f} - {serial_times.max():.2f}), "
        f"{3600 / serial_times.mean():.0f} simulations per hour, "
        f"{1e3 * serial_times.mean() / steps:.2f} ms per step.", "",
        "| batching | batch | compile + first call (s) | run (s) | s / member | sims / hour | serial loop, same members (s) "
        "| serial sims / hour | speed-up |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['mode']} | {r['batch']} | {r['compile_s']:.1f} | {r['run_s']:.2f} | {r['per_member_s']:.3f} "
                     f"| {r['sims_per_hour']:.0f} | {r['serial_s']:.2f} | {r['serial_sims_per_hour']:.0f} "
                     f"| {r['speedup']:.2f} |")
    if sharded:
        lines += ["", f"Sharded (lax.map per device) over {sharded['devices']} forced host devices "
                      f"(XLA_FLAGS=--xla_force_host_platform_device_count={sharded['devices']}), batch "
                      f"{sharded['batch']}: compile + first call {sharded['compile_s']:.1f} s, run "
                      f"{sharded['run_s']:.2f} s, {sharded['sims_per_hour']:.0f} simulations per hour."]
    best = max(rows, key=lambda r: r["sims_per_hour"])
    serial_rate = 3600 / serial_times.mean()
    ratio = {b: next(r["per_member_s"] for r in rows if r["mode"] == "vmap" and r["batch"] == b)
             / next(r["per_member_s"] for r in rows if r["mode"] == "map" and r["batch"] == b)
             for b in args.batches if {"map", "vmap"} <= set(args.modes)}
    lines += ["", f"Reading: the best single-device rate is {best['sims_per_hour']:.0f} simulations per hour "
                  f"({best['mode']}, batch {best['batch']}), {best['sims_per_hour'] / serial_rate:.2f}x the serial "
                  "loop: on one CPU core a batch cannot beat one member at a time, because a step of one member "
                  f"(its kernels and dense solves at n = {args.n}) already keeps the core busy and the per-call "
                  f"overhead is small against a {serial_times.mean():.2f} s simulation. vmap costs "
                  + ", ".join(f"{v:.2f}x (B={b})" for b, v in ratio.items())
                  + " the time per member of lax.map, so `run_sweep(batching='auto')` uses lax.map on CPU (vmap "
                  "on accelerators, where batching is what fills the device); the chunk size on CPU then only "
                  "sets the unit of saving and resuming. The speed-up on CPU comes from devices: sharding the "
                  "batch over forced host devices runs one member per core."
                  + (f" Here 2 host devices gave {sharded['sims_per_hour'] / serial_rate:.2f}x the serial rate."
                     if sharded else ""), ""]
    with open(args.out, "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    sys.exit(main())
