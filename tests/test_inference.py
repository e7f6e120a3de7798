"""jaxves.inference: data checks, the time stretch of pulses, the fit's Jacobian against central
differences, recovery of known parameters (and their uncertainties) from synthetic data, the AC
capacitance method, and ``jaxves fit``."""
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxves
from jaxves import Numerics, cli, compilation, inference, pulses, units, waveforms

import notebook_checks as notebooks

SETUP = units.seed_typical().replace(kappa_b=1e-18, E0=units.kv_per_cm(0.16803))  # chi = 0.01, beta = 2
TRUTH = {"kappa_b": 1e-18, "C_m": 1e-2}
# a short unipolar pulse and the relaxation after it, at a coarse resolution (the fit and the synthetic
# data use the same discretisation: what is tested is the estimator, not the discretisation error)
NUMERICS = Numerics(n=12, dt=0.2, compile="quick")  # the quick compile: these tests are compile-bound
PULSE = pulses.unipolar(0.0525)  # 52.5 ms = t_m / 2
TIMES = np.linspace(0.004, 0.2, 40)


def _setting(**changes):
    return inference.Setting(SETUP.replace(**changes), 0.9, PULSE, NUMERICS)


# ----------------------------------------------------------------------------
# bad data and bad requests: refused before any compilation, naming the problem
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("times, values, message", [
    ([0.0, 0.2, 0.1], [1.0, 1.1, 1.2], "sorted"),
    ([0.0, 0.1, 0.1], [1.0, 1.1, 1.2], "duplicate time"),
    ([0.0, 0.1, 0.2], [1.0, np.nan, 1.2], "values has a non-finite value"),
    ([0.0, np.inf, 0.2], [1.0, 1.1, 1.2], "times has a non-finite value"),
    ([0.0, 0.1], [1.0, 1.1, 1.2], "same length"),
])
def test_bad_data_is_refused(times, values, message):
    with pytest.raises(ValueError, match=message):
        inference.Measurement(times, values)


def test_bad_noise_and_signal_are_refused():
    with pytest.raises(ValueError, match="sigma"):
        inference.Measurement([0.0, 0.1, 0.2], [1.0, 1.1, 1.2], sigma=[0.01, 0.0, 0.01])
    with pytest.raises(ValueError, match="signal"):
        inference.Measurement([0.0, 0.1, 0.2], [1.0, 1.1, 1.2], signal="length")


def test_latin_hypercube_has_one_point_per_stratum():
    points = inference._latin_hypercube(8, 3, seed=5)
    assert points.shape == (8, 3) and np.all((points > 0) & (points < 1))
    for d in range(3):
        assert sorted(np.floor(points[:, d] * 8).astype(int)) == list(range(8))


def test_bad_fit_requests_are_refused_before_compiling():
    data = inference.Measurement([0.0, 0.1, 0.2], [1.0, 1.1, 1.2])
    setting = _setting()
    with pytest.raises(ValueError, match="unknown free parameter 'stiffness'"):
        inference.fit(data, setting, ["stiffness"])
    with pytest.raises(ValueError, match="3 data points cannot determine 3 free parameters"):
        inference.fit(data, setting, ["kappa_b", "C_m", "sigma_e"])
    with pytest.raises(ValueError, match="bounds of kappa_b"):
        inference.fit(data, setting, ["kappa_b"], bounds={"kappa_b": (2e-18, 1e-18)})
    with pytest.raises(ValueError, match="not inside its bounds"):
        inference.fit(data, setting, ["kappa_b"], start={"kappa_b": 1e-16})
    with pytest.raises(ValueError, match="given twice"):
        inference.fit(data, setting, ["kappa", "kappa_b"])
    with pytest.raises(ValueError, match="candidates must be >= 0"):
        inference.fit(data, setting, ["kappa_b"], candidates=-1)


