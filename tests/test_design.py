"""jaxves.design: derivatives against central finite differences, bounded fits,
root finding, and the pulse-design notebook (its committed outputs checked by default; smoke and full runs slow).

The simulation tests share one small experiment (n=16, t_end=4, dt=0.1) and one
compiled Jacobian of several objectives w.r.t. a switch time, a pulse amplitude,
beta and chi.
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxves
from jaxves import compilation, design, pulses, units

import notebook_checks as notebooks
from notebook_checks import ROOT

NOTEBOOK = ROOT / "notebooks" / "pulse_design.py"

T_END = 4.0
COMPILE = "quick"  # the derivatives' programs (jaxves.compilation): these tests are compile-bound
PARAMS = {"t1": 1.3, "level": 0.8, "beta": 2.0, "chi": 0.01}
SETUP = units.seed_typical(sigma_e=1e-4)
NAMES = ("final_aspect_ratio", "peak_tmp", "tmp_integral", "field_energy", "mode_distance", "peak_volts",
         "aspect_ratio_error", "peak_tmp_membrane", "tmp_abs_integral", "max_tmp")


def _build(p):
    physics = jaxves.Physics(nu=0.9, chi=p["chi"], beta=p["beta"], sigma_r=0.1)
    # +1 until t1, -level until 2.5, then off: a switch time and an amplitude
    pulse = pulses.Pulse(jnp.stack([p["t1"], jnp.asarray(2.5)]), jnp.stack([jnp.asarray(1.0), -p["level"], jnp.asarray(0.0)]))
    return physics, pulse


@pytest.fixture(scope="module")
def exp():
    physics, pulse = _build({k: jnp.asarray(v) for k, v in PARAMS.items()})
    return design.experiment(physics, pulse, T_END, jaxves.Numerics(n=16, dt=0.1, switch_window=0.38))


@pytest.fixture(scope="module")
def target_modes(exp):
    return design.legendre_target(jaxves.spheroid(1.5, n=16), lmax=6)


@pytest.fixture(scope="module")
def objectives(exp, target_modes):
    def f(p):
        physics, pulse = _build(p)
        out = exp.run(physics, pulse)
        return jnp.stack([
            design.final_aspect_ratio(out),
            design.peak_tmp(out, temperature=0.02),
            design.tmp_integral(out, power=2),
            design.field_energy(out),
            design.mode_distance(out, target_modes),
            design.peak_tmp_volts(out, SETUP, temperature=0.02),
            design.aspect_ratio_error(out, 1.2),
            design.peak_tmp(out, temperature=0.02, where="membrane"),
            design.tmp_integral(out, power=1),
            design.max_tmp(out),
        ])

    return f


def _p(**changes):
    p = dict(PARAMS, **changes)
    return {k: jnp.asarray(v, dtype=jnp.float64) for k, v in p.items()}


@pytest.fixture(scope="module")
def fd_jacobian(objectives):
    """Fourth-order central differences, h = 1e-3 relative: truncation ~h^4 ~ 1e-12; round-off: the
    objectives carry ~1e-13 of solver noise, which a second-order difference with h = 1e-4 amplified
    to ~1e-5 relative in the small d(TMP)/d(chi) (measured), above the 1e-5 tolerance."""
    f = jax.jit(objectives, compiler_options=compilation.options(COMPILE))
    jac, spread = {}, {}
    for k, v in PARAMS.items():
        h = 1e-3 * abs(v)
        at = {m: np.asarray(f(_p(**{k: v + m * h}))) for m in (-4, -2, -1, 1, 2, 4)}
        fine = (8.0 * (at[1] - at[-1]) - (at[2] - at[-2])) / (12.0 * h)
        coarse = (8.0 * (at[2] - at[-2]) - (at[4] - at[-4])) / (24.0 * h)
        jac[k], spread[k] = fine, np.abs(fine - coarse)  # spread: the difference's own error estimate
    FD_SPREAD.update(spread)
    return np.asarray(f(_p())), jac


@pytest.fixture(scope="module")
def forward_jacobian(objectives, fd_jacobian):
    # design.value_and_grad works for vector outputs too (jacfwd: dict of (outputs,) arrays)
    values, jac = design.value_and_grad(objectives, mode="forward", compile=COMPILE)(_p())
    np.testing.assert_allclose(values, fd_jacobian[0], rtol=1e-12)
    return jac


FD_SPREAD = {}  # |FD(h) - FD(2h)| per parameter, filled by fd_jacobian


def _compare(ad, fd, rtol=1e-5, spread=0.0):
    """Relative errors, and whether AD agrees with FD to rtol or within 10x the FD's own error estimate."""
    ad, fd = np.asarray(ad), np.asarray(fd)
    rel = np.abs(ad - fd) / np.maximum(np.abs(fd), 1e-6)
    return rel, bool(np.all((rel < rtol) | (np.abs(ad - fd) <= 10.0 * np.asarray(spread))))


