"""Speed, side by side: this working tree against an earlier revision, in one run.

Both trees run the same measurements in fresh subprocesses, interleaved (before,
after, before, after: the fastest of the repeats is kept; ``--fresh-repeats`` of the
fresh process, which this VM's speed changes most, ``--repeats`` of the rest), each importing its
own jaxves (the revision is checked out with ``git worktree`` in a temporary
folder):

1. fresh process: Python start to result for UP(t_m), beta = 2, to t = 44 at
   n = 24, dt = 0.05, with each tree's default Numerics otherwise (the cheapest setting with aspect-ratio error <= 1e-3,
   benchmarks/results/work_precision.json) from the stress-free shape at n = 24
   (``jaxves.initial_shape``, what every entry point starts from), without a
   compilation cache; the result's time (the wall clock in the child) and the
   process's end (the interpreter's shut-down included) from the spawn; per compiled
   program, the seconds of tracing, lowering and XLA compilation (jax_log_compiles);
2. step time: DC beta = 2 to t = 44 at n = 32, dt = 0.025 (the issue's setting), the
   stepping program compiled optimised in both trees, CPU ms per step on the second call, on one core (the process pinned to it:
   XLA's CPU runtime keeps a second thread even with one Eigen thread);
3. the stages of one step: ``benchmarks/profile_step.py --n 32`` of each tree, on one core;
4. sweep throughput: ``jaxves.sweep.run_sweep`` of 64 UP members (8 beta x 8 widths)
   at n = 24, dt = 0.05, t_end = 44 on 2 host devices; the second sweep (compiled)
   gives simulations per hour of wall time;
5. measurements 1 and 2 in this tree with each compile of the stepping program
   (``Numerics(compile=...)`` for each of ``jaxves.compilation.COMPILES``); measurement 4 in this tree
   with error-controlled steps (rtol = 1e-6).

    python benchmarks/speed.py --before e348a73      # -> benchmarks/results/speed.md / .json
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
COMPILE_LOG = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation) (?:of )?(?:jit\()?(\w+)\)?"
                         r"(?: for jit)? in ([0-9.e-]+) sec")
#: measured in this tree only: fresh and step with the compile named after the dash, the adaptive sweep
COMPILES = ("optimised", "quick", "unoptimised")  # jaxves.compilation.COMPILES (this file runs the earlier tree too)
AFTER_KINDS = tuple(f"fresh-{c}" for c in COMPILES) + tuple(f"step-{c}" for c in COMPILES[1:]) + ("sweep-adaptive",)
#: the stepping program's compile of each kind (``_compile``); 'default': the tree's default Numerics
COMPILE_OF = {"fresh": "default", "step": "optimised"}
#: the sweep of measurement 4: SWEEP_SIDE beta x SWEEP_SIDE widths (64 members: 4 chunks of 8 per device)
SWEEP_SIDE = 8
PHASES = {"tracing": "trace", "jaxpr to MLIR module conversion": "lower", "XLA compilation": "compile"}


# ----------------------------------------------------------------------------- children (one tree each)
def _compile(choice):
    """The Numerics keyword for the stepping program's compile ``choice`` ('default', 'optimised' or
    'quick') in the imported tree: ``compile`` where it has that field, else the earlier bool ``optimise``."""
    import jaxves

    if choice == "default":
        return {}
    if "compile" in jaxves.Numerics.__dataclass_fields__:
        return dict(compile=choice)
    return dict(optimise=choice == "optimised")


def _child_fresh(choice="default"):
    """Measurement 1 (this process is fresh): seconds from start and per-program compile times."""
    import logging

    import jax

    records = []

    class Collect(logging.Handler):
        def emit(self, record):
            match = COMPILE_LOG.search(record.getMessage())
            if match:
                records.append((PHASES[match.group(1)], match.group(2), float(match.group(3))))

    logging.getLogger("jax").addHandler(Collect())
    logging.getLogger("jax").setLevel(logging.DEBUG)
    jax.config.update("jax_log_compiles", True)
    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import jaxves
    from jaxves import presets

    imported = time.perf_counter()
    preset = presets.get("up-tm")
    shape = jaxves.initial_shape(0.9, 24)
    shaped = time.perf_counter()
    result = jaxves.simulate(shape, preset.make_physics(), preset.pulse, 44.0,
                             numerics=jaxves.Numerics(n=24, dt=0.05, **_compile(choice)), throw=False)
    ar = float(np.asarray(result.aspect_ratio)[-1])
    done = time.perf_counter()
    result_clock = time.time()
    programs = {}
    for phase, name, seconds in records:
        programs.setdefault(name, dict(trace=0.0, lower=0.0, compile=0.0))[phase] += seconds
    return dict(shape=shaped - imported, simulate=done - shaped, ar=ar, cpu=time.process_time(),
                programs=programs, result_clock=result_clock, compile=result.metadata.get("compile", "optimised"))


def _child_step(choice="optimised"):
    """Measurement 2: CPU ms per step of the second DC beta = 2 run at n = 32, dt = 0.025, on one core."""
    os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})  # XLA's runtime thread too: CPU = wall
    import jax

    from jaxves import runtime

    runtime.limit_xla_threads()
    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import jaxves
    from jaxves import presets

    preset = presets.get("dc-beta2")
    shape = jaxves.stress_free_shape(0.9, "prolate", n=32)
    numerics = jaxves.Numerics(n=32, dt=0.025, **_compile(choice))

    def run():
        return jaxves.simulate(shape, preset.make_physics(), preset.pulse, 44.0, numerics=numerics, throw=False)

    c0 = time.process_time()
    run()
    c1 = time.process_time()
    result = run()
    c2 = time.process_time()
    steps = round(44.0 / 0.025)  # the planned dt's count; both trees take the same steps
    return dict(first_cpu=c1 - c0, second_cpu=c2 - c1, steps=steps, ms_per_step=1e3 * (c2 - c1) / steps,
                ar=float(np.asarray(result.aspect_ratio)[-1]))


def _child_sweep(out_dir, adaptive=False):
    """Measurement 4: two identical sweeps of SWEEP_SIDE^2 members on 2 host devices; wall seconds of each
    (adaptive: error-controlled steps, rtol = atol = 1e-6, benchmarks/adaptive_sweep.py's setting)."""
    import jax

    from jaxves import runtime

    runtime.use_host_devices(2)
    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import jaxves
    from jaxves import pulses, sweep

    grid = dict(beta=np.linspace(0.8, 4.0, SWEEP_SIDE), width=np.linspace(2.0, 30.0, SWEEP_SIDE))
    numerics = (jaxves.Numerics(n=24, dt=0.5, rtol=1e-6, atol=1e-6, max_steps=20_000) if adaptive
                else jaxves.Numerics(n=24, dt=0.05))
    physics = jaxves.Physics(nu=0.9, chi=0.01, sigma_r=0.1)
    walls = []
    for k in range(2):
        w0 = time.perf_counter()
        data = sweep.run_sweep(physics, lambda width: pulses.unipolar(float(width)), grid, 44.0, numerics,
                               os.path.join(out_dir, f"sweep{k}.nc"), resume=False)
        walls.append(time.perf_counter() - w0)
    members = SWEEP_SIDE**2
    return dict(members=members, devices=len(jax.devices()), first_wall=walls[0], second_wall=walls[1],
                sims_per_hour=3600 * members / walls[1], final_aspect_ratio=np.asarray(data["final_aspect_ratio"]).ravel().tolist())


def child(kind, out_dir):
    if kind.startswith("sweep"):
        result = _child_sweep(out_dir, adaptive=kind == "sweep-adaptive")
    else:  # "fresh", "step", or with the compile after a dash (this tree only)
        what, _, choice = kind.partition("-")
        result = dict(fresh=_child_fresh, step=_child_step)[what](choice or COMPILE_OF[what])
    print("RESULT " + json.dumps(result))


# ----------------------------------------------------------------------------- parent
def run_child(tree, kind, out_dir):
    env = dict(os.environ, PYTHONPATH=tree, OPENBLAS_NUM_THREADS="1", JAXVES_CACHE_DIR=os.path.join(out_dir, "cache"))
    env.pop("XLA_FLAGS", None)
    w0, clock0 = time.perf_counter(), time.time()
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", kind, "--out-dir", out_dir],
                          env=env, capture_output=True, text=True, cwd=out_dir)
    wall = time.perf_counter() - w0
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode or not lines:
        raise RuntimeError(f"{kind} in {tree} failed:\n{proc.stderr[-3000:]}")
    result = json.loads(lines[-1][len("RESULT "):])
    result["process_wall"] = wall
    if "result_clock" in result:
        result["to_result"] = result.pop("result_clock") - clock0
    return result