def test_csv_reading_converts_units_and_refuses_unitless_times(tmp_path):
    good = tmp_path / "good.csv"
    good.write_text("# a comment\nt [ms], aspect_ratio, sigma\n0, 1.2, 0.01\n10, 1.3, 0.02\n20, 1.25, 0.01\n")
    data = inference.Measurement.from_csv(good)
    np.testing.assert_allclose(data.times, [0.0, 0.01, 0.02], rtol=1e-15)
    np.testing.assert_allclose(data.sigma, [0.01, 0.02, 0.01])
    assert data.signal == "aspect_ratio"
    volts = tmp_path / "tmp.csv"
    volts.write_text("t_us,tmp_pole [mV]\n0,0\n5,120\n10,200\n")
    data = inference.Measurement.from_csv(volts)
    np.testing.assert_allclose(data.times, [0.0, 5e-6, 1e-5], rtol=1e-15)
    np.testing.assert_allclose(data.values, [0.0, 0.12, 0.2], rtol=1e-15)
    bare = tmp_path / "bare.csv"
    bare.write_text("t,aspect_ratio\n0,1.2\n1,1.3\n")
    with pytest.raises(ValueError, match="has no unit"):
        inference.Measurement.from_csv(bare)
    none = tmp_path / "none.csv"
    none.write_text("t_s,length\n0,1.2\n1,1.3\n")
    with pytest.raises(ValueError, match="signal column"):
        inference.Measurement.from_csv(none)


# ----------------------------------------------------------------------------
# the time stretch of pulses and drives (a fit of C_m moves t_c)
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("drive", [
    pulses.two_step(1.0, 2.0, 0.4),
    pulses.ac(3.0, width=1.5),
    pulses.exponential(0.7),
    pulses.waveform([0.0, 0.5, 1.0, 2.0], [0.0, 1.0, 0.3, 0.0]),
    pulses.unipolar(1.0) * 0.5 + waveforms.Sine(2.0),
])
def test_stretch_time_is_a_change_of_the_time_axis(drive):
    t = np.linspace(0.0, 4.0, 97) + 1e-3  # off the switch times
    stretched = waveforms.stretch_time(drive, 2.5)
    np.testing.assert_allclose(np.asarray(stretched.amplitude(2.5 * t)), np.asarray(drive.amplitude(t)),
                               rtol=1e-12, atol=1e-12)


def test_stretch_time_with_a_rise_time_needs_a_concrete_factor():
    pulse = pulses.unipolar(1.0, rise_time=0.1)
    np.testing.assert_allclose(float(waveforms.stretch_time(pulse, 2.0).rise_time), 0.2)
    with pytest.raises(ValueError, match="rise time"):
        jax.jit(lambda f: waveforms.stretch_time(pulse, f).switch_times)(2.0)


# ----------------------------------------------------------------------------
# the model, its Jacobian and the fit
# ----------------------------------------------------------------------------
def test_model_jacobian_matches_central_differences():
    """d AR(t_i) / d s for s = log kappa_b, log C_m (which moves t_c, beta and chi), nu (the initial
    stress-free shape, through its implicit solve) and t0 (the pulse on the data's clock): jacfwd through
    the solver against central differences of step 1e-5 (truncation ~1e-10 relative; the tolerance 1e-6
    of the largest entry of each column leaves room for the round-off of the quotient, ~1e-11 / 1e-5)."""
    setting = _setting()
    names = ("kappa_b", "C_m", "nu", "t0")
    x0 = {**TRUTH, "nu": 0.9, "t0": 0.002}
    n_steps, _ = inference._plan(setting, x0, TIMES)

    def model(s):
        x = {n: s[i] if n in inference.LINEAR else jnp.exp(s[i]) for i, n in enumerate(names)}
        return inference.model_values(setting, x, TIMES, n_steps=n_steps)[0]

    s0 = jnp.array([x0[n] if n in inference.LINEAR else math.log(x0[n]) for n in names])
    quick = compilation.options(NUMERICS.compile)
    jac = np.asarray(jax.jit(jax.jacfwd(model), compiler_options=quick)(s0))
    f = jax.jit(model, compiler_options=quick)
    h = 1e-5
    fd = np.stack([(np.asarray(f(s0.at[j].add(h))) - np.asarray(f(s0.at[j].add(-h)))) / (2 * h)
                   for j in range(len(names))], axis=1)
    scale = np.max(np.abs(jac), axis=0)
    assert np.all(scale > 1e-2)  # the data depend on every parameter
    np.testing.assert_allclose(jac / scale, fd / scale, rtol=0, atol=1e-6)


