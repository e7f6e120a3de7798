"""The dominant operator work of one time step in plain numpy/scipy against jaxves's jitted JAX.

The numpy side covers (i) the ring kernels (Laplace single and double layer,
Stokes single layer) at every (target node, quadrature point) pair, from the
classical closed forms in complete elliptic integrals (scipy.special), (ii)
their assembly into the three dense operators on node values exactly as
jaxves.quadrature.layer_operators does (same quadrature rule, log
correction, full targets, no mirror symmetry), and (iii) the two dense
solves of a step (the electric system coupled with the charging equation
and the tension-constrained Stokes system, both of size 3(n+1)), on random
well-conditioned matrices of those sizes. That is not a full numpy solver:
geometry, tractions, the bending Jacobian, relabelling and diagnostics are
left out; the jaxves full step is timed for reference.

The numpy matrices are checked against jaxves.quadrature.layer_operators
(float64) before timing. Single-threaded: OPENBLAS_NUM_THREADS=1, XLA's
CPU kernels on one thread, and the process pinned to one core (--no-pin: not
pinned). Times are medians of repeated calls, process CPU time and wall time.

    python benchmarks/numpy_step.py              # n = 16, 32, 64 -> benchmarks/results/numpy_step.md/.json
"""
from __future__ import annotations

import os
import sys

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # before numpy/scipy load OpenBLAS
# one core for the whole process (threads inherit it): even with XLA's Eigen single-threaded, XLA's CPU
# runtime otherwise also works on a second thread, which costs CPU time (--no-pin to compare)
PINNED = None
if "--no-pin" not in sys.argv and hasattr(os, "sched_setaffinity"):
    PINNED = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {PINNED})

import jax  # noqa: E402

from jaxves import runtime  # noqa: E402

runtime.limit_xla_threads()  # single-threaded XLA CPU kernels (before any computation)
jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402
import scipy.special as sp  # noqa: E402

import jaxves  # noqa: E402
from jaxves import integrate, quadrature  # noqa: E402
from jaxves.geometry import with_resolution  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TOL = 1e-11  # max |numpy - jaxves| / max |jaxves| allowed per operator
M_SERIES = 0.05  # power series in m below this (the closed forms divide by m and m^2)
SERIES_TERMS = 16  # term k ~ m^k sqrt(k): 0.05^16 is far below round-off
M1_CARLSON = 0.05  # El from Carlson's R_D below this m1 (the difference K - E loses digits ~ 1/m1)
W_LO, W_HI = 0.2, 0.5  # log window: 1 for m1 <= W_LO, 0 for m1 >= W_HI


def _series_coefficients():
    """Power-series coefficients in m of the five ring integrals (see ``ring_integrals``).

    With phi = pi - 2 theta, int_0^{2pi} f(cos phi) rho^-p dphi = 4 Q^{-p/2} int_0^{pi/2} f(2s^2 - 1)
    (1 - m s^2)^{-p/2} dtheta (s = sin theta); expand (1 - m s^2)^{-p/2} = sum_k (p/2)_k/k! m^k s^{2k}
    and Wallis' integral int_0^{pi/2} s^{2j} dtheta = (pi/2) (1/2)_j / j!.
    """
    k = np.arange(SERIES_TERMS)
    t = lambda j: sp.poch(0.5, k + j) / sp.factorial(k + j)  # noqa: E731
    binom = {p: sp.poch(0.5 * p, k) / sp.factorial(k) * (0.5 * np.pi) for p in (1, 3)}
    return {"K": binom[1] * t(0),                               # int 1/rho: K
            "C1": binom[1] * (2 * t(1) - t(0)),                 # int cos phi / rho
            "E3": binom[3] * t(0),                              # int 1/rho^3
            "D1": binom[3] * 2 * (t(0) - t(1)),                 # int (1 - cos phi) / rho^3: 1 - cos = 2 - 2 s^2
            "U2": binom[3] * 4 * (t(0) - 2 * t(1) + t(2))}      # int (1 - cos phi)^2 / rho^3


SERIES = _series_coefficients()


def log_window(m1):
    """C-infinity window 1 for m1 <= 0.2, 0 for m1 >= 0.5: f(1 - t) / (f(1 - t) + f(t)), f(x) = exp(-1/x)."""
    t = (m1 - W_LO) / (W_HI - W_LO)
    bump = lambda x: np.where(x > 0, np.exp(-1.0 / np.where(x > 0, x, 1.0)), 0.0)  # noqa: E731
    f0, f1 = bump(1.0 - t), bump(t)
    return f0 / (f0 + f1)


