"""Test configuration: float64 everywhere (the entry point switches it on), and one persistent
compilation cache per test session, in a fresh temporary folder that the pytest-xdist workers share
(the default run has two): every program is compiled at least once in every run (nothing comes from
an earlier run or from the user's cache, which JAXVES_CACHE_DIR = off keeps out), and a module that
needs a program another module compiled, on either worker, reads it back instead of compiling it
again (tests/test_runtime.py tests the cache itself)."""
import os
import shutil
import tempfile

import jax

#: environment variable through which the xdist workers find the session's cache folder
SESSION_CACHE_ENV = "JAXVES_TEST_SESSION_CACHE"

os.environ.setdefault("JAXVES_CACHE_DIR", "off")
jax.config.update("jax_enable_x64", True)
if SESSION_CACHE_ENV not in os.environ:  # the controller (or a run without workers) makes it; workers inherit it
    os.environ[SESSION_CACHE_ENV] = tempfile.mkdtemp(prefix="jaxves-test-cache-")
jax.config.update("jax_compilation_cache_dir", os.environ[SESSION_CACHE_ENV])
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
    if not hasattr(session.config, "workerinput"):  # the controller removes it once the workers are done
        shutil.rmtree(os.environ[SESSION_CACHE_ENV], ignore_errors=True)
