"""Should jaxves's time stepping be built on diffrax, or stay a hand-written lax.scan?

jaxves.integrate runs a semi-implicit SBDF2 step (a dense linear solve of a
3(n+1) system plus kernel evaluations) over a planned list of step sizes in
``lax.scan``, saving frames into a buffer. Its targets at n = 32 (a state of
99 float64 numbers) are a compile time under 2 s and a step time of ~1 ms.
This script measures what diffrax would cost on a toy problem of the same
shape, so that the choice rests on numbers rather than taste.

Toy problem: y' = A(y) y + b, y in R^99, A(y) = -L - diag(y^2) - c K(y) with
L a fixed SPD matrix and K(y)_ij = exp(-(y_i - y_j)^2) (a dense kernel). The
step is linearly implicit variable-step BDF2 (semi-implicit Euler on the
first step): A is evaluated at the extrapolated state, the 99x99 matrix is
assembled and solved with jnp.linalg.solve. 2000 steps: a geometric ramp of
50 steps, then equal steps to t = 1; 200 requested output times, filled by
linear interpolation within the step that contains them.

Two implementations of the same arithmetic:

* scan: ``lax.scan`` over chunks of steps (each chunk a ``lax.scan`` over its
  steps), carrying (y, y_prev, dt_prev, save buffer); the host computes which
  step holds each output time. For reverse mode each chunk is wrapped in
  ``jax.checkpoint`` (chunks of ~sqrt(steps) steps), as jaxves does.
* diffrax: ``diffeqsolve`` with a custom ``AbstractSolver`` whose solver state
  is the previous step (y_prev, dt_prev), ``StepTo(ts=...)``,
  ``SaveAt(ts=...)``, ``LocalLinearInterpolation`` and (default)
  ``RecursiveCheckpointAdjoint``; for the gradient also ``diffrax_ck``, the
  same with ``RecursiveCheckpointAdjoint(checkpoints=steps)`` (one checkpoint
  per step: no recomputation beyond one step, memory steps x state).

Measured, each in a fresh subprocess with the persistent compilation cache
off, single-threaded XLA and OpenBLAS (jaxves.runtime.configure):
(a) trace+lower and compile times (``jax.jit(f).lower(...).compile()``),
then those of a second program (n = 98) in the same process (the cost per
program once one-time warm-up is paid), and, in another fresh process, the
first call of ``jax.jit(f)`` (trace, compile and run); (b) the first and the
best of 3 further calls of the compiled function (run time); (c) the same for
``jax.grad`` of a final-state objective; (d) the same for ``jax.vmap`` over 4
members. The outputs of the first round are compared: the implementations
must agree to round-off. Up to --rounds rounds (minimum taken), within
--budget seconds.

    python benchmarks/diffrax_fit.py    # writes benchmarks/results/diffrax_fit.md
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from typing import ClassVar, NamedTuple

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results", "diffrax_fit.md")
TASKS = ("forward", "grad", "vmap")
# method -> tasks; diffrax_ck (RecursiveCheckpointAdjoint(checkpoints=steps), i.e. a checkpoint at
# every step) only for grad, where the default (~sqrt(2 steps) checkpoints) recomputes more
METHODS = dict(scan=TASKS, diffrax=TASKS, diffrax_ck=("grad",))
MODES = ("aot", "jit")  # aot: lower/compile/run timings; jit: first call of jax.jit(f), fresh process
SIZE, STEPS, SAVES = 99, 2000, 200  # state size (3(n+1) at n = 32), steps, requested outputs


# --------------------------------------------------------------------------- set-up


def configure_jax():
    """Float64, no persistent compilation cache, one XLA and one OpenBLAS thread (before any computation)."""
    import importlib.util

    import jax

    # jaxves/runtime.py alone (it imports nothing from jaxves): the toy needs none of the package
    spec = importlib.util.spec_from_file_location("jaxves_runtime", os.path.join(HERE, "..", "jaxves", "runtime.py"))
    runtime = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(runtime)

    done = runtime.configure(cache=False, xla_single_thread=True)
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_enable_compilation_cache", False)
    return done


class Params(NamedTuple):
    """Differentiable parameters of the toy problem."""
    b: object  # forcing, (n,)
    c: object  # kernel weight, scalar


class Plan(NamedTuple):
    """Step times and output times (and, for the scan, where each output falls)."""
    ts: object       # step times, (steps + 1,)
    ts_save: object  # requested output times, (saves,)
    slots: object    # (steps, m): output index filled in that step (saves = none)
    weights: object  # (steps, m): interpolation weight in [0, 1]


def step_times(steps, t_end=1.0, ramp=50, dt0=1e-6, ratio=1.12):
    """Geometric ramp of `ramp` steps from dt0, then equal steps to t_end."""
    import numpy as np

    dts_ramp = dt0 * ratio ** np.arange(ramp)
    dts = np.concatenate([dts_ramp, np.full(steps - ramp, (t_end - dts_ramp.sum()) / (steps - ramp))])
    return np.concatenate([[0.0], np.cumsum(dts)])


def save_slots(ts, ts_save):
    """For each step, the outputs whose time lies in (t_n, t_n+1] and their weights (host side)."""
    import numpy as np

    steps, saves = len(ts) - 1, len(ts_save)
    owner = np.clip(np.searchsorted(ts, ts_save, side="left") - 1, 0, steps - 1)
    m = max(1, int(np.bincount(owner, minlength=steps).max()))
    slots, weights = np.full((steps, m), saves), np.zeros((steps, m))
    fill = np.zeros(steps, dtype=int)
    for k, n in enumerate(owner):
        slots[n, fill[n]] = k
        weights[n, fill[n]] = (ts_save[k] - ts[n]) / (ts[n + 1] - ts[n])
        fill[n] += 1
    return slots, weights


def problem(size=SIZE, steps=STEPS, saves=SAVES):
    """y0, parameters, the fixed SPD matrix L and the plan."""
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(0)
    x = np.linspace(0.0, 1.0, size)
    g = rng.standard_normal((size, size))
    lap = 2 * np.eye(size) - np.eye(size, k=1) - np.eye(size, k=-1)
    L = 50.0 * lap + 0.1 * g @ g.T / size
    ts = step_times(steps)
    ts_save = ts[-1] * np.arange(1, saves + 1) / saves
    slots, weights = save_slots(ts, ts_save)
    plan = Plan(jnp.asarray(ts), jnp.asarray(ts_save), jnp.asarray(slots), jnp.asarray(weights))
    params = Params(jnp.ones(size), jnp.asarray(0.5))
    return jnp.asarray(2.0 * np.sin(np.pi * x)), params, jnp.asarray(L), plan


# --------------------------------------------------------------------------- the shared step


def matrix(y, params, L):
    """A(y) = -L - diag(y^2) - c K(y), K the dense Gaussian kernel of the state."""
    import jax.numpy as jnp

    kernel = jnp.exp(-(y[:, None] - y[None, :]) ** 2)
    return -L - jnp.diag(y ** 2) - params.c * kernel


def bdf2_step(y, y_prev, dt, dt_prev, params, L):
    """Linearly implicit variable-step BDF2 (w = dt/dt_prev); w = 0 (dt_prev = 0) is semi-implicit Euler."""
    import jax.numpy as jnp

    first = dt_prev == 0
    w = jnp.where(first, 0.0, dt / jnp.where(first, 1.0, dt_prev))
    a = matrix((1 + w) * y - w * y_prev, params, L)
    lhs = (1 + 2 * w) / (1 + w) * jnp.eye(y.shape[0]) - dt * a
    rhs = (1 + w) * y - w ** 2 / (1 + w) * y_prev + dt * params.b
    return jnp.linalg.solve(lhs, rhs)


# --------------------------------------------------------------------------- (1) lax.scan


def chunk_length(steps):
    """The divisor of `steps` nearest sqrt(steps)."""
    divisors = [d for d in range(1, steps + 1) if steps % d == 0]
    return min(divisors, key=lambda d: abs(d - steps ** 0.5))


def solve_scan(y0, params, L, plan, checkpoint=False):
    """Outputs at plan.ts_save, (saves, n): nested lax.scan, chunks checkpointed if asked."""
    import jax
    import jax.numpy as jnp

    steps = plan.slots.shape[0]
    chunk = chunk_length(steps)

    def body(carry, x):
        y, y_prev, dt_prev, buf = carry
        t0, t1, slot, weight = x
        dt = t1 - t0
        y1 = bdf2_step(y, y_prev, dt, dt_prev, params, L)
        buf = buf.at[slot].set(y[None] + weight[:, None] * (y1 - y)[None])
        return (y1, y, dt, buf), None

    def run_chunk(carry, xs):
        return jax.lax.scan(body, carry, xs)[0], None

    if checkpoint:
        run_chunk = jax.checkpoint(run_chunk)
    xs = (plan.ts[:-1], plan.ts[1:], plan.slots, plan.weights)
    xs = jax.tree.map(lambda a: a.reshape((steps // chunk, chunk) + a.shape[1:]), xs)
    buf = jnp.zeros((plan.ts_save.shape[0] + 1, y0.shape[0]), y0.dtype)  # last row: no output
    carry = (y0, y0, jnp.zeros((), plan.ts.dtype), buf)
    return jax.lax.scan(run_chunk, carry, xs)[0][3][:-1]


# --------------------------------------------------------------------------- (2) diffrax


@functools.cache
def diffrax_solver_class():
    """The custom diffrax solver: the previous step (y_prev, dt_prev) is its solver state."""
    import diffrax
    import jax.numpy as jnp

    class SemiImplicitBDF2(diffrax.AbstractSolver):
        term_structure: ClassVar = diffrax.ODETerm
        interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

        def order(self, terms):
            return 2

        def init(self, terms, t0, t1, y0, args):
            return y0, jnp.zeros((), jnp.result_type(t0, float))

        def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
            y_prev, dt_prev = solver_state
            params, L = args
            y1 = bdf2_step(y0, y_prev, t1 - t0, dt_prev, params, L)
            return y1, None, dict(y0=y0, y1=y1), (y0, t1 - t0), diffrax.RESULTS.successful

        def func(self, terms, t0, y0, args):
            return terms.vf(t0, y0, args)

    return SemiImplicitBDF2


def vector_field(t, y, args):
    """f(t, y) = A(y) y + b (diffrax's ODETerm; the solver's step does not call it)."""
    params, L = args
    return matrix(y, params, L) @ y + params.b


def solve_diffrax(y0, params, L, plan, checkpoint=False, checkpoints=None):
    """Outputs at plan.ts_save, (saves, n): diffeqsolve with StepTo, SaveAt(ts) and the custom solver;
    `checkpoints`: RecursiveCheckpointAdjoint's (None: its default, ~sqrt(2 max_steps))."""
    import diffrax

    del checkpoint  # RecursiveCheckpointAdjoint checkpoints on its own
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), diffrax_solver_class()(), t0=plan.ts[0], t1=plan.ts[-1],
        dt0=None, y0=y0, args=(params, L), saveat=diffrax.SaveAt(ts=plan.ts_save),
        stepsize_controller=diffrax.StepTo(ts=plan.ts), max_steps=plan.ts.shape[0] - 1,
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints))
    return sol.ys


