"""Long validation runs (excluded from the default run; `python -m pytest -q -m slow`)."""
import numpy as np
import pytest

import jaxves
from jaxves import pulses
from jaxves.shapes import stress_free_shape

pytestmark = pytest.mark.slow


def _spectral_tail(shapes, k_min):
    """Largest Fourier coefficient of r(alpha) above k_min over all frames (roughness indicator)."""
    r = np.asarray(shapes[:, 0])
    ext = np.concatenate([r, -r[:, -2:0:-1]], axis=1)
    return np.max(np.abs(np.fft.rfft(ext, axis=1))[:, k_min:] / ext.shape[1])


@pytest.mark.parametrize("beta,pulse", [(1.0, pulses.dc()), (1.6, pulses.dc()),
                                         (2.0, pulses.two_step(3.0, 7.5, 0.35))])
def test_long_lived_pole_dimples_stay_smooth(beta, pulse):
    """DC beta in [1, 1.6] and the early two-step case dimple the poles for a long time: no spurious growth."""
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=beta, sigma_r=0.1)
    res = jaxves.simulate(stress_free_shape(0.9, "prolate", n=32), physics, pulse, 44.0,
                          jaxves.Numerics(n=32, dt=0.05), save_every=0.5)
    assert res.ok
    assert _spectral_tail(res.shapes, 24) < 1e-4  # smooth shapes have tails < 1e-5 at n = 32
    assert np.max(np.abs(np.asarray(res.volume) / float(res.volume[0]) - 1)) < 1e-4


def test_stable_at_chi_0001():
    """The seed could not go below chi = 0.01; DC beta = 2 at chi = 0.001 runs to t = 44."""
    physics = jaxves.Physics(nu=0.9, chi=0.001, beta=2.0, sigma_r=0.1)
    res = jaxves.simulate(stress_free_shape(0.9, "prolate", n=32), physics, pulses.dc(), 44.0,
                          jaxves.Numerics(n=32, dt=0.05), save_every=0.5)
    assert res.ok and res.sequence == "POP"
    assert np.max(np.abs(np.asarray(res.volume) / float(res.volume[0]) - 1)) < 1e-3


def test_conservation_table_case():
    """The seed's beta = 4.6 conservation case: |dA|/A <= 2e-4 % and |dV|/V <= 3e-4 % up to t_m at dt = 0.0025.

    The drift is temporal (SBDF2, ~dt^1.8: 1.8e-5 at dt = 0.01, 5.1e-6 at 0.005), independent of relabelling.
    """
    physics = jaxves.Physics(nu=0.9, chi=0.02, beta=4.6, sigma_r=0.1)
    res = jaxves.simulate(stress_free_shape(0.9, "prolate", n=32), physics, pulses.dc(), 10.5,
                          jaxves.Numerics(n=32, dt=0.0025), save_every=1.05)
    assert np.max(np.abs(np.asarray(res.area) / float(res.area[0]) - 1)) < 2e-6
    assert np.max(np.abs(np.asarray(res.volume) / float(res.volume[0]) - 1)) < 3e-6
