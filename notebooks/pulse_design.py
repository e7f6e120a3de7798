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
# # Differentiable pulse design
#
# jaxves integrates every pulse segment with a fixed number of steps of size
# `segment length / n_steps`, so the whole simulation is a smooth function of
# switch times, pulse amplitudes and physical parameters, and JAX gives exact
# derivatives of any outcome. `jaxves.design` wraps this into objectives,
# a safeguarded Newton root finder and bounded, constrained optax fits.
#
# Three questions for the seed's vesicle (nu = 0.9, chi = 0.01, sigma_r = 0.1,
# lam = 1, stress-free prolate start, t_m = 10.5):
#
# * (a) two-step pulse beta 2 -> 0.7: at which switch time does the final
#   shape flip between prolate and oblate?
# * (b) the shortest unipolar pulse UP(w) at beta = 2 that leaves the vesicle oblate;
# * (c) a bipolar pulse BP(d1, d2) with field strength beta that gives a
#   target aspect ratio at a given time while the peak transmembrane
#   potential (in volts, for the seed's 10 um vesicle) stays below a cap.
#
# Everything is designed at n = 16, dt = 0.2 (a few minutes in total) and then
# re-simulated at n = 32, dt = 0.05 to check that the answers hold.
# Derivatives are taken in forward mode (`mode="forward"`): for one to three
# parameters it is several times cheaper than reverse mode here and needs no
# tape at all (reverse mode with checkpointing is `mode="reverse"`).
#
# Set `JAXVES_NOTEBOOK_SMOKE=1` for a quick run with tiny settings (used by the tests).
#
# `notebooks/pulse_design.py` (jupytext percent format) is the reviewed source and
# `notebooks/pulse_design.ipynb` its pair with the outputs of a full run; after editing either,
# `jupytext --sync notebooks/pulse_design.py` updates the other. The slow test
# `python -m pytest -m slow -k notebook_full tests/test_design.py` re-executes the notebook and
# rewrites the outputs of the .ipynb and the figures in `notebooks/figures/`.

# %%
import os
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from IPython.display import HTML, display  # noqa: E402
from matplotlib import animation  # noqa: E402

import jaxves  # noqa: E402
from jaxves import design, pulses, units  # noqa: E402

SMOKE = os.environ.get("JAXVES_NOTEBOOK_SMOKE", "0") == "1"
FIGURES = pathlib.Path(os.environ.get("JAXVES_FIGURES", "figures"))
FIGURES.mkdir(parents=True, exist_ok=True)

N, DT = 16, 0.2  # design resolution
N_HI, DT_HI = (N, DT) if SMOKE else (32, 0.05)  # verification resolution
PHYS = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
NUM = jaxves.Numerics(n=N, dt=DT)
NUM_HI = jaxves.Numerics(n=N_HI, dt=DT_HI)
SHAPE = jaxves.stress_free_shape(0.9, "prolate", n=32)
START = time.perf_counter()
RESULTS = {}


def check(ok, message):
    print(("CHECK passed: " if ok else "CHECK FAILED: ") + message)
    return bool(ok)


def outline(r, z):
    """The full meridian cross-section of a generating curve: r, then back along -r."""
    r, z = np.asarray(r), np.asarray(z)
    return np.concatenate([r, -r[::-1]]), np.concatenate([z, z[::-1]])


def sweep(exp, make):
    """Jitted, vmapped forward runs: x (k,) -> final aspect ratio, per-step t, AR, TMP, final shape
    and the shapes at the experiment's frames (frame_t, frame_r, frame_z)."""

    def one(x):
        physics, pulse = make(x)
        out = exp.run(physics, pulse)
        return dict(final=design.final_aspect_ratio(out), t=out.scalars["t"], ar=out.scalars["aspect_ratio"],
                    tmp=out.scalars["tmp_pole"], r=out.state.r, z=out.state.z, mask=out.mask,
                    frame_t=out.solution.frame_ts, frame_r=out.frames["r"], frame_z=out.frames["z"])

    return jax.jit(jax.vmap(one))


