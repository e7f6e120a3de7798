"""Where one time step spends its time, and what its compile costs.

Each stage of the step (``jaxves.integrate.Stepper``, the step that ``jaxves.solve`` runs) is compiled on its own, on the same
inputs as inside a step (the stress-free nu = 0.9 shape, charged membrane,
field on), and timed as the median CPU time of repeated calls; the whole
step is timed the same way. Compile time is the CPU time of
``jit(...).lower(...).compile()``. The stages:

  geometry        tangents, normals, curvatures of the frozen shape
  kernels         ring kernels at every (node, quadrature point) pair and the
                  three layer matrices (Laplace S, D; Stokes single layer)
  electric        the electric system and the coupled implicit charging solve (3(n+1))
  traction        fields and Maxwell tractions from the solution
  jacobian        d/dx of bending + tension force (forward-mode AD)
  stokes solve    tension-constrained Stokes system (3(n+1)) and its solve
  relabel         equal-arclength angles (Newton) and spectral resampling
  diagnostics     aspect ratio, pole-to-pole ratio, area, volume, energy

and, for the mirror-symmetric fast path (Numerics.symmetry = 'mirror'), the
kernels stage and the full step again (upper-half kernel rows, mirrored).

    python benchmarks/profile_step.py            # n = 16, 32, 64 -> benchmarks/results/profile_step.md/.json
"""
from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxves  # noqa: E402
from jaxves import compilation, electric, integrate, membrane, quadrature, runtime, stokes  # noqa: E402
from jaxves.geometry import (aspect_ratio, area, bending_energy, equal_arclength_angles, evaluate_shape,  # noqa: E402
                             geometry, pole_to_pole_ratio, volume, with_resolution)

HERE = os.path.dirname(os.path.abspath(__file__))
STAGES = ("geometry", "kernels", "electric", "traction", "jacobian", "stokes solve", "relabel", "diagnostics")


def timed(fn, *args, repeats):
    """(compile CPU seconds, median run CPU seconds) of jit(fn)(*args), compiled with the options of
    jaxves's optimised programs (``compilation.options("optimised")``: 512-bit vectors on AVX-512 CPUs)."""
    c0 = time.process_time()
    compiled = jax.jit(fn, compiler_options=compilation.options("optimised")).lower(*args).compile()
    compile_s = time.process_time() - c0
    jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        t0 = time.process_time()
        jax.block_until_ready(compiled(*args))
        runs.append(time.process_time() - t0)
    return compile_s, float(np.median(runs))