def test_objectives_are_sensible(fd_jacobian, exp):
    values, _ = fd_jacobian
    ar, peak, integral, energy, dist, volts, err, peak_membrane, abs_integral, exact = values
    assert 0.5 < ar < 1.95  # on its way from the stress-free prolate shape (1.94) towards oblate
    assert 0.1 < peak < 1.6
    # energy = beta (t1 * 1 + (2.5 - t1) * level^2), exact for piecewise-constant steps
    expected = PARAMS["beta"] * (PARAMS["t1"] + (2.5 - PARAMS["t1"]) * PARAMS["level"] ** 2)
    assert energy == pytest.approx(expected, rel=1e-12)
    assert integral > 0 and dist > 0 and abs_integral > 0
    assert err == pytest.approx((ar - 1.2) ** 2, rel=1e-12)
    assert peak_membrane > 0.5 * peak  # frames only, but every node
    assert exact <= peak <= exact + 0.02 * math.log(exp.total_steps)
    assert volts == pytest.approx(peak * SETUP.a * SETUP.field_for_beta(PARAMS["beta"]), rel=1e-12)


def test_forward_mode_matches_central_differences(forward_jacobian, fd_jacobian):
    _, fd = fd_jacobian
    for k in PARAMS:
        rel, ok = _compare(forward_jacobian[k], fd[k], spread=FD_SPREAD[k])
        print(f"d/d{k}: relative error vs central FD:", {n: f"{r:.1e}" for n, r in zip(NAMES, rel)})
        assert ok, f"d/d{k}: relative errors {dict(zip(NAMES, rel))}, AD {forward_jacobian[k]}, FD {fd[k]}"


