"""Entry-point set-up: the persistent compilation cache is used by a second process."""
import os
import subprocess
import sys

from jaxves import runtime

SCRIPT = """
import sys
from jaxves import cli
sys.exit(cli.main(["run", "up-tm", "--n", "16", "--dt", "0.1", "--t-end", "0.5", "--out", sys.argv[1],
                   "--no-animation"]))
"""


def test_cache_directory_is_filled_and_reused(tmp_path):
    env = dict(os.environ, JAXVES_CACHE_DIR=str(tmp_path / "cache"))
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