def bracket(xs, values, target=1.0, falling=True):
    """First grid interval where values - target changes sign (falling: from + to -)."""
    f = np.asarray(values) - target
    for i in range(len(xs) - 1):
        if (f[i] > 0 >= f[i + 1]) if falling else (f[i] < 0 <= f[i + 1]):
            return i
    return None


# %% [markdown]
# ## (a) Two-step pulse: where does the final shape flip?
#
# The seed reports that beta = 2 until t = 17, then 0.7 until t = 21 ends
# prolate, and beta = 2 until 3, then 0.7 until 10.5 ends oblate. Here the
# second case agrees, but the first ends **oblate** as well, at n = 16 (cell
# below) and at n = 32, dt = 0.05 (AR(40) = 0.51 for both cases, checked
# outside this notebook): switching off at t = 21 after a long strong step gives
# the POPO of UP(2 t_m), and four time units of weak field do not prevent it.
# A longer weak step does: with the field off at t = 30, early switches to the
# weak field end prolate and late ones oblate. We fix the off time at 30 and
# look for the switch time s* at which the aspect ratio at t = 60 crosses 1:
# a coarse forward scan to bracket it, then Newton steps on the exact
# derivative d AR / d s.

# %%
# the seed's two cases (n = 16, dt = 0.2), final aspect ratio at t = 40
seed_cases = [(17.0, 21.0), (3.0, 10.5)]
if not SMOKE:
    seed_pulses = [pulses.two_step(s, off - s, 0.35) for s, off in seed_cases]
    exp_seed = design.experiment(PHYS, seed_pulses[0], 40.0, NUM, shape=SHAPE, cover=seed_pulses[1:])
    seed_sweep = jax.jit(jax.vmap(lambda st: design.final_aspect_ratio(
        exp_seed.run(PHYS, pulses.two_step(st[0], st[1] - st[0], 0.35)))))
    for (s, off), ar in zip(seed_cases, np.asarray(seed_sweep(jnp.asarray(seed_cases)))):
        print(f"seed two-step case: switch at {s:g}, off at {off:g}: AR(t=40) = {ar:.3f} -> "
              f"{'prolate' if ar > 1 else 'oblate'}")

# %%
OFF, RATIO = 30.0, 0.7 / 2.0
T_A = 60.0
GRID_A = np.linspace(8.0, 15.0, 3 if SMOKE else 8)


def make_two_step(s):
    return PHYS, pulses.two_step(s, OFF - s, RATIO)


cover_a = [make_two_step(7.0)[1], make_two_step(16.0)[1]]
exp_a = design.experiment(PHYS, make_two_step(10.0)[1], T_A, NUM, shape=SHAPE, cover=cover_a)
print("steps per segment:", exp_a.n_steps, " total:", exp_a.total_steps)

t0 = time.perf_counter()
sweep_a = sweep(exp_a, make_two_step)
scan_a = sweep_a(jnp.asarray(GRID_A))
print(f"forward scan of {len(GRID_A)} switch times: {time.perf_counter() - t0:.1f} s")
for s, ar in zip(GRID_A, np.asarray(scan_a["final"])):
    print(f"  switch at {s:6.2f}: AR(t={T_A:g}) = {ar:.3f}")


def final_ar_a(s):
    return design.final_aspect_ratio(exp_a.run(*make_two_step(s)))


i = bracket(GRID_A, scan_a["final"], falling=True)
if i is None:
    print("no sign change on the grid")
    root_a = None
else:
    t0 = time.perf_counter()
    root_a = design.find_root(final_ar_a, GRID_A[i], GRID_A[i + 1], target=1.0, xtol=1e-3, ftol=1e-4,
                              values=(scan_a["final"][i], scan_a["final"][i + 1]), max_iter=0 if SMOKE else 20,
                              mode="forward", verbose=True)
    print(f"switch time of the flip s* = {root_a.x:.4f} (bracket {root_a.bracket[0]:.4f} .. {root_a.bracket[1]:.4f}, "
          f"{root_a.iterations} evaluations, slope dAR/ds = {root_a.slope:.3f}, {time.perf_counter() - t0:.1f} s)")
    RESULTS["two_step_switch"] = root_a.x

# %% [markdown]
# Check at n = 32, dt = 0.05: switching a little earlier than s* must end
# prolate and a little later oblate.

