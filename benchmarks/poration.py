"""Electroporation coupled to deformation: convergence, the rigid-sphere reference, cost, and the
seed's pulses in its dimensional setting.

1. Rigid cell (a = 50 um in saline, sigma_e = 1.2 S/m, sigma_i = 0.3 S/m, E0 = 0.4 kV/cm, DC; beta = 0, chi = 1)
   against the independent Legendre-space Radau reference (tests/sphere_poration.py): errors of the
   pole TMP and of ln(N/N0) at every node over n and dt; the published picture (peak and plateau
   of the pole TMP in volts, onset times at the pole and at 45 degrees, largest density).
2. A deforming vesicle that porates (a = 10 um, sigma_e = 1e-4 S/m, E0 = 1 kV/cm, UP(t_m), a stiff
   membrane kappa_b = 1e-17 J so that chi = 0.01): AR(t) and ln N(t) against n and dt, and the
   change of AR that the pores make.
3. The same vesicle at E0 = 0.1 kV/cm (pole TMP below 0.15 V) and at 1 kV/cm: CPU time and AR
   with and without poration.
4. The seed's pulses (beta = 2 DC for t_m against its two-step pulse two-step-late, and beta = 4.6
   DC) in the seed's dimensional setting (a = 10 um, sigma_e = 1e-5 or 1e-4 S/m; E0 from beta):
   largest pole TMP in volts, largest density and porated fraction, with the mechanics of the preset.

    python benchmarks/poration.py       # -> benchmarks/results/poration.{md,json}
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import presets, pulses, units  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))
import sphere_poration  # noqa: E402

CELL = units.DimensionalSetup(a=50e-6, mu_e=1e-3, sigma_e=1.2, sigma_i=0.3, eps_e=80.0, eps_i=80.0, C_m=1e-2,
                              kappa_b=1e-19, E0=4e4)
VESICLE = units.seed_typical(sigma_e=1e-4, E0=1e5).replace(kappa_b=1e-17)


def rigid_rows():
    values = CELL.to_physics(0.9999)
    values.update(beta=0.0, chi=1.0)  # rigid: no Maxwell stress, stiff shape modes
    physics = jaxves.Physics(**values, poration=jaxves.Poration(CELL))
    por = physics.poration
    ts = np.linspace(0.0, 10.0, 101)
    rows = []
    for n in (16, 32, 48):
        _, v_ref, l_ref = sphere_poration.solve(0.25, float(por.rate), float(por.v_ep), float(por.q),
                                                float(por.pore_conductance), 0.0, ts[-1],
                                                np.asarray(jaxves.sphere(n).z), ts=ts)
        for dt in (0.02, 0.01, 0.005):
            t0 = time.process_time()
            sol = jaxves.solve(jaxves.sphere(n), physics, pulses.dc(), ts[-1], jaxves.Numerics(n=n, dt=dt),
                               jaxves.SaveAt(ts=ts, frames=ts))
            tmp, log_pores = np.asarray(sol.ys["tmp_pole"]), np.asarray(sol.frames["log_pores"])
            rows.append(dict(n=n, dt=dt, tmp_error=float(np.max(np.abs(tmp - v_ref[:, 0]))),
                             log_pores_error=float(np.max(np.abs(log_pores - l_ref))),
                             cpu=time.process_time() - t0))
            print(rows[-1], flush=True)
    volts = v_ref[:, 0] * por.volts
    picture = dict(peak_V=float(volts.max()), peak_t_us=float(ts[np.argmax(volts)] * CELL.t_c * 1e6),
                   plateau_V=float(volts[-1]), no_pores_V=1.5 * float(por.volts),
                   onset_pole_us=float(ts[np.argmax(l_ref[:, 0] > 1.0)] * CELL.t_c * 1e6),
                   onset_45_us=float(ts[np.argmax(l_ref[:, n // 4] > 1.0)] * CELL.t_c * 1e6),
                   max_density_per_um2=float(np.exp(l_ref.max()) * por.resting_density * 1e-12))
    return rows, picture


def vesicle_run(setup, pulse, t_end, n, dt, porated=True, ts=None):
    """(AR at ts, ln N frames at ts, pole TMP at ts, CPU s without the first compile) of the vesicle."""
    poration = jaxves.Poration(setup) if porated else None
    physics = jaxves.Physics(**setup.to_physics(0.9), poration=poration)
    ts = np.linspace(0.0, t_end, 29) if ts is None else ts
    numerics = jaxves.Numerics(n=n, dt=dt, compile="optimised")  # one program for both fields: warm CPU times
    args = (jaxves.initial_shape(0.9, n), physics, pulse, t_end, numerics, jaxves.SaveAt(ts=ts, frames=ts))
    jaxves.solve(*args)
    t0 = time.process_time()
    sol = jaxves.solve(*args)
    return (np.asarray(sol.ys["aspect_ratio"]), np.asarray(sol.frames["log_pores"]), np.asarray(sol.ys["tmp_pole"]),
            time.process_time() - t0, int(sol.status))


def deforming_rows():
    pulse, t_end = pulses.unipolar(10.5), 14.0
    ref_ar, ref_lp, _, _, _ = vesicle_run(VESICLE, pulse, t_end, 32, 0.0025)
    rows = []
    for n, dt in ((16, 0.01), (24, 0.01), (32, 0.01), (32, 0.02), (32, 0.005)):
        ar, lp, tmp, cpu, status = vesicle_run(VESICLE, pulse, t_end, n, dt)
        rows.append(dict(n=n, dt=dt, status=status, ar_error=float(np.max(np.abs(ar - ref_ar))),
                         pole_log_pores_error=float(np.max(np.abs(lp[:, 0] - ref_lp[:, 0]))),
                         max_log_pores=float(lp.max()), max_tmp_V=float(tmp.max() * VESICLE.E0 * VESICLE.a), cpu=cpu))
        print(rows[-1], flush=True)
    bare, _, _, _, _ = vesicle_run(VESICLE, pulse, t_end, 32, 0.0025, porated=False)
    return rows, float(np.max(np.abs(ref_ar - bare)))


def cost_rows(E0, repeats=5):
    """AR difference and CPU with and without poration at field E0 [V/m], at the deforming vesicle's
    resolution (n = 32, dt = 0.01, 1400 steps): the compiled programs warm, the runs interleaved, the
    fastest of ``repeats`` each (the spread of a 2-core machine is larger than the overhead measured)."""
    setup = VESICLE.replace(E0=E0)
    out = {porated: dict(cpu=[]) for porated in (False, True)}
    for _ in range(repeats):
        for porated in (False, True):
            ar, lp, tmp, cpu, _ = vesicle_run(setup, pulses.unipolar(10.5), 14.0, 32, 0.01, porated)
            out[porated].update(ar=ar, max_tmp_V=float(tmp.max() * setup.E0 * setup.a), max_log_pores=float(lp.max()))
            out[porated]["cpu"].append(cpu)
    return dict(E0_kV_per_cm=E0 * 1e-5, cpu_without=min(out[False]["cpu"]), cpu_with=min(out[True]["cpu"]),
                max_tmp_V=out[True]["max_tmp_V"], cpu_all_without=out[False]["cpu"], cpu_all_with=out[True]["cpu"],
                max_log_pores=out[True]["max_log_pores"],
                ar_difference=float(np.max(np.abs(out[True]["ar"] - out[False]["ar"]))))


def seed_rows():
    rows = []
    cases = (("dc-beta2 to t_m", "dc-beta2", pulses.unipolar(10.5)), ("two-step-late", "two-step-late", None),
             ("dc-beta4.6 to t_m", "dc-beta4.6-stressfree", pulses.unipolar(10.5)))
    for sigma_e in (1e-5, 1e-4):
        for label, name, pulse in cases:
            preset = presets.get(name)
            setup = units.seed_typical(sigma_e=sigma_e).with_beta(preset.physics["beta"])
            physics = jaxves.Physics(**preset.physics, poration=jaxves.Poration(setup))
            pulse = preset.pulse if pulse is None else pulse
            ts = np.linspace(0.0, 21.0, 43)
            sol = jaxves.solve(jaxves.initial_shape(0.9, 24), physics, pulse, 21.0, jaxves.Numerics(n=24, dt=0.01),
                               jaxves.SaveAt(ts=ts, frames=ts))
            lp = np.asarray(sol.frames["log_pores"])
            rows.append(dict(case=label, sigma_e=sigma_e, E0_kV_per_cm=setup.E0 / 1e5, status=int(sol.status),
                             max_tmp_V=float(np.max(np.abs(np.asarray(sol.ys["tmp_pole"])))) * setup.potential_scale,
                             max_density_per_um2=float(np.exp(lp.max()) * 1.5e9 * 1e-12),
                             max_pore_fraction=float(np.max(np.asarray(sol.ys["pore_fraction"])))))
            print(rows[-1], flush=True)
    return rows


def main():
    rigid, picture = rigid_rows()
    deforming, pore_effect = deforming_rows()
    costs = [cost_rows(E0) for E0 in (1e4, 1e5)]
    seed = seed_rows()
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    out = os.path.join(HERE, "results", "poration")
    with open(out + ".json", "w") as fh:
        json.dump(dict(date=stamp, machine=platform.node(), rigid=rigid, picture=picture, deforming=deforming,
                       pore_effect_on_ar=pore_effect, cost=costs, seed=seed), fh, indent=1)
    lines = [f"# Electroporation coupled to deformation ({stamp})", "",
             f"Command: `python benchmarks/poration.py` on {platform.node()} ({os.cpu_count()} cores); "
             "pore model and literature parameters of `jaxves.poration` (DEFAULTS).", "",
             "## 1. Rigid cell against the independent reference", "",
             "a = 50 um, sigma_e = 1.2 S/m, sigma_i = 0.3 S/m, C_m = 1 uF/cm^2, E0 = 0.4 kV/cm DC, beta = 0, chi = 1, "
             f"t_c = {CELL.t_c * 1e6:.3f} us, to t = 10 t_c; errors = max over 101 times (TMP in E0 a = "
             f"{CELL.E0 * CELL.a:.1f} V; ln N/N0 at every node).", "",
             "| n | dt | pole TMP error | ln N error | CPU s (compile included) |", "|---|---|---|---|---|"]
    lines += [f"| {r['n']} | {r['dt']:g} | {r['tmp_error']:.2e} | {r['log_pores_error']:.2e} | {r['cpu']:.1f} |"
              for r in rigid]
    lines += ["", f"Reference: pole TMP peaks at {picture['peak_V']:.3f} V at {picture['peak_t_us']:.2f} us and is "
              f"{picture['plateau_V']:.3f} V at 4.2 us (without pores it would reach {picture['no_pores_V']:.1f} V); "
              f"ln N/N0 > 1 at the pole from {picture['onset_pole_us']:.2f} us, at 45 degrees from "
              f"{picture['onset_45_us']:.2f} us; largest density {picture['max_density_per_um2']:.3g} pores/um^2.", "",
              "## 2. A deforming vesicle that porates", "",
              "a = 10 um, sigma_e = 1e-4 S/m, sigma_r = 0.1, E0 = 1 kV/cm (beta = 7.1), kappa_b = 1e-17 J (chi = 0.01), "
              "nu = 0.9, UP(t_m) to t = 14; errors against n = 32, dt = 0.0025 (max over 29 times).", "",
              "| n | dt | status | AR error | pole ln N error | max ln N/N0 | max pole TMP (V) | CPU s |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['n']} | {r['dt']:g} | {r['status']} | {r['ar_error']:.2e} | {r['pole_log_pores_error']:.2e} | "
              f"{r['max_log_pores']:.2f} | {r['max_tmp_V']:.3f} | {r['cpu']:.1f} |" for r in deforming]
    lines += ["", f"The pores change AR(t) by at most {pore_effect:.2e} (n = 32, dt = 0.0025, with against without).", "",
              "## 3. Cost below and above threshold", "",
              "The same vesicle, n = 32, dt = 0.01, 1400 steps, with and without poration (fastest of 5 interleaved "
              "warm runs, CPU s of both cores). Below threshold the pores' conductance after every step stays under "
              "`poration.COUPLING_FLOOR` and the charging is the program without poration; above it every coupled "
              "step adds PORATION_NEWTON = 4 solves of the charging.", "",
              "| E0 (kV/cm) | max pole TMP (V) | max ln N/N0 | AR difference | CPU with | CPU without | ratio |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {c['E0_kV_per_cm']:g} | {c['max_tmp_V']:.3f} | {c['max_log_pores']:.2e} | {c['ar_difference']:.1e} | "
              f"{c['cpu_with']:.2f} | {c['cpu_without']:.2f} | {c['cpu_with'] / c['cpu_without']:.2f}x |" for c in costs]
    lines += ["",
              "## 4. The seed's pulses in its dimensional setting", "",
              "a = 10 um, C_m = 1 uF/cm^2, sigma_r = 0.1, E0 from the preset's beta (`units.seed_typical(sigma_e)."
              "with_beta`), the preset's chi and nu; n = 24, dt = 0.01, to t = 21.", "",
              "| case | sigma_e (S/m) | E0 (kV/cm) | status | max pole TMP (V) | max density (1/um^2) | max porated fraction |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['case']} | {r['sigma_e']:g} | {r['E0_kV_per_cm']:.3f} | {r['status']} | {r['max_tmp_V']:.3f} | "
              f"{r['max_density_per_um2']:.3g} | {r['max_pore_fraction']:.2e} |" for r in seed]
    with open(out + ".md", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
