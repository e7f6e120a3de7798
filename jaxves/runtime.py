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

Before the first JAX computation an entry point may also make XLA's CPU
kernels single-threaded (``limit_xla_threads``, for robust CPU timings) or
split the CPU into one JAX device per core (``use_host_devices``, for sweeps).
"""
from __future__ import annotations

import ctypes
import os

import jax

CACHE_ENV = "JAXVES_CACHE_DIR"
HOST_DEVICES_ENV = "JAXVES_HOST_DEVICES"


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


def _xla_flag_given(flag: str) -> bool:
    """True when XLA_FLAGS sets --flag already (the user's setting wins)."""
    return any(token.split("=", 1)[0] == f"--{flag}" for token in os.environ.get("XLA_FLAGS", "").split())


def limit_xla_threads() -> str:
    """Single-threaded Eigen in XLA's CPU kernels unless JAXVES_XLA_THREADS is set; returns a description.

    Adds --xla_cpu_multi_thread_eigen=false to XLA_FLAGS: on a shared machine the
    threads of the default pool busy-wait and inflate CPU time (seen 4x on this
    2-core machine under load). XLA reads XLA_FLAGS once, when JAX's backend
    starts: call this before the first JAX computation.
    """
    flag = "xla_cpu_multi_thread_eigen"
    if "JAXVES_XLA_THREADS" in os.environ:
        return "XLA default threads (JAXVES_XLA_THREADS is set)"
    if not _xla_flag_given(flag):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --{flag}=false").strip()
    return f"XLA_FLAGS='{os.environ['XLA_FLAGS']}'"


def default_host_devices() -> int:
    """Host devices for sweeps: $JAXVES_HOST_DEVICES, else one per core (os.cpu_count())."""
    text = os.environ.get(HOST_DEVICES_ENV)
    if text is None:
        return os.cpu_count() or 1
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"${HOST_DEVICES_ENV} = {text!r} must be a whole number") from None


def use_host_devices(count: int | None = None) -> str:
    """Split the CPU into ``count`` JAX devices (default ``default_host_devices()``); returns a description.

    A sweep shards its members over the devices, so one device per core runs
    them in parallel (2.4x the serial throughput on a 2-core machine,
    benchmarks/results/sweep.md). Sets ``jax_num_cpu_devices``, unless XLA_FLAGS
    gives --xla_force_host_platform_device_count. Only before the first JAX
    computation: once the backend has started its devices stay as they are.
    """
    count = default_host_devices() if count is None else int(count)
    if count < 1:
        raise ValueError(f"host devices = {count} must be >= 1")
    if _xla_flag_given("xla_force_host_platform_device_count"):
        return "host devices as XLA_FLAGS sets them"
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:  # raised once the backend has started with another count
        return "host devices unchanged (JAX's backend had started)"
    return f"{count} host device{'s' if count > 1 else ''}"


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Use JAX's persistent compilation cache in ``path`` (default $JAXVES_CACHE_DIR or
    ~/.cache/jaxves/jax; 'off' disables); programs compiling for >= 0.5 s are stored
    (unless $JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS sets the threshold).
    Returns the directory, or None when disabled."""
    path = os.environ.get(CACHE_ENV, os.path.join(os.path.expanduser("~"), ".cache", "jaxves", "jax")) \
        if path is None else path
    if not path or path.lower() == "off":
        return None
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def configure(threads: bool = True, cache: bool = True, xla_single_thread: bool = False) -> dict:
    """Float64, one OpenBLAS thread (unless OPENBLAS_NUM_THREADS is set), the persistent
    compilation cache, and optionally a single-threaded XLA CPU pool (benchmarks: robust
    CPU timings; call before the first computation); returns what was set, for reports."""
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