def test_the_signals_of_one_run():
    """The deformation D = (AR - 1)/(AR + 1) and the pole TMP in volts (E0 a times the solver's) of the same run."""
    setting = _setting()
    ar, _ = inference.model_values(setting, TRUTH, TIMES)
    deformation, _ = inference.model_values(setting, TRUTH, TIMES, "deformation")
    volts, _ = inference.model_values(setting, TRUTH, TIMES, "tmp_pole")
    np.testing.assert_allclose(deformation, (np.asarray(ar) - 1) / (np.asarray(ar) + 1), rtol=1e-13, atol=1e-15)
    physics = jaxves.Physics(**SETUP.to_physics(0.9))
    sol = jaxves.solve(setting.shape, physics, waveforms.stretch_time(PULSE, 1 / SETUP.t_c), TIMES[-1] / SETUP.t_c,
                       NUMERICS, jaxves.SaveAt(ts=TIMES / SETUP.t_c))
    np.testing.assert_allclose(volts, np.asarray(sol.ys["tmp_pole"]) * SETUP.E0 * SETUP.a, rtol=1e-9)
    np.testing.assert_allclose(ar, sol.ys["aspect_ratio"], rtol=1e-9)
    assert 0.05 < np.max(np.abs(volts)) < 1.5 * SETUP.E0 * SETUP.a  # charged, below the sphere's plateau 1.5 E0 a


def test_capacitance_from_the_switch_frequency_inverts_the_closed_form():
    """f_c = omega_c t_c / (2 pi t_c) with t_c = a C_m / sigma_e and, for eps_r = 1, omega_c t_c =
    sigma_r / sqrt((1 - sigma_r)(3 + sigma_r)) (Salipante et al. 2012): C_m back to 1e-12."""
    setup = units.seed_typical(sigma_e=1e-4, sigma_r=0.5)
    omega_tc = 0.5 / math.sqrt(0.5 * 3.5)
    f_c = omega_tc / (2 * math.pi * setup.t_c)
    c_m, sigma = inference.capacitance_from_switch_frequency(f_c, setup, sigma_f=0.05 * f_c)
    assert c_m == pytest.approx(setup.C_m, rel=1e-12)
    assert sigma == pytest.approx(0.05 * setup.C_m, rel=1e-12)
    with pytest.raises(ValueError, match="no prolate-oblate switch"):
        inference.capacitance_from_switch_frequency(100.0, units.seed_typical(sigma_r=2.0))


def test_switch_frequency_from_a_scan_and_its_uncertainty():
    """Steady aspect ratios of a scan, AR = 1 + 0.08 ln(f_c / f) + noise: the crossing back to 1e-12
    without noise; with noise 0.004 the reported sigma_f matches the spread of 400 noisy scans (a
    brute-force reference) to 15 % (the spread of a 400-sample standard deviation is ~3.5 %, the linear
    error propagation is first order in sigma / slope)."""
    f = np.geomspace(1e3, 1e6, 13)
    f_c = 2.7e4
    ar = 1.0 + 0.08 * np.log(f_c / f)
    est, _ = inference.switch_frequency_from_scan(f, ar)
    assert est == pytest.approx(f_c, rel=1e-12)
    rng = np.random.default_rng(3)
    draws = [inference.switch_frequency_from_scan(f, ar + 0.004 * rng.standard_normal(f.size), sigma=0.004)
             for _ in range(400)]
    estimates, sigmas = np.array([d[0] for d in draws]), np.array([d[1] for d in draws])
    assert np.std(estimates) == pytest.approx(np.median(sigmas), rel=0.15)
    with pytest.raises(ValueError, match="does not cross 1"):
        inference.switch_frequency_from_scan(f, 1.0 + 0.01 + 0 * f)


CONFIG = """
[dimensional]
nu = 0.9
a = "10 um"
mu_e = "1 mPa*s"
sigma_e = "10 uS/m"
sigma_r = 0.1
eps_e = 80
eps_r = 1
C_m = "0.8 uF/cm^2"      # the start of the fit (truth 1 uF/cm^2)
kappa_b = "1.6e-18 J"    # the start of the fit (truth 1e-18 J)
E0 = "0.16803 kV/cm"

[pulse]
kind = "unipolar"
width = "52.5 ms"

[numerics]
n = 12
dt = 0.2
compile = "quick"
"""


