"""Quick compilation (jaxves.compilation): the same runs as the optimised programs, to round-off."""
import numpy as np
import pytest

import jaxves
from jaxves import compilation, pulses


@pytest.fixture(scope="module")
def start16():
    return jaxves.initial_shape(0.9, 16)


def test_quick_programs_reproduce_the_optimised_run(start16):
    """Numerics(compile="quick") and "unoptimised" compile the stepping program with compilation.QUICK
    and UNOPTIMISED (XLA's loop emitters, LLVM -O1 and -O0): through a reversal and switch-off, solve gives
    the optimised run's aspect ratios and shapes to round-off (different instruction orders; ~1e-14
    measured, amplified over 80 steps). simulate's chunks run the same programs (solver.advance)."""
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    pulse = pulses.bipolar(3.0, 3.0)
    saveat = jaxves.SaveAt(ts=np.linspace(0.0, 8.0, 9))
    runs = {how: jaxves.solve(start16, phys, pulse, 8.0, jaxves.Numerics(n=16, dt=0.1, compile=how), saveat)
            for how in compilation.COMPILES}
    assert abs(float(runs["optimised"].ys["aspect_ratio"][4]) - 1.0) > 0.05  # deformed: the comparison means something
    for how in ("quick", "unoptimised"):
        np.testing.assert_allclose(runs[how].ys["aspect_ratio"], runs["optimised"].ys["aspect_ratio"], rtol=0,
                                   atol=1e-11)
        np.testing.assert_allclose(runs[how].state.r, runs["optimised"].state.r, rtol=0, atol=1e-11)


def test_compile_options_only_on_the_cpu_and_compile_checked():
    wide = compilation.WIDE if compilation.cpu_vector_bits() >= 512 else None
    assert compilation.options("optimised") in (wide, None)  # None on an accelerator (XLA's defaults)
    assert compilation.options("quick") in (compilation.QUICK, None)
    assert compilation.options("unoptimised") in (compilation.UNOPTIMISED, None)
    with pytest.raises(ValueError, match="compile = 'fast' is not one of 'auto', 'optimised', 'quick', 'unoptimised'"):
        jaxves.Numerics(compile="fast")
    with pytest.raises(ValueError, match="compile = 'auto' is not one of"):
        compilation.options("auto")


def test_auto_compile_takes_the_compile_of_the_shortest_predicted_time():
    """compile='auto' resolves by the steps a program runs: the compile whose predicted XLA compile plus
    steps is shortest (power laws in n fitted to compilation.COSTS): the unoptimised one for the
    shortest runs, the quick one between the measured break-evens, the optimised one for long runs and
    where the steps are not known (error-controlled runs); an explicit choice stays. COSTS is the table
    benchmarks/optimise_choice.py measured (its results file, as rounded there), and the fits follow
    every measured time to within 1.5x (the VM's speed varies by up to 1.5x within an hour, docs/speed.md)."""
    import json
    import pathlib

    results = pathlib.Path(__file__).parents[1] / "benchmarks" / "results" / "optimise_choice.json"
    measured = json.loads(results.read_text())["results"]
    costs = {"mirror": {}, "none": {}}
    for key, r in measured.items():
        n, path = key.split("-")
        for how in compilation.COMPILES:
            costs[path].setdefault(how, {})[int(n)] = (round(r["compile_s"][how], 2), round(r["step_ms"][how], 3))
    assert compilation.COSTS == costs
    for path, by_compile in costs.items():
        for how, table in by_compile.items():
            for n, (compile_s, step_ms) in table.items():
                for steps, seconds in ((0, compile_s), (10 ** 5, 1e2 * step_ms)):  # the compile; the steps
                    predicted = compilation.predicted_seconds(how, n, path, steps)
                    if steps:
                        predicted -= compilation.predicted_seconds(how, n, path, 0)
                    assert 1 / 1.5 < predicted / seconds < 1.5, (path, how, n, steps)
    assert compilation.predicted_seconds("quick", 32, "auto", 500) == compilation.predicted_seconds("quick", 32, "none",
                                                                                                    500)
    even = measured["24-mirror"]["break_even_steps"]
    auto = jaxves.Numerics(n=24, symmetry="mirror")
    assert auto.compile == "auto"
    assert compilation.chosen(auto, 10).compile == "unoptimised"
    assert compilation.chosen(auto, round((even["quick"] * even["optimised"]) ** 0.5)).compile == "quick"
    assert compilation.chosen(auto, 10 ** 7).compile == "optimised"
    assert compilation.chosen(auto, None).compile == "optimised"
    for how in compilation.COMPILES:
        assert compilation.chosen(jaxves.Numerics(n=24, compile=how), 10).compile == how
        assert compilation.chosen(jaxves.Numerics(n=24, compile=how), 10 ** 7).compile == how


def test_entry_points_resolve_auto_by_their_planned_steps(start16):
    """simulate records the compile it took: 'unoptimised' for a short run at the default 'auto', the one
    asked for otherwise, 'optimised' for error-controlled steps; a sweep resolves it by all members'
    steps."""
    from jaxves import sweep

    phys, pulse = jaxves.Physics(nu=0.9, beta=2.0, sigma_r=0.1), pulses.unipolar(1.0)
    for numerics, expected in ((jaxves.Numerics(n=16, dt=0.1), "unoptimised"),
                               (jaxves.Numerics(n=16, dt=0.1, compile="quick"), "quick"),
                               (jaxves.Numerics(n=16, dt=0.5, rtol=1e-5, atol=1e-5), "optimised")):
        assert jaxves.simulate(start16, phys, pulse, 1.0, numerics).metadata["compile"] == expected
    grid = dict(beta=np.array([1.0, 2.0]))
    for t_end, expected in ((1.0, "unoptimised"), (1e3, "optimised")):  # 2 x 20 steps; 2 x ~20000 steps (not run)
        plan = sweep._plan_members(phys, lambda: pulse, grid, True, t_end, jaxves.Numerics(n=16, dt=0.05),
                                   start16, "prolate", None)
        assert plan.numerics.compile == expected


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


