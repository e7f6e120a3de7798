"""What XLA spends the stepping program's compile on, and which parts of the step make the program.

The program is the first chunk that ``jaxves.simulate`` compiles for UP(t_m) (beta = 2, n = 24,
dt = 0.05, 200 steps per chunk, the mirror path: ``solver.advance``), built as simulate builds it.
This process has no compilation cache.

1. The lowered program (StableHLO) by part of the step: the operations (constants left out) that
   each part of the code contributes, from the source locations JAX records (the ring kernels, the
   membrane force and its Jacobian, the relabelling, the dense output, the per-step scalars, ...).
2. XLA's compile of it, optimised (``compilation.options("optimised")``, what simulate uses) and with the
   quick options (``compilation.QUICK``, ``Numerics(compile="quick")``): wall and CPU seconds, and
   the phases from XLA's own trace events (``jax.profiler``, no Python tracer): the HLO passes,
   the emission of the kernels (one thread) and the code generation of the kernels (XLA's codegen
   threads, one per core), with the number of kernels and the CPU milliseconds per kernel;
3. XLA's options tried on it (``OPTION_SETS``: the emitters, LLVM's optimisation level, its expensive
   passes, the split of the code generation): compile against step time, in one process;
4. the same program without the parts of the step that a run can switch off (``VARIANTS``: the
   per-step scalars, the relabelling): how much of the compile the step's physics, its dense output
   and its checks need on their own.

With ``--before REV`` the same measurements of that revision (checked out with ``git worktree``) run
too, each tree in its own fresh processes, interleaved (``--repeats`` per tree; the process with the
fastest optimised compile is kept), and the report puts them side by side.

    python benchmarks/compile_profile.py --before 0902c47    # -> benchmarks/results/compile_profile.{md,json}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import argparse  # noqa: E402
import collections  # noqa: E402
import datetime  # noqa: E402
import glob  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import compilation, driver, fieldmodel, presets, solver  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
REPEATS = 3
#: XLA options tried on the stepping program (section 3): the compile against the step time
#: option sets compiled as they are, not on top of the optimised options
STANDALONE = (compilation.QUICK, compilation.UNOPTIMISED)
OPTION_SETS = (("optimised (what simulate uses)", None),
               ("quick (Numerics(compile='quick'))", compilation.QUICK),
               ("unoptimised (Numerics(compile='unoptimised'))", compilation.UNOPTIMISED),
               ("loop emitters, LLVM -O3", {"xla_cpu_use_fusion_emitters": False}),
               ("loop emitters, LLVM -O2", {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 2}),
               ("fusion emitters, LLVM -O2", {"xla_backend_optimization_level": 2}),
               ("fusion emitters, LLVM -O1", {"xla_backend_optimization_level": 1}),
               ("no expensive LLVM passes", {"xla_llvm_disable_expensive_passes": True}),
               ("codegen split in 8", {"xla_cpu_parallel_codegen_split_count": 8}))
ROUNDS = 5
#: section 4: (label, Numerics keywords, whether the chunk records the per-step scalars)
VARIANTS = (("the chunk as simulate compiles it", {}, True),
            ("without the per-step scalars (record_steps=False)", {}, False),
            ("without relabelling (Numerics(reparametrize=False))", dict(reparametrize=False), True),
            ("without both", dict(reparametrize=False), False))
VARIANT_COMPILES = 4  # compiles of each variant, the fastest kept
T_END, N, DT, CHUNK, FRAMES = 44.0, 24, 0.05, 200, 25
#: parts of the step, by the first of these functions found on an operation's call stack (innermost first)
PARTS = (("ring kernels", ("_u_integrals", "_stokes_single_parts", "_laplace_double", "stokes_double_components")),
         ("layer operators (assembly)", ("layer_operators",)),
         ("membrane force, its Jacobian, Stokes solve", ("Stepper._move",)),
         ("charging solve", ("Stepper._charge",)),
         ("relabelling (state)", ("Stepper._relabel", "equal_arclength_angles", "equal_arclength_angles.<locals>.newton")),
         ("status checks", ("Stepper._status",)),
         ("dense output (history, relabelled)", ("_save_step",)),
         ("per-step scalars", ("_step_scalars", "extents", "extents.<locals>.newton")),
         ("rest of the step", ("Stepper.__call__",)))
#: XLA's trace events of each compile phase (CpuCompiler, the thunk emitter, the codegen threads)
HLO_PASSES = ("HLO passes through layout assignment", "HLO passes after layout assignment")
EMISSION = "ThunkEmitter::EmitEntryComputation"
KERNEL = "TaskDispatcher::dispatch"


def first_chunk(record_steps=True, n=N, **numerics):
    """(advance, its arguments) of simulate's first chunk for UP(t_m) at n (default 24), dt = 0.05
    (``numerics``: more Numerics keywords; record_steps: whether the chunk records the per-step scalars)."""
    preset = presets.get("up-tm")
    shape = jaxves.stress_free_shape(0.9, "prolate", n=32)
    shape, physics, numerics = driver._checked(shape, preset.make_physics(), jaxves.Numerics(n=n, dt=DT, **numerics),
                                               T_END)
    numerics = fieldmodel.resolve(shape, physics, preset.pulse, T_END, numerics)
    drive, omega = solver.field_drive(preset.pulse, numerics)
    stepper = solver.make_step(physics, numerics, omega=omega)
    n_steps = solver.plan_steps(drive, T_END, numerics)
    _, dts, levels = (np.asarray(x) for x in drive.step_times(T_END, n_steps, solver.step_ramp(drive, numerics)))
    state, hist, *_ = driver._start(stepper, shape, levels[0])
    inputs = driver._fixed_chunk_inputs(stepper, state, hist, dts, levels, drive.restarts(n_steps), 0, CHUNK,
                                        np.zeros(0), CHUNK, FRAMES)
    return inputs[:7] + (record_steps,) + inputs[8:]


def _call_stacks(asm: str):
    """{location alias: [function names, outermost first]} from MLIR debug locations."""
    locs = dict(re.findall(r"^(#loc\d*) = (loc\(.*\))$", asm, re.M))
    memo = {}

    def names(key):
        if key not in memo:
            text = locs.get(key, "")
            site = re.match(r"loc\(callsite\((#loc\d+) at (#loc\d+)\)\)", text)
            named = re.match(r'loc\("([^"]+)"\((#loc\d+)\)\)', text)
            memo[key] = (names(site.group(2)) + names(site.group(1)) if site
                         else [named.group(1)] + names(named.group(2)) if named and not named.group(1).startswith(("jit(", "/"))
                         else names(named.group(2)) if named else [])
        return memo[key]

    return names


def parts_of(lowered) -> dict:
    """StableHLO operations (no constants) per part of the step (``PARTS``), and the total."""
    asm = lowered.compiler_ir().operation.get_asm(enable_debug_info=True, large_elements_limit=16)
    names = _call_stacks(asm)
    counts = collections.Counter()
    for op, loc in re.findall(r'= "?stablehlo\.(\w+)"?.*loc\((#loc\d+)\)', asm):
        if op == "constant":
            continue
        stack = names(loc)
        part = next((label for label, keys in PARTS if any(k in stack for k in keys)), "unattributed (the scans; JAX's own lowerings: LU, loops)")
        counts[part] += 1
    return dict(counts, total=sum(counts.values()))


def phases(trace_dir: str) -> dict:
    """Seconds of the compile phases and the kernels' CPU milliseconds from XLA's trace events."""
    from jax._src.lib import _profile_data  # the reader of jax.profiler's trace files

    (path,) = glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True)
    total = collections.Counter()
    kernels = []
    for plane in _profile_data.ProfileData.from_file(path).planes:
        for line in plane.lines:
            for event in line.events:
                total[event.name] += event.duration_ns / 1e9
                if event.name == KERNEL:
                    kernels.append(event.duration_ns / 1e6)
    kernels = np.asarray(kernels)
    return dict(hlo_passes=sum(total[name] for name in total if name.startswith(HLO_PASSES)),
                emission=total[EMISSION], codegen_cpu=float(kernels.sum() / 1e3), kernels=int(kernels.size),
                kernel_ms_median=float(np.median(kernels)), kernel_ms_p90=float(np.percentile(kernels, 90)))


def compile_profile(lowered, options) -> dict:
    """Wall and CPU seconds of XLA's compile with these options, and its phases."""
    profile = jax.profiler.ProfileOptions()
    profile.python_tracer_level = 0
    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir, profiler_options=profile)
        cpu, wall = time.process_time(), time.perf_counter()
        compiled = lowered.compile(compiler_options=options)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        jax.profiler.stop_trace()
        result = dict(wall=wall, cpu=cpu, **phases(trace_dir))
    result["fusions"] = compiled.as_text().count(" fusion(")
    return result


