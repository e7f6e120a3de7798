"""Fits of membrane properties to synthetic data: coverage, 1/sqrt(N), resolution, cost.

The scene (tests/test_inference.py): a giant vesicle (a = 10 um, sigma_e = 10 uS/m, sigma_r = 0.1,
nu = 0.9) under a 52.5 ms unipolar pulse of 0.168 kV/cm, filmed for 0.2 s; true kappa_b = 1e-18 J,
C_m = 1 uF/cm^2 (chi = 0.01, beta = 2); the fits free kappa_b and C_m from the start 1.6e-18 J,
0.8 uF/cm^2, aspect-ratio noise 0.01 per frame.

1. Coverage (small n: n = 12, dt = 0.2; data made at the fit's own discretisation, so that only the
   estimator is tested): over SEEDS noise seeds, how often the truth lies within 2 sigma of the
   estimate (target >= 90 %), with 40 and 160 frames; the ratio of the sigmas (1/sqrt(N): 2).
2. Resolution: the model's aspect ratio at (n, dt) against n = 32, dt = 0.0125, relative to the noise;
   fits at several resolutions of data made at n = 32, dt = 0.0125 (as a real film would be), with the
   default search (8 Latin-hypercube candidates, 2 Levenberg-Marquardt starts): where the estimates
   stop moving.
3. Cost: simulations and wall time of the 2-parameter fit to 100 frames at the resolution of section 2.

    python benchmarks/inference.py [--seeds 20]     # -> benchmarks/results/inference.{md,json}
    python benchmarks/inference.py --example        # rewrites the synthetic film examples/fit/vesicle-ar.csv
"""
from __future__ import annotations

from jaxves import runtime

runtime.configure(cache=False)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

from jaxves import Numerics, inference, pulses, units  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TRUE_SETUP = units.seed_typical().replace(kappa_b=1e-18, E0=units.kv_per_cm(0.16803))
TRUTH = {"kappa_b": 1e-18, "C_m": 1e-2}
START = TRUE_SETUP.replace(kappa_b=1.6e-18, C_m=0.8e-2)
PULSE = pulses.unipolar(0.0525)
NOISE = 0.01
RECORD = (0.004, 0.2)
COARSE = Numerics(n=12, dt=0.2)
REFERENCE = Numerics(n=32, dt=0.0125)
RESOLUTIONS = [Numerics(n=16, dt=0.1), Numerics(n=24, dt=0.05)]


def frames(count):
    return np.linspace(*RECORD, count)


def synthetic(numerics, times, at_start_plan=True):
    """The true aspect ratio at ``times`` [s]; with at_start_plan the step plan the fit from START uses."""
    setting = inference.Setting(START, 0.9, PULSE, numerics)
    n_steps = inference._plan(setting, {k: setting.value(k) for k in TRUTH}, times)[0] if at_start_plan else None
    values, status = inference.model_values(setting, TRUTH, times, n_steps=n_steps)
    assert int(status) == 0
    return np.asarray(values)


