"""How jaxves's programs are compiled: XLA's options by kind of program.

A fresh process spends most of its time compiling (benchmarks/results/speed.md): XLA's CPU
back end optimises every program for speed, which pays off for the stepping program (run
thousands of times) but not for the programs that run once per run or shape (the
stress-free shape's JAX Newton solve and its sampling for a traced nu, the t = 0 electrostatics, a
resampling).

Three compiles (``COMPILES``): 'optimised' (XLA's fusion emitters, LLVM -O3), 'quick' (``QUICK``:
its loop emitters, LLVM -O1) and 'unoptimised' (``UNOPTIMISED``: the loop emitters, LLVM -O0). On two
cores the stepping program compiles in ~3.1-3.7 / 1.8-2.2 / 0.9-1.3 s and steps in 1x / 1.4-1.8x /
2.5-4.1x the optimised time (benchmarks/results/optimise_choice.md), so a run of few steps gets its result soonest
unoptimised, a long one optimised. ``Numerics.compile`` chooses; 'auto' (default) is resolved by the
entry points that plan their steps (``chosen``: ``jaxves.solve`` and ``jaxves.simulate`` by the run's
steps, sweeps by all members' steps) to the compile of the shortest predicted compile plus steps
(``predicted_seconds``: power laws in n fitted to the measured ``COSTS``); error-controlled steps and
the fits of ``jaxves.inference`` take 'optimised' for 'auto' (their step count is not known before
the run), and a program staged inside another (under jit, vmap or grad) takes the enclosing
program's options. A program used again (a notebook's reruns of one setting, repeated processes
with the persistent cache) pays its compile once: 'optimised' serves it best. The programs that run
once per run or shape (the t = 0 electrostatics, a resampling, the stress-free shape's JAX solve for
a traced nu) are compiled ``ONCE``: unoptimised (the start's XLA compile in a fresh process: 0.29 s
against 0.83 s quick, benchmarks/results/speed.md, section 1; it runs for milliseconds either way). ``jaxves.design.value_and_grad`` takes ``compile`` too.

Optimised programs on a CPU with AVX-512 are compiled for its 512-bit vectors (``WIDE``; XLA
prefers 256 bits by default): the ring kernels and the other elementwise work of a step run 8
doubles per instruction instead of 4: a time step at n = 16-32 takes 0.83-0.89x the CPU time
(0.93x at n = 48), the kernels 0.79x, at the same compile time and with results equal to
round-off (benchmarks/results/vector_width.md). ``$JAXVES_VECTOR_BITS = 256`` keeps XLA's default.

On other back ends than the CPU the options are XLA's defaults (not measured there).
"""
from __future__ import annotations

import dataclasses
import functools
import os
import threading

import equinox as eqx
import jax
import numpy as np

#: the compiles of a stepping program, fastest steps first (``Numerics.compile``, besides 'auto')
COMPILES = ("optimised", "quick", "unoptimised")
#: XLA's CPU options of the 'quick' compile: the loop emitters, LLVM -O1
QUICK = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
#: of the 'unoptimised' compile: the loop emitters, LLVM -O0
UNOPTIMISED = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 0}
#: the compile of the programs that run once per run or shape
ONCE = "unoptimised"
#: the options of an optimised program on a CPU with AVX-512
WIDE = {"xla_cpu_prefer_vector_width": 512}
#: environment variable that sets the vector bits (256: XLA's default preference, also on AVX-512)
VECTOR_BITS_ENV = "JAXVES_VECTOR_BITS"


@functools.lru_cache(maxsize=1)
def cpu_vector_bits(cpuinfo: str = "/proc/cpuinfo") -> int:
    """Bits of the widest vectors this CPU gives XLA: $JAXVES_VECTOR_BITS if set, else 512 where
    ``cpuinfo`` lists avx512f, else 256 (also where the file cannot be read: XLA's own preference)."""
    if VECTOR_BITS_ENV in os.environ:
        text = os.environ[VECTOR_BITS_ENV]
        if text not in ("256", "512"):
            raise ValueError(f"${VECTOR_BITS_ENV} = {text!r} must be 256 or 512")
        return int(text)
    try:
        with open(cpuinfo) as fh:
            flags = next((line.split(":", 1)[1].split() for line in fh if line.startswith("flags")), [])
    except OSError:
        return 256
    return 512 if "avx512f" in flags else 256


