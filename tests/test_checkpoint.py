"""jaxves.checkpoint: a run interrupted after any chunk and resumed from its checkpoint is bitwise identical
to an uninterrupted run; a checkpoint of other inputs is refused."""
import dataclasses

import numpy as np
import pytest

import jaxves
from jaxves import pulses
from jaxves.diagnostics import Result

# the numerics of tests/test_io.py: one compile per pytest process
NUMERICS = jaxves.Numerics(n=16, dt=0.05)
PHYSICS = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
PULSE = pulses.bipolar(0.6, 0.6)
RUN = dict(t_end=2.0, numerics=NUMERICS, save_every=0.1, steps_per_chunk=10, frames_per_chunk=4)


class Interrupt(Exception):
    pass


def _interrupt_after(chunks: int):
    seen = []

    def on_chunk(partial):
        seen.append(partial.t[-1])
        if len(seen) == chunks:
            raise Interrupt
    return on_chunk


def _assert_identical(a: Result, b: Result):
    for f in dataclasses.fields(Result):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y, equal_nan=True), f.name
        else:
            assert x == y or (x != x and y != y), f.name


@pytest.fixture(scope="module")
def uninterrupted():
    return jaxves.simulate(None, PHYSICS, PULSE, **RUN)


@pytest.mark.parametrize("chunks", [1, 3])
def test_resume_after_a_kill_is_bitwise_identical(uninterrupted, tmp_path, chunks):
    path = tmp_path / "run.ckpt.npz"
    with pytest.raises(Interrupt):
        jaxves.simulate(None, PHYSICS, PULSE, **RUN, checkpoint=path, on_chunk=_interrupt_after(chunks))
    assert path.exists()
    resumed_chunks = []
    resumed = jaxves.simulate(None, PHYSICS, PULSE, **RUN, checkpoint=path,
                              on_chunk=lambda partial: resumed_chunks.append(partial.t[-1]))
    _assert_identical(resumed, uninterrupted)
    assert resumed_chunks[0] > uninterrupted.t[0]  # it continued, it did not start again ...
    assert len(resumed_chunks) < int(np.ceil((uninterrupted.t.size - 1) / RUN["steps_per_chunk"]))
    assert not path.exists()  # ... and removed its checkpoint at the end


def test_checkpoint_of_another_run_is_refused(tmp_path):
    path = tmp_path / "run.ckpt.npz"
    with pytest.raises(Interrupt):
        jaxves.simulate(None, PHYSICS, PULSE, **RUN, checkpoint=path, on_chunk=_interrupt_after(1))
    other = jaxves.Physics(nu=0.9, chi=0.01, beta=2.5, sigma_r=0.1)
    with pytest.raises(ValueError, match="different run"):
        jaxves.simulate(None, other, PULSE, **RUN, checkpoint=path)
    (tmp_path / "junk.npz").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a jaxves checkpoint"):
        jaxves.simulate(None, PHYSICS, PULSE, **RUN, checkpoint=tmp_path / "junk.npz")
