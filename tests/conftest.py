"""Test configuration: float64 everywhere (the entry point switches it on), and one persistent
compilation cache per test session, in a fresh temporary folder: every program is compiled at least
once in every run (nothing comes from an earlier run or from the user's cache, which
JAXVES_CACHE_DIR = off keeps out), and a module that needs a program an earlier module compiled
reads it back instead of compiling it again (tests/test_runtime.py tests the cache itself). Under
pytest-xdist (the default: two workers) each worker runs XLA's CPU kernels single-threaded."""
import os
import shutil
import tempfile

import jax

from jaxves import runtime

if os.environ.get("PYTEST_XDIST_WORKER"):  # one core per worker: XLA's thread pool would oversubscribe them
    runtime.limit_xla_threads()
os.environ.setdefault("JAXVES_CACHE_DIR", "off")
jax.config.update("jax_enable_x64", True)
SESSION_CACHE = tempfile.mkdtemp(prefix="jaxves-test-cache-")
jax.config.update("jax_compilation_cache_dir", SESSION_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after every test module: a full run compiles thousands of
    programs, and keeping them all alive exhausts the process's memory mappings (XLA aborted a
    late compile in one process after ~20 minutes)."""
    yield
    jax.clear_caches()


def pytest_sessionfinish(session, exitstatus):
    shutil.rmtree(SESSION_CACHE, ignore_errors=True)