#: path -> compile -> n -> (XLA compile s, ms per step) of the stepping program, measured on two cores for
#: simulate's chunk of UP(t_m) on the mirror path ('mirror') and the general path ('none')
#: (benchmarks/results/optimise_choice.md)
COSTS = {
    "mirror": {
        "optimised": {16: (3.13, 0.228), 24: (3.28, 0.437), 32: (3.32, 0.684), 48: (4.82, 1.434), 64: (3.64, 2.068)},
        "quick": {16: (1.82, 0.363), 24: (1.95, 0.669), 32: (1.95, 1.103), 48: (2.15, 2.326), 64: (3.08, 2.965)},
        "unoptimised": {16: (0.93, 0.822), 24: (1.05, 1.391), 32: (1.06, 2.213), 48: (1.26, 3.606), 64: (1.24, 6.92)},
    },
    "none": {
        "optimised": {16: (3.69, 0.406), 24: (3.03, 0.54), 32: (2.9, 1.176), 48: (3.68, 2.04), 64: (3.59, 2.824)},
        "quick": {16: (2.03, 0.696), 24: (1.75, 0.943), 32: (1.81, 1.796), 48: (2.45, 2.856), 64: (2.23, 4.755)},
        "unoptimised": {16: (1.26, 1.65), 24: (1.13, 1.861), 32: (0.95, 3.999), 48: (1.22, 5.476), 64: (1.19, 8.189)},
    },
}


@functools.lru_cache(maxsize=None)
def _power_laws(path: str, compile: str) -> np.ndarray:
    """(2, 2): the least-squares lines (slope, intercept) in (log n, log value) through the compile seconds
    and the ms per step of ``COSTS[path][compile]``: power laws in n that smooth the timings' scatter."""
    table = COSTS[path][compile]
    ns = np.log(np.asarray(list(table), dtype=np.float64))
    return np.stack([np.polyfit(ns, np.log([v[part] for v in table.values()]), 1) for part in (0, 1)])


def predicted_seconds(compile: str, n: int, symmetry: str, steps: int) -> float:
    """Predicted seconds of a stepping program's XLA compile plus ``steps`` steps: the power laws in n of
    the path's ``COSTS`` (symmetry 'mirror', else the general path)."""
    laws = _power_laws("mirror" if symmetry == "mirror" else "none", compile)
    compile_s, step_ms = np.exp(laws[:, 0] * np.log(n) + laws[:, 1])
    return float(compile_s + 1e-3 * step_ms * steps)


def chosen(numerics, steps: int | None):
    """``numerics`` with ``compile = 'auto'`` resolved for a program that runs ``steps`` steps: the compile
    of the shortest ``predicted_seconds`` (steps None, not known before the run: 'optimised'). Other
    settings are returned as they are."""
    if numerics.compile != "auto":
        return numerics
    best = compile_of(numerics) if steps is None else min(
        COMPILES, key=lambda c: predicted_seconds(c, numerics.n, numerics.symmetry, steps))
    return dataclasses.replace(numerics, compile=best)


def compile_of(numerics) -> str:
    """The compile ``numerics`` asks for ('auto' unresolved, the steps not known: 'optimised')."""
    return "optimised" if numerics.compile == "auto" else numerics.compile


def _checked(compile: str) -> str:
    if compile not in COMPILES:
        raise ValueError(f"compile = {compile!r} is not one of {COMPILES}")
    return compile


