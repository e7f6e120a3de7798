"""The jaxves command line: every command runs, files appear, bad input gives one line and exit 2,
and Ctrl-C leaves a loadable data file.

All runs use n = 16, dt = 0.05, t_end = 1, frames every 0.1 and the physics of the up-2tm preset, as
tests/test_io.py and tests/test_plot.py do, so the time stepper is compiled once per pytest process.
"""
import dataclasses
import math
import os
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import pytest

import jaxves
from jaxves import cli, geometry, io, presets, progress, runtime, shapes

ROOT = Path(__file__).resolve().parents[1]

FAST = ["--n", "16", "--dt", "0.05", "--t-end", "1", "--save-every", "0.1"]
FIGURES = ("_shapes.png", "_aspect_ratio.png", "_tmp.png", "_stresses.png", "_field.png")

TINY_TOML = """
[physics]
nu = 0.9
chi = 0.01
beta = 2.0
sigma_r = 0.1
lam = 1.0
eps_r = 1.0

[pulse]
kind = "bipolar"
d1 = 0.4
d2 = 0.4

[numerics]
n = 16
dt = 0.05
scheme = "sbdf2"

[run]
t_end = 1.0
save_every = 0.1
shape_times = [0, 0.4, 0.8, 1.0]
name = "tiny"
"""


def write(path, text):
    path.write_text(textwrap.dedent(text))
    return str(path)


@pytest.fixture(scope="module")
def toml_run(tmp_path_factory):
    """`jaxves run tiny.toml --out DIR` (with the animation)."""
    folder = tmp_path_factory.mktemp("toml_run")
    config = write(folder / "tiny.toml", TINY_TOML)
    out = folder / "out"
    rc = cli.main(["run", config, "--out", str(out)])
    return rc, out


@pytest.fixture(scope="module")
def preset_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("preset_run")
    rc = cli.main(["run", "up-2tm", "--out", str(out), *FAST, "--no-animation"])
    return rc, out