def test_jaxves_fit_recovers_known_parameters_with_their_uncertainties(tmp_path, capsys):
    """`jaxves fit` on synthetic data made with known kappa_b and C_m plus noise 0.01 (seeded), at the
    fit's own discretisation: both estimates within 3 sigma of the truth (a 3-sigma test fails by chance
    in 0.3 % of seeds; the coverage over 20 seeds is in benchmarks/inference.py), the Hessian sigmas
    of the right size (kappa_b ~ 28 %, C_m ~ 2 % from the linearised misfit: between 1/3 and 3x of a
    brute-force estimate, the scatter of the estimates over seeds measured there), the strong positive
    correlation of the two (both slow the relaxation), and the files."""
    config = tmp_path / "setup.toml"
    config.write_text(CONFIG)
    spec = cli.load_fit_config(config)
    setting = inference.Setting(spec.dimensional, 0.9, waveforms.stretch_time(spec.pulse, spec.dimensional.t_c),
                                spec.numerics)
    n_steps, _ = inference._plan(setting, {k: setting.value(k) for k in TRUTH}, TIMES)
    clean, status = inference.model_values(setting, TRUTH, TIMES, n_steps=n_steps)
    assert int(status) == 0
    noisy = np.asarray(clean) + 0.01 * np.random.default_rng(1).standard_normal(TIMES.size)
    csv = tmp_path / "ar.csv"
    rows = "".join(f"{float(t) * 1e3!r},{float(v)!r},0.01\n" for t, v in zip(TIMES, noisy))
    csv.write_text("t [ms],aspect_ratio,sigma\n" + rows)
    out = tmp_path / "fit"
    # the start is good: one Levenberg-Marquardt run, no candidates (the search: the slow test below)
    rc = cli.main(["fit", str(csv), "--config", str(config), "--free", "kappa,C_m", "--out", str(out),
                   "--starts", "1", "--candidates", "0"])
    captured = capsys.readouterr()
    printed = captured.out
    assert rc == 0, captured.err
    record = json.loads((out / "fit.json").read_text())
    est = record["estimates"]
    for name, truth in TRUTH.items():
        value, sigma = est[name]["value"], est[name]["sigma"]
        assert abs(value - truth) < 3 * sigma, (name, value, sigma)
    assert 0.08 < est["kappa_b"]["sigma"] / TRUTH["kappa_b"] < 0.9
    assert 0.007 < est["C_m"]["sigma"] / TRUTH["C_m"] < 0.07
    assert est["kappa_b"]["unit"] == "J" and est["C_m"]["unit"] == units.UNITS["C_m"]
    assert record["correlations"]["names"] == ["kappa_b", "C_m"]
    assert 0.5 < record["correlations"]["matrix"][0][1] < 1.0
    assert record["misfit"]["dof"] == TIMES.size - 2 and record["simulations"] > 2
    assert len(record["starts"]) == 1 and record["starts"][0]["chi2"] == pytest.approx(record["misfit"]["chi2"])
    assert 0.5 < record["misfit"]["reduced_chi2"] < 1.6  # chi2 / dof of 38 points: 1 +- 0.23 (1 sigma)
    assert (out / "fit.png").stat().st_size > 1000 and (out / "fit.nc").exists()
    assert "kappa_b = " in printed and "+-" in printed


def test_uncertainties_and_identifiability_of_a_linear_model():
    """The Gauss-Newton covariance on a model linear in s = log x, y = J s: cov = (J^T W J)^-1 exactly
    (against numpy's inverse), and when two columns of J are proportional (only kappa_b C_m enters) the
    undetermined combination is named; an estimate at its bound is flagged too."""
    rng = np.random.default_rng(0)
    m = 30
    names = ("kappa_b", "C_m")
    box = {"kappa_b": (1e-19, 1e-17), "C_m": (1e-3, 1e-1)}
    sigma = np.full(m, 0.02)
    data = inference.Measurement(np.linspace(0.0, 1.0, m), np.ones(m), sigma=sigma)
    u = np.full(2, inference.SPAN / 2)  # the middle of the bounds: ds/du = (s_hi - s_lo) / SPAN
    ds_du = np.full(2, math.log(100.0) / inference.SPAN)
    jac_s = np.stack([np.linspace(0.0, 1.0, m), np.linspace(1.0, 0.5, m)], axis=1)  # d y / d s
    run = inference._Run(u=u, residuals=0.01 * rng.standard_normal(m) / sigma, jacobian=jac_s * ds_du / sigma[:, None],
                         chi2=1.0, simulations=1, converged=True)
    report = inference._uncertainties(names, run, box, data)
    cov = np.linalg.inv((jac_s / sigma[:, None]).T @ (jac_s / sigma[:, None]))
    x = np.array([1e-18, 1e-2])  # the bounds' geometric middles
    np.testing.assert_allclose(report.values, x, rtol=1e-12)
    np.testing.assert_allclose(report.sigmas, x * np.sqrt(np.diag(cov)), rtol=1e-10)
    np.testing.assert_allclose(report.correlations[0, 1], cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1]), rtol=1e-10)
    assert report.warnings == []
    # without a noise level: the residuals' standard deviation sqrt(chi2 / (m - p)) takes its place
    unweighted = 0.01 * rng.standard_normal(m)
    plain = run._replace(residuals=unweighted, jacobian=jac_s * ds_du, chi2=float(np.sum(unweighted**2)))
    estimated = inference._uncertainties(names, plain, box, inference.Measurement(data.times, data.values))
    noise = math.sqrt(np.sum(unweighted**2) / (m - 2))
    np.testing.assert_allclose(estimated.noise, noise, rtol=1e-12)
    np.testing.assert_allclose(estimated.sigmas, report.sigmas * noise / 0.02, rtol=1e-10)
    assert estimated.noise_estimated and estimated.chi2 == m - 2
    collinear = jac_s[:, :1] @ np.ones((1, 2))
    run = run._replace(jacobian=collinear * ds_du / sigma[:, None])
    undetermined = r"\+0\.71 log kappa_b -0\.71 log C_m is determined not at all"
    with pytest.warns(inference.NotIdentifiableWarning, match=undetermined):
        inference._uncertainties(names, run, box, data)
    run = run._replace(u=np.array([inference.SPAN, inference.SPAN / 2]), jacobian=jac_s * ds_du / sigma[:, None])
    with pytest.warns(inference.NotIdentifiableWarning, match="kappa_b = .* is at its bound"):
        inference._uncertainties(names, run, box, data)


