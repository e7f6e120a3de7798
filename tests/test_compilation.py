"""Quick compilation (jaxves.compilation): the same runs as the optimised programs, to round-off."""
import numpy as np
import pytest

import jaxves
from jaxves import compilation, pulses


@pytest.fixture(scope="module")
def start16():
    return jaxves.initial_shape(0.9, 16)


def test_quick_programs_reproduce_the_optimised_run(start16):
    """Numerics(optimise=False) compiles the stepping program with compilation.QUICK (XLA's loop emitters,
    LLVM -O1): through a reversal and switch-off, solve gives the optimised run's aspect
    ratios and shapes to round-off (different instruction orders; ~1e-14 measured, amplified over 80 steps).
    simulate's chunks run the same programs (solver.advance)."""
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    pulse = pulses.bipolar(3.0, 3.0)
    saveat = jaxves.SaveAt(ts=np.linspace(0.0, 8.0, 9))
    runs = {opt: jaxves.solve(start16, phys, pulse, 8.0, jaxves.Numerics(n=16, dt=0.1, optimise=opt), saveat)
            for opt in (True, False)}
    np.testing.assert_allclose(runs[False].ys["aspect_ratio"], runs[True].ys["aspect_ratio"], rtol=0, atol=1e-11)
    np.testing.assert_allclose(runs[False].state.r, runs[True].state.r, rtol=0, atol=1e-11)


def test_quick_options_only_on_the_cpu_and_optimise_checked():
    assert compilation.options(False) is None
    assert compilation.options(True) in (compilation.QUICK, None)  # None on an accelerator (XLA's defaults)
    with pytest.raises(ValueError, match="optimise = 1 must be true or false"):
        jaxves.Numerics(optimise=1)


@pytest.mark.slow  # ~20 s; jit and grad through the stress-free solve also run in the default suite (test_shapes.py)
def test_quick_programs_inside_jit_grad_and_vmap():
    """A quick program staged into an enclosing program or transformation takes that program's options
    (JAX refuses compiler options on nested programs): the same values as the top-level call."""
    import jax

    def equator(nu):
        return jaxves.stress_free_shape(nu, "prolate", n=16).r[4]

    top = float(equator(0.9))
    assert float(jax.jit(lambda: equator(0.9))()) == pytest.approx(top, abs=1e-13)
    np.testing.assert_allclose(jax.vmap(equator)(np.array([0.9, 0.9])), top, rtol=0, atol=1e-13)
    # d r / d nu against a central difference (the shape is smooth in nu; h^2 error ~1e-8)
    h = 1e-4
    assert float(jax.grad(equator)(0.9)) == pytest.approx((float(equator(0.9 + h)) - float(equator(0.9 - h))) / (2 * h),
                                                          abs=1e-6)