# %%
DELTA_A = 0.6
if root_a is not None:
    exp_a_hi = design.experiment(PHYS, make_two_step(10.0)[1], T_A, NUM_HI, shape=SHAPE, cover=cover_a)
    xs = jnp.asarray([root_a.x - DELTA_A, root_a.x, root_a.x + DELTA_A])
    hi_a = (sweep_a if SMOKE else sweep(exp_a_hi, make_two_step))(xs)
    ar_hi = np.asarray(hi_a["final"])
    print(f"n={N_HI}, dt={DT_HI}: AR(t={T_A:g}) for switch at s*-{DELTA_A}, s*, s*+{DELTA_A}:", np.round(ar_hi, 3))
    if check(ar_hi[0] > 1.0 > ar_hi[2],
             f"two-step flip: switch at {root_a.x - DELTA_A:.2f} ends prolate ({ar_hi[0]:.3f}), "
             f"at {root_a.x + DELTA_A:.2f} oblate ({ar_hi[2]:.3f}) at n={N_HI}, dt={DT_HI}") and not SMOKE:
        # the flip at the verification resolution (derivative-free, inside the checked bracket)
        j = 0 if ar_hi[1] < 1.0 else 1
        fine_a = design.find_root(jax.jit(lambda s: design.final_aspect_ratio(exp_a_hi.run(*make_two_step(s)))),
                                  float(xs[j]), float(xs[j + 1]), target=1.0, xtol=0.01, ftol=1e-3,
                                  values=(ar_hi[j], ar_hi[j + 1]), mode=None)
        print(f"flip at n={N_HI}, dt={DT_HI}: s* = {fine_a.x:.3f} ({fine_a.iterations} evaluations)")
        RESULTS["two_step_switch_fine"] = fine_a.x

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(GRID_A, scan_a["final"], "o-", label=f"forward scan (n={N})")
    hist = root_a.history
    ax[0].plot(hist["x"], np.asarray(hist["value"]) + 1.0, "kx", ms=8, label="root-finder iterates")
    ax[0].axhline(1.0, color="gray", lw=0.8)
    ax[0].axvline(root_a.x, color="r", ls="--", label=f"s* = {root_a.x:.3f}")
    ax[0].set(xlabel="switch time s (beta 2 -> 0.7, off at 30)", ylabel=f"aspect ratio at t = {T_A:g}")
    ax[0].legend()
    for k, (lab, c) in enumerate([(f"s*-{DELTA_A}", "C0"), ("s*", "k"), (f"s*+{DELTA_A}", "C3")]):
        m = np.asarray(hi_a["mask"][k])
        ax[1].plot(np.asarray(hi_a["t"][k])[m], np.asarray(hi_a["ar"][k])[m], color=c, label=lab)
    ax[1].axhline(1.0, color="gray", lw=0.8)
    ax[1].axvline(OFF, color="gray", ls=":")
    ax[1].set(xlabel="t", ylabel="aspect ratio", title=f"n={N_HI}, dt={DT_HI}")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(FIGURES / "design_two_step_flip.png", dpi=110)
    plt.show()

# %% [markdown]
# ## (b) The shortest unipolar pulse that leaves the vesicle oblate
#
# At beta = 2 the seed finds UP(t_m/2) = UP(5.25) ends oblate; a very short
# pulse cannot push the vesicle over to the oblate branch before it relaxes
# back. The boundary is the width w* where the aspect ratio at t = 30 crosses
# 1. Near w* the vesicle lingers for a long time close to AR ~ 0.9 (near the
# saddle between the two branches) before it decides, so AR(30) is still on
# its way there and a later end time moves w* up slightly; the widths
# w* -/+ 0.25 are already clearly on their branches at t = 30.

# %%
T_B = 30.0
GRID_B = np.linspace(1.0, 4.0, 3 if SMOKE else 7)


def make_up(w):
    return PHYS, pulses.unipolar(w)


