"""Process set-up for the entry points (CLI, validation, sweeps, benchmarks).

Entry points switch float64 on and call ``configure()``; importing jaxves as
a library changes nothing. ``configure`` also

* limits scipy's OpenBLAS (which jaxlib's CPU LU calls) to one thread: on a
  shared 2-core machine its busy-waiting workers cost 26.8 against 35.7 ms CPU
  per step at n = 48 (benchmarks/results/performance.md);
* turns on JAX's persistent compilation cache, so that a second run of the
  same program (same n, scheme, chunk length) loads its compiled step instead
  of compiling it again (benchmarks/results/performance.md measures both).
  Directory: $JAXVES_CACHE_DIR, default ~/.cache/jaxves/jax; set
  JAXVES_CACHE_DIR=off to disable.
"""
from __future__ import annotations

import os

CACHE_ENV = "JAXVES_CACHE_DIR"


def limit_blas_threads(threads: int = 1) -> str:
    """Single-threaded OpenBLAS unless OPENBLAS_NUM_THREADS is set; returns a description.

    jaxlib's CPU LU (the dense step solve) calls scipy's OpenBLAS, whose worker
    threads busy-wait when the cores are shared: on this 2-core machine under
    load, the LU of the 3(n+1) = 147 step matrix (n = 48) took ~125 ms CPU with
    the default threads against ~0.3 ms single-threaded (sizes <= 144 stay on
    one thread and are unaffected). The variable is read when scipy's OpenBLAS
    is first loaded (at the first LU); if it is already loaded, its
    ``*_set_num_threads`` is called through ctypes.
    """
    import ctypes

    if "OPENBLAS_NUM_THREADS" in os.environ:
        return f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']} (from the environment)"
    os.environ["OPENBLAS_NUM_THREADS"] = str(threads)
    done = []
    try:
        with open("/proc/self/maps") as fh:
            libs = {line.split()[-1] for line in fh if "openblas" in line.lower() and ".so" in line}
    except OSError:
        libs = set()
    for lib in sorted(libs):
        try:
            handle = ctypes.CDLL(lib)
        except OSError:
            continue
        for sym in ("scipy_openblas_set_num_threads", "scipy_openblas_set_num_threads64_",
                    "openblas_set_num_threads", "openblas_set_num_threads64_"):
            if hasattr(handle, sym):
                getattr(handle, sym)(ctypes.c_int(threads))
                done.append(os.path.basename(lib))
                break
    return f"OPENBLAS_NUM_THREADS={threads} (set by the script" + (f"; also via ctypes in {', '.join(done)}" if done else "") + ")"


def limit_xla_threads() -> str:
    """Single-threaded XLA CPU pool unless JAXVES_XLA_THREADS is set (only effective before JAX's
    backend starts, i.e. before the first computation): on a shared machine the default pool's
    threads busy-wait and inflate CPU time (seen 4x on this 2-core machine under load)."""
    from jax._src import xla_bridge

    if "JAXVES_XLA_THREADS" in os.environ:
        return "XLA default thread pool"
    if getattr(xla_bridge, "_backends", None):
        return "XLA thread pool unchanged (backend already started)"
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    return "XLA single-threaded"


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Use JAX's persistent compilation cache in ``path`` (default $JAXVES_CACHE_DIR or
    ~/.cache/jaxves/jax; 'off' disables); programs compiling for >= 0.5 s are stored.
    Returns the directory, or None when disabled."""
    import jax

    path = os.environ.get(CACHE_ENV, os.path.join(os.path.expanduser("~"), ".cache", "jaxves", "jax")) \
        if path is None else path
    if not path or path.lower() == "off":
        return None
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def configure(threads: bool = True, cache: bool = True, xla_single_thread: bool = False) -> dict:
    """Float64, one OpenBLAS thread (unless OPENBLAS_NUM_THREADS is set), the persistent
    compilation cache, and optionally a single-threaded XLA CPU pool (benchmarks: robust
    CPU timings; call before the first computation); returns what was set, for reports."""
    import jax

    if xla_single_thread:
        xla = limit_xla_threads()
    jax.config.update("jax_enable_x64", True)
    done = dict(x64=True)
    if xla_single_thread:
        done["xla"] = xla
    if threads:
        done["blas"] = limit_blas_threads()
    if cache:
        done["cache"] = enable_compilation_cache()
    return done
