"""The configurations in examples/: each parses, reads back from its own spec_to_toml, the seed's
cases in laboratory units reproduce their presets, and each runs end to end.

The runs are short and coarse (n = 16, dt = 0.05, to t = T_SHORT): every example but the poration
and the averaged AC field runs the same compiled program, so the file takes about a minute.
"""
import dataclasses
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

import jaxves
from jaxves import cli, presets

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "examples"
#: sweep configurations (jaxves sweep --config) end in .sweep.toml; the rest are run configurations
SWEEPS = sorted(FOLDER.glob("*.sweep.toml"))
EXAMPLES = sorted(set(FOLDER.glob("*.toml")) - set(SWEEPS))
IDS = [p.stem for p in EXAMPLES]
#: end time of the test runs (t_c): past the first switches of most pulses
T_SHORT = 2.0
#: the test resolution: one compiled program for the runs without pores (tests/test_cli.py uses it too)
N, DT = 16, 0.05


def test_every_preset_has_a_laboratory_example_and_the_readme_lists_every_file():
    assert {f"{name}-lab" for name in presets.names()} <= set(IDS)
    listed = set(re.findall(r"\[([\w.-]+\.(?:toml|csv))\]", (FOLDER / "README.md").read_text()))
    assert listed == {p.name for p in FOLDER.iterdir() if p.suffix in (".toml", ".csv")}


@pytest.mark.parametrize("path", EXAMPLES, ids=IDS)
def test_example_parses_says_what_it_shows_and_reads_back(path):
    text = path.read_text()
    assert text.startswith("# ") and f"jaxves run examples/{path.name} --out runs" in text
    spec = cli.load_config(path)
    assert spec.dimensional is not None  # laboratory units, all of them
    again = cli.spec_from_config(tomllib.loads(cli.spec_to_toml(spec)))
    assert dataclasses.replace(again, source="") == dataclasses.replace(spec, source="")


@pytest.mark.parametrize("name", presets.names())
def test_laboratory_units_reproduce_the_preset(name):
    """chi, beta, sigma_r, ... to 5e-4 (E0 given to 4-5 digits), the pulse and the end time to rounding."""
    spec, preset = cli.load_config(FOLDER / f"{name}-lab.toml"), presets.get(name)
    for key, value in preset.physics.items():
        assert float(getattr(spec.physics, key)) == pytest.approx(value, rel=5e-4), key
    np.testing.assert_allclose(spec.pulse.switch_times, preset.pulse.switch_times, rtol=1e-12, atol=0)
    np.testing.assert_allclose(spec.pulse.levels, preset.pulse.levels, rtol=1e-12, atol=0)
    assert spec.pulse.kind == preset.pulse.kind
    assert spec.t_end == pytest.approx(preset.t_end, rel=1e-12)
    assert (spec.start, spec.branch) == (preset.start, preset.branch)


@pytest.fixture(scope="module")
def initial_shapes():
    """One initial shape per (nu, start, branch), shared by the runs."""
    cache = {}

    def get(spec):
        key = (float(spec.physics.nu), spec.start, spec.branch)
        if key not in cache:
            cache[key] = jaxves.initial_shape(key[0], N, spec.start, spec.branch)
        return cache[key]

    return get


@pytest.mark.parametrize("path", EXAMPLES, ids=IDS)
def test_example_runs(path, initial_shapes):
    spec = cli.load_config(path)
    t_end = min(spec.t_end, T_SHORT)
    numerics = dataclasses.replace(spec.numerics, n=N, dt=DT)
    result = jaxves.simulate(initial_shapes(spec), spec.physics, spec.pulse, t_end, numerics, save_every=t_end,
                             throw=False)
    assert result.status == 0, result.message
    assert float(result.t[-1]) == pytest.approx(t_end, rel=1e-12)
    area = np.asarray(result.area)
    assert np.max(np.abs(area / area[0] - 1)) < 1e-3
    if spec.physics.poration is not None:  # the summary of jaxves run reports the pores
        fraction = np.asarray(result.pore_fraction)
        assert np.all(fraction >= 0.999 * float(spec.physics.poration.pore_area))
        assert f"Peak pore fraction {fraction.max():.3g} at t = " in cli.summary(spec, result, 0.0)


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_sweep_example_runs_with_its_keys_and_command_line_overrides(path, tmp_path, capsys):
    """The [sweep] keys reach the sweep (its grid spans beta_range and width_range in t_m); options given on
    the command line override them (a 2 x 1 grid at n = 16 here, to t = 1)."""
    text = path.read_text()
    assert text.startswith("# ") and f"jaxves sweep --config examples/{path.name}" in text
    keys = tomllib.loads(text)["sweep"]
    out = tmp_path / "sweep.nc"
    argv = ["sweep", "--config", str(path), "--nbeta", "2", "--nwidth", "1", "--n", str(N), "--dt", str(DT),
            "--t-end", "1", "--out", str(out), "--quiet", "--devices", "1"]
    assert cli.main(argv) in (0, 1)
    ds = jaxves.io.load_sweep(out)
    assert ds.sizes["member"] == 2 and int(ds["done"].sum()) == 2
    np.testing.assert_allclose(sorted(set(ds["beta"].values.tolist())), keys["beta_range"])
    t_m = 0.5 + 1.0 / keys["sigma_r"]
    np.testing.assert_allclose(ds["width"].values, keys["width_range"][0] * t_m)
    assert float(ds.attrs["physics_chi"]) == keys["chi"] and ds.attrs["t_end"] == 1.0


def test_sweep_configuration_errors_name_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.sweep.toml"
    for body, message in (('[sweep]\nnbeat = 3\n', "[sweep] unknown key 'nbeat'"),
                          ('[sweep]\npulse = "tp"\n', "[sweep] pulse"),
                          ('[sweep]\nbeta_range = [1]\n', "must be a list of two numbers"),
                          ('[sweep]\nnbeta = 2.5\n', "[sweep] nbeta = 2.5 must be an integer"),
                          ('[run]\nt_end = 3\n', "one section, [sweep]")):
        bad.write_text(body)
        assert cli.main(["sweep", "--config", str(bad), "--out", str(tmp_path / "x.nc")]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "x.nc").exists()