def test_reverse_mode_with_checkpointing_matches(exp, target_modes, forward_jacobian, fd_jacobian):
    """Reverse mode (checkpointed frames) of a scalar combination equals forward mode and FD."""
    _, fd = fd_jacobian
    weights = jnp.asarray([1.0, 0.5, 0.1, 0.01, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    def scalar(p):
        physics, pulse = _build(p)
        out = exp.run(physics, pulse)
        return (weights[0] * design.final_aspect_ratio(out) + weights[1] * design.peak_tmp(out, temperature=0.02)
                + weights[2] * design.tmp_integral(out) + weights[3] * design.field_energy(out)
                + weights[4] * design.mode_distance(out, target_modes))

    assert exp.checkpoint_every > 1
    (value, grad) = design.value_and_grad(scalar, mode="reverse", compile=COMPILE)(_p())
    for k in PARAMS:
        fwd = float(jnp.dot(weights, forward_jacobian[k]))
        fdk = float(np.dot(np.asarray(weights), fd[k]))
        assert float(grad[k]) == pytest.approx(fwd, rel=1e-9, abs=1e-12)
        assert float(grad[k]) == pytest.approx(fdk, rel=1e-5)


def test_experiment_validation(exp):
    # equal steps (13, 12, 15) of <= 0.1; each segment's first 5 replaced by the 14 graded ones (dt/20 ... x1.25;
    # window 0.38 gives growth 1 + 0.095 / 0.38 = 1.25 at dt = 0.1: these segments are shorter than the default window)
    assert exp.n_steps == (22, 21, 24)
    assert exp.total_steps == 67
    assert exp.checkpoint_every == 8  # round(sqrt(67))
    with pytest.raises(ValueError, match="segments"):
        exp.run(jaxves.Physics(), pulses.unipolar(1.0))
    with pytest.raises(ValueError, match="t_end"):
        design.experiment(jaxves.Physics(), pulses.unipolar(1.0), -1.0, shape=exp.shape)
    with pytest.raises(ValueError, match="compile = 'auto' is not one of \\('optimised', 'quick', 'unoptimised'\\)"):
        design.value_and_grad(lambda p: p, compile="auto")
    wide = design.experiment(jaxves.Physics(), pulses.unipolar(1.0), 4.0,
                             jaxves.Numerics(n=16, dt=0.1, switch_window=0.38),
                             shape=exp.shape, cover=[pulses.unipolar(3.0)])
    assert wide.n_steps == (39, 39)  # max of (19, 39) and (39, 19): equal steps (10, 30), (30, 10) plus 9 each
    assert float(jnp.max(wide.step_sizes(pulses.unipolar(3.0)))) <= 0.1 + 1e-12


# ----------------------------------------------------------------------------
# fit and root finding on closed forms (no simulation)
# ----------------------------------------------------------------------------
def _quadratic(p):
    # minimum at (3, -2), outside the box for x
    return (p["x"] - 3.0) ** 2 + 2.0 * (p["y"] + 2.0) ** 2


@pytest.mark.parametrize("parametrization", ["transform", "project"])
def test_fit_respects_bounds(parametrization):
    bounds = {"x": (0.0, 1.0), "y": (-1.0, None)}
    res = design.fit(_quadratic, {"x": 0.5, "y": 0.5}, bounds, steps=300, learning_rate=0.1,
                     parametrization=parametrization)
    xs, ys = res.history["params"]["x"], res.history["params"]["y"]
    assert np.all((xs >= 0.0) & (xs <= 1.0)) and np.all(ys >= -1.0)
    # the transform approaches an active bound only asymptotically; projection lands on it
    tol = 5e-2 if parametrization == "transform" else 1e-6
    assert float(res.params["x"]) == pytest.approx(1.0, abs=tol)
    assert float(res.params["y"]) == pytest.approx(-1.0, abs=tol)
    assert res.history["value"].shape == (res.n_evals,)  # no constraint: one evaluation per row
    assert res.value == pytest.approx(float(np.min(res.history["value"])))


@pytest.mark.parametrize("method", ["augmented_lagrangian", "penalty"])
def test_fit_inequality_constraint(method):
    # minimise (x-2)^2 + (y-2)^2 subject to x + y <= 1: solution (0.5, 0.5), multiplier 3
    def f(p):
        return (p["x"] - 2.0) ** 2 + (p["y"] - 2.0) ** 2, {"s": p["x"] + p["y"]}

    res = design.fit(f, {"x": 0.0, "y": 0.0}, {"x": (-5, 5), "y": (-5, 5)}, has_aux=True, steps=200,
                     learning_rate=0.1, constraint=lambda p, aux: aux["s"] - 1.0, method=method,
                     penalty=10.0, update_every=20, constraint_tol=2e-3)
    assert float(res.aux["s"]) <= 1.0 + 2e-3
    assert float(res.params["x"]) == pytest.approx(0.5, abs=3e-2)
    assert float(res.params["y"]) == pytest.approx(0.5, abs=3e-2)
    if method == "augmented_lagrangian":
        # the multiplier converges to the KKT value and the last iterate to the solution
        assert float(res.history["multiplier"][-1, 0]) == pytest.approx(3.0, rel=0.02)
        assert float(res.last_params["x"]) == pytest.approx(0.5, abs=2e-3)


def test_bound_transforms_round_trip():
    b = {"a": (1.0, 3.0), "b": (0.0, None), "c": (None, 2.0)}
    x = {"a": jnp.asarray(2.5), "b": jnp.asarray(0.3), "c": jnp.asarray(-4.0), "d": jnp.asarray(7.0)}
    back = design.from_unbounded(design.to_unbounded(x, b), b)
    for k in x:
        assert float(back[k]) == pytest.approx(float(x[k]), rel=1e-12)
    with pytest.raises(ValueError, match="strictly inside"):
        design.to_unbounded({"a": 3.0}, {"a": (1.0, 3.0)})
    with pytest.raises(ValueError, match="unknown"):
        design.fit(_quadratic, {"x": 0.5, "y": 0.0}, {"z": (0, 1)})


@pytest.mark.parametrize("mode", ["forward", "reverse", None])
def test_find_root_on_a_steep_sigmoid(mode):
    # a sharp switch like the oblate/prolate flip: f = 0.5 + 1.4 tanh((x - 1.234) / 0.05)
    root = 1.234 + 0.05 * math.atanh(0.5 / 1.4)

    def f(x):
        return 0.5 + 1.4 * jnp.tanh((x - 1.234) / 0.05)

    res = design.find_root(f, 0.0, 3.0, target=1.0, xtol=1e-10, ftol=1e-12, mode=mode, max_iter=60)
    assert res.converged
    assert res.x == pytest.approx(root, abs=1e-8)
    assert res.bracket[0] <= res.x <= res.bracket[1]
    if mode is not None:
        assert res.slope == pytest.approx(1.4 / 0.05 * (1 - (0.5 / 1.4) ** 2), rel=1e-6)
        assert res.iterations < 20
    with pytest.raises(ValueError, match="bracket"):
        design.find_root(f, 2.0, 3.0, target=1.0, mode=mode)


# ----------------------------------------------------------------------------
# the notebook
# ----------------------------------------------------------------------------
PAIRED = NOTEBOOK.with_suffix(".ipynb")  # the jupytext pair of NOTEBOOK, committed with a full run's outputs


@pytest.mark.slow  # ~2-3 min; by default test_notebook_pair_in_sync checks the committed outputs of the full run
def test_notebook_smoke(tmp_path):
    """The notebook top to bottom with tiny settings (JAXVES_NOTEBOOK_SMOKE=1): its figures are
    displayed inline as well as saved, and so is the animation."""
    nb = notebooks.execute(NOTEBOOK, tmp_path / "figures", smoke=True, timeout=900)
    assert "CHECK" in notebooks.printed(nb)
    pngs, animations = notebooks.displayed(nb)
    assert len(pngs) == len(list((tmp_path / "figures").glob("*.png"))) > 0
    assert animations == len(list((tmp_path / "figures").glob("*.gif"))) == 1


def test_notebook_pair_in_sync():
    """The committed .ipynb has the cells of the .py and the outputs of a full run (tests/notebooks.py)."""
    notebooks.assert_pair_in_sync(NOTEBOOK, checks=3, animations=1)


@pytest.mark.slow
def test_notebook_full(tmp_path):
    """The full notebook (a few minutes): writes notebooks/figures/ and, once its checks and figures
    pass, rewrites notebooks/pulse_design.ipynb with its outputs."""
    jupytext = pytest.importorskip("jupytext")
    nb = notebooks.execute(NOTEBOOK, ROOT / "notebooks" / "figures", smoke=False, timeout=3600)
    notebooks.assert_full_run(nb, checks=3, animations=1)
    jupytext.write(nb, PAIRED)