def fit(values, times, numerics, seed, **options):
    noisy = values + NOISE * np.random.default_rng(seed).standard_normal(times.size)
    data = inference.Measurement(times, noisy, sigma=NOISE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", inference.NotIdentifiableWarning)
        return inference.fit(data, inference.Setting(START, 0.9, PULSE, numerics), ["kappa_b", "C_m"], **options)


def coverage(seeds):
    out = {}
    for count in (40, 160):
        times = frames(count)
        clean = synthetic(COARSE, times)
        rows = []
        for seed in range(seeds):
            r = fit(clean, times, COARSE, seed, starts=1, candidates=0)
            rows.append(dict(seed=seed, values=r.values.tolist(), sigmas=r.sigmas.tolist(), chi2=r.chi2,
                             converged=r.converged, simulations=r.simulations, wall=r.wall_time))
            print(f"  N = {count} seed {seed}: {r.estimates} chi2 {r.chi2:.1f} ({r.wall_time:.1f} s)", flush=True)
        z = np.array([[(row["values"][i] - TRUTH[n]) / row["sigmas"][i] for i, n in enumerate(TRUTH)]
                      for row in rows])
        out[count] = dict(rows=rows, z=z.tolist(), within_2sigma=float(np.mean(np.abs(z) < 2.0)),
                          within_1sigma=float(np.mean(np.abs(z) < 1.0)),
                          median_sigma={n: float(np.median([row["sigmas"][i] for row in rows]))
                                        for i, n in enumerate(TRUTH)},
                          scatter={n: float(np.std([row["values"][i] for row in rows])) for i, n in enumerate(TRUTH)})
    out["sigma_ratio"] = {n: out[40]["median_sigma"][n] / out[160]["median_sigma"][n] for n in TRUTH}
    return out


def resolution():
    times = frames(100)
    reference = synthetic(REFERENCE, times, at_start_plan=False)
    rows = []
    for numerics in RESOLUTIONS:
        model = synthetic(numerics, times, at_start_plan=False)
        r = fit(reference, times, numerics, seed=100)
        rows.append(dict(n=numerics.n, dt=numerics.dt, model_error=float(np.max(np.abs(model - reference))),
                         values=r.values.tolist(), sigmas=r.sigmas.tolist(), chi2=r.chi2,
                         simulations=r.simulations, wall=r.wall_time,
                         starts=[(s.tolist(), c) for s, c in r.starts], warnings=r.warnings))
        print(f"  n = {numerics.n}, dt = {numerics.dt}: model error {rows[-1]['model_error']:.2e}, {r.estimates}, "
              f"chi2 {r.chi2:.1f}, {r.simulations} simulations, {r.wall_time:.1f} s", flush=True)
    return rows


def write(cov, res, seeds):
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    with open(os.path.join(HERE, "results", "inference.json"), "w") as f:
        json.dump(dict(date=stamp, machine=platform.node(), coverage={str(k): v for k, v in cov.items()},
                       resolution=res), f, indent=1)
    lines = [f"# Fits of kappa_b and C_m to synthetic aspect-ratio data ({stamp})", "",
             f"Command: `python benchmarks/inference.py --seeds {seeds}` on {platform.node()} ({os.cpu_count()} cores); "
             "the scene and the method in the script's docstring. Truth kappa_b = 1e-18 J, C_m = 1e-2 F/m^2, "
             f"noise {NOISE} per frame, record {RECORD[0]}-{RECORD[1]} s.", "",
             f"## 1. Coverage (n = {COARSE.n}, dt = {COARSE.dt}; data at the fit's discretisation; one "
             "Levenberg-Marquardt start at the guess, no candidates)", "",
             "| frames | truth within 2 sigma | within 1 sigma | median sigma kappa_b / J | scatter kappa_b | "
             "median sigma C_m | scatter C_m | mean wall per fit / s |", "|---|---|---|---|---|---|---|---|"]
    for count in (40, 160):
        c = cov[count]
        wall = np.mean([row["wall"] for row in c["rows"]])
        lines.append(f"| {count} | {100 * c['within_2sigma']:.0f} % | {100 * c['within_1sigma']:.0f} % | "
                     f"{c['median_sigma']['kappa_b']:.3g} | {c['scatter']['kappa_b']:.3g} | "
                     f"{c['median_sigma']['C_m']:.3g} | {c['scatter']['C_m']:.3g} | {wall:.1f} |")
    ratio = cov["sigma_ratio"]
    lines += ["", f"Over {seeds} seeds and both parameters ({2 * seeds} cases per row); 2 sigma covers 95.4 % of a "
              "normal estimate, 1 sigma 68.3 %. Sigma ratio 40 / 160 frames (1/sqrt(N): 2): "
              f"kappa_b {ratio['kappa_b']:.3f}, C_m {ratio['C_m']:.3f}.", "",
              "## 2-3. Resolution and cost (data at n = 32, dt = 0.0125, the same noise draw for every fit, 100 "
              "frames; the default search: 8 candidates, 2 starts)", "",
              "| n | dt | max model error / noise | kappa_b / J | sigma | C_m | sigma | z (truth) | chi2 (98 dof) | "
              "simulations | wall / s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in res:
        z = ", ".join(f"{(v - TRUTH[n]) / s:+.2f}" for v, s, n in zip(row["values"], row["sigmas"], TRUTH))
        lines.append(f"| {row['n']} | {row['dt']} | {row['model_error'] / NOISE:.3g} | {row['values'][0]:.4g} | "
                     f"{row['sigmas'][0]:.2g} | {row['values'][1]:.5g} | {row['sigmas'][1]:.2g} | {z} | "
                     f"{row['chi2']:.1f} | {row['simulations']} | {row['wall']:.1f} |")
    lines += ["", "z: (estimate - truth) / sigma for this one noise draw; the two estimates are correlated (~0.88), so "
              "a single fluctuation moves both (the coverage over draws is section 1).", "",
              "A resolution is good enough where its estimates differ from the finest one's by well under their "
              "sigma, and chi2 is near its degrees of freedom (98 +- 14); the cost of section 3 is the row of that "
              "resolution (simulations: the 9 candidates' runs without derivatives and the iterations' with both "
              "tangents; wall time includes the compilation).", "",
              "The Levenberg-Marquardt runs of each row (start kappa_b, C_m -> final chi2): the guess and the best "
              "candidate; where the guess's run ends far above the other it slid into the second basin at small "
              "kappa_b.", ""]
    for row in res:
        runs = "; ".join(f"({s[0]:.3g} J, {s[1]:.3g}) -> {c:.1f}" for s, c in row["starts"])
        lines.append(f"- n = {row['n']}, dt = {row['dt']}: {runs}")
    with open(os.path.join(HERE, "results", "inference.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def write_example():
    """examples/fit/vesicle-ar.csv: the truth at 500 frames per second for 0.2 s at the reference resolution,
    plus noise (seed 17), for `jaxves fit` with examples/fit/setup.toml."""
    times = np.arange(1, 101) / 500.0
    noisy = synthetic(REFERENCE, times, at_start_plan=False) + NOISE * np.random.default_rng(17).standard_normal(100)
    lines = [f"# synthetic: kappa_b = 1e-18 J, C_m = 1 uF/cm^2 (examples/fit/setup.toml), n = {REFERENCE.n}, "
             f"dt = {REFERENCE.dt}, noise {NOISE}", "t [ms],aspect_ratio,sigma"]
    lines += [f"{t * 1e3:.1f},{v:.5f},{NOISE}" for t, v in zip(times, noisy)]
    with open(os.path.join(HERE, "..", "examples", "fit", "vesicle-ar.csv"), "w") as f:
        f.write("\n".join(lines) + "\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--example", action="store_true", help="only rewrite examples/fit/vesicle-ar.csv")
    args = parser.parse_args()
    if args.example:
        return write_example()
    started = time.perf_counter()
    print("1. coverage", flush=True)
    cov = coverage(args.seeds)
    print("2. resolution", flush=True)
    res = resolution()
    write(cov, res, args.seeds)
    print(f"done in {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
