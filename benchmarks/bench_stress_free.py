"""Benchmark of the stress-free shape solver (jaxves.shapes).

Run from the repository root:

    python benchmarks/bench_stress_free.py

Writes benchmarks/results/stress_free.md and .json, stress_free_shapes.png and
stress_free_branches.png: timings (compile and run separately), energy accuracy
versus the number of modes M and the sampling n, the energy / aspect-ratio
branches over nu, and the four seed shapes (nu = 0.95, 0.9 x prolate, oblate).
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxves import shapes  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results")
SEED = {(0.95, "prolate"): 1.0959, (0.95, "oblate"): 1.1068, (0.9, "prolate"): 1.1913, (0.9, "oblate"): 1.2217}
CASES = [(0.95, "prolate"), (0.95, "oblate"), (0.9, "prolate"), (0.9, "oblate")]
TOL = 1e-13
M_LIST = [2, 3, 4, 6, 8, 12, 16, 24, 32]
M_REF = 48
N_LIST = [16, 24, 32, 48, 64, 96, 128]


def solver(m, branch):
    return shapes._solver(m, shapes._default_quadrature(m), branch, TOL)


def timings():
    """Compile and run times of the jitted solve and of the shape sampling at n = 64 (M = 16)."""
    rows = []
    for nu, branch in CASES:
        m = shapes.default_modes(64)
        q = shapes._default_quadrature(m)
        fn = shapes._solver.__wrapped__(m, q, branch, TOL)  # fresh jit: measure its compile
        t0 = time.perf_counter()
        lowered = fn.lower(nu)
        t1 = time.perf_counter()
        c1 = time.process_time()
        compiled = lowered.compile()
        t2 = time.perf_counter()
        compile_cpu = time.process_time() - c1
        runs = []
        for _ in range(20):
            t = time.perf_counter()
            jax.block_until_ready(compiled(nu))
            runs.append(time.perf_counter() - t)
        sol = compiled(nu)
        sampler = shapes._sampler.__wrapped__(m, q, 64)
        t = time.perf_counter()
        jax.block_until_ready(sampler(sol.coefficients))
        t_sample_first = time.perf_counter() - t
        sruns = []
        for _ in range(20):
            t = time.perf_counter()
            jax.block_until_ready(sampler(sol.coefficients))
            sruns.append(time.perf_counter() - t)
        rows.append(dict(nu=nu, branch=branch, trace_s=t1 - t0, compile_s=t2 - t1, compile_cpu_s=compile_cpu,
                         run_ms=1e3 * float(np.median(runs)),
                         sample_first_s=t_sample_first, sample_ms=1e3 * float(np.median(sruns)),
                         newton_steps_final=int(sol.num_steps)))
    # grad (compile + run), prolate nu = 0.9
    f = jax.jit(jax.grad(lambda v: shapes.stress_free_energy(v, "prolate")))
    t = time.perf_counter()
    jax.block_until_ready(f(0.9))
    grad_first = time.perf_counter() - t
    gr = []
    for _ in range(10):
        t = time.perf_counter()
        jax.block_until_ready(f(0.9))
        gr.append(time.perf_counter() - t)
    return rows, dict(first_call_s=grad_first, run_ms=1e3 * float(np.median(gr)))


def convergence():
    """Energy error versus M (tangent-angle energy) and versus n (the sampled Shape's energy)."""
    out = {}
    for nu, branch in CASES:
        ref = solver(M_REF, branch)(nu)
        e_ref = float(ref.energy)
        by_m = {}
        for m in M_LIST:
            sol = solver(m, branch)(nu)
            by_m[m] = dict(energy=float(sol.energy), error=float(sol.energy) - e_ref, residual=float(sol.residual),
                           converged=bool(sol.converged))
        by_n = {}
        for n in N_LIST:
            m = shapes.default_modes(n)
            sol = solver(m, branch)(nu)
            shape = shapes.solution_shape(sol, n)
            by_n[n] = dict(modes=m, shape_energy=float(shape.bending_energy()),
                           error=float(shape.bending_energy()) - e_ref,
                           reduced_volume_error=float(shape.reduced_volume) - nu,
                           volume_error=float(shape.volume) - 4 * np.pi / 3)
        out[f"{nu}-{branch}"] = dict(nu=nu, branch=branch, reference_energy=e_ref, reference_modes=M_REF,
                                     seed=SEED[(nu, branch)], difference_from_seed=e_ref - SEED[(nu, branch)],
                                     multiplier_dE_dnu=float(ref.multiplier), by_modes=by_m, by_n=by_n)
    return out


def crossing():
    """nu where the prolate and oblate energies are equal (bisection)."""
    f = lambda v: float(shapes.stress_free_energy(v, "prolate")) - float(shapes.stress_free_energy(v, "oblate"))
    a, b = 0.63, 0.68
    fa = f(a)
    for _ in range(40):
        mid = 0.5 * (a + b)
        fm = f(mid)
        if np.sign(fm) == np.sign(fa):
            a, fa = mid, fm
        else:
            b = mid
    return 0.5 * (a + b)


def tables():
    nus_table = np.round(np.arange(0.70, 0.9901, 0.01), 4)
    nus_plot = {br: np.round(np.arange(shapes.SUPPORTED_RANGE[br][0], 0.9951, 0.005), 4) for br in shapes.BRANCHES}
    table = {br: shapes.branch_table(nus_table, br) for br in shapes.BRANCHES}
    plot = {br: shapes.branch_table(nus_plot[br], br) for br in shapes.BRANCHES}
    return table, plot


def figure_shapes(path):
    fig, axes = plt.subplots(1, 4, figsize=(13, 4.6), sharey=True)
    for ax, (nu, branch) in zip(axes, [(0.95, "prolate"), (0.9, "prolate"), (0.95, "oblate"), (0.9, "oblate")]):
        shape = shapes.stress_free_shape(nu, branch, n=128)
        r, z = map(np.asarray, shape.points())
        rr = np.concatenate([r, -r[::-1]])
        zz = np.concatenate([z, z[::-1]])
        ax.fill(rr, zz, color="#cfe3f5", zorder=0)
        ax.plot(rr, zz, color="#1f4e79", lw=1.8)
        ax.plot(0, 0, "+", color="0.4")
        ax.axhline(0, color="0.85", lw=0.6, zorder=-1)
        ax.axvline(0, color="0.85", lw=0.6, zorder=-1)
        ax.set_aspect("equal")
        ax.set_xlim(-1.6, 1.6)
        ax.set_ylim(-1.6, 1.6)
        ax.set_xlabel("r")
        e = float(shapes.stress_free_energy(nu, branch))
        ax.set_title(f"{branch}, $\\nu$ = {nu}\n$E_b/8\\pi\\kappa$ = {e:.6f}\naspect ratio = {float(shape.aspect_ratio):.4f}",
                     fontsize=10)
    axes[0].set_ylabel("z")
    fig.suptitle("Stress-free shapes (unit equivalent radius; symmetry axis vertical)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def figure_branches(path, plot, cross, conv):
    from matplotlib.ticker import FixedLocator, NullLocator, ScalarFormatter

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(16, 4.8), gridspec_kw=dict(width_ratios=[1.2, 1.2, 0.8]))
    colors = {"prolate": "#c0392b", "oblate": "#2471a3"}
    for br in shapes.BRANCHES:
        t = plot[br]
        ax1.plot(t["nu"], t["energy"], color=colors[br], label=f"{br} (this solver)")
        ax2.plot(t["nu"], t["aspect_ratio"], color=colors[br], label=br)
    for (nu, br), e in SEED.items():
        ax1.plot(nu, e, "x", color=colors[br], ms=8, mew=2, label=f"seed, {br}" if nu == 0.9 else None)
    ax1.axvline(cross, color="0.5", ls="--", lw=1)
    ax1.text(cross + 0.006, 1.05, f"energies equal\nat $\\nu$ = {cross:.4f}\n(Seifert 1991: 0.652)", fontsize=9, color="0.3")
    ax1.set_xlabel("reduced volume $\\nu$")
    ax1.set_ylabel("$E_b / 8\\pi\\kappa$")
    ax1.set_title("(a) minimal bending energy, symmetric branches")
    ax1.legend(fontsize=9)
    ax1.grid(alpha=0.3)

    ax2.axhline(1.0, color="0.5", lw=0.8)
    ax2.set_yscale("log")
    ticks = [0.25, 0.3, 0.4, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0]
    ax2.yaxis.set_major_locator(FixedLocator(ticks))
    ax2.yaxis.set_minor_locator(NullLocator())
    ax2.yaxis.set_major_formatter(ScalarFormatter())
    ax2.axvline(cross, color="0.5", ls="--", lw=1)
    ax2.set_xlabel("reduced volume $\\nu$")
    ax2.set_ylabel("aspect ratio (max z - min z) / (2 max r)")
    ax2.set_title("(b) aspect ratio")
    ax2.legend(fontsize=9)
    ax2.grid(alpha=0.3)

    labels, diffs, cols = [], [], []
    for key, c in conv.items():
        labels.append(f"{c['branch']}\n$\\nu$={c['nu']}")
        diffs.append(1e3 * c["difference_from_seed"])
        cols.append(colors[c["branch"]])
    x = np.arange(len(labels))
    ax3.bar(x, diffs, color=cols, width=0.6)
    for xi, d in zip(x, diffs):
        ax3.text(xi, d - 0.12, f"{d:.2f}", ha="center", va="top", fontsize=9)
    ax3.axhline(0, color="k", lw=0.8)
    ax3.axhline(0.1, color="0.5", ls=":", lw=1)
    ax3.text(x[-1] + 0.35, 0.15, "test bound +1e-4", ha="right", fontsize=8, color="0.4")
    ax3.set_xticks(x, labels, fontsize=9)
    ax3.set_ylim(min(diffs) * 1.35, 0.5)
    ax3.set_ylabel("(E - seed) x 1e3")
    ax3.set_title("(c) this minimum minus the seed value")
    ax3.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main():
    os.makedirs(OUT, exist_ok=True)
    t_start = time.perf_counter()
    rows, grad = timings()
    conv = convergence()
    cross = crossing()
    table, plot = tables()
    figure_shapes(os.path.join(OUT, "stress_free_shapes.png"))
    figure_branches(os.path.join(OUT, "stress_free_branches.png"), plot, cross, conv)
    total = time.perf_counter() - t_start

    meta = dict(date=datetime.datetime.now().isoformat(timespec="seconds"), platform=platform.platform(),
                processor=platform.processor() or platform.machine(), cpu_count=os.cpu_count(),
                python=sys.version.split()[0], jax=jax.__version__, backend=jax.default_backend(),
                load_average=list(os.getloadavg()), command="python benchmarks/bench_stress_free.py",
                total_runtime_s=total)
    result = dict(meta=meta, timings=rows, grad_timing=grad, convergence=conv, crossing_nu=cross,
                  branch_table={br: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in t.items()}
                                for br, t in table.items()})
    with open(os.path.join(OUT, "stress_free.json"), "w") as f:
        json.dump(result, f, indent=1)

    L = []
    L.append("# Stress-free shapes: accuracy and speed\n")
    L.append(f"- date: {meta['date']}")
    L.append(f"- machine: {meta['platform']}, {meta['processor']}, {meta['cpu_count']} CPUs, backend {meta['backend']} "
             f"(load average at the end {', '.join(f'{x:.1f}' for x in meta['load_average'])}: the machine was shared, "
             f"so timings are upper bounds)")
    L.append(f"- python {meta['python']}, jax {meta['jax']}")
    L.append(f"- command: `{meta['command']}` (total {total:.0f} s)\n")
    L.append("Method: tangent angle psi(sigma) = pi sigma + sum_k c_k sin(2 k pi sigma) in normalised arclength "
             "(up-down symmetric, equal-arclength), energy/area/volume by Gauss-Legendre quadrature (Q = 2M + 48 on "
             "[0, 1/2]), KKT system (grad E - lambda grad nu = 0, nu = nu0) by Newton with exact JAX Jacobians "
             "(spheroid initial guess, continuation in nu below 0.75, final solve `optimistix.Newton` with implicit "
             "differentiation).\n")
    L.append("## Converged energies vs the seed\n")
    L.append(f"Reference: M = {M_REF} modes. `dE/dnu` is the Lagrange multiplier (= jax.grad of the energy).\n")
    L.append("| nu | branch | E_b / 8 pi kappa (converged) | seed | E - seed | dE/dnu |")
    L.append("|---|---|---|---|---|---|")
    for key, c in conv.items():
        L.append(f"| {c['nu']} | {c['branch']} | {c['reference_energy']:.10f} | {c['seed']} | "
                 f"{c['difference_from_seed']:+.2e} | {c['multiplier_dE_dnu']:.8f} |")
    L.append(f"\nAll four lie below the seed's quoted values. Prolate and oblate energies are equal at "
             f"nu = {cross:.4f} (Seifert, Berndl & Lipowsky 1991: 0.652).\n")
    L.append("## Energy error versus the number of modes M\n")
    L.append("E(M) - E(M = 48), tangent-angle energy:\n")
    L.append("| case | " + " | ".join(f"M={m}" for m in M_LIST) + " |")
    L.append("|---|" + "---|" * len(M_LIST))
    for key, c in conv.items():
        L.append(f"| {key} | " + " | ".join(f"{c['by_modes'][m]['error']:.1e}" for m in M_LIST) + " |")
    L.append("\n## Energy error of the sampled Shape versus n\n")
    L.append("geometry.bending_energy of the (n+1)-node Shape returned by `stress_free_shape(nu, branch, n)` "
             "(default M = max(n // 4, 12)) minus E(M = 48); last column: reduced-volume error at n = 64.\n")
    L.append("| case | " + " | ".join(f"n={n}" for n in N_LIST) + " | nu err (n=64) |")
    L.append("|---|" + "---|" * (len(N_LIST) + 1))
    for key, c in conv.items():
        L.append(f"| {key} | " + " | ".join(f"{c['by_n'][n]['error']:.1e}" for n in N_LIST)
                 + f" | {c['by_n'][64]['reduced_volume_error']:.1e} |")
    L.append("\n## Timings (n = 64, M = 16)\n")
    L.append("Wall-clock times; the compile's process CPU time in brackets (less sensitive to the shared machine's load).\n")
    L.append("| case | trace (s) | XLA compile (s) | solve run (ms) | final Newton steps | sample compile+run (s) | sample run (ms) |")
    L.append("|---|---|---|---|---|---|---|")
    for r in rows:
        L.append(f"| {r['nu']}-{r['branch']} | {r['trace_s']:.2f} | {r['compile_s']:.2f} ({r['compile_cpu_s']:.2f} CPU) | {r['run_ms']:.2f} | "
                 f"{r['newton_steps_final']} | {r['sample_first_s']:.2f} | {r['sample_ms']:.3f} |")
    L.append(f"\n`jax.jit(jax.grad(stress_free_energy))` at nu = 0.9 (prolate): first call (trace + compile + run) "
             f"{grad['first_call_s']:.2f} s, then {grad['run_ms']:.2f} ms per call.\n")
    L.append("## Branches over nu (n = 64)\n")
    L.append("| nu | E prolate | aspect prolate | E oblate | aspect oblate |")
    L.append("|---|---|---|---|---|")
    tp, to = table["prolate"], table["oblate"]
    for i, nu in enumerate(tp["nu"]):
        L.append(f"| {nu:.2f} | {tp['energy'][i]:.8f} | {tp['aspect_ratio'][i]:.5f} | {to['energy'][i]:.8f} | "
                 f"{to['aspect_ratio'][i]:.5f} |")
    L.append("\nFigures: `stress_free_branches.png` (energy and aspect ratio over the supported range, seed values "
             "marked), `stress_free_shapes.png` (the four seed shapes).")
    with open(os.path.join(OUT, "stress_free.md"), "w") as f:
        f.write("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