cover_b = [pulses.unipolar(1.0), pulses.unipolar(4.0)]
exp_b = design.experiment(PHYS, pulses.unipolar(2.5), T_B, NUM, shape=SHAPE, cover=cover_b)
t0 = time.perf_counter()
sweep_b = sweep(exp_b, make_up)
scan_b = sweep_b(jnp.asarray(GRID_B))
print(f"forward scan of {len(GRID_B)} widths: {time.perf_counter() - t0:.1f} s")
for w, ar in zip(GRID_B, np.asarray(scan_b["final"])):
    print(f"  UP({w:.2f}): AR(t={T_B:g}) = {ar:.3f}")


def final_ar_b(w):
    return design.final_aspect_ratio(exp_b.run(*make_up(w)))


i = bracket(GRID_B, scan_b["final"], falling=True)
if i is None:
    print("no sign change on the grid")
    root_b = None
else:
    t0 = time.perf_counter()
    root_b = design.find_root(final_ar_b, GRID_B[i], GRID_B[i + 1], target=1.0, xtol=1e-3, ftol=1e-4,
                              values=(scan_b["final"][i], scan_b["final"][i + 1]), max_iter=0 if SMOKE else 20,
                              mode="forward", verbose=True)
    print(f"shortest oblate UP width w* = {root_b.x:.4f} = {root_b.x / PHYS.t_m:.3f} t_m "
          f"({root_b.iterations} evaluations, slope dAR/dw = {root_b.slope:.3f}, {time.perf_counter() - t0:.1f} s)")
    RESULTS["up_width"] = root_b.x

# %%
DELTA_B = 0.25
if root_b is not None:
    exp_b_hi = design.experiment(PHYS, pulses.unipolar(2.5), T_B, NUM_HI, shape=SHAPE, cover=cover_b)
    xs = jnp.asarray([root_b.x - DELTA_B, root_b.x, root_b.x + DELTA_B])
    hi_b = (sweep_b if SMOKE else sweep(exp_b_hi, make_up))(xs)
    ar_hi = np.asarray(hi_b["final"])
    print(f"n={N_HI}, dt={DT_HI}: AR(t={T_B:g}) for UP(w*-{DELTA_B}), UP(w*), UP(w*+{DELTA_B}):", np.round(ar_hi, 3))
    if check(ar_hi[0] > 1.0 > ar_hi[2],
             f"UP boundary: UP({root_b.x - DELTA_B:.2f}) ends prolate ({ar_hi[0]:.3f}), "
             f"UP({root_b.x + DELTA_B:.2f}) oblate ({ar_hi[2]:.3f}) at n={N_HI}, dt={DT_HI}") and not SMOKE:
        j = 0 if ar_hi[1] < 1.0 else 1
        fine_b = design.find_root(jax.jit(lambda w: design.final_aspect_ratio(exp_b_hi.run(*make_up(w)))),
                                  float(xs[j]), float(xs[j + 1]), target=1.0, xtol=0.005, ftol=1e-3,
                                  values=(ar_hi[j], ar_hi[j + 1]), mode=None)
        print(f"boundary at n={N_HI}, dt={DT_HI}: w* = {fine_b.x:.3f} = {fine_b.x / PHYS.t_m:.3f} t_m "
              f"({fine_b.iterations} evaluations)")
        RESULTS["up_width_fine"] = fine_b.x

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    ax[0].plot(GRID_B, scan_b["final"], "o-", label=f"forward scan (n={N})")
    ax[0].plot(root_b.history["x"], np.asarray(root_b.history["value"]) + 1.0, "kx", ms=8, label="root-finder iterates")
    ax[0].axhline(1.0, color="gray", lw=0.8)
    ax[0].axvline(root_b.x, color="r", ls="--", label=f"w* = {root_b.x:.3f}")
    ax[0].set(xlabel="UP width w (beta = 2)", ylabel=f"aspect ratio at t = {T_B:g}")
    ax[0].legend()
    for k, (lab, c) in enumerate([(f"w*-{DELTA_B}", "C0"), ("w*", "k"), (f"w*+{DELTA_B}", "C3")]):
        m = np.asarray(hi_b["mask"][k])
        ax[1].plot(np.asarray(hi_b["t"][k])[m], np.asarray(hi_b["ar"][k])[m], color=c, label=lab)
        ax[2].plot(*outline(hi_b["r"][k], hi_b["z"][k]), color=c, label=lab)
    ax[1].axhline(1.0, color="gray", lw=0.8)
    ax[1].set(xlabel="t", ylabel="aspect ratio", title=f"n={N_HI}, dt={DT_HI}")
    ax[1].legend()
    ax[2].set(aspect="equal", title=f"final shapes, t = {T_B:g}")
    ax[2].legend()
    fig.tight_layout()
    fig.savefig(FIGURES / "design_unipolar_boundary.png", dpi=110)
    plt.show()