def run_stages(tree, out_dir):
    """Measurement 3: the tree's own benchmarks/profile_step.py at n = 32 -> {stage: (compile_s, run_s)}."""
    out = os.path.join(out_dir, "profile")
    env = dict(os.environ, PYTHONPATH=tree, OPENBLAS_NUM_THREADS="1")
    core = max(os.sched_getaffinity(0))
    proc = subprocess.run([sys.executable, os.path.join(tree, "benchmarks", "profile_step.py"), "--n", "32",
                           "--out", out], env=env, capture_output=True, text=True, cwd=out_dir,
                          preexec_fn=lambda: os.sched_setaffinity(0, {core}))
    if proc.returncode:
        raise RuntimeError(f"profile_step in {tree} failed:\n{proc.stderr[-3000:]}")
    with open(out + ".json") as f:
        return {k: (v["compile_s"], v["run_s"]) for k, v in json.load(f)["results"]["32"].items()}


def best(runs, key):
    """The repeat with the smallest value of key."""
    return min(runs, key=lambda r: r[key])


def measure(trees, repeats, fresh_repeats, scratch):
    results = {label: dict(fresh=[], step=[], sweep=[]) for label in trees}
    for kind in ("fresh", "step", "sweep"):
        for k in range(fresh_repeats if kind == "fresh" else repeats):
            for label, tree in trees.items():
                out_dir = os.path.join(scratch, f"{label}-{kind}-{k}")
                os.makedirs(out_dir)
                results[label][kind].append(run_child(tree, kind, out_dir))
                print(f"{label} {kind} {k}: {json.dumps(results[label][kind][-1])[:300]}", flush=True)
    for kind in AFTER_KINDS:
        results["after"][kind] = []
        for k in range(fresh_repeats if kind.startswith("fresh") else repeats):
            out_dir = os.path.join(scratch, f"after-{kind}-{k}")
            os.makedirs(out_dir)
            results["after"][kind].append(run_child(trees["after"], kind, out_dir))
    for label, tree in trees.items():
        out_dir = os.path.join(scratch, f"{label}-stages")
        os.makedirs(out_dir)
        results[label]["stages"] = run_stages(tree, out_dir)
    return results