def measure(with_options: bool) -> dict:
    """This process's measurements (parts, lowering, compiles; with_options: ``options_tried``) of the
    jaxves it imports."""
    inputs = first_chunk()
    start = time.perf_counter()
    staged = solver.advance.lower(*inputs)  # equinox's Lowered (called with the chunk's arguments)
    lowered = staged.lowered  # JAX's
    lowering = time.perf_counter() - start
    compiles = {label: compile_profile(lowered, options)
                for label, options in (("optimised", compilation.options("optimised")), ("quick", compilation.QUICK))}
    return dict(parts=parts_of(lowered), trace_and_lower=lowering, compiles=compiles,
                options=options_tried(staged, inputs) if with_options else None,
                variants=variants_compiled() if with_options else None)


def options_tried(staged, inputs, option_sets=OPTION_SETS, compiles=1) -> dict:
    """Per ``option_sets`` entry (on top of the optimised options, those of STANDALONE alone): XLA's compile (wall s,
    the fastest of ``compiles``, the sets taking turns) and the step time (ms per step, the fastest of
    ROUNDS runs of the chunk, the sets taking turns)."""
    wide = compilation.options("optimised") or {}
    programs, compile_s = {}, {label: np.inf for label, _ in option_sets}
    for _ in range(compiles):
        for label, extra in option_sets:
            options = extra if any(extra is alone for alone in STANDALONE) else {**wide, **(extra or {})}
            jax.clear_caches()  # a set compiled before (section 2) is compiled again
            start = time.perf_counter()
            programs[label] = staged.compile(compiler_options=options)
            compile_s[label] = min(compile_s[label], time.perf_counter() - start)
    step_ms = {label: np.inf for label in programs}
    for _ in range(ROUNDS):
        for label, program in programs.items():
            start = time.perf_counter()
            jax.block_until_ready(program(*inputs))
            step_ms[label] = min(step_ms[label], 1e3 * (time.perf_counter() - start) / CHUNK)
    return {label: dict(compile=compile_s[label], step_ms=step_ms[label]) for label in programs}