# %% [markdown]
# The same three runs as an animation: the cross-sections (left) and the aspect ratio
# (right) at the experiment's frames (`Outcome.frames`, saved at the ends of equally spaced
# steps, so the frame times of the three runs differ by up to 2 x DELTA_B = 0.5; the title gives
# those of UP(w*)). It is also written to `figures/design_unipolar_boundary.gif`.

# %%
if root_b is not None:
    frames_b = {k: np.asarray(v) for k, v in hi_b.items()}
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(7.5, 3.4), dpi=72)
    shapes, dots = [], []
    for k, (w, c) in enumerate(zip(np.asarray(xs), ("C0", "k", "C3"))):
        m = frames_b["mask"][k]
        ax_t.plot(frames_b["t"][k][m], frames_b["ar"][k][m], color=c, lw=0.8, label=f"UP({w:.2f})")
        shapes.append(ax_s.plot(*outline(frames_b["frame_r"][k, 0], frames_b["frame_z"][k, 0]), color=c)[0])
        dots.append(ax_t.plot([], [], "o", color=c)[0])
    lim = 1.1 * max(np.abs(frames_b["frame_r"]).max(), np.abs(frames_b["frame_z"]).max())
    ax_s.set(xlim=(-lim, lim), ylim=(-lim, lim), aspect="equal", xlabel="r", ylabel="z")
    ax_t.axhline(1.0, color="gray", lw=0.8)
    ax_t.set(xlabel="t", ylabel="aspect ratio", title=f"n={N_HI}, dt={DT_HI}")
    ax_t.legend(loc="upper right", fontsize=8)
    fig.tight_layout()

    def draw_b(j):
        for k, (shape, dot) in enumerate(zip(shapes, dots)):
            t, m = frames_b["frame_t"][k, j], frames_b["mask"][k]
            shape.set_data(*outline(frames_b["frame_r"][k, j], frames_b["frame_z"][k, j]))
            dot.set_data([t], [np.interp(t, frames_b["t"][k][m], frames_b["ar"][k][m])])
        ax_s.set_title(f"t = {frames_b['frame_t'][1, j]:.1f}")

    anim_b = animation.FuncAnimation(fig, draw_b, frames=frames_b["frame_t"].shape[1], interval=125)
    anim_b.save(FIGURES / "design_unipolar_boundary.gif", writer="pillow")
    plt.close(fig)  # shown as the animation only
    display(HTML(anim_b.to_jshtml(default_mode="loop")))

# %% [markdown]
# ## (c) A bipolar pulse for a target shape, with a cap on the TMP in volts
#
# Target: aspect ratio 0.8 at t = 10 with BP(d1, d2) at field strength beta.
# Units: the seed's example (a = 10 um, mu_e = 1e-3 Pa s, C_m = 1e-2 F/m^2,
# eps_e = 80) with sigma_e = 1e-4 S/m, the top of its conductivity range. One
# unit of dimensionless TMP is E0 a = 0.376 sqrt(beta) V, and beta <= 4 means
# E0 <= 0.75 kV/cm. Pulses of this size stay far below the ~1 V poration
# threshold here, so, to show the constraint at work, we cap the peak TMP at
# V_MAX = 0.075 V; the volts scale as sqrt(sigma_e), so in a 100x more
# conductive buffer (1e-2 S/m, E0 of a few kV/cm) the same design keeps the
# TMP below 0.75 V. The peak is a smooth maximum (logsumexp, temperature 0.005)
# of |TMP| at the pole over all steps, an upper bound of the true peak.
#
# Loss ((AR(10) - 0.8) / 0.05)^2; constraint peak_volts / V_MAX - 1 <= 0
# (augmented Lagrangian); Adam on sigmoid-transformed d1 in (0.2, 4),
# d2 in (0.05, 4), beta in (0.5, 4). The start BP(1, 1) at beta = 2 deforms
# too little (AR(10) ~ 0.9) at a peak of ~0.073 V: more deformation at the
# same peak TMP is what the fit has to find.