SOLVERS = dict(scan=solve_scan, diffrax=solve_diffrax,
               diffrax_ck=functools.partial(solve_diffrax, checkpoints=STEPS))


# --------------------------------------------------------------------------- tasks and timing


def task(method, name, members, size=SIZE):
    """(function, arguments) for one measurement."""
    import jax
    import jax.numpy as jnp

    solve = SOLVERS[method]
    y0, params, L, plan = problem(size)
    if name == "forward":
        return solve, (y0, params, L, plan)
    if name == "grad":
        def loss(y0, params, L, plan):
            return jnp.sum(solve(y0, params, L, plan, checkpoint=True)[-1] ** 2)
        return jax.grad(loss, argnums=(0, 1)), (y0, params, L, plan)
    ys0 = y0[None] * (1.0 + 0.1 * jnp.arange(members))[:, None]
    return jax.vmap(solve, in_axes=(0, None, None, None)), (ys0, params, L, plan)


def timed(fn):
    """(result, CPU s, wall s) of fn() with its result blocked on."""
    import jax

    c0, w0 = time.process_time(), time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.process_time() - c0, time.perf_counter() - w0


def measure(method, name, mode, members, repeats, save=None):
    """Timings (CPU s, wall s) of one task in this (fresh) process; the result's leaves to `save` (.npz)."""
    import jax
    import numpy as np

    fn, args = task(method, name, members)
    if mode == "jit":
        return {"first jit call (fresh process)": timed(lambda: jax.jit(fn)(*args))[1:]}
    lowered, *lower = timed(lambda: jax.jit(fn).lower(*args))
    compiled, *comp = timed(lowered.compile)
    out, *first = timed(lambda: compiled(*args))
    if save:
        np.savez(save, *jax.tree.leaves(out))
    runs = [timed(lambda: compiled(*args))[1:] for _ in range(repeats)]
    # a second program in the same process (n = 98): the per-program cost without one-time warm-up
    fn2, args2 = task(method, name, members, size=SIZE - 1)
    lowered2, *lower2 = timed(lambda: jax.jit(fn2).lower(*args2))
    _, *comp2 = timed(lowered2.compile)
    return {"trace + lower": lower, "compile": comp, "first call of compiled": first,
            "run (best)": min(runs), "2nd program: trace + lower": lower2, "2nd program: compile": comp2}