def ring_integrals(r, z, r0, z0):
    """Azimuthal integrals int_0^{2pi} g(phi) rho^-p dphi over a source ring (r, z), target (r0, 0, z0).

    rho^2 = Q (1 - m sin^2 theta), phi = pi - 2 theta, Q = (r + r0)^2 + (z - z0)^2, m = 4 r r0 / Q,
    m1 = 1 - m = P / Q, P = (r - r0)^2 + (z - z0)^2 (Pozrikidis 1992, ch. 2). In units of 4 Q^{-p/2}:
      I10 = int 1/rho              = K
      I11 = int cos phi/rho        = ((2 - m) K - 2 E) / m
      I30 = int 1/rho^3            = E / m1
      D1  = int (1 - cos phi)/rho^3 = 2 (K - E) / m                  (= I30 - I31)
      U2  = int (1 - cos phi)^2/rho^3 = 4 ((1 + m1) E - 2 m1 K) / m^2 (= I30 - 2 I31 + I32)
    D1 and U2 are the combinations the kernels need, simplified by hand so that no 1/m1 terms cancel
    near the target. K = K(m) = ellipkm1(m1), E = ellipe(m). For m < M_SERIES: power series in m.
    Returns (values, logc): logc are the coefficients of (-ln m1), from K = Kr + Kl (-ln m1),
    E = Er + El (-ln m1), Kl = K(m1)/pi, El = (K(m1) - E(m1))/pi (DLMF 19.12.1-2), windowed.
    """
    dz = z - z0
    Q = (r + r0) ** 2 + dz**2
    m1 = ((r - r0) ** 2 + dz**2) / Q
    m = 4.0 * r * r0 / Q
    closed = m >= M_SERIES
    mc = np.where(closed, m, 0.5)
    k, e = sp.ellipkm1(np.where(closed, m1, 0.5)), sp.ellipe(mc)
    m1l = np.minimum(m1, W_HI)  # log coefficients only matter (window > 0) for m1 < W_HI
    kl = sp.ellipk(m1l) / np.pi
    el = kl - sp.ellipe(m1l) / np.pi
    near = m1 < M1_CARLSON  # K - E = m1 R_D(0, 1 - m1, 1) / 3 (DLMF 19.25.1): no cancellation as m1 -> 0
    el[near] = m1[near] * sp.elliprd(0.0, 1.0 - m1[near], 1.0) / (3.0 * np.pi)

    def forms(k, e, m1):
        return {"K": k, "C1": ((2.0 - mc) * k - 2.0 * e) / mc, "E3": e / m1, "D1": 2.0 * (k - e) / mc,
                "U2": 4.0 * ((1.0 + m1) * e - 2.0 * m1 * k) / mc**2}

    value, logc = forms(k, e, m1), forms(kl, el, m1)
    win = log_window(m1)
    far = ~closed
    mf = m[far]
    out_v, out_l = {}, {}
    for name in value:
        p = 1 if name in ("K", "C1") else 3
        v = value[name]
        v[far] = np.polynomial.polynomial.polyval(mf, SERIES[name])
        scale = 4.0 * Q ** (-0.5 * p)
        out_v[name], out_l[name] = scale * v, scale * win * np.where(closed, logc[name], 0.0)
    return out_v, out_l


def ring_kernels(r, z, n_r, n_z, r0, z0):
    """Laplace single, Laplace double and Stokes single ring kernels, each (value, logc).

    Laplace single layer int dphi / (4 pi rho) = I10 / (4 pi); double layer (source normal
    n = n_r e_r(phi) + n_z e_z) -int (xh . n) / (4 pi rho^3) dphi with xh . n = n_r (r - r0) + n_z (z - z0)
    + n_r r0 (1 - cos phi); Stokeslet G_ij = delta_ij / rho + xh_i xh_j / rho^3 between e_a(0) at the
    target and e_b(phi) at the source (Pozrikidis 1992, ch. 2), with xh . e_r(0) = r cos phi - r0,
    xh . e_r(phi) = r - r0 cos phi, e_r(0) . e_r(phi) = cos phi: M_rr = I11 + (r^2 + r0^2) I31
    - r r0 (I30 + I32), M_rz = dz (r I31 - r0 I30), M_zr = dz (r I30 - r0 I31), M_zz = I10 + dz^2 I30,
    written without the cancelling 1/m1 parts as
      M_rr = I11 + (r - r0)^2 I31 - r r0 U2,  M_rz = dz ((r - r0) I30 - r D1),
      M_zr = dz ((r - r0) I30 + r0 D1),       M_zz = I10 + dz^2 I30,   I31 = I30 - D1.
    The Stokes arrays have trailing dims (2, 2) [target component, source component].
    """
    d, dz = r - r0, z - z0
    dn = n_r * d + n_z * dz
    out = []
    for I in ring_integrals(r, z, r0, z0):
        i31 = I["E3"] - I["D1"]
        stokes = np.stack([np.stack([I["C1"] + d * d * i31 - r * r0 * I["U2"], dz * (d * I["E3"] - r * I["D1"])], -1),
                           np.stack([dz * (d * I["E3"] + r0 * I["D1"]), I["K"] + dz * dz * I["E3"]], -1)], -2)
        out.append((I["K"] / (4 * np.pi), -(dn * I["E3"] + n_r * r0 * I["D1"]) / (4 * np.pi), stokes))
    return tuple(zip(*out))


