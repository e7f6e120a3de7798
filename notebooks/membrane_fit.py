# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Membrane properties from a filmed deformation
#
# An experimentalist films a giant vesicle (radius 10 um, reduced volume 0.9, outer
# conductivity 10 uS/m, inner 1 uS/m) under a 52.5 ms pulse of 0.168 kV/cm at
# 500 frames per second for 0.2 s, and measures its aspect ratio in every frame to
# about 1 %. What are the membrane's bending rigidity kappa_b and capacitance C_m,
# and how well do the data fix them?
#
# Here the "film" is synthetic: made with known values (kappa_b = 1e-18 J,
# C_m = 1 uF/cm^2) at a fine resolution (n = 32, dt = 0.0125, as a real vesicle would be
# "computed" by nature), plus Gaussian noise of 0.01. `jaxves.inference.fit` then
# recovers both from a start 60 % and 20 % off, with error bars, at two resolutions, to
# show that the estimates no longer depend on the discretisation.
#
# Set `JAXVES_NOTEBOOK_SMOKE=1` for a quick run with tiny settings (used by the tests).
# `notebooks/membrane_fit.py` (jupytext percent format) is the reviewed source and
# `notebooks/membrane_fit.ipynb` its pair with the outputs of a full run
# (`jupytext --sync notebooks/membrane_fit.py` after editing either).

# %%
import os
import pathlib
import tempfile
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from IPython.display import Image, display  # noqa: E402

from jaxves import Numerics, inference, plot, pulses, units  # noqa: E402