def test_run_config_writes_data_figures_and_animation(toml_run):
    rc, out = toml_run
    assert rc == 0
    for suffix in (".nc", *FIGURES, "_shapes.gif"):
        path = out / f"tiny{suffix}"
        assert path.is_file() and path.stat().st_size > 1000, path
    result, info = io.load(out / "tiny.nc")
    assert info["complete"] and info["pulse_description"] == "BP(0.4,0.4)"
    assert info["numerics"]["n"] == 16 and info["numerics"]["dt"] == 0.05
    assert np.asarray(result.t)[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(result.frame_t, np.arange(11) * 0.1, rtol=0, atol=1e-12)  # frames at k * 0.1
    assert list(np.atleast_1d(info["attrs"]["shape_times"])) == [0.0, 0.4, 0.8, 1.0]
    assert not [p for p in out.iterdir() if ".tmp" in p.name]  # no temporary files left


def test_run_preset_with_overrides_prints_summary(preset_run, capsys, tmp_path):
    rc, out = preset_run
    assert rc == 0
    assert (out / "up-2tm.nc").is_file()
    for suffix in FIGURES:
        assert (out / f"up-2tm{suffix}").is_file()
    assert not (out / "up-2tm_shapes.gif").exists()  # --no-animation
    result, info = io.load(out / "up-2tm.nc")
    assert info["preset"] == "up-2tm" and info["t_end"] == 1.0 and info["numerics"]["n"] == 16
    assert info["physics"]["beta"] == 2.0
    # a second run in-process: check what it prints (the progress bar goes to stderr)
    rc = cli.main(["run", "up-2tm", "--out", str(tmp_path), *FAST, "--no-animation", "--name", "again"])
    captured = capsys.readouterr()
    assert rc == 0
    assert "ETA" in captured.err and "t = " in captured.err
    summary = captured.out
    assert "Transition sequence P" in summary and "final shape prolate" in summary
    assert "aspect ratio" in summary and "Area drift" in summary and "wall time" in summary
    assert "The seed reports: POPO" in summary
    assert (tmp_path / "again.nc").is_file()


def test_run_with_error_controlled_steps_from_a_config(tmp_path):
    """[numerics] rtol > 0 runs `jaxves run` with error-controlled steps (no checkpoint; the data
    file records the tolerance, the steps land on both switches)."""
    config = write(tmp_path / "adaptive.toml", TINY_TOML.replace('scheme = "sbdf2"', 'scheme = "sbdf2"\nrtol = 1e-4\natol = 1e-4'))
    rc = cli.main(["run", config, "--out", str(tmp_path / "out"), "--no-animation"])
    assert rc == 0
    result, info = io.load(tmp_path / "out" / "tiny.nc")  # the name of TINY_TOML
    assert info["complete"] and info["numerics"]["rtol"] == 1e-4
    t = np.asarray(result.t)
    assert t[-1] == pytest.approx(1.0) and np.min(np.abs(t - 0.4)) < 1e-12 and np.min(np.abs(t - 0.8)) < 1e-12
    assert not list((tmp_path / "out").glob("*.checkpoint.npz"))


def test_plot_redraws_from_the_file(toml_run, tmp_path):
    _, out = toml_run
    before = {s: (out / f"tiny{s}").stat().st_size for s in FIGURES}
    rc = cli.main(["plot", str(out / "tiny.nc"), "--out", str(tmp_path)])
    assert rc == 0
    for suffix in (*FIGURES, "_shapes.gif"):
        assert (tmp_path / f"tiny{suffix}").is_file(), suffix
    # the same data give the same figures (to within font-rendering noise)
    for s, size in before.items():
        assert abs((tmp_path / f"tiny{s}").stat().st_size - size) < 0.05 * size, s


def test_compare(toml_run, preset_run, tmp_path, capsys):
    figure = tmp_path / "sub" / "compare.png"
    rc = cli.main(["compare", str(toml_run[1] / "tiny.nc"), str(preset_run[1] / "up-2tm.nc"), "--out", str(figure)])
    assert rc == 0 and figure.is_file() and figure.stat().st_size > 1000
    assert "2 runs" in capsys.readouterr().out
    rc = cli.main(["compare", str(toml_run[1] / "tiny.nc"), "--out", str(figure), "--labels", "a", "b"])
    assert rc == 2


def test_interrupt_leaves_a_loadable_file(tmp_path, monkeypatch, capsys):
    calls = {"n": 0}
    original = progress.ProgressBar.update

    def interrupt_on_second_chunk(self, t_done, t_end=None):
        calls["n"] += 1
        if calls["n"] == 2:  # the first chunk has been saved by on_chunk by now
            raise KeyboardInterrupt
        return original(self, t_done, t_end)

    monkeypatch.setattr(progress.ProgressBar, "update", interrupt_on_second_chunk)
    rc = cli.main(["run", "up-2tm", "--out", str(tmp_path), *FAST, "--name", "cut"])
    err = capsys.readouterr().err
    assert rc == 130
    result, info = io.load(tmp_path / "cut.nc")
    # the first chunk holds the first frame (t = 0.1) and ends with the step that passes it
    t_cut = float(np.asarray(result.t)[-1])
    assert f"interrupted at t = {t_cut:.4g} of 1" in err and "jaxves plot" in err
    assert not info["complete"] and info["t_reached"] == pytest.approx(t_cut) and 0.1 <= t_cut < 0.1 + 0.05
    np.testing.assert_allclose(result.frame_t, [0.0, 0.1], rtol=0, atol=1e-12)
    # no figures, no temporary files; the checkpoint that `jaxves run --resume` continues from
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut" + cli.CHECKPOINT_SUFFIX, "cut.nc"]
    assert cli.main(["plot", str(tmp_path / "cut.nc"), "--no-animation"]) == 0  # a partial file still plots


def test_unstable_run_is_saved_and_exits_1(tmp_path, monkeypatch, capsys):
    import dataclasses

    from jaxves import driver, integrate

    real = driver.simulate

    def failing(*args, **kwargs):  # as if the run had gone unstable (without compiling a new program)
        result = real(*args, **kwargs)
        return dataclasses.replace(result, status=integrate.STATUS_AREA, fail_time=1.0,
                                   message="stopped at t = 1: " + integrate.STATUS_MESSAGES[integrate.STATUS_AREA])

    monkeypatch.setattr(driver, "simulate", failing)
    rc = cli.main(["run", "up-2tm", "--out", str(tmp_path), *FAST, "--no-animation"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "The run went unstable: stopped at t = 1: area drift" in out
    result, info = io.load(tmp_path / "up-2tm.nc")
    assert info["status"] == integrate.STATUS_AREA and not info["complete"] and "area drift" in info["message"]
    assert (tmp_path / "up-2tm_shapes.png").is_file()  # the figures show what was computed


def test_presets_in_process(capsys):
    from jaxves import presets

    assert cli.main(["presets"]) == 0
    out = capsys.readouterr().out
    for name in presets.names():
        assert name in out
    assert "beta" in out and "sigma_r" in out and "UP(21)" in out


def test_python_m_jaxves_presets():
    proc = subprocess.run([sys.executable, "-m", "jaxves", "presets"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "up-2tm" in proc.stdout and "two-step-early" in proc.stdout


#: a [dimensional] section in SI numbers (t_c = 10 ms) and t_end
DIM = ("[run]\nt_end = 1\n[dimensional]\nnu = 0.9\na = 1e-5\nmu_e = 1e-3\nsigma_e = 1e-5\nsigma_i = 1e-6\neps_e = 80\n"
       "eps_i = 80\nC_m = 0.01\nkappa_b = 1e-18\nE0 = 1e4\n")

BAD_CONFIGS = [
    ("[physics]\nchii = 0.01\n", "config error: [physics] unknown key 'chii'"),
    ("[run]\nt_end = 1\n[numerics]\noptimise = 1\n", "config error: [numerics] optimise = 1 (a key of earlier "
     "versions, now compile) must be true or false"),
    ("[physics]\nchi = 'stiff'\n", "config error: [physics] chi = 'stiff' must be a number"),
    ("[physics]\nchi = true\n", "config error: [physics] chi = true must be a number"),
    ("[physics]\nchi = -1\n", "config error: [physics] chi = -1 is outside the valid range (0, inf)"),
    ("[physics]\nnu = 1.2\n", "config error: [physics] nu = 1.2 is outside the valid range (0, 1)"),
    ("[run]\npreset = 'up-2tm'\n[numerics]\nn = 15\n", "config error: [numerics] n = 15 must be a multiple of 4"),
    ("[run]\npreset = 'up-2tm'\n[numerics]\nscheme = 'rk4'\n", "config error: [numerics] scheme = 'rk4' is not one of"),
    ("[run]\npreset = 'up-2tm'\n[numerics]\nsymmetry = 'half'\n", "config error: [numerics] symmetry = 'half' is not one of"),
    ("[run]\npreset = 'up-2tm'\n[numerics]\nswitch_window = -1\n",
     "config error: [numerics] switch_window = -1 is outside the valid range [0, 1000]"),
    ("[run]\npreset = 'up-2tm'\n[numerics]\ndt = 0.1\nswitch_window = 0.05\n",
     "config error: [numerics] switch_window = 0.05 must be 0 (equal steps) or >= dt = 0.1"),
    ("[run]\npreset = 'up-2tm'\nstart = 'cube'\n", "config error: [run] start = 'cube' is not one of"),
    ("[run]\npreset = 'up-3tm'\n", "config error: [run] preset: unknown preset 'up-3tm'"),
    ("[run]\nt_end = 1\nfoo = 2\n", "config error: [run] unknown key 'foo'"),
    ("[run]\nt_end = 0\n", "config error: [run] t_end = 0 is outside the valid range (0, inf)"),
    ("[physics]\nbeta = 2\n", "config error: [run] t_end is required"),
    ("[run]\nt_end = 1\n[pulse]\nkind = 'unipolar'\nd1 = 3\n", "config error: [pulse] unknown key 'd1' for kind = 'unipolar'"),
    ("[run]\nt_end = 1\n[pulse]\nkind = 'unipolar'\n", "config error: [pulse] width is required for kind = 'unipolar'"),
    ("[run]\nt_end = 1\n[pulse]\nkind = 'unipolar'\nwidth = 'long'\n", "config error: [pulse] width = 'long' must be a number or a multiple of t_m"),
    ("[run]\nt_end = 1\n[pulse]\nkind = 'unipolar'\nwidth = -2\n", "config error: [pulse] width = -2 is outside the valid range [0, inf)"),
    ("[run]\nt_end = 1\n[pulse]\nkind = 'unipolar'\nwidth_us = 100\n", "config error: [pulse] width_us needs a [dimensional] section"),
    ("[run]\nt_end = 1\n[pulse]\nkind = 'square'\n", "config error: [pulse] kind = 'square' is not one of"),
    ("[run]\nt_end = 1\n[dimensional]\nnu = 0.9\na = -1\nmu_e = 1e-3\nsigma_e = 1e-5\nsigma_i = 1e-6\neps_e = 80\n"
     "eps_i = 80\nC_m = 0.01\nkappa_b = 1e-19\nE0 = 1e4\n", "config error: [dimensional] a must be a positive finite number"),
    ("[run]\nt_end = 1\n[dimensional]\nnu = 0.9\na = 1e-5\n", "config error: [dimensional] missing ['mu_e'"),
    ("[run]\nt_end = 1\n[dimensional]\nnu = 0.9\nradius = 1\n", "config error: [dimensional] unknown key 'radius'"),
    ("[physics]\nbeta = 1\n[dimensional]\nnu = 0.9\n", "config error: give either [physics] (dimensionless) or [dimensional]"),
    ("[phsyics]\nbeta = 1\n", "config error: unknown section [phsyics]"),
    ("beta = 1\n", "config error: key 'beta' is outside any section"),
    ("[physics\nbeta = 1\n", "config error:"),
    ("[run]\nt_end = '100 ms'\n", "config error: [run] t_end = '100 ms' must be a number or a multiple of t_m such as "
     "\"0.5 t_m\" (a time in seconds such as '100 us' needs a [dimensional] section)"),
    ("[run]\nt_end = 1\n[pulse]\nkind = 'ac'\nfrequency = '2 kHz'\n",
     "config error: [pulse] frequency = '2 kHz' needs a [dimensional] section"),
    (DIM.replace("a = 1e-5", "a = '10 kV'"), "config error: [dimensional] a = '10 kV': has dimension [mass] * [length] ** 2 "
     "/ [time] ** 3 / [current] (a voltage), expected a length (e.g. '10 um')"),
    (DIM.replace("E0 = 1e4", "E0 = '0.1'"), "config error: [dimensional] E0 = '0.1': has no unit, expected an electric field"),
    (DIM.replace("C_m = 0.01", "C_m = '1 uF/cm'"), "config error: [dimensional] C_m = '1 uF/cm': has dimension"),
    (DIM.replace("mu_e = 1e-3", "mu_e = '1 mPoisez'"), "config error: [dimensional] mu_e = '1 mPoisez': unknown unit"),
    (DIM + "[pulse]\nkind = 'unipolar'\nwidth = '5 kV'\n", "config error: [pulse] width = '5 kV': has dimension"),
    (DIM + "[pulse]\nkind = 'unipolar'\nwidth = '-5 ms'\n",
     "config error: [pulse] width = '-5 ms' (= -0.5 t_c) is outside the valid range [0, inf)"),
    (DIM + "[pulse]\nkind = 'ac'\nfrequency = '2 km'\n", "config error: [pulse] frequency = '2 km': has dimension [length]"),
    (DIM + "[pulse]\nkind = 'waveform'\nfile = 'x.csv'\ntimes = [0, 1]\n",
     "config error: [pulse] kind = 'waveform' takes either file"),
    ("[run]\nt_end = 1\n[poration]\nenabled = true\n", "config error: [poration] needs a [dimensional] section"),
    (DIM + "[poration]\nalpha = -1\n", "config error: [poration] alpha = -1.0 is outside the valid range (0, inf)"),
    (DIM + "[poration]\nV_ep = '0 V'\n", "config error: [poration] V_ep = 0.0 is outside the valid range (0, inf)"),
    (DIM + "[poration]\nV_ep = '0.2 m'\n",
     "config error: [poration] V_ep = '0.2 m': has dimension [length] (a length), expected a voltage (e.g. '0.258 V')"),
    (DIM + "[poration]\nq = 'many'\n", "config error: [poration] q = 'many': unknown unit 'many'"),
    (DIM + "[poration]\npore_conductivity = -0.1\n", "config error: [poration] pore_conductivity = -0.1 is outside"),
    (DIM + "[poration]\nenabled = 1\n", "config error: [poration] enabled = 1 must be true or false"),
    (DIM + "[poration]\nradius = 1e-9\n", "config error: [poration] unknown key 'radius'"),
]


@pytest.mark.parametrize("text, message", BAD_CONFIGS, ids=[m.split(":", 1)[1][:40] for _, m in BAD_CONFIGS])
def test_bad_config_gives_one_line_and_exit_2(text, message, tmp_path, capsys):
    config = write(tmp_path / "bad.toml", text)
    rc = cli.main(["run", config, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith(message), err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()  # rejected before anything ran


@pytest.mark.parametrize("argv, message", [
    (["run", "missing.toml", "--out", "x"], "config error: file 'missing.toml' not found"),
    (["run", "up-3tm", "--out", "x"], "error: 'up-3tm' is neither a config file nor a preset"),
    (["run", "up-2tm", "--out", "x", "--n", "15"], "error: --n = 15 must be a multiple of 4"),
    (["run", "up-2tm", "--out", "x", "--dt", "-1"], "error: --dt = -1.0 is outside the valid range (0, 1]"),
    (["run", "up-2tm", "--out", "x", "--t-end", "soon"], "error: --t-end = 'soon' must be a number or a multiple of t_m"),
    (["plot", "missing.nc"], "error: no such file: 'missing.nc'"),
])
def test_bad_command_line_gives_one_line_and_exit_2(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(message), err
    assert err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_argparse_errors_return_2(capsys):
    assert cli.main(["run"]) == 2  # missing arguments: argparse's usage message
    assert cli.main(["frobnicate"]) == 2
    assert cli.main([]) == 2
    assert cli.main(["--help"]) == 0
    capsys.readouterr()


def test_sweep_defaults_are_the_phase_map_resolution_and_all_cores(monkeypatch):
    """jaxves sweep runs at the committed maps' n = 24, dt = 0.05 (at dt = 0.1 half the BP pulses fail), one
    device per core."""
    monkeypatch.delenv("JAXVES_HOST_DEVICES", raising=False)
    args = cli.build_parser().parse_args(["sweep", "--out", "x.nc"])
    assert (args.n, args.dt, args.scheme, args.t_end) == (24, 0.05, "sbdf2", 44.0)
    assert args.devices is None and runtime.default_host_devices() == os.cpu_count()
    assert (args.nu, args.chi, args.sigma_r, args.lam) == (0.9, 0.01, 0.1, 1.0)


@pytest.mark.parametrize("argv, message", [
    (["--n", "10"], "error: --n = 10 must be a multiple of 4 in [8, inf)"),
    (["--dt", "2"], "error: --dt = 2.0 is outside the valid range (0, 1]"),
    (["--sigma-r", "0"], "error: --sigma-r = 0.0 is outside the valid range (0, inf)"),
    (["--nbeta", "0"], "error: --nbeta = 0 must be >= 1"),
    (["--devices", "0"], "error: --devices = 0 must be >= 1"),
])
def test_sweep_bad_options_give_one_line_and_exit_2(argv, message, tmp_path, capsys):
    assert cli.main(["sweep", *argv, "--out", str(tmp_path / "x.nc"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == message + "\n"
    assert not (tmp_path / "x.nc").exists()


def test_folder_named_like_a_preset_does_not_shadow_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "up-2tm").mkdir()
    assert cli.resolve_target("up-2tm").preset == "up-2tm"
    (tmp_path / "mine").write_text(TINY_TOML)  # an existing file is a configuration, extension or not
    assert cli.resolve_target("mine").name == "tiny"
    (tmp_path / "folder").mkdir()
    with pytest.raises(cli.ConfigError, match="'folder' is a directory, not a TOML file"):
        cli.resolve_target("folder")


def test_run_refuses_to_overwrite_a_data_file(tmp_path, monkeypatch, capsys):
    """`jaxves run up-2tm --out up-2tm` twice: the second finds the preset, and refuses to replace the data."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "up-2tm").mkdir()
    nc = tmp_path / "up-2tm" / "up-2tm.nc"
    nc.write_bytes(b"an earlier run")
    assert cli.main(["run", "up-2tm", "--out", "up-2tm", *FAST, "--no-animation"]) == 2
    err = capsys.readouterr().err
    assert err == (f"error: {os.path.join('up-2tm', 'up-2tm.nc')} exists; pass --overwrite to replace it "
                   "(or --name / --out for another file)\n")
    assert nc.read_bytes() == b"an earlier run" and sorted(p.name for p in nc.parent.iterdir()) == ["up-2tm.nc"]
    assert cli.main(["run", "up-2tm", "--out", "up-2tm", *FAST, "--no-animation", "--overwrite"]) == 0
    assert io.load(nc)[1]["complete"] and (tmp_path / "up-2tm" / "up-2tm_shapes.png").is_file()


def test_gallery_config_is_in_the_repository_and_loads():
    gallery = (ROOT / "docs" / "gallery.md").read_text()
    assert "jaxves run examples/bp-tm-lab.toml" in gallery
    path = ROOT / "examples" / "bp-tm-lab.toml"
    spec = cli.load_config(path)
    assert spec.name == "bp-tm-lab" and spec.pulse.describe() == "BP(10.5,10.5)"
    assert float(spec.physics.beta) == pytest.approx(1.999, abs=1e-3) and float(spec.physics.chi) == pytest.approx(0.01)
    assert spec.dimensional.t_c == pytest.approx(0.01) and (spec.numerics.n, spec.numerics.dt) == (32, 0.01)
    shown = gallery.split("```toml\n", 1)[1].split("```", 1)[0]  # the configuration the gallery prints
    assert tomllib.loads(shown) == tomllib.loads(path.read_text())


def test_config_times_in_t_m_and_microseconds():
    import tomllib

    spec = cli.spec_from_config(tomllib.loads(textwrap.dedent("""
        [physics]
        sigma_r = 0.1
        [pulse]
        kind = "bipolar"
        d1 = "0.5 t_m"
        d2 = "t_m/2"
        [run]
        t_end = "2*t_m"
        shape_times = [0, "t_m", 12.5]
        start = "spheroid"
        branch = "oblate"
    """)), name="x")
    assert spec.pulse.describe() == "BP(5.25,5.25)"
    assert spec.t_end == 21.0 and spec.shape_times == (0.0, 10.5, 12.5)
    assert spec.start == "spheroid" and spec.branch == "oblate" and spec.preset is None

    spec = cli.spec_from_config(tomllib.loads(textwrap.dedent("""
        [dimensional]
        nu = 0.9
        a_um = 10
        mu_e_Pa_s = 1e-3
        sigma_e_S_per_m = 1e-5
        sigma_r = 0.1
        eps_e = 80
        eps_r = 1
        C_m_F_per_m2 = 0.01
        kappa_b_J = 1e-19
        E0_kV_per_cm = 0.1
        [pulse]
        kind = "unipolar"
        width_us = 50000
        [run]
        t_end_us = 200000
    """)), name="dim")
    d = spec.dimensional
    assert d.t_c == pytest.approx(1e-2)  # a C_m / sigma_e = 1e-5 * 1e-2 / 1e-5
    assert float(spec.physics.beta) == pytest.approx(d.beta) and float(spec.physics.chi) == pytest.approx(1e-3)
    assert float(spec.pulse.switch_times[0]) == pytest.approx(5.0)  # 50 ms / 10 ms
    assert spec.t_end == pytest.approx(20.0)


def test_preset_in_config_is_overridden_by_sections():
    spec = cli.spec_from_config({"run": {"preset": "up-tm", "t_end": 5.0}, "physics": {"beta": 3.0}}, name="p")
    assert spec.preset == "up-tm" and spec.pulse.describe() == "UP(10.5)"
    assert float(spec.physics.beta) == 3.0 and float(spec.physics.sigma_r) == 0.1
    assert spec.t_end == 5.0 and spec.shape_times[0] == 4.2


@pytest.mark.parametrize("nu, branch", [(0.9, "prolate"), (0.9, "oblate"), (0.95, "prolate"), (0.99, "oblate")])
def test_spheroid_aspect_ratio_matches_geometry(nu, branch):
    q = shapes.spheroid_aspect_ratio(nu, branch)
    assert (q > 1) == (branch == "prolate")
    assert float(geometry.reduced_volume(geometry.spheroid(q, n=64))) == pytest.approx(nu, abs=1e-9)


def test_auto_save_every_hits_shape_times_and_switches():
    assert cli.auto_save_every(44.0, 0.01, [0, 4.5, 10.5, 15, 21, 25, 44, 21]) == 0.25
    assert cli.auto_save_every(44.0, 0.01, [1.5, 3.0, 4.2, 7, 10.5, 12]) == 0.1
    assert cli.auto_save_every(18.0, 0.01, [0.6, 0.65, 1.0]) == 0.05
    assert cli.auto_save_every(1.0, 0.05) == 0.05
    every = cli.auto_save_every(44.0, 0.01, [math.pi])  # nothing fits: the largest round interval
    assert every == 0.25


# ------------------------------------------------------------------ laboratory units, quantity strings
LAB = {"nu": 0.9, "a_um": 10, "mu_e_Pa_s": 1e-3, "sigma_e_S_per_m": 1e-5, "sigma_r": 0.1, "eps_e": 80, "eps_r": 1,
       "C_m_F_per_m2": 0.01, "kappa_b_J": 1e-18, "E0_kV_per_cm": 0.168}


def test_quantity_strings_equal_the_unit_suffixed_keys():
    """'10 um', '52.5 ms', '2 kHz' give what a_um = 10, width_us = 52500, frequency_khz = 2 give (t_c = 10 ms)."""
    keyed = cli.spec_from_config({"dimensional": LAB, "pulse": {"kind": "bipolar", "d1_us": 52500, "d2": "t_m"},
                                  "run": {"t_end_us": 440000, "shape_times_us": [0, 105000], "save_every_us": 2500}})
    quantity = cli.spec_from_config({
        "dimensional": {"nu": 0.9, "a": "10 um", "mu_e": "1 mPa*s", "sigma_e": "10 uS/m", "sigma_i": "1 uS/m",
                        "eps_e": 80, "eps_i": "80", "C_m": "1 uF/cm^2", "kappa_b": "1e-18 J", "E0": "16.8 kV/m"},
        "pulse": {"kind": "bipolar", "d1": "52.5 ms", "d2": "105 ms"},
        "run": {"t_end": "0.44 s", "shape_times": ["0 ms", "t_m"], "save_every": "2.5 ms"}})
    for key, value in keyed.dimensional.to_dict().items():
        assert getattr(quantity.dimensional, key) == (None if value is None else pytest.approx(value, rel=1e-15)), key
    np.testing.assert_allclose(quantity.pulse.switch_times, [5.25, 15.75], rtol=1e-14)
    np.testing.assert_allclose(keyed.pulse.switch_times, [5.25, 15.75], rtol=1e-14)
    for spec in (keyed, quantity):
        assert spec.t_end == pytest.approx(44.0, rel=1e-14) and spec.save_every == pytest.approx(0.25, rel=1e-14)
        np.testing.assert_allclose(spec.shape_times, [0.0, 10.5], rtol=1e-14)
    base = {"dimensional": LAB, "run": {"t_end": 5.0}}
    f = {key: cli.spec_from_config({**base, "pulse": {"kind": "ac", key: value}}).pulse.time_scale
         for key, value in (("frequency", "2 kHz"), ("frequency_khz", 2), ("frequency_hz", 2000), ("frequency", 20.0))}
    assert f["frequency"] == pytest.approx(1 / 20.0) and 1 / f["frequency_khz"] == pytest.approx(20.0, rel=1e-14)
    spec = cli.spec_from_config({**base, "pulse": {"kind": "ac", "frequency": "2 kHz"}})
    assert float(1 / spec.pulse.time_scale) == pytest.approx(2e3 * 1e-2, rel=1e-14)  # f t_c
    assert float(1 / spec.pulse.time_scale) == pytest.approx(f["frequency_hz"] ** -1, rel=1e-14)


def test_command_line_times_take_quantities_with_a_dimensional_setup():
    args = cli.build_parser().parse_args(["run", "x", "--out", "o", "--t-end", "52.5 ms", "--save-every", "500 us"])
    spec = cli.apply_options(cli.spec_from_config({"dimensional": LAB, "run": {"t_end": 1.0}}), args)
    assert spec.t_end == pytest.approx(5.25, rel=1e-14) and spec.save_every == pytest.approx(0.05, rel=1e-14)
    with pytest.raises(cli.UsageError, match=r"^--t-end = '52.5 ms' must be a number or a multiple of t_m .* needs a "
                                             r"\[dimensional\] section\)$"):
        cli.apply_options(cli.spec_from_preset("up-2tm"), args)
    args = cli.build_parser().parse_args(["run", "x", "--out", "o", "--t-end", "2 kV"])
    with pytest.raises(cli.UsageError, match=r"^--t-end = '2 kV': has dimension .* \(a voltage\), expected a time"):
        cli.apply_options(cli.spec_from_config({"dimensional": LAB, "run": {"t_end": 1.0}}), args)


def test_poration_section_builds_the_model_of_the_literature_or_the_values_given():
    from jaxves import poration

    spec = cli.spec_from_config({"dimensional": LAB, "poration": {"enabled": True}, "run": {"t_end": 1.0}})
    assert spec.poration == {key: value for key, (value, _, _) in poration.DEFAULTS.items()}
    assert bool(eqx.tree_equal(spec.physics.poration, poration.Poration(spec.dimensional)))
    given = {"V_ep": "0.3 V", "N0": "2e9 m^-2", "pore_radius": "0.6 nm", "alpha": 2e9, "pore_conductivity": "50 mS/m"}
    spec = cli.spec_from_config({"dimensional": LAB, "poration": given, "run": {"t_end": 1.0}})
    expected = poration.Poration(spec.dimensional, V_ep=0.3, N0=2e9, pore_radius=0.6e-9, alpha=2e9,
                                 pore_conductivity=0.05)
    assert bool(eqx.tree_equal(spec.physics.poration, expected, rtol=1e-15, atol=0))
    assert spec.poration["pore_conductivity"] == pytest.approx(0.05, rel=1e-15) and spec.poration["q"] == 2.46
    off = cli.spec_from_config({"dimensional": LAB, "poration": {**given, "enabled": False}, "run": {"t_end": 1.0}})
    assert off.physics.poration is None and off.poration is None


# ------------------------------------------------------------------ TOML out: spec_to_toml, jaxves init
@pytest.mark.parametrize("value", ["plain", 'say "hi"', "back\\slash", "tab\tnew\nline", "µm ° ✓ 😀", "del\x7f",
                                   "bell\x07", ""])
def test_toml_strings_read_back(value):
    assert tomllib.loads(f"x = {cli.toml_value(value)}")["x"] == value


def test_toml_values_read_back_exactly():
    values = [0.1 + 0.2, 1e9, 1.5e9, 9.999999999999999e-06, 5e-324, 1e300, -0.0, 16800.0, 44.0, 3, -7, True, False,
              [0.0, "t_m", [1, 2]], math.inf, -math.inf]
    text = "\n".join(f"v{i} = {cli.toml_value(v)}" for i, v in enumerate(values))
    back = tomllib.loads(text)
    for i, v in enumerate(values):
        assert back[f"v{i}"] == v and type(back[f"v{i}"]) is type(v), (i, v)
    assert math.isnan(tomllib.loads(f"x = {cli.toml_value(math.nan)}")["x"])
    assert cli.toml_value(1e9) == "1e+09" and cli.toml_value(16800.0) == "16800.0"  # the shorter exact text
    with pytest.raises(TypeError):
        cli.toml_value(None)
    text = cli.toml_text({"a": {"x": 1}, "b": {"y": "z"}}, note=lambda section, key: f"{section}.{key}")
    assert text == "# a.None\n[a]\nx = 1                       # a.x\n\n# b.None\n[b]\ny = \"z\"                     # b.y\n"


def _round_trip(spec):
    again = cli.spec_from_config(tomllib.loads(cli.spec_to_toml(spec)), name="other")
    return dataclasses.replace(again, source=""), dataclasses.replace(spec, source="")


def _specials():
    """Specs beyond the presets and examples: inexact widths, ramps, waveforms, pores with values given."""
    from jaxves import pulses

    base = {"physics": {"beta": 1.5, "conductance": 0.01}, "run": {"t_end": 3.0, "save_every": 0.1}}
    lab = {"dimensional": LAB, "run": {"t_end": 3.0}}
    trace = ROOT / "examples" / "pulse-trace.csv"
    return [
        cli.spec_from_config({**base, "pulse": {"kind": "bipolar", "d1": 0.1, "d2": 0.2, "rise_time": 0.05}}),
        cli.spec_from_config({**base, "pulse": {"kind": "two_step", "width1": 1 / 3, "width2": 0.7, "ratio": 0.3}}),
        cli.spec_from_config({**base, "pulse": {"kind": "schedule", "times": [0, 0.1, 0.35], "amplitudes": [1, -0.2]}}),
        cli.spec_from_config({**base, "pulse": {"kind": "ac", "frequency": 0.3, "width": 2.5, "phase": 0.4,
                                                "amplitude": 0.8}}),
        cli.spec_from_config({**base, "pulse": {"kind": "exponential", "tau": "t_m/3", "amplitude": 2.0}}),
        cli.spec_from_config({**lab, "pulse": {"kind": "waveform", "file": str(trace)}}),
        cli.spec_from_config({**lab, "poration": {"V_ep": "0.3 V", "pore_conductivity": "50 mS/m"},
                              "run": {"t_end": 2.0, "start": "spheroid", "branch": "oblate", "name": "pores"}}),
        cli.RunSpec(name="x", physics=jaxves.Physics(), pulse=pulses.bipolar(0.1, 0.30000000000000004 - 0.1), t_end=1.0,
                    numerics=jaxves.Numerics(n=16, symmetry="none", steps_per_scale=8)),
    ]


@pytest.mark.parametrize("spec", [cli.spec_from_preset(name) for name in presets.names()] + _specials(),
                         ids=lambda spec: f"{spec.name}:{spec.pulse.describe()[:24]}")
def test_spec_to_toml_gives_back_an_equal_spec(spec):
    again, spec = _round_trip(spec)
    assert again == spec
    # the comparison sees one bit of a pulse time
    nudged = dataclasses.replace(spec, pulse=jax.tree_util.tree_map(lambda x: x * (1 + 2**-52), spec.pulse))
    assert nudged != spec


def test_spec_to_toml_refuses_a_field_no_pulse_section_describes():
    from jaxves import pulses, waveforms

    spec = cli.spec_from_preset("up-2tm")
    for drive in (pulses.dc() * 0.5 + waveforms.Sine(1.0), pulses.ac(1.0) * waveforms.Decay(3.0),
                  jaxves.pulses.Pulse([1.0], [1.0, 0.5], kind="unipolar")):
        with pytest.raises(ValueError, match=r"has no \[pulse\] section"):
            cli.spec_to_toml(dataclasses.replace(spec, pulse=drive))


@pytest.mark.parametrize("scene", list(cli.SCENES))
def test_init_writes_a_commented_config_that_run_accepts(scene, tmp_path, capsys):
    path = tmp_path / f"my-{scene}.toml"
    assert cli.main(["init", str(path), "--scene", scene]) == 0
    assert f"wrote {path}" in capsys.readouterr().out
    text = path.read_text()
    assert text.startswith(f"# {cli.SCENES[scene][0]}\n") and f"jaxves run {path} --out runs" in text
    assert all("  # " in line for line in text.splitlines() if " = " in line and not line.startswith("#"))
    spec = cli.load_config(path)
    assert spec.name == f"my-{scene}"
    expected = cli.spec_from_config(cli.SCENES[scene][1], name=f"my-{scene}")
    assert dataclasses.replace(spec, source="") == dataclasses.replace(expected, source="")


def test_init_refuses_to_overwrite_unless_asked(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["init"]) == 0 and cli.load_config("up.toml").preset == "up-2tm"  # the default scene and file
    (tmp_path / "mine.toml").write_text("# my own\n")
    assert cli.main(["init", "mine.toml", "--scene", "ac"]) == 2
    assert capsys.readouterr().err == "error: mine.toml exists; pass --overwrite to replace it\n"
    assert (tmp_path / "mine.toml").read_text() == "# my own\n"
    assert cli.main(["init", "mine.toml", "--scene", "ac", "--overwrite"]) == 0
    assert cli.load_config("mine.toml").pulse.describe().startswith("UP(20) * sin")
    assert cli.main(["init", "my run.toml"]) == 2 and "must be a file name" in capsys.readouterr().err


# ------------------------------------------------------------------ rerun from a data file
def test_run_stores_its_configuration_and_reruns_it_bitwise(toml_run, tmp_path, capsys):
    _, out = toml_run
    result, info = io.load(out / "tiny.nc")
    stored = cli.spec_from_config(tomllib.loads(info["attrs"]["config_toml"]))
    assert dataclasses.replace(stored, source="") == dataclasses.replace(cli.load_config(out.parent / "tiny.toml"),
                                                                         source="")
    assert info["jax_version"] == jax.__version__
    assert cli.main(["run", str(out / "tiny.nc"), "--out", str(tmp_path), "--no-animation"]) == 0
    assert f"(rerun of {out / 'tiny.nc'})" in capsys.readouterr().err
    again, info2 = io.load(tmp_path / "tiny.nc")
    assert np.array_equal(again.aspect_ratio, result.aspect_ratio) and np.array_equal(again.t, result.t)
    assert np.array_equal(again.shapes, result.shapes)
    assert info2["attrs"]["config_toml"] == info["attrs"]["config_toml"]


def test_rerun_needs_a_file_written_by_run(toml_run, tmp_path, capsys):
    result, info = io.load(toml_run[1] / "tiny.nc")
    bare = tmp_path / "bare.nc"
    io.save(result, bare, physics=jaxves.Physics(**info["physics"]), numerics=jaxves.Numerics(**info["numerics"]),
            pulse=info["pulse"])
    assert cli.main(["run", str(bare), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == (f"error: {bare} stores no configuration (attribute config_toml): only files written by 'jaxves run' "
                   "can be rerun (a file saved from Python with jaxves.io.save cannot)\n")
    assert cli.main(["run", str(tmp_path / "missing.nc"), "--out", str(tmp_path / "out")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_docs_name_every_configuration_key():
    import re

    from jaxves import units

    doc = (ROOT / "docs" / "cli.md").read_text()
    keys = (set(cli.RUN_KEYS) | set(cli.PORATION_KEYS) | set(units.UNITS) | set(cli.FREQUENCY_KEYS)
            | {key for keys in cli.PULSE_PARAMS.values() for key in keys}
            | {key for required, optional in cli.WAVEFORM_PARAMS.values() for key in required + optional})
    assert not [f"[{s}]" for s in cli.SECTIONS if f"[{s}]" not in doc]
    assert not sorted(key for key in keys if not re.search(rf"(^|[\s`(]){re.escape(key)}[\s`=,)]", doc, re.M))


def test_docs_configurations_parse():
    """Every ```toml block of docs/cli.md is a valid configuration ([poration] on the first [dimensional] block)."""
    import re

    blocks = [tomllib.loads(text) for text in re.findall(r"```toml\n(.*?)```", (ROOT / "docs" / "cli.md").read_text(),
                                                          re.S)]
    lab = next(block["dimensional"] for block in blocks if "dimensional" in block)
    assert len(blocks) == 4 and any("poration" in block for block in blocks)
    for block in blocks:
        spec = cli.spec_from_config({"run": {"t_end": 1.0}, **({"dimensional": lab} if "poration" in block else {}),
                                     **block})
        assert spec.t_end > 0


# ------------------------------------------------------------------ resume an interrupted run
def test_resume_after_an_interrupt_is_bitwise_identical(toml_run, tmp_path, monkeypatch, capsys):
    """`jaxves run` keeps a checkpoint beside its data file; killed after its second chunk (Ctrl-C while
    saving), `jaxves run --resume DIR` finishes the run bitwise as the uninterrupted one, then removes it."""
    _, out = toml_run
    config = str(out.parent / "tiny.toml")
    folder = tmp_path / "killed"
    real_save, calls = io.save, []

    def save_then_kill(result, path, **kwargs):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_save(result, path, **kwargs)

    monkeypatch.setattr(io, "save", save_then_kill)
    assert cli.main(["run", config, "--out", str(folder), "--no-animation"]) == 130
    monkeypatch.undo()
    assert f"jaxves run --resume {folder}" in capsys.readouterr().err
    assert (folder / ("tiny" + cli.CHECKPOINT_SUFFIX)).exists()
    assert cli.main(["run", "--resume", str(folder), "--n", "16"]) == 2
    assert "drop --n" in capsys.readouterr().err
    assert cli.main(["run", "--resume", str(folder), "--no-animation"]) == 0
    resumed, _ = io.load(folder / "tiny.nc")
    uninterrupted, _ = io.load(out / "tiny.nc")
    for name in ("t", "aspect_ratio", "tmp_pole", "shapes", "tension"):
        assert np.array_equal(getattr(resumed, name), getattr(uninterrupted, name), equal_nan=True), name
    assert not (folder / ("tiny" + cli.CHECKPOINT_SUFFIX)).exists()
    assert cli.main(["run", "--resume", str(folder)]) == 2
    assert "found none" in capsys.readouterr().err


def test_numerics_key_of_earlier_versions_reads_as_its_compile():
    """A configuration stored by an earlier version (``optimise = true`` in [numerics], e.g. in a run's data
    file that ``jaxves run FILE.nc`` reruns) reads as the compile it meant: true -> 'optimised' (the program
    it ran, so the rerun is the same program), false -> 'quick'."""
    for old, new in ((True, "optimised"), (False, "quick")):
        spec = cli.spec_from_config({"run": {"t_end": 1.0}, "numerics": {"n": 16, "optimise": old}})
        assert spec.numerics.compile == new and spec.numerics.n == 16
