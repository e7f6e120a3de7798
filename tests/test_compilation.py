"""Quick compilation (jaxves.compilation): the same runs as the optimised programs, to round-off."""
import numpy as np
import pytest

import jaxves
from jaxves import compilation, pulses


@pytest.fixture(scope="module")
def start16():
    return jaxves.initial_shape(0.9, 16)


def test_quick_programs_reproduce_the_optimised_run(start16):
    """Numerics(optimise=False) compiles the stepping program with compilation.QUICK (XLA's loop emitters,
    LLVM -O1): through a reversal and switch-off, solve gives the optimised run's aspect
    ratios and shapes to round-off (different instruction orders; ~1e-14 measured, amplified over 80 steps).
    simulate's chunks run the same programs (solver.advance)."""
    phys = jaxves.Physics(nu=0.9, chi=0.01, beta=2.0, sigma_r=0.1)
    pulse = pulses.bipolar(3.0, 3.0)
    saveat = jaxves.SaveAt(ts=np.linspace(0.0, 8.0, 9))
    runs = {opt: jaxves.solve(start16, phys, pulse, 8.0, jaxves.Numerics(n=16, dt=0.1, optimise=opt), saveat)
            for opt in (True, False)}
    np.testing.assert_allclose(runs[False].ys["aspect_ratio"], runs[True].ys["aspect_ratio"], rtol=0, atol=1e-11)
    np.testing.assert_allclose(runs[False].state.r, runs[True].state.r, rtol=0, atol=1e-11)


def test_quick_options_only_on_the_cpu_and_optimise_checked():
    wide = compilation.WIDE if compilation.cpu_vector_bits() >= 512 else None
    assert compilation.options(False) in (wide, None)  # None on an accelerator (XLA's defaults)
    assert compilation.options(True) in (compilation.QUICK, None)
    with pytest.raises(ValueError, match="optimise = 1 must be true or false"):
        jaxves.Numerics(optimise=1)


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
                                 jaxves.Numerics(n=16, dt=0.05, optimise=False))
        print(result.status, sorted(names))
    """
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[-2] == "0 ['_start', 'advance']", out.stdout