def table(rows):
    lines = ["| " + " | ".join(rows[0]) + " |", "|---" * len(rows[0]) + "|"]
    return lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows[1:]]


def report(results, before, command):
    b, a = results["before"], results["after"]
    fb, fa = best(b["fresh"], "to_result"), best(a["fresh"], "to_result")
    sb, sa = best(b["step"], "ms_per_step"), best(a["step"], "ms_per_step")
    wb, wa = best(b["sweep"], "second_wall"), best(a["sweep"], "second_wall")
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    lines = [f"# Speed: {before} (before) against this tree (after), side by side ({stamp})", "",
             f"Command: `{command}` on {platform.node()} ({os.cpu_count()} cores, {platform.machine()}); "
             "each measurement in fresh subprocesses, interleaved, the fastest of "
             f"{len(b['fresh'])} repeats (fresh process) or {len(b['step'])} (the rest). CPU = process time, "
             "wall = elapsed.", "",
             "## 1. A fresh process: UP(t_m), n = 24, dt = 0.05, to t = 44, no compilation cache", "",
             f"Each tree's default Numerics otherwise; the stepping program compiled {fb['compile']} (before) and "
             f"{fa['compile']} (after).", ""]
    rows = [["", "before", "after", "after / before"]]
    for key, name in (("to_result", "Python start to result, wall s"), ("process_wall", "Python start to exit, wall s"),
                      ("shape", "stress-free shape (initial_shape), wall s"),
                      ("simulate", "simulate (compile + run), wall s"), ("cpu", "process CPU s")):
        rows.append([name, f"{fb[key]:.2f}", f"{fa[key]:.2f}", f"{fa[key] / fb[key]:.2f}"])
    rows.append(["final aspect ratio", f"{fb['ar']:.10f}", f"{fa['ar']:.10f}", f"diff {abs(fa['ar'] - fb['ar']):.1e}"])
    lines += table(rows)
    lines += ["", "Programs compiled in that process (seconds of tracing + lowering + XLA compile, the largest):", ""]
    names = sorted(set(fb["programs"]) | set(fa["programs"]),
                   key=lambda k: -sum(fb["programs"].get(k, {}).values()))
    rows = [["program", "before trace / lower / compile", "after trace / lower / compile"]]
    for name in names:
        cells = []
        for f in (fb, fa):
            p = f["programs"].get(name)
            cells.append(f"{p['trace']:.2f} / {p['lower']:.2f} / {p['compile']:.2f}" if p else "-")
        if max(sum(f["programs"].get(name, {}).values()) for f in (fb, fa)) >= 0.1:
            rows.append([name] + cells)
    total = [sum(sum(p.values()) for p in f["programs"].values()) for f in (fb, fa)]
    rows.append(["all programs", f"{total[0]:.2f}", f"{total[1]:.2f}"])
    lines += table(rows)
    lines += ["", "## 2. Step time: DC beta = 2, n = 32, dt = 0.025, to t = 44 (second call, one core)", "",
              "Per step: the run's CPU time over t_end / dt = 1760 (the few graded steps after the switch-on "
              "are extra, the same in both trees).", ""]
    rows = [["", "before", "after", "after / before"],
            ["CPU ms per step", f"{sb['ms_per_step']:.3f}", f"{sa['ms_per_step']:.3f}",
             f"{sa['ms_per_step'] / sb['ms_per_step']:.2f}"],
            ["first call CPU s (compile + run)", f"{sb['first_cpu']:.2f}", f"{sa['first_cpu']:.2f}",
             f"{sa['first_cpu'] / sb['first_cpu']:.2f}"],
            ["final aspect ratio", f"{sb['ar']:.10f}", f"{sa['ar']:.10f}", f"diff {abs(sa['ar'] - sb['ar']):.1e}"]]
    lines += table(rows)
    lines += ["", "## 3. The stages of one step at n = 32 (each tree's benchmarks/profile_step.py, one core)", "",
              "Each stage compiled and timed alone (median of 30 calls, so a stage's own call overhead is in "
              "it); 'stokes solve' and 'jacobian' are the profile's general-path stand-ins, not the mirror "
              "path's reduced system; the full steps are the real ones.", ""]
    rows = [["stage", "before run ms", "after run ms", "before compile s", "after compile s"]]
    for stage in a["stages"]:
        cb, rb = b["stages"].get(stage, (float("nan"), float("nan")))
        ca, ra = a["stages"][stage]
        rows.append([stage, f"{1e3 * rb:.3f}", f"{1e3 * ra:.3f}", f"{cb:.2f}", f"{ca:.2f}"])
    lines += table(rows)
    lines += ["", f"## 4. Sweep: {SWEEP_SIDE**2} UP members, n = 24, dt = 0.05, t_end = 44, 2 host devices", ""]
    rows = [["", "before", "after", "after / before"],
            ["first sweep wall s (compile + run)", f"{wb['first_wall']:.1f}", f"{wa['first_wall']:.1f}",
             f"{wa['first_wall'] / wb['first_wall']:.2f}"],
            ["second sweep wall s", f"{wb['second_wall']:.1f}", f"{wa['second_wall']:.1f}",
             f"{wa['second_wall'] / wb['second_wall']:.2f}"],
            ["simulations per hour", f"{wb['sims_per_hour']:.0f}", f"{wa['sims_per_hour']:.0f}",
             f"{wa['sims_per_hour'] / wb['sims_per_hour']:.2f}"]]
    lines += table(rows)
    diff = max(abs(x - y) for x, y in zip(wa["final_aspect_ratio"], wb["final_aspect_ratio"]))
    lines += ["", f"Largest difference of the {SWEEP_SIDE**2} members' final aspect ratios, after against before: {diff:.1e}."]
    wq = best(a["sweep-adaptive"], "second_wall")
    diff = max(abs(x - y) for x, y in zip(wq["final_aspect_ratio"], wa["final_aspect_ratio"]))
    lines += ["", "The same sweep in this tree with error-controlled steps (rtol = atol = 1e-6, largest step 0.5; "
              "less error than dt = 0.05 against dt = 0.0125: benchmarks/results/adaptive_sweep.md):", ""]
    lines += table([["", "fixed dt = 0.05", "rtol = 1e-6", "rtol / fixed"],
                    ["second sweep wall s", f"{wa['second_wall']:.1f}", f"{wq['second_wall']:.1f}",
                     f"{wq['second_wall'] / wa['second_wall']:.2f}"],
                    ["simulations per hour", f"{wa['sims_per_hour']:.0f}", f"{wq['sims_per_hour']:.0f}",
                     f"{wq['sims_per_hour'] / wa['sims_per_hour']:.2f}"]])
    lines += ["", f"Largest difference of the final aspect ratios, rtol = 1e-6 against dt = 0.05: {diff:.1e}."]
    fresh = {c: best(a[f"fresh-{c}"], "to_result") for c in COMPILES}
    step = dict(optimised=sa, **{c: best(a[f"step-{c}"], "ms_per_step") for c in COMPILES[1:]})
    lines += ["", "## 5. The stepping program's compiles, this tree", "",
              "Measurement 1 with each Numerics(compile=...) (the default 'auto' of section 1 took "
              f"{fa['compile']}), measurement 2 with each (optimised: section 2's); the one-off programs "
              "are compiled as in section 1 in every column.", ""]
    rows = [[""] + list(COMPILES)]
    for key, name in (("to_result", "1. Python start to result, wall s"), ("process_wall", "1. Python start to exit, wall s"),
                      ("simulate", "1. simulate (compile + run), wall s")):
        rows.append([name] + [f"{fresh[c][key]:.2f}" for c in COMPILES])
    rows += [["1. advance: trace / lower / compile s"]
             + [" / ".join(f"{fresh[c]['programs']['advance'][p]:.2f}" for p in ("trace", "lower", "compile"))
                for c in COMPILES],
             ["2. CPU ms per step"] + [f"{step[c]['ms_per_step']:.3f}" for c in COMPILES],
             ["2. first call CPU s (compile + run)"] + [f"{step[c]['first_cpu']:.2f}" for c in COMPILES],
             ["final aspect ratios, diff from optimised (1 / 2)"]
             + [f"{abs(fresh[c]['ar'] - fresh['optimised']['ar']):.1e} / {abs(step[c]['ar'] - sa['ar']):.1e}"
                for c in COMPILES]]
    lines += table(rows)
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="e348a73", help="git revision to compare with")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--fresh-repeats", type=int, default=5)
    parser.add_argument("--out", default=os.path.join(HERE, "results", "speed"))
    parser.add_argument("--child", choices=("fresh", "step", "sweep") + AFTER_KINDS)
    parser.add_argument("--out-dir")
    args = parser.parse_args(argv)
    if args.child:
        return child(args.child, args.out_dir)
    command = "python benchmarks/speed.py " + " ".join(sys.argv[1:] if argv is None else argv)
    with tempfile.TemporaryDirectory() as scratch:
        before_tree = os.path.join(scratch, "before")
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", "-q", before_tree, args.before], check=True)
        try:
            results = measure(dict(before=before_tree, after=ROOT), args.repeats, args.fresh_repeats, scratch)
        finally:
            subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", before_tree], check=True)
    text = report(results, args.before, command.strip())
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out + ".md", "w") as f:
        f.write(text)
    with open(args.out + ".json", "w") as f:
        json.dump(dict(command=command, before=args.before, results=results), f, indent=1)
    print(text)


if __name__ == "__main__":
    main()