def test_vector_bits_from_the_cpu_flags_and_the_environment(tmp_path, monkeypatch):
    """512 bits exactly where the CPU lists avx512f; $JAXVES_VECTOR_BITS overrides it, and a bad value
    names the variable and its valid values."""
    bits = compilation.cpu_vector_bits.__wrapped__
    monkeypatch.delenv(compilation.VECTOR_BITS_ENV, raising=False)
    for flags, expected in (("fpu sse2 avx2 fma", 256), ("fpu avx2 avx512f avx512dq", 512)):
        info = tmp_path / "cpuinfo"
        info.write_text(f"processor\t: 0\nflags\t\t: {flags}\n")
        assert bits(str(info)) == expected
    assert bits(str(tmp_path / "missing")) == 256
    monkeypatch.setenv(compilation.VECTOR_BITS_ENV, "256")
    assert bits(str(info)) == 256
    monkeypatch.setenv(compilation.VECTOR_BITS_ENV, "128")
    with pytest.raises(ValueError, match="JAXVES_VECTOR_BITS = '128' must be 256 or 512"):
        bits(str(info))


def test_wide_vectors_reproduce_the_default_width(start16):
    """compilation.WIDE (512-bit vectors: the optimised programs' options on an AVX-512 CPU) gives the
    steps of XLA's default width to round-off: 40 steps with the field on from the stress-free shape at
    n = 16, the same program compiled both ways (vectorised sums add in another order; ~3e-14 measured
    after 400 steps, benchmarks/results/vector_width.md)."""
    import jax
    import jax.numpy as jnp

    from jaxves import integrate

    physics = jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.float64), jaxves.Physics(nu=0.9, beta=2.0, sigma_r=0.1))
    stepper = integrate.make_step(physics, jaxves.Numerics(n=16, dt=0.05))

    def run(state):
        return jax.lax.scan(lambda s, _: (stepper(s, jnp.asarray(0.05), jnp.asarray(1.0))[0], None), state, None,
                            length=40)[0]

    state = integrate.initial_state(start16)
    default, wide = (jax.jit(run, compiler_options=options)(state) for options in (None, compilation.WIDE))
    assert int(default.status) == int(wide.status) == 0
    assert float(jnp.max(jnp.abs(default.r - state.r))) > 1e-3  # the shape has moved
    for name in ("r", "z", "phi", "zeta"):
        np.testing.assert_allclose(getattr(wide, name), getattr(default, name), rtol=0, atol=1e-12)


@pytest.mark.parametrize("numerics", [jaxves.Numerics(n=16, dt=0.05),
                                      jaxves.Numerics(n=16, dt=0.5, rtol=1e-5, atol=1e-5)],
                         ids=["fixed", "adaptive"])
def test_simulate_compiles_its_chunk_program_once(start16, numerics, caplog):
    """simulate compiles its chunk program (solver.advance, or driver._adaptive_chunk with error-controlled
    steps) once for all its chunks: ahead, on another thread, while the start is computed (the call then
    finds it compiled), and the next chunks' inputs match the first's in shapes and types (the adaptive
    controller's start is strongly typed, as the controller a chunk returns). Chunk sizes no other test
    uses, so the program is new to this process."""
    import logging

    import jax

    program = "_adaptive_chunk" if numerics.adaptive else "advance"
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level(logging.WARNING, logger="jax"):
            result = jaxves.simulate(start16, jaxves.Physics(nu=0.9, beta=2.0, sigma_r=0.1), pulses.unipolar(1.0), 2.0,
                                     numerics, save_every=0.1, steps_per_chunk=7, frames_per_chunk=3)
    finally:
        jax.config.update("jax_log_compiles", False)
    assert result.ok and result.frame_t.size == 21  # 7 chunks at least
    requests = [r for r in caplog.records if r.getMessage().startswith(f"Compiling jit({program})")]
    assert len(requests) == 1


def test_a_fresh_run_compiles_only_the_start_and_the_stepping_program():
    """In a fresh process, the user's path (a preset's pulse, ``initial_shape`` at the run's n, simulate)
    compiles two programs: the start (driver._start) and the chunk (solver.advance). No small program
    is compiled for a staged array, a resampling or a pulse's arithmetic (each costs 10-400 ms of a
    fresh process, benchmarks/results/speed.md, section 1). A fresh interpreter, since this process
    has compiled them all already."""
    import subprocess
    import sys

    code = """if True:
        import logging
        import jax
        jax.config.update("jax_enable_x64", True)
        jax.config.update("jax_log_compiles", True)
        names = []
        class Collect(logging.Handler):
            def emit(self, record):
                text = record.getMessage()
                if text.startswith("Finished XLA compilation of jit("):
                    names.append(text.split("jit(", 1)[1].split(")", 1)[0])
        logging.getLogger("jax").addHandler(Collect())
        import jaxves
        from jaxves import presets
        preset = presets.get("up-tm")
        shape = jaxves.initial_shape(0.9, 16)
        result = jaxves.simulate(shape, preset.make_physics(), preset.pulse, 0.5,
                                 jaxves.Numerics(n=16, dt=0.05))  # 10 steps: 'auto' takes the unoptimised compile
        print(result.status, sorted(names))
    """
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[-2] == "0 ['_start', 'advance']", out.stdout