# %%
SETUP = units.seed_typical(sigma_e=1e-4)
TARGET, T_C, V_MAX = 0.8, 10.0, 0.075
BOUNDS_C = {"d1": (0.2, 4.0), "d2": (0.05, 4.0), "beta": (0.5, 4.0)}
INIT_C = {"d1": 1.0, "d2": 1.0, "beta": 2.0}
print(f"volts per unit TMP at beta = 1: {design.volts_per_tmp(SETUP, 1.0):.4f} V; "
      f"E0(beta=4) = {SETUP.field_for_beta(4.0) / 1e5:.3f} kV/cm")


def build_c(p):
    physics = jaxves.Physics(nu=0.9, chi=0.01, beta=p["beta"], sigma_r=0.1)
    return physics, pulses.bipolar(p["d1"], p["d2"])


cover_c = [pulses.bipolar(4.0, 0.05), pulses.bipolar(0.2, 4.0), pulses.bipolar(0.2, 0.05)]
exp_c = design.experiment(PHYS, pulses.bipolar(1.0, 1.0), T_C, NUM, shape=SHAPE, cover=cover_c)
print("steps per segment:", exp_c.n_steps)
objective_c = design.objective(
    exp_c, build_c, lambda o: ((design.final_aspect_ratio(o) - TARGET) / 0.05) ** 2,
    metrics={"peak_volts": lambda o: design.peak_tmp_volts(o, SETUP, temperature=0.005),
             "energy": design.field_energy})


def log(rec):
    p, a = rec["params"], rec["aux"]
    print(f"  {rec['step']:3d}  d1={float(p['d1']):.4f} d2={float(p['d2']):.4f} beta={float(p['beta']):.4f}  "
          f"AR={float(a['final_aspect_ratio']):.4f}  peak={float(a['peak_volts']):.4f} V  "
          f"lam={rec['multiplier'][0]:.3f} mu={rec['penalty']:g}  ({rec['time']:.0f} s)")


t0 = time.perf_counter()
fit_c = design.fit(objective_c, INIT_C, BOUNDS_C, has_aux=True, steps=1 if SMOKE else 40, learning_rate=0.1,
                   constraint=lambda p, aux: aux["peak_volts"] / V_MAX - 1.0, penalty=100.0, update_every=10,
                   constraint_tol=1e-3, value_tol=(0.002 / 0.05) ** 2, callback=log)
best = {k: float(v) for k, v in fit_c.params.items()}
print(f"fit: BP({best['d1']:.4f}, {best['d2']:.4f}) at beta = {best['beta']:.4f} "
      f"(E0 = {SETUP.field_for_beta(best['beta']) / 1e5:.3f} kV/cm): AR(10) = {float(fit_c.aux['final_aspect_ratio']):.4f}, "
      f"smooth peak TMP = {float(fit_c.aux['peak_volts']):.4f} V, energy beta int e^2 dt = {float(fit_c.aux['energy']):.3f}; "
      f"{fit_c.n_evals} evaluations, converged: {fit_c.converged}, {time.perf_counter() - t0:.0f} s")
RESULTS["bipolar_fit"] = best

# %% [markdown]
# Check at n = 32, dt = 0.05 (exact maximum of the TMP). AR(10) is steep in
# the pulse parameters (it comes right after the fast prolate -> oblate drop),
# so the discretisation error of the design resolution (time stepping is
# second order: ~0.006 in AR(10) at dt = 0.2; n = 16 versus 32: ~0.002) leaves
# the designed pulse about 0.01 off target at the fine resolution. The peak TMP
# is set at the reversal (t = d1), so d2 changes the deformation but hardly
# the peak: one derivative-free secant solve for d2 at n = 32, dt = 0.05 puts
# AR(10) back on target.