def numpy_sources(q, r_nodes, z_nodes):
    """Geometry at the quadrature points from the node values: (r, z, n_r, n_z, jacobian r s')."""
    r, z = q["to_odd"] @ r_nodes, q["to_even"] @ z_nodes
    dr, dz = q["d_odd"] @ r_nodes, q["d_even"] @ z_nodes
    speed = np.sqrt(dr**2 + dz**2)
    return r, z, -dz / speed, dr / speed, r * speed


def numpy_operators(q, r_nodes, z_nodes, src=None):
    """(S, D, Stokes single) on node values, as jaxves.quadrature.layer_operators assembles them:
    W[i, q] = (w_q value - 2 log_correction[i, q] logc) r s', then W @ to_even (even fields: z, scalars)
    or W @ to_odd (odd fields: r). src: the source geometry (default ``numpy_sources``)."""
    r, z, n_r, n_z, jac = numpy_sources(q, r_nodes, z_nodes) if src is None else src
    ls, ld, st = ring_kernels(r[None, :], z[None, :], n_r[None, :], n_z[None, :], r_nodes[:, None], z_nodes[:, None])
    w, corr = q["weight"][None, :], q["log_correction"]
    S = ((w * ls[0] - 2.0 * corr * ls[1]) * jac) @ q["to_even"]
    D = ((w * ld[0] - 2.0 * corr * ld[1]) * jac) @ q["to_even"]
    W = (w[..., None, None] * st[0] - 2.0 * corr[..., None, None] * st[1]) * jac[None, :, None, None]
    G = np.block([[W[:, :, 0, 0] @ q["to_odd"], W[:, :, 0, 1] @ q["to_even"]],
                  [W[:, :, 1, 0] @ q["to_odd"], W[:, :, 1, 1] @ q["to_even"]]])
    return S, D, G


