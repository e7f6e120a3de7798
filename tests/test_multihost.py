"""Multi-host sweeps (jaxves.sweep over jax.distributed): two CPU processes of one machine.

Each job is two processes of tests/data/multihost_sweep.py (6 members, n = 12,
t_end = 2, chunks of two: one member per process), joined by
``jax.distributed.initialize`` on 127.0.0.1 (JAX_PLATFORMS=cpu; gloo
collectives, jax's CPU default). The jobs share a compilation cache in a
temporary folder, which process 0 of the later jobs loads (jax writes it from
process 0 only; process 1 compiles in every job). Checked: a job's file
equals the same sweep in one process; a job killed (SIGKILL, both processes)
after its first chunk resumes without recomputing it and ends with the
uninterrupted job's file; processes that would compute different members
all stop with ValueError instead of mixing up members. The first check runs in
the default suite (one job, ~20 s wall), the other two in the slow suite.
"""
import importlib.util
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxves import io, shapes

HELPER = Path(__file__).resolve().parent / "data" / "multihost_sweep.py"
JOB_TIMEOUT = 300.0  # seconds per job (about 20 s on an idle 2-core machine)
COMPARED = ["done", "chunk", "status", "steps", "dt_max", "fail_time", "t_reached", "final_aspect_ratio",
            "final_pole_ratio", "min_aspect_ratio", "min_pole_ratio", "time_of_min_aspect_ratio", "area_drift",
            "volume_drift", "aspect_ratio_series", "pole_ratio_series", "final_r", "final_z"]
LABELS = ["sequence", "sequence_pole", "final_kind", "pulse"]