# %%
exp_c_hi = exp_c if SMOKE else design.experiment(PHYS, pulses.bipolar(1.0, 1.0), T_C, NUM_HI, shape=SHAPE,
                                                 cover=cover_c)


def run_c(p):
    out = exp_c_hi.run(*build_c(p))
    return dict(final=design.final_aspect_ratio(out), volts=design.volts_per_tmp(SETUP, p["beta"]) * design.max_tmp(out),
                t=out.scalars["t"], ar=out.scalars["aspect_ratio"], tmp=out.scalars["tmp_pole"], mask=out.mask,
                r=out.state.r, z=out.state.z)


run_c_hi = jax.jit(run_c)


def as_params(p):
    return {k: jnp.asarray(v, dtype=jnp.float64) for k, v in p.items()}


hi_c0, hi_c1 = run_c_hi(as_params(INIT_C)), run_c_hi(as_params(best))
print(f"n={N_HI}, dt={DT_HI}: start BP(1, 1) beta 2: AR(10) = {float(hi_c0['final']):.4f}, "
      f"peak TMP = {float(hi_c0['volts']):.4f} V")
print(f"n={N_HI}, dt={DT_HI}: fitted pulse:         AR(10) = {float(hi_c1['final']):.4f}, "
      f"peak TMP = {float(hi_c1['volts']):.4f} V")

# secant solve of AR(10; d2) = 0.8 at the verification resolution
if SMOKE:  # (no extra compile in the smoke run)
    final_c = dict(best)
else:
    ar_d2 = jax.jit(lambda d2: run_c({**as_params(best), "d2": d2})["final"])
    lo_d2, f_lo = best["d2"], float(hi_c1["final"])
    hi_d2 = lo_d2
    for _ in range(4):
        hi_d2 = hi_d2 + (0.3 if f_lo > TARGET else -0.3)
        f_hi = float(ar_d2(jnp.asarray(hi_d2)))
        if (f_lo - TARGET) * (f_hi - TARGET) <= 0:
            break
    polish = design.find_root(ar_d2, min(lo_d2, hi_d2), max(lo_d2, hi_d2), target=TARGET, xtol=1e-4, ftol=1e-4,
                              values=(f_lo, f_hi) if lo_d2 < hi_d2 else (f_hi, f_lo), mode=None, verbose=True)
    final_c = dict(best, d2=polish.x)
hi_c = run_c_hi(as_params(final_c))
ar_c, volts_c = float(hi_c["final"]), float(hi_c["volts"])
print(f"n={N_HI}, dt={DT_HI}: with d2 = {final_c['d2']:.4f}: AR(10) = {ar_c:.4f}, peak TMP = {volts_c:.4f} V")
RESULTS["bipolar"] = final_c
check(abs(ar_c - TARGET) < 0.005 and volts_c <= V_MAX,
      f"bipolar design BP({final_c['d1']:.3f}, {final_c['d2']:.3f}) at beta {final_c['beta']:.3f}: "
      f"AR(10) = {ar_c:.4f} (target {TARGET}), peak TMP {volts_c:.4f} V <= {V_MAX} V at n={N_HI}, dt={DT_HI}")

h = fit_c.history
fig, ax = plt.subplots(2, 3, figsize=(14, 7))
ax[0, 0].semilogy(h["step"], np.maximum(h["value"], 1e-8), "o-")
ax[0, 0].set(xlabel="iteration", ylabel="loss ((AR - 0.8)/0.05)^2")
ax[0, 1].plot(h["step"], h["aux"]["final_aspect_ratio"], "o-")
ax[0, 1].axhline(TARGET, color="gray", ls="--")
ax[0, 1].set(xlabel="iteration", ylabel=f"AR(t = {T_C:g}), n={N}, dt={DT}")
ax[0, 2].plot(h["step"], h["aux"]["peak_volts"], "o-")
ax[0, 2].axhline(V_MAX, color="r", ls="--", label="cap")
ax[0, 2].set(xlabel="iteration", ylabel="smooth peak TMP [V]")
ax[0, 2].legend()
for k in ("d1", "d2", "beta"):
    ax[1, 0].plot(h["step"], h["params"][k], "o-", label=k)