def options(compile: str = "optimised") -> dict | None:
    """XLA compiler options of a compile (``COMPILES``): on the CPU ``QUICK`` or ``UNOPTIMISED``, or for
    'optimised' ``WIDE`` where the CPU has 512-bit vectors; otherwise None (XLA's defaults)."""
    _checked(compile)
    if jax.default_backend() != "cpu":
        return None
    if compile != "optimised":
        return dict(quick=QUICK, unoptimised=UNOPTIMISED)[compile]
    return WIDE if cpu_vector_bits() >= 512 else None


def jit(fn=None, *, compile: str = "optimised", **jit_kwargs):
    """``equinox.filter_jit`` of ``fn``, compiled with ``options(compile)``.

    The back end is read at the first call (importing jaxves initialises no back end).
    """
    if fn is None:
        return functools.partial(jit, compile=compile, **jit_kwargs)
    return _by_backend(lambda compiler_options: eqx.filter_jit(fn, compiler_options=compiler_options, **jit_kwargs),
                       fn, compile)


def array_jit(fn, *, compile: str = "optimised"):
    """``jax.jit`` of ``fn`` (every argument traced, so new values reuse the program), compiled with
    ``options(compile)``."""
    return _by_backend(lambda compiler_options: jax.jit(fn, compiler_options=compiler_options), fn, compile)


def _by_backend(make, fn, compile: str):
    """``make(compiler_options)`` per back end, built at the first call there (``call.lower`` lowers it);
    ``compile`` checked now."""
    _checked(compile)
    compiled = {}

    def program(args, kwargs):
        # Inside an enclosing program (a new array is then a tracer) or a transformation (traced
        # arguments: grad and vmap stage the program too), XLA's defaults: JAX takes compiler options
        # on top-level programs only.
        # (device_put of a numpy constant: a tracer inside a trace, and no program compiled outside)
        probe = jax.device_put(np.float64(0.0))
        staged = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((probe, args, kwargs)))
        key = None if staged else jax.default_backend()
        if key not in compiled:
            compiled[key] = make(None if staged else options(compile))
        return compiled[key]

    @functools.wraps(fn)
    def call(*args, **kwargs):
        return program(args, kwargs)(*args, **kwargs)

    call.lower = lambda *args, **kwargs: program(args, kwargs).lower(*args, **kwargs)
    return call


def compile_ahead(program, *args, **kwargs) -> threading.Thread:
    """Lower ``program`` (made by this module) for these arguments now and compile it in a background
    thread.

    Tracing and lowering hold the GIL, so they run here, before the caller's next work; XLA compiles
    outside the GIL, so that work (the t = 0 electrostatics, say) then runs on another core meanwhile.
    A later call whose arguments have the same shapes, dtypes and static values finds the program
    compiled (JAX's in-memory cache). Join the thread before that call (else the call compiles the
    program a second time). A failure is left to the call to raise.
    """
    try:
        lowered = program.lower(*args, **kwargs)
    except Exception:  # noqa: BLE001 -- the call itself traces again and raises
        lowered = None

    def work():
        try:
            if lowered is not None:
                lowered.compile()
        except Exception:  # noqa: BLE001 -- the call itself compiles again and raises
            pass

    thread = threading.Thread(target=work, name=f"compile {getattr(program, '__name__', 'program')}", daemon=True)
    thread.start()
    return thread


def by_numerics(numerics_of):
    """Decorator: the program compiled as ``compile_of(numerics_of(*args, **kwargs))`` says: for the
    programs that run the steps (``Numerics.compile``)."""
    def wrap(fn):
        programs = {c: jit(fn, compile=c) for c in COMPILES}

        def program(args, kwargs):
            return programs[compile_of(numerics_of(*args, **kwargs))]

        @functools.wraps(fn)
        def call(*args, **kwargs):
            return program(args, kwargs)(*args, **kwargs)

        call.lower = lambda *args, **kwargs: program(args, kwargs).lower(*args, **kwargs)
        return call

    return wrap


#: a program whose first argument is a ``Stepper`` (``by_numerics`` of its numerics)
stepping = by_numerics(lambda stepper, *args, **kwargs: stepper.numerics)