def _helper_module():
    spec = importlib.util.spec_from_file_location("multihost_sweep", HELPER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Job:
    """Two processes of the helper, one sweep (``outs``: the file of each); their output goes to log files."""

    def __init__(self, folder: Path, name: str, outs, *options):
        port = _free_port()
        env = dict(os.environ, JAX_PLATFORMS="cpu", JAXVES_CACHE_DIR=str(folder / "cache"),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
        for name in [k for k in env if k == "XLA_FLAGS" or k.lower().endswith("_proxy")]:
            env.pop(name)  # one CPU device per process; no proxy between the processes
        self.logs = [folder / f"{name}_{i}.log" for i in range(2)]
        self.procs = []
        for i, out in enumerate(outs):
            with open(self.logs[i], "w") as log:
                self.procs.append(subprocess.Popen(
                    [sys.executable, str(HELPER), f"127.0.0.1:{port}", "2", str(i), str(out),
                     "--shape", str(folder / "shape.npz"), *options],
                    env=env, stdout=log, stderr=subprocess.STDOUT))
        self.deadline = time.monotonic() + JOB_TIMEOUT

    def text(self, i: int) -> str:
        return self.logs[i].read_text(errors="replace")

    def report(self) -> str:
        return "\n".join(f"--- process {i} (rc {p.poll()}):\n{self.text(i)[-3000:]}" for i, p in enumerate(self.procs))

    def wait(self) -> list:
        """Exit codes of both processes (past the deadline: both killed, and the test fails)."""
        for p in self.procs:
            try:
                p.wait(timeout=max(1.0, self.deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.kill()
                pytest.fail(f"the job ran past {JOB_TIMEOUT:.0f} s\n{self.report()}")
        return [p.returncode for p in self.procs]

    def wait_for(self, line: str, i: int = 0):
        """Until process i prints ``line`` (the test fails if a process exits first or past the deadline)."""
        while line not in self.text(i):
            if any(p.poll() is not None for p in self.procs) or time.monotonic() > self.deadline:
                self.kill()
                pytest.fail(f"no {line!r} from process {i}\n{self.report()}")
            time.sleep(0.2)

    def kill(self):
        """SIGKILL whichever process still runs."""
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=30)


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    """One two-process job and the same sweep in this process: {"folder", "paths", "jobs"} (~20 s wall).

    Every process starts from the stress-free shape computed here (shape.npz), rather than computing
    it (seconds of compiling that process 1 cannot load from the cache)."""
    folder = tmp_path_factory.mktemp("multihost")
    paths = {k: folder / f"{k}.nc" for k in ("job", "reference", "killed", "copy", "other")}
    helper = _helper_module()
    shape = shapes.initial_shape(helper.BASE.nu, helper.NUMERICS.n)
    np.savez(folder / "shape.npz", r=np.asarray(shape.r), z=np.asarray(shape.z))
    jobs = {"job": Job(folder, "job", [paths["job"]] * 2)}
    try:
        helper.run(str(paths["reference"]), shape)  # in this process, while the job runs
        assert jobs["job"].wait() == [0, 0], jobs["job"].report()
        yield dict(folder=folder, paths=paths, jobs=jobs)
    finally:
        jobs["job"].kill()


@pytest.fixture(scope="module")
def runs(first):
    """The first job's, and a killed, a resumed and a disagreeing job: {"paths": files by name, "jobs": Job
    by name, "partial": the killed job's file (done, complete)} (~70 s wall more: the slow suite)."""
    folder, paths, jobs = first["folder"], first["paths"], dict(first["jobs"])
    try:
        jobs["killed"] = Job(folder, "killed", [paths["killed"]] * 2, "--hold-after", "0")
        jobs["killed"].wait_for("process 0: saved chunk 0")
        jobs["killed"].kill()
        killed = io.load_sweep(paths["killed"])
        partial = dict(done=killed["done"].values.tolist(), complete=int(killed.attrs["complete"]))
        shutil.copyfile(paths["killed"], paths["copy"])

        jobs["disagree"] = Job(folder, "disagree", [paths["copy"], paths["other"]])  # alongside the resumed job
        jobs["resumed"] = Job(folder, "resumed", [paths["killed"]] * 2)
        jobs["disagree"].wait()
        assert jobs["resumed"].wait() == [0, 0], jobs["resumed"].report()
        yield dict(paths=paths, jobs=jobs, partial=partial)
    finally:
        for job in jobs.values():
            job.kill()


def _assert_same(a, b, tol):
    for name in COMPARED:
        x, y = np.asarray(a[name].values, dtype=float), np.asarray(b[name].values, dtype=float)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
        np.testing.assert_allclose(np.nan_to_num(x), np.nan_to_num(y), rtol=0, atol=tol, err_msg=name)
    for name in LABELS:
        assert list(a[name].values) == list(b[name].values), name


def test_two_processes_equal_one_process(first):
    job, ref = io.load_sweep(first["paths"]["job"]), io.load_sweep(first["paths"]["reference"])
    assert int(job.attrs["n_devices"]) == 2 and int(ref.attrs["n_devices"]) == 1
    assert int(job.attrs["complete"]) == 1
    assert job["chunk"].values.tolist() == [0, 0, 1, 1, 2, 2]
    status = job["status"].values
    assert np.all(status[0::2] == 0) and np.all(status[1::2] != 0)  # the beta = 1e4 members blow up
    _assert_same(job, ref, tol=1e-12)


@pytest.mark.slow
def test_killed_job_resumes_without_losing_members(runs):
    assert runs["partial"] == dict(done=[1, 1, 0, 0, 0, 0], complete=0)  # killed with chunk 0 saved
    for i in range(2):
        log = runs["jobs"]["resumed"].text(i)
        assert "saved chunk 0" not in log and f"process {i}: saved chunk 2" in log, log[-3000:]
    resumed = io.load_sweep(runs["paths"]["killed"])
    assert int(resumed.attrs["complete"]) == 1
    _assert_same(resumed, io.load_sweep(runs["paths"]["job"]), tol=0.0)


@pytest.mark.slow
def test_processes_that_would_compute_different_members_all_stop(runs):
    """Process 0 resumes a copy of the killed job's file, process 1 a missing file: both raise ValueError
    before the first chunk (rather than storing one member's results under another's index)."""
    job = runs["jobs"]["disagree"]
    assert [p.returncode for p in job.procs] == [1, 1], job.report()
    for i in range(2):
        assert "ValueError: the processes of this job would compute different members" in job.text(i), job.report()
    assert not runs["paths"]["other"].exists()
    assert io.load_sweep(runs["paths"]["copy"])["done"].values.tolist() == [1, 1, 0, 0, 0, 0]