SMOKE = os.environ.get("JAXVES_NOTEBOOK_SMOKE", "0") == "1"
FIGURES = pathlib.Path(os.environ.get("JAXVES_FIGURES", "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)
START = time.perf_counter()


def check(ok, text):
    print(("CHECK passed: " if ok else "CHECK FAILED: ") + text)


TRUTH = {"kappa_b": 1e-18, "C_m": 1e-2}
TRUE_SETUP = units.seed_typical().replace(kappa_b=TRUTH["kappa_b"], E0=units.kv_per_cm(0.16803))  # chi 0.01, beta 2
GUESS = TRUE_SETUP.replace(kappa_b=1.6e-18, C_m=0.8e-2)  # what the experimentalist starts from
PULSE = pulses.unipolar(0.0525)  # seconds
NOISE = 0.01
FRAMES = np.arange(1, 101) / 500.0  # 500 fps, 0.2 s
NATURE = Numerics(n=12, dt=0.2) if SMOKE else Numerics(n=32, dt=0.0125)
RESOLUTIONS = [Numerics(n=12, dt=0.2)] if SMOKE else [Numerics(n=16, dt=0.1), Numerics(n=24, dt=0.05)]
print(f"t_c = {TRUE_SETUP.t_c * 1e3:.3g} ms, t_m = {TRUE_SETUP.t_m_seconds * 1e3:.4g} ms, "
      f"beta = {TRUE_SETUP.beta:.4g}, chi = {TRUE_SETUP.chi:.4g}")

# %% [markdown]
# ## 1. The film
# The aspect ratio at the frame times, from the true setup at the fine resolution, plus
# noise; written to a CSV file the way a tracking script would (time in ms, a noise column),
# and read back with `Measurement.from_csv`, which insists that the time column names its unit.

# %%
truth_setting = inference.Setting(TRUE_SETUP, 0.9, PULSE, NATURE)
clean, status = inference.model_values(truth_setting, TRUTH, FRAMES)
noisy = np.asarray(clean) + NOISE * np.random.default_rng(2026).standard_normal(FRAMES.size)
csv = pathlib.Path(tempfile.mkdtemp()) / "vesicle_ar.csv"
csv.write_text("t [ms],aspect_ratio,sigma\n" + "".join(f"{t * 1e3:.4f},{v:.6f},{NOISE}\n" for t, v in zip(FRAMES, noisy)))
data = inference.Measurement.from_csv(csv)
print(f"{data.size} frames from {data.times[0] * 1e3:.3g} to {data.times[-1] * 1e3:.3g} ms; "
      f"aspect ratio {data.values.min():.3f} .. {data.values.max():.3f}; status {int(status)}")

# %% [markdown]
# ## 2. The fit, at two resolutions
# The default search: the misfit at the guess and at 8 points of a Latin hypercube in the bounds
# (one batched run without derivatives), then Levenberg-Marquardt from the two best on the exact
# Jacobian (forward mode through the solver: one simulation with two tangents per iteration);
# uncertainties from the Gauss-Newton Hessian. From this guess a single run slides into a second
# basin at small kappa_b (chi2 ~ 120 at its bound, ~ 89 in the truth's basin, benchmarks/results/inference.md);
# the candidates find the right one. The model's own error should be small against the noise
# over the square root of the number of frames (a systematic error e can shift an estimate by up
# to e sqrt(N) / noise sigmas, and chi2 would not show it): for this scene the aspect ratio is off
# by ~3e-3 at n = 16, dt = 0.1 and ~4e-4 at n = 24, dt = 0.05 against n = 32, dt = 0.0125; the
# estimates themselves move much less than that bound (benchmarks/results/inference.md).

# %%
reports = {}
for numerics in RESOLUTIONS:
    setting = inference.Setting(GUESS, 0.9, PULSE, numerics)
    with warnings.catch_warnings():
        warnings.simplefilter("error", inference.NotIdentifiableWarning)  # both must be identifiable here
        reports[numerics.n] = r = inference.fit(data, setting, ["kappa_b", "C_m"])
    text = ", ".join(f"{n} = {v:.4g} +- {s:.2g}" for n, (v, s) in r.estimates.items())
    print(f"n = {numerics.n}, dt = {numerics.dt}: {text}; chi2 = {r.chi2:.1f} / {r.dof} dof; "
          f"correlation {r.correlations[0, 1]:+.2f}; {r.simulations} simulations, {r.wall_time:.1f} s")
finest = reports[RESOLUTIONS[-1].n]
z = {n: (v - TRUTH[n]) / s for n, (v, s) in finest.estimates.items()}
check(SMOKE or all(abs(v) < 3.0 for v in z.values()),
      f"the truth lies within 3 sigma of the finest fit (z = {', '.join(f'{k} {v:+.2f}' for k, v in z.items())}; "
      "a single noise draw: the 2-sigma coverage over 20 draws is in benchmarks/results/inference.md)")
for numerics in RESOLUTIONS[:-1]:
    r = reports[numerics.n]
    shift = {n: (r.estimates[n][0] - finest.estimates[n][0]) / finest.estimates[n][1] for n in TRUTH}
    print(f"n = {numerics.n} minus n = {RESOLUTIONS[-1].n}, in sigmas: " + ", ".join(f"{n} {v:+.2f}" for n, v in shift.items()))
model_error = {}
for numerics in RESOLUTIONS:  # the model at the truth against the film's noiseless truth
    values, _ = inference.model_values(inference.Setting(TRUE_SETUP, 0.9, PULSE, numerics), TRUTH, FRAMES)
    model_error[numerics.n] = float(np.max(np.abs(np.asarray(values) - np.asarray(clean))))
print("model error / noise: " + ", ".join(f"n = {k} {v / NOISE:.3f}" for k, v in model_error.items()))
if not SMOKE:
    coarse = reports[RESOLUTIONS[0].n]
    shift = max(abs(coarse.estimates[n][0] - finest.estimates[n][0]) / finest.estimates[n][1] for n in TRUTH)
    check(shift < 0.5, f"the estimates are converged: n = {RESOLUTIONS[0].n}, dt = {RESOLUTIONS[0].dt} is within "
          f"{shift:.2f} sigma of n = {RESOLUTIONS[-1].n}, dt = {RESOLUTIONS[-1].dt}, whose model error is "
          f"{model_error[RESOLUTIONS[-1].n] / NOISE:.3f} of the noise")
check(SMOKE or 0.5 < finest.chi2 / finest.dof < 1.5, f"chi2 / dof = {finest.chi2 / finest.dof:.2f} near 1")

# %% [markdown]
# The data against the fitted run, and the residuals (`jaxves.plot.fit_figure`, the figure
# `jaxves fit` draws):

# %%
best_setting = inference.Setting(GUESS.replace(**{k: v for k, (v, _) in finest.estimates.items()}), 0.9, PULSE,
                                 RESOLUTIONS[-1])
fine_t = np.linspace(0.001, 0.2, 400)
curve, _ = inference.model_values(best_setting, {k: v for k, (v, _) in finest.estimates.items()}, fine_t)
path = plot.fit_figure(finest, data, str(FIGURES / "fit_kappa_cm.png"), curve=(fine_t, np.asarray(curve)))
display(Image(filename=path))

# %% [markdown]
# The 1- and 2-sigma ellipses of the two estimates (the Gauss-Newton covariance in log x) and
# the truth: kappa_b and C_m are positively correlated, since a stiffer membrane and a slower
# charging both speed the way back from the pulse's prolate peak.

# %%
fig, ax = plt.subplots(figsize=(4.6, 3.8))
for n_key, colour in zip(reports, ("C1", "C0")):
    r = reports[n_key]
    values, sig, corr = r.values, r.sigmas / r.values, r.correlations
    cov = np.outer(sig, sig) * corr
    w, v = np.linalg.eigh(cov)
    angle = np.linspace(0, 2 * np.pi, 200)
    for k in (1.0, 2.0):
        pts = (v @ (k * np.sqrt(w)[:, None] * np.stack([np.cos(angle), np.sin(angle)])))
        ax.plot(values[0] * np.exp(pts[0]) * 1e18, values[1] * np.exp(pts[1]) * 1e2, color=colour,
                lw=1.2 if k == 1 else 0.6, label=f"n = {n_key}" if k == 1 else None)
ax.plot(TRUTH["kappa_b"] * 1e18, TRUTH["C_m"] * 1e2, "k*", ms=10, label="truth")
ax.set_xlabel("kappa_b [1e-18 J]")
ax.set_ylabel("C_m [uF/cm^2]")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(FIGURES / "fit_ellipses.png", dpi=150)
plt.show()

# %% [markdown]
# ## 3. Without a noise level
# A tracking script rarely knows its error. Without `sigma` the fit estimates it from the
# residuals (s^2 = chi^2 / (m - p)) and scales the covariance with it.

# %%
unknown = inference.Measurement(data.times, data.values)
r = inference.fit(unknown, inference.Setting(GUESS, 0.9, PULSE, RESOLUTIONS[-1]), ["kappa_b", "C_m"], starts=1,
                  candidates=0, start={k: v for k, (v, _) in finest.estimates.items()})  # from the estimate above
print(f"estimated noise {r.noise[0]:.4f} (true {NOISE}); "
      + ", ".join(f"{n} = {v:.4g} +- {s:.2g}" for n, (v, s) in r.estimates.items()))
check(SMOKE or abs(r.noise[0] / NOISE - 1) < 0.25, "the estimated noise level is within 25 % of the true one "
      "(the sample standard deviation of 98 residuals scatters by ~7 %)")

# %% [markdown]
# The same fit from the command line, on the film of `examples/fit/`:
# `jaxves fit examples/fit/vesicle-ar.csv --config examples/fit/setup.toml --free kappa_b,C_m --out fit`
# writes `fit/fit.json` (estimates with sigma, correlations, misfit), `fit/fit.png` (the figure above)
# and `fit/fit.nc` (the fitted run). C_m from an AC switch frequency instead:
# `inference.switch_frequency_from_scan` and `inference.capacitance_from_switch_frequency`
# (docs/inference.md).

# %%
print(f"notebook ran in {time.perf_counter() - START:.0f} s")