def variants_compiled() -> dict:
    """Per VARIANTS entry: XLA's optimised compile (wall s, the fastest of VARIANT_COMPILES, the variants
    taking turns, JAX's caches cleared before each) and its fusions."""
    lowered = {label: solver.advance.lower(*first_chunk(record_steps, **numerics)).lowered
               for label, numerics, record_steps in VARIANTS}
    out = {label: dict(compile=np.inf, fusions=0) for label in lowered}
    for _ in range(VARIANT_COMPILES):
        for label, program in lowered.items():
            jax.clear_caches()
            start = time.perf_counter()
            compiled = program.compile(compiler_options=compilation.options("optimised"))
            out[label] = dict(compile=min(out[label]["compile"], time.perf_counter() - start),
                              fusions=compiled.as_text().count(" fusion("))
    return out


def measured_in_child(tree: str, with_options: bool = False) -> dict:
    """``measure(with_options)`` in a fresh process that imports the jaxves of ``tree``."""
    with tempfile.TemporaryDirectory() as scratch:
        out = os.path.join(scratch, "result.json")
        env = dict(os.environ, PYTHONPATH=tree)
        subprocess.run([sys.executable, os.path.abspath(__file__), "--child", out]
                       + (["--with-options"] if with_options else []), check=True, env=env, cwd=tree)
        with open(out) as fh:
            return json.load(fh)


def fastest(runs: list) -> dict:
    """Of repeated measurements of one tree, the one whose optimised compile was fastest (wall)."""
    return min(runs, key=lambda r: r["compiles"]["optimised"]["wall"])