def differences(saved):
    """Largest |method - scan| / max |scan| over the saved outputs of each (method, task)."""
    import numpy as np

    out = {}
    for name in TASKS:
        with np.load(saved("scan", name)) as f:
            ref = [f[k] for k in f.files]
        for method in (m for m, tasks in METHODS.items() if m != "scan" and name in tasks):
            with np.load(saved(method, name)) as f:
                out[f"{method} {name}"] = max(float(np.max(np.abs(a - f[k])) / np.max(np.abs(a)))
                                              for a, k in zip(ref, f.files))
    return out


# --------------------------------------------------------------------------- driver and report


def child(argv):
    """Entry of a measuring subprocess: prints one JSON line."""
    configure_jax()
    method, name, mode, members, repeats, save = argv[0], argv[1], argv[2], int(argv[3]), int(argv[4]), argv[5]
    print(json.dumps(measure(method, name, mode, members, repeats, save if save != "-" else None)))


def spawn(*argv):
    """Run one child in a fresh process; its JSON result."""
    env = dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false", JAXVES_CACHE_DIR="off")
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", *map(str, argv)],
                          capture_output=True, text=True, env=env, check=False)
    if proc.returncode:
        sys.exit(f"child {argv} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure_all(members, repeats, rounds, budget):
    """results[method][task][quantity] = [CPU s, wall s], the minimum over up to `rounds` rounds of fresh
    processes (no new round once it would likely end past `budget` s), the differences of the outputs
    (first round's 'aot' processes) and the number of rounds done."""
    results = {m: {t: {} for t in tasks} for m, tasks in METHODS.items()}
    start, done, errors = time.perf_counter(), 0, {}
    with tempfile.TemporaryDirectory() as tmp:
        def saved(method, name):
            return os.path.join(tmp, f"{method}-{name}.npz")

        while done < rounds and (not done or (time.perf_counter() - start) * (done + 1) / done < budget):
            for name in TASKS:
                for method in (m for m, tasks in METHODS.items() if name in tasks):
                    for mode in MODES:
                        save = saved(method, name) if mode == "aot" and not done else "-"
                        for key, val in spawn(method, name, mode, members, repeats, save).items():
                            old = results[method][name].get(key, val)
                            results[method][name][key] = [min(a, b) for a, b in zip(old, val)]
                    print(f"round {done + 1}: {method} {name}", flush=True)
            if not done:
                errors = differences(saved)
            done += 1
    return results, errors, done


def machine():
    """Date, CPUs, load and versions for the report."""
    import diffrax
    import equinox
    import jax
    import jaxlib

    with open("/proc/cpuinfo") as fh:
        cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), "?")
    return dict(date=subprocess.run(["date"], capture_output=True, text=True).stdout.strip(),
                nproc=subprocess.run(["nproc"], capture_output=True, text=True).stdout.strip(), cpu=cpu,
                load=" ".join(f"{x:.2f}" for x in os.getloadavg()), python=platform.python_version(),
                versions=f"jax {jax.__version__}, jaxlib {jaxlib.__version__}, "
                         f"diffrax {diffrax.__version__}, equinox {equinox.__version__}")


