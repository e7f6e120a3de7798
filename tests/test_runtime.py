"""Entry-point set-up: the persistent compilation cache is used by a second process; XLA flags and host devices."""
import os
import subprocess
import sys

import pytest

from jaxves import runtime

SCRIPT = """
import sys
from jaxves import cli
sys.exit(cli.main(["run", "up-tm", "--n", "16", "--dt", "0.1", "--t-end", "0.5", "--out", sys.argv[1],
                   "--no-animation"]))
"""


def test_cache_directory_is_filled_and_reused(tmp_path):
    """Every program is stored (threshold 0 s: with 0.5 s, a program compiled in just under it by the first
    process and just over it by the second, on a loaded machine, would be a new entry), and a second process
    finds them all."""
    env = dict(os.environ, JAXVES_CACHE_DIR=str(tmp_path / "cache"), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    runs = []
    for k in range(2):
        proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / f"out{k}")], env=env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs.append(sorted(os.listdir(tmp_path / "cache")))
    assert runs[0], "the first run stored no compiled program"
    assert runs[1] == runs[0]  # the second run found every program in the cache (no new entries)


def test_cache_can_be_switched_off(monkeypatch):
    monkeypatch.setenv(runtime.CACHE_ENV, "off")
    assert runtime.enable_compilation_cache() is None


XLA_PROBE = """
import os, sys
from jaxves import runtime
print(runtime.{call})
import jax, jax.numpy as jnp
print(os.environ.get("XLA_FLAGS", ""))
print(len(jax.devices()), float(jnp.ones(3).sum()))
"""


def _probe(call, **env):
    full = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXVES_XLA_THREADS", "JAXVES_HOST_DEVICES")}
    full.update(env, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", XLA_PROBE.format(call=call)], env=full, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0 and "Unknown flag" not in proc.stderr, proc.stderr[-2000:]
    return proc.stdout.splitlines()


def test_xla_single_thread_flag_is_one_xla_accepts():
    """Every token added to XLA_FLAGS is a --flag that XLA parses (XLA silently skips a bare word such as
    'intra_op_parallelism_threads=1' after a first flag, and stops on an unknown --flag)."""
    description, flags, devices = _probe("limit_xla_threads()", XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert flags.split() == ["--xla_force_host_platform_device_count=2", "--xla_cpu_multi_thread_eigen=false"]
    assert description == f"XLA_FLAGS='{flags}'" and devices == "2 3.0"
    _, flags, _ = _probe("limit_xla_threads()", XLA_FLAGS="--xla_cpu_multi_thread_eigen=true")
    assert flags == "--xla_cpu_multi_thread_eigen=true"  # the user's setting is kept


def test_host_devices_one_per_core_before_the_first_computation():
    description, _, devices = _probe("use_host_devices(3)")
    assert description == "3 host devices" and devices == "3 3.0"
    assert _probe("use_host_devices()", JAXVES_HOST_DEVICES="2")[2] == "2 3.0"
    description, _, devices = _probe("use_host_devices(3)", XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert description == "host devices as XLA_FLAGS sets them" and devices == "2 3.0"


def test_host_devices_unchanged_once_jax_has_started():
    import jax.numpy as jnp

    float(jnp.ones(2).sum())  # the backend of this process is running
    count = runtime.jax.device_count()
    assert runtime.use_host_devices(count + 1) == "host devices unchanged (JAX's backend had started)"
    assert runtime.jax.device_count() == count


def test_host_devices_from_the_environment(monkeypatch):
    monkeypatch.setenv(runtime.HOST_DEVICES_ENV, "3")
    assert runtime.default_host_devices() == 3
    monkeypatch.setenv(runtime.HOST_DEVICES_ENV, "all")
    with pytest.raises(ValueError, match=r"\$JAXVES_HOST_DEVICES = 'all' must be a whole number"):
        runtime.default_host_devices()