def report(results: dict, command: str) -> str:
    labels = list(results)
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    lines = ["# The stepping program's compile, by part of the step and by phase of XLA", "",
             f"Command: `{command}` on {platform.node()} ({os.cpu_count()} cores, {platform.machine()}), {stamp}; "
             f"jax {jax.__version__}; each tree in its own fresh processes, interleaved, no compilation cache, the "
             "process with the fastest optimised compile of each tree kept. The program: "
             f"simulate's first chunk of UP(t_m) (n = {N}, dt = {DT}, {CHUNK} steps, mirror path, `solver.advance`); "
             "traced and lowered in " + ", ".join(f"{r['trace_and_lower']:.2f} s ({k})" for k, r in results.items()) + ".",
             "", "## 1. The lowered program by part of the step", "",
             "StableHLO operations (constants left out), by the part of the code on each one's call stack.", "",
             "| part | " + " | ".join(labels) + " |", "|---" * (len(labels) + 1) + "|"]
    last = results[labels[-1]]["parts"]
    for part in sorted((k for k in last if k != "total"), key=lambda k: -last[k]):
        lines.append(f"| {part} | " + " | ".join(str(r["parts"].get(part, 0)) for r in results.values()) + " |")
    lines += ["| **all** | " + " | ".join(str(r["parts"]["total"]) for r in results.values()) + " |", "",
              "## 2. XLA's compile", "",
              "Wall and CPU seconds; the phases from XLA's trace events: the HLO passes, the emission of the kernels "
              "(one thread), their code generation (CPU seconds summed over XLA's codegen threads, one per core).", "",
              "| tree | options | wall s | CPU s | HLO passes s | kernel emission s | kernel codegen CPU s | kernels "
              "| ms per kernel (median, p90) | fusions |", "|---|---|---|---|---|---|---|---|---|---|"]
    for tree, r in results.items():
        for label, c in r["compiles"].items():
            lines.append(f"| {tree} | {label} | {c['wall']:.2f} | {c['cpu']:.2f} | {c['hlo_passes']:.2f} | "
                         f"{c['emission']:.2f} | {c['codegen_cpu']:.2f} | {c['kernels']} | "
                         f"{c['kernel_ms_median']:.1f}, {c['kernel_ms_p90']:.1f} | {c['fusions']} |")
    tried = results[labels[-1]]["options"]
    base = tried[OPTION_SETS[0][0]]
    lines += ["", "## 3. XLA's options: compile against step time (this tree, one process)", "",
              f"Each set on top of the optimised options (the quick set alone), compiled after clearing JAX's caches; "
              f"the step time is the fastest of {ROUNDS} runs of the {CHUNK}-step chunk, the sets taking turns.", "",
              "| options | XLA compile, wall s | ms per step | compile / optimised | step / optimised |",
              "|---|---|---|---|---|"]
    for label, t in tried.items():
        lines.append(f"| {label} | {t['compile']:.2f} | {t['step_ms']:.3f} | {t['compile'] / base['compile']:.2f} | "
                     f"{t['step_ms'] / base['step_ms']:.2f} |")
    variants = results[labels[-1]]["variants"]
    full = variants[VARIANTS[0][0]]
    lines += ["", "## 4. The compile of the step without its optional parts (this tree, one process)", "",
              f"The same chunk built with the parts a run can switch off left out, each compiled optimised "
              f"{VARIANT_COMPILES} times (the variants taking turns, JAX's caches cleared before each), the fastest kept. What remains in the last "
              "row is the step's physics (geometry, ring kernels, charging, forces and their Jacobian, the Stokes "
              "solve) with its dense output, its status checks and the scans.", "",
              "| program | XLA compile, wall s | fusions | compile / full |", "|---|---|---|---|"]
    for label, v in variants.items():
        lines.append(f"| {label} | {v['compile']:.2f} | {v['fusions']} | {v['compile'] / full['compile']:.2f} |")
    opt = results[labels[-1]]["compiles"]["optimised"]
    lines += ["", f"Optimised ({labels[-1]}), the code generation of {opt['kernels']} kernels takes "
              f"{opt['codegen_cpu']:.2f} CPU s ({opt['codegen_cpu'] / opt['cpu']:.0%} of the compile's CPU time), spread "
              "over XLA's codegen threads; no kernel dominates (the median and the 90th percentile above): the compile "
              "time follows the number of kernels the step needs, XLA's CPU back end compiling each fusion on its own."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", help="an earlier revision measured side by side")
    parser.add_argument("--repeats", type=int, default=REPEATS, help="fresh processes per tree (the fastest is kept)")
    parser.add_argument("--out", default=os.path.join(HERE, "results"))
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--with-options", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        with open(args.child, "w") as fh:
            json.dump(measure(args.with_options), fh)
        return
    root = os.path.dirname(HERE)
    runs = collections.defaultdict(list)
    with tempfile.TemporaryDirectory() as scratch:
        trees = {"this tree": root}
        if args.before:
            trees = {f"before ({args.before})": os.path.join(scratch, "before"), **trees}
            subprocess.run(["git", "-C", root, "worktree", "add", "--detach", "-q", trees[next(iter(trees))],
                            args.before], check=True)
        try:
            for _ in range(args.repeats):  # interleaved: before, this tree, before, ...
                for label, tree in trees.items():
                    runs[label].append(measured_in_child(tree))
            extra = measured_in_child(root, with_options=True)
        finally:
            if args.before:
                subprocess.run(["git", "-C", root, "worktree", "remove", "--force", trees[next(iter(trees))]], check=True)
    results = {label: fastest(r) for label, r in runs.items()}
    results["this tree"].update(options=extra["options"], variants=extra["variants"])
    command = ("python benchmarks/compile_profile.py" + (f" --before {args.before}" if args.before else "")
               + (f" --repeats {args.repeats}" if args.repeats != REPEATS else ""))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "compile_profile.md"), "w") as fh:
        fh.write(report(results, command))
    with open(os.path.join(args.out, "compile_profile.json"), "w") as fh:
        json.dump(dict(date=datetime.datetime.now().isoformat(timespec="seconds"), machine=platform.node(),
                       command=command, results=results), fh, indent=1)
    print(report(results, command))


if __name__ == "__main__":
    main()