def stages(n: int):
    """{stage: (function, args)} on the inputs of a step at resolution n."""
    physics = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), jaxves.Physics(beta=2.0))
    numerics = jaxves.Numerics(n=n, dt=0.025)
    rule = quadrature.rule(n)
    shape = with_resolution(jaxves.stress_free_shape(0.9, "prolate", n=max(n, 32)), n)
    phi = 0.8 * shape.z / jnp.max(shape.z)
    geo = geometry(shape)
    layers = quadrature.layer_operators(rule, shape)
    op = electric.operator(shape, physics, rule, geo, layers)
    phi_new, phi_in, flux = op.implicit_charge(phi, 1.0, 1.5, 0.025, 0.0)
    x = jnp.concatenate([shape.r, shape.z])
    zeta = jnp.full_like(shape.r, 0.5)
    mob = stokes.mobility(shape, physics, rule, True, layers.stokes_single)
    jac = jax.jacfwd(membrane.membrane_force_flat)(x, physics.chi, zeta)
    force = x * 0.1

    def charge(shape, layers, phi):
        g = geometry(shape)
        o = electric.operator(shape, physics, rule, g, layers)
        return o.implicit_charge(phi, 1.0, 1.5, 0.025, 0.0)

    def traction(shape, phi_new, phi_in, flux):
        g = geometry(shape)
        est = electric.fields(shape, phi_new, 1.0, physics, op, g, solution=(phi_in, flux))
        return electric.traction(est.tau_n, est.tau_t, g)

    def stokes_solve(shape, mob, jac, force):
        g = geometry(shape)
        n1 = shape.r.shape[0]
        system = jnp.block([[jnp.eye(2 * n1) - 0.025 / 1.5 * mob @ jac, -mob @ membrane.tension_matrix(g)],
                            [membrane.divergence_matrix(g), jnp.zeros((n1, n1))]])
        return jnp.linalg.solve(system, jnp.concatenate([mob @ force, jnp.zeros(n1)]))

    def relabel(shape, phi):
        angles = equal_arclength_angles(shape)
        return evaluate_shape(shape, angles), jaxves.spectral.evaluate(phi, angles, odd=False)

    def diagnostics(shape):
        return aspect_ratio(shape), pole_to_pole_ratio(shape), area(shape), volume(shape), bending_energy(shape)

    state = integrate.initial_state(shape, phi)

    def full_step(state, numerics=numerics):
        return integrate.make_step(physics, numerics, rule)(state, jnp.asarray(0.025), jnp.asarray(1.0))

    mirror = jaxves.Numerics(n=n, dt=0.025, symmetry="mirror")

    return {
        "geometry": (geometry, (shape,)),
        "kernels": (lambda s: quadrature.layer_operators(rule, s), (shape,)),
        "electric": (charge, (shape, layers, phi)),
        "traction": (traction, (shape, phi_new, phi_in, flux)),
        "jacobian": (jax.jacfwd(membrane.membrane_force_flat), (x, physics.chi, zeta)),
        "stokes solve": (stokes_solve, (shape, mob, jac, force)),
        "relabel": (relabel, (shape, phi)),
        "diagnostics": (diagnostics, (shape,)),
        "full step": (full_step, (state,)),
        "kernels, mirror": (lambda s: quadrature.layer_operators(rule, s, mirror=True), (shape,)),
        "full step, mirror": (lambda st: full_step(st, mirror), (state,)),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[16, 32, 64])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", default=os.path.join(HERE, "results", "profile_step"))
    args = parser.parse_args(argv)
    blas = runtime.configure(cache=False)["blas"]  # compile times measured, not cache loads
    results = {}
    for n in args.n:
        results[n] = {}
        for name, (fn, fargs) in stages(n).items():
            results[n][name] = timed(fn, *fargs, repeats=args.repeats)
            print(f"n={n:4d} {name:<13} compile {results[n][name][0]:7.3f} s  run {1e3 * results[n][name][1]:8.3f} ms",
                  flush=True)
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    command = "python benchmarks/profile_step.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [f"# Profile of one time step ({stamp})", "",
             f"Command: `{command.strip()}` on {platform.node()} ({os.cpu_count()} cores, {platform.processor() or platform.machine()}), "
             f"jax {jax.__version__}, CPU backend, {blas}. Times are CPU seconds (process time: robust to other load on the "
             "machine); run = median of repeated calls of the separately compiled stage; compile = "
             f"lower + compile of that stage alone, with jaxves's optimised options ({compilation.options('optimised')}).", ""]
    names = list(next(iter(results.values())))
    header = "| stage | " + " | ".join(f"n={n} run (ms) | n={n} compile (s)" for n in results) + " |"
    lines += [header, "|---" * (1 + 2 * len(results)) + "|"]
    for name in names:
        cells = " | ".join(f"{1e3 * results[n][name][1]:.3f} | {results[n][name][0]:.2f}" for n in results)
        lines.append(f"| {name} | {cells} |")
    sums = " | ".join(f"{1e3 * sum(v[1] for k, v in results[n].items() if k in STAGES):.3f} | "
                      f"{sum(v[0] for k, v in results[n].items() if k in STAGES):.2f}" for n in results)
    lines.append(f"| sum of stages (general path) | {sums} |")
    lines += ["", "The full step runs one relabelling branch (lax.cond) and skips nothing; its compile covers "
              "both branches of the two conds."]
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    with open(args.out + ".json", "w") as f:
        json.dump(dict(date=stamp, command=command, machine=platform.node(),
                       results={str(n): {k: dict(compile_s=v[0], run_s=v[1]) for k, v in r.items()}
                                for n, r in results.items()}), f, indent=1)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