def median_times(fns, repeats):
    """{name: {cpu, wall}}: median seconds of each fn() over ``repeats`` rounds; each round calls every fn,
    once untimed (warm caches) and once timed, so that all of them see the same load on a shared machine."""
    times = {name: ([], []) for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            fn()
            c0, w0 = time.process_time(), time.perf_counter()
            fn()
            times[name][0].append(time.process_time() - c0)
            times[name][1].append(time.perf_counter() - w0)
    return {name: dict(cpu=float(np.median(c)), wall=float(np.median(w))) for name, (c, w) in times.items()}


def compiled(fn, *args):
    """(jit(fn) compiled for args, compile CPU s, compile wall s)."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = jax.jit(fn).lower(*args).compile()
    return out, time.process_time() - c0, time.perf_counter() - w0


def measure(n, repeats):
    """Agreement and timings at resolution n."""
    rule = quadrature.rule(n)
    q = {name: np.asarray(getattr(rule, name)) for name in
         ("weight", "to_even", "to_odd", "d_even", "d_odd", "log_correction")}
    shape = with_resolution(jaxves.stress_free_shape(0.9, "prolate", n=32), n)
    r_nodes, z_nodes = np.asarray(shape.r), np.asarray(shape.z)
    ops, op_cpu, op_wall = compiled(lambda s: quadrature.layer_operators(rule, s), shape)
    ref = ops(shape)
    mine = numpy_operators(q, r_nodes, z_nodes)
    # the same kernels and assembly on jaxves's source geometry: separates the kernels' differences from
    # round-off in the interpolated sources (numpy's and XLA's matrix products sum in different orders)
    jsrc = quadrature.sources(rule, shape)
    on_jax = numpy_operators(q, r_nodes, z_nodes, [np.asarray(x) for x in (jsrc.r, jsrc.z, jsrc.n_r, jsrc.n_z,
                                                                          jsrc.jacobian)])
    agree = {}
    for name, a, a2, b in zip(("laplace_single", "laplace_double", "stokes_single"), mine, on_jax,
                              (ref.laplace_single, ref.laplace_double, ref.stokes_single)):
        b = np.asarray(b)
        diff = np.abs(a - b)
        i, j = np.unravel_index(np.argmax(diff), diff.shape)
        agree[name] = dict(max_abs=float(diff[i, j]), max_entry=float(np.max(np.abs(b))), argmax=[int(i), int(j)],
                           rel=float(diff[i, j] / np.max(np.abs(b))),
                           rel_jaxves_sources=float(np.max(np.abs(a2 - b)) / np.max(np.abs(b))))
        if not agree[name]["rel"] < TOL:
            raise SystemExit(f"n={n}: numpy {name} differs from jaxves by {agree[name]['rel']:.2e} of the largest entry")
    size = 3 * (n + 1)  # electric (implicit charging) and tension-constrained Stokes systems
    rng = np.random.default_rng(n)
    systems = [(np.eye(size) + rng.standard_normal((size, size)) / (3.0 * np.sqrt(size)), rng.standard_normal(size))
               for _ in range(2)]

    def np_solves():
        return [scipy.linalg.lu_solve(scipy.linalg.lu_factor(a, check_finite=False), b, check_finite=False)
                for a, b in systems]

    jsys = [tuple(jnp.asarray(x) for x in ab) for ab in systems]
    solves, _, _ = compiled(lambda s: [jnp.linalg.solve(a, b) for a, b in s], jsys)
    err = max(float(np.max(np.abs(np.asarray(x) - y))) for x, y in zip(solves(jsys), np_solves()))
    physics = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), jaxves.Physics(beta=2.0))
    numerics = jaxves.Numerics(n=n, dt=0.025)
    state = integrate.initial_state(shape, 0.8 * shape.z / jnp.max(shape.z))
    step, step_cpu, step_wall = compiled(
        lambda st: integrate.make_step(physics, numerics, rule)(st, jnp.asarray(0.025), jnp.asarray(1.0)), state)
    res = dict(pairs=int((n + 1) * rule.alpha.size), quadrature_points=int(rule.alpha.size), system_size=size,
               agreement=agree, solve_max_difference=err,
               kernels_compile_s=dict(cpu=op_cpu, wall=op_wall), step_compile_s=dict(cpu=step_cpu, wall=step_wall))
    res.update(median_times({"numpy kernels": lambda: numpy_operators(q, r_nodes, z_nodes),
                             "jax kernels": lambda: jax.block_until_ready(ops(shape)),
                             "numpy solves": np_solves,
                             "jax solves": lambda: jax.block_until_ready(solves(jsys)),
                             "jax full step": lambda: jax.block_until_ready(step(state))}, repeats))
    for key in ("numpy kernels", "jax kernels", "numpy solves", "jax solves", "jax full step"):
        print(f"n={n:3d} {key:<14} {1e3 * res[key]['cpu']:8.3f} ms CPU {1e3 * res[key]['wall']:8.3f} ms wall", flush=True)
    return res


def report(results, command, stamp):
    """The results table (markdown lines)."""
    ms = lambda r, key, kind="cpu": 1e3 * r[key][kind]  # noqa: E731
    lines = [f"# One step's operator work: numpy/scipy against jaxves's jitted JAX ({stamp})", "",
             f"Command: `{command}` on {platform.node()} ({os.cpu_count()} cores, "
             f"{platform.processor() or platform.machine()}), jax {jax.__version__}, numpy {np.__version__}, "
             f"scipy {scipy.__version__}, CPU backend, float64, OPENBLAS_NUM_THREADS=1, "
             f"XLA_FLAGS='{os.environ.get('XLA_FLAGS', '')}', "
             + (f"process pinned to core {PINNED} (os.sched_setaffinity; --no-pin: not)." if PINNED is not None
                else "process not pinned to one core (XLA's runtime may use a second thread)."), "",
             "**What the numpy side covers**: the ring kernels (Laplace S, D, Stokes single layer) at every "
             "(node, quadrature point) pair from the closed forms in scipy.special.ellipkm1/ellipk/ellipe "
             "(power series in m for m < 0.05), their assembly into the three dense matrices on node values "
             "(the quadrature rule and log correction of jaxves.quadrature.rule(n), full targets, no mirror), and "
             "the step's two dense solves of size 3(n+1) (scipy.linalg.lu_factor + lu_solve, check_finite=False, "
             "on random well-conditioned matrices I + N(0,1)/(3 sqrt(size)) of that size). That is the dominant "
             "operator work of a step, **not a whole step**: geometry, tractions, the bending Jacobian, the "
             "system's assembly, relabelling and diagnostics are not in it. The JAX side is the same work: "
             "jit(layer_operators) and jit of two jnp.linalg.solve; the last column is jaxves's whole jitted "
             "step (integrate.make_step, nu = 0.9 prolate, beta = 2, as in profile_step.py) for reference.", "",
             "Median of repeated rounds (each round calls every timed function twice, timing the second call, so "
             "that numpy and JAX see the same load on this shared machine), process CPU time (wall time in the second table); "
             "ratio = numpy / jax."]
    header = ("| n | pairs | numpy kernels (ms) | jax kernels (ms) | ratio | numpy solves (ms) | jax solves (ms) | ratio "
              "| numpy sum (ms) | jax sum (ms) | ratio | jaxves full step (ms) |")
    for kind in ("cpu", "wall"):
        lines += ["", f"{'Process CPU' if kind == 'cpu' else 'Wall'} time:", "", header, "|---" * 12 + "|"]
        for n, r in results.items():
            nk, jk, ns, js = (ms(r, k, kind) for k in ("numpy kernels", "jax kernels", "numpy solves", "jax solves"))
            lines.append(f"| {n} | {r['pairs']} | {nk:.3f} | {jk:.3f} | {nk / jk:.2f} | {ns:.3f} | {js:.3f} | "
                         f"{ns / js:.2f} | {nk + ns:.3f} | {jk + js:.3f} | {(nk + ns) / (jk + js):.2f} | "
                         f"{ms(r, 'jax full step', kind):.3f} |")
    lines += ["", "Compile (CPU s / wall s, once per n, not in the times above):", "",
              "| n | jit(layer_operators) | jaxves full step |", "|---|---|---|"]
    for n, r in results.items():
        c, s = r["kernels_compile_s"], r["step_compile_s"]
        lines.append(f"| {n} | {c['cpu']:.2f} / {c['wall']:.2f} | {s['cpu']:.2f} / {s['wall']:.2f} |")
    names = ("laplace_single", "laplace_double", "stokes_single")
    lines += ["", f"Agreement with jaxves.quadrature.layer_operators (float64, jitted): max |numpy - jaxves| / "
              f"max |jaxves| per matrix (required < {TOL:g}), with the (row, column) of the largest difference; "
              "'on jaxves sources': the numpy kernels and assembly fed jaxves.quadrature.sources' geometry instead "
              "of their own numpy interpolation of the nodes. The difference between the two columns is round-off "
              "in the interpolated source geometry (numpy's and XLA's matrix products sum in different orders, "
              "one ulp apart), amplified where a quadrature point lies close to a target. At a pole target "
              "(row 0 or n), for example, the nearest source ring lies only ~1e-8-1e-7 from the pole in z (the "
              "pole panels are graded), so one ulp of its interpolated z (~2e-16 |z|) changes z - z0, and the "
              "double layer's n . (x - x0), by ~1e-9 relatively; with the same sources the matrices agree to "
              "round-off. Solves: max |x_numpy - x_jax|.", "",
              "| n | Laplace S | Laplace D | Stokes single | on jaxves sources (S, D, Stokes) "
              "| largest entries (S, D, Stokes) | solves |", "|---|---|---|---|---|---|---|"]
    for n, r in results.items():
        a = r["agreement"]
        lines.append(f"| {n} | " + " | ".join(f"{a[k]['rel']:.1e} at {tuple(a[k]['argmax'])}" for k in names) + " | "
                     + ", ".join(f"{a[k]['rel_jaxves_sources']:.1e}" for k in names) + " | "
                     + ", ".join(f"{a[k]['max_entry']:.3g}" for k in names) + f" | {r['solve_max_difference']:.1e} |")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[16, 32, 64])
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--out", default=os.path.join(HERE, "results", "numpy_step"))
    parser.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    args = parser.parse_args(argv)
    results = {n: measure(n, args.repeats) for n in args.n}
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    command = ("python benchmarks/numpy_step.py " + " ".join(sys.argv[1:] if argv is None else argv)).strip()
    lines = report(results, command, stamp)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(args.out + ".json", "w") as f:
        json.dump(dict(date=stamp, command=command, machine=platform.node(), cores=os.cpu_count(), pinned_core=PINNED,
                       jax=jax.__version__, numpy=np.__version__, scipy=scipy.__version__,
                       results={str(n): r for n, r in results.items()}), f, indent=1)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
