"""Stability at the edges of parameter space (small n, short runs): each case runs or stops with a clear message.

The full report at n = 32 is benchmarks/results/extremes.md (python benchmarks/extremes.py).
"""
import numpy as np
import pytest

import jaxves
from jaxves import geometry, pulses
from jaxves.shapes import stress_free_shape

CASES = {
    "chi=0.001": dict(chi=0.001), "chi=1": dict(chi=1.0), "beta=10": dict(beta=10.0),
    "sigma_r=0.01": dict(sigma_r=0.01), "sigma_r=100": dict(sigma_r=100.0),
    "lam=0.1": dict(lam=0.1), "lam=10": dict(lam=10.0), "eps_r=2": dict(eps_r=2.0),
}


@pytest.fixture(scope="module")
def start():
    return geometry.with_resolution(stress_free_shape(0.9, "prolate", n=32), 16)


@pytest.mark.parametrize("name", sorted(CASES))
def test_extreme_parameters_run_or_stop_clearly(start, name):
    params = dict(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1) | CASES[name]
    res = jaxves.simulate(start, jaxves.Physics(**params), pulses.dc(), 1.0, jaxves.Numerics(n=16, dt=0.05),
                          save_every=0.5, throw=False)
    if res.ok:
        assert np.all(np.isfinite(res.aspect_ratio))
        assert np.max(np.abs(np.asarray(res.area) / float(res.area[0]) - 1)) < 0.01
        assert np.max(np.abs(np.asarray(res.volume) / float(res.volume[0]) - 1)) < 0.01
    else:
        assert res.message.startswith("stopped at t =") and ("reduce dt" in res.message or "increase n" in res.message)


@pytest.mark.parametrize("pulse", [pulses.unipolar(0.05), pulses.bipolar(0.05, 0.05), pulses.unipolar(40.0)])
def test_very_short_and_long_pulses(start, pulse):
    res = jaxves.simulate(start, jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1), pulse, 1.0,
                          jaxves.Numerics(n=16, dt=0.05), save_every=0.5)
    assert res.ok and np.all(np.isfinite(res.tmp_pole))