def with_derived(rows):
    """Add compile = trace + lower + compile and the run time per step (ms)."""
    total = [a + b for a, b in zip(rows["trace + lower"], rows["compile"])]
    total2 = [a + b for a, b in zip(rows["2nd program: trace + lower"], rows["2nd program: compile"])]
    return {**rows, "= compile (trace + lower + compile)": total, "= 2nd program: compile": total2,
            "= run per step, ms": [1e3 * v / STEPS for v in rows["run (best)"]]}


def table(results, clock):
    """Markdown table of one clock (0: CPU, 1: wall): each method's seconds, then ratios to the scan."""
    others = [m for m in METHODS if m != "scan"]
    head = ["task", "quantity", *METHODS, *(f"{m} / scan" for m in others)]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in TASKS:
        vals = {m: with_derived(results[m][name]) for m in METHODS if name in results[m]}
        for key in vals["scan"]:
            cells = [f"{vals[m][key][clock]:.3g}" if m in vals else "" for m in METHODS]
            cells += [f"{vals[m][key][clock] / vals['scan'][key][clock]:.2f}" if m in vals else "" for m in others]
            rows.append(f"| {name} | {key} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def compare(s, d, name, label):
    """One summary line (CPU s): compile against the 2 s target, first call, run and per-step cost."""
    def pair(key, fmt=".2f"):
        a, b = s[key][0], d[key][0]
        return f"{a:{fmt}} vs {b:{fmt}} s (x{b / a:.2f}, {b - a:+{fmt}})"

    comp = d["= compile (trace + lower + compile)"][0]
    over = 1e6 * (d["run (best)"][0] - s["run (best)"][0]) / STEPS
    return (f"- {name}, scan vs {label}: compile {pair('= compile (trace + lower + compile)')} "
            f"({label} {'within' if comp < 2 else 'over'} the 2 s target); 2nd program "
            f"{pair('= 2nd program: compile')}; first jit call {pair('first jit call (fresh process)')}; "
            f"run {pair('run (best)', '.3f')}, {over:+.1f} us per step "
            f"({100 * (d['run (best)'][0] / s['run (best)'][0] - 1):+.0f} % of the scan's step).")


def summary(results):
    """compare() for every method and task against the scan."""
    return "\n".join(compare(with_derived(results["scan"][name]), with_derived(results[m][name]), name, m)
                     for name in TASKS for m in METHODS if m != "scan" and name in results[m])


def report(results, errors, info, args, command):
    return f"""# diffrax versus hand-written lax.scan for the SBDF2 time stepping

- Date: {info['date']}
- Machine: {info['nproc']} CPUs ({info['cpu']}), shared with other jobs; load average at start
  {info['load']}; Python {info['python']}; {info['versions']}; CPU backend, float64, persistent
  compilation cache off, single-threaded XLA and OpenBLAS
  (jaxves.runtime.configure(cache=False, xla_single_thread=True)).
- Command: `{command}`
- Toy problem (the script's docstring): state of {SIZE} float64; each step assembles a dense
  {SIZE}x{SIZE} matrix (Gaussian kernel of the state, fixed SPD L, diag(y^2)) and solves it
  (jnp.linalg.solve); {STEPS} steps (geometric ramp of 50, then equal steps to t = 1); {SAVES} outputs
  by linear interpolation. grad: jax.grad of sum(y(t_end)^2) with respect to y0 and (b, c); scan with
  jax.checkpoint on chunks of {chunk_length(STEPS)} steps, diffrax with RecursiveCheckpointAdjoint()
  (diffrax: default checkpoints; diffrax_ck: checkpoints = {STEPS}, one per step). vmap: {args.members} members (different y0).
- Each (method, task) is timed in fresh processes: 'aot' rows in one (trace + lower, compile, first
  call of the compiled function, run = best of {args.repeats} calls, then a second program of size
  {SIZE - 1} in the same process: the per-program cost once the one-time warm-up is paid), the first
  call of jax.jit(f) in another. Every number is the minimum over {args.rounds} such round(s); the outputs compared are those of the
  first round's 'aot' processes.
  CPU = time.process_time (all threads), wall = time.perf_counter; "X / scan" = ratio.

## Same answer

Largest |method - scan| / max |scan| over all outputs: {", ".join(f"{k} {v:.1e}" for k, v in errors.items())}.

## CPU seconds (unless marked)

{table(results, 0)}

## Wall seconds (unless marked)

{table(results, 1)}

## Summary (CPU: on this shared machine wall time is inflated by other jobs; XLA's compile uses
a few threads, so its CPU time can exceed its wall time on an idle machine)

{summary(results)}

Notes: 'trace + lower' is Python work (jaxpr tracing, lowering to StableHLO) and is paid in every
process, also when JAX's persistent compilation cache (on in jaxves's entry points) supplies the
compiled program; 'compile' is what that cache saves on a second run. The '2nd program' rows show
the cost per program after one-time warm-up (first use of diffrax/equinox code paths).
"""


def main():
    if "--child" in sys.argv:
        return child(sys.argv[sys.argv.index("--child") + 1:])
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--members", type=int, default=4, help="vmap batch size")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls of a compiled function")
    parser.add_argument("--rounds", type=int, default=2, help="fresh processes per measurement (minimum)")
    parser.add_argument("--budget", type=float, default=180.0,
                        help="no further round if it would likely end after this many seconds")
    parser.add_argument("--out", default=RESULTS)
    args = parser.parse_args()
    command = "python " + " ".join([os.path.relpath(__file__, os.getcwd())] + sys.argv[1:])
    info = machine()
    results, errors, args.rounds = measure_all(args.members, args.repeats, args.rounds, args.budget)
    text = report(results, errors, info, args, command)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        fh.write(text)
    print(text)


if __name__ == "__main__":
    main()