ax[1, 0].set(xlabel="iteration", ylabel="parameter")
ax[1, 0].legend()
ax2 = ax[1, 1].twinx()
for res, beta, lab, c in [(hi_c0, INIT_C["beta"], "start BP(1,1), beta 2", "C0"), (hi_c, final_c["beta"], "designed", "C3")]:
    m = np.asarray(res["mask"])
    t = np.asarray(res["t"])[m]
    ax[1, 1].plot(t, np.asarray(res["ar"])[m], color=c, label=lab)
    ax2.plot(t, np.asarray(res["tmp"])[m] * design.volts_per_tmp(SETUP, beta), color=c, ls=":")
    ax[1, 2].plot(*outline(res["r"], res["z"]), color=c, label=lab)
ax2.set_ylabel("TMP at the pole [V] (dotted)")
ax[1, 1].axhline(TARGET, color="gray", ls="--")
ax[1, 1].set(xlabel="t", ylabel="aspect ratio", title=f"n={N_HI}, dt={DT_HI}")
ax[1, 1].legend(loc="upper right")
ax[1, 2].set(aspect="equal", title=f"shapes at t = {T_C:g}")
ax[1, 2].legend()
fig.tight_layout()
fig.savefig(FIGURES / "design_bipolar_fit.png", dpi=110)
plt.show()

# %% [markdown]
# ## (d) The strongest unipolar pulse that does not porate
#
# With `jaxves.Poration` the membrane opens pores where the TMP exceeds ~V_ep = 0.26 V for long
# enough (the asymptotic Smoluchowski model, `docs/poration.md`). A stiff vesicle (a = 10 um,
# sigma_e = 1e-4 S/m, kappa_b = 1e-17 J so that chi = 0.01) under UP(t_m) at E0 = 1 kV/cm
# (beta = 7.1) reaches a pole TMP above 1 V and porates. Which pulse amplitude L (in units of that
# E0) keeps the peak porated area fraction (`design.peak_pore_fraction`) at 100 times its resting
# value, and how much deformation does it still give? A root of log10(fraction) - log10(cap) in L,
# by safeguarded Newton on the exact forward-mode derivative through the pore dynamics.

# %%
SETUP_D = units.seed_typical(sigma_e=1e-4, E0=1e5).replace(kappa_b=1e-17)
PHYS_D = jaxves.Physics(**SETUP_D.to_physics(0.9), poration=jaxves.Poration(SETUP_D))
N_D, DT_D = (16, 0.1) if SMOKE else (16, 0.05)
T_END_D = 10.5
CAP = 100 * float(PHYS_D.poration.pore_area)  # 100 x the resting porated fraction N0 pi r_p^2
EXP_D = design.experiment(PHYS_D, pulses.unipolar(T_END_D), T_END_D, jaxves.Numerics(n=N_D, dt=DT_D))


def porated(level):
    pulse = pulses.Pulse(jnp.array([T_END_D]), jnp.stack([level, jnp.asarray(0.0)]))
    out = EXP_D.run(PHYS_D, pulse)
    return jnp.log10(design.peak_pore_fraction(out, temperature=1e-3 * CAP)) - jnp.log10(CAP), \
        dict(final_ar=design.final_aspect_ratio(out))


root = design.find_root(porated, 0.5, 1.0, has_aux=True, xtol=1e-2 if SMOKE else 1e-3,
                        max_iter=4 if SMOKE else 12)
full, full_aux = porated(jnp.asarray(1.0))
print(f"(d) peak porated fraction = 100 x resting at L = {root.x:.4f} ({root.iterations} evaluations); "
      f"final AR there {float(root.aux['final_ar']):.4f}, at L = 1: {float(full_aux['final_ar']):.4f} "
      f"(log10 fraction / cap at L = 1: {float(full):+.2f})")
check(float(full) > 0 and 0.5 < root.x < 1.0, "full strength porates beyond the cap, the root lies inside the bracket")
RESULTS["d_level"] = root.x

# %% [markdown]
# ## Summary

# %%
print("results:", RESULTS)
print(f"notebook wall time: {time.perf_counter() - START:.0f} s")