def test_the_fit_example_reads():
    """examples/fit: the setup is a fit configuration in laboratory units, the film a Measurement of 100 frames."""
    folder = pathlib.Path(__file__).resolve().parents[1] / "examples" / "fit"
    spec = cli.load_fit_config(folder / "setup.toml")
    assert spec.dimensional.kappa_b == pytest.approx(1.6e-18) and spec.dimensional.C_m == pytest.approx(0.8e-2)
    data = inference.Measurement.from_csv(folder / "vesicle-ar.csv")
    assert data.size == 100 and data.times[-1] == pytest.approx(0.2) and np.all(data.sigma == 0.01)


@pytest.mark.slow  # a batch of 9 runs and three fits (~2 min)
def test_several_starts_keep_the_lowest_misfit():
    """starts = 3 of the start and 8 Latin-hypercube candidates (by their chi2); the estimate is the run with
    the lowest final chi2, and every run is reported."""
    setting = _setting(kappa_b=1.6e-18, C_m=0.8e-2)
    n_steps, _ = inference._plan(setting, {k: setting.value(k) for k in TRUTH}, TIMES)
    clean, _ = inference.model_values(setting, TRUTH, TIMES, n_steps=n_steps)
    data = inference.Measurement(TIMES, np.asarray(clean) + 0.01 * np.random.default_rng(4).standard_normal(TIMES.size),
                                 sigma=0.01)
    report = inference.fit(data, setting, ["kappa_b", "C_m"], starts=3, candidates=8, seed=1)
    assert len(report.starts) == 3
    assert report.chi2 == pytest.approx(min(chi2 for _, chi2 in report.starts))
    assert report.simulations > 9
    for name, (value, sigma) in report.estimates.items():
        assert abs(value - TRUTH[name]) < 3 * sigma


# ----------------------------------------------------------------------------
# the notebook (notebooks/membrane_fit.py and its .ipynb pair with a full run's outputs)
# ----------------------------------------------------------------------------
NOTEBOOK = notebooks.ROOT / "notebooks" / "membrane_fit.py"
NOTEBOOK_CHECKS = 4


def test_notebook_pair_in_sync():
    notebooks.assert_pair_in_sync(NOTEBOOK, checks=NOTEBOOK_CHECKS, animations=0)


@pytest.mark.slow  # the notebook at n = 12 (not timed)
def test_notebook_smoke(tmp_path):
    nb = notebooks.execute(NOTEBOOK, tmp_path / "figures", smoke=True, timeout=1800)
    assert "CHECK FAILED" not in notebooks.printed(nb)
    pngs, _ = notebooks.displayed(nb)
    assert len(pngs) == len(list((tmp_path / "figures").glob("*.png"))) == 2


@pytest.mark.slow  # ~8 min
def test_notebook_full():
    """The full notebook: writes notebooks/figures/fit_*.png and, once its checks pass, the .ipynb's outputs."""
    jupytext = pytest.importorskip("jupytext")
    nb = notebooks.execute(NOTEBOOK, notebooks.ROOT / "notebooks" / "figures", smoke=False, timeout=3600)
    notebooks.assert_full_run(nb, checks=NOTEBOOK_CHECKS, animations=0)
    jupytext.write(nb, NOTEBOOK.with_suffix(".ipynb"))
