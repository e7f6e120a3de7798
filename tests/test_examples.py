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
EXAMPLES = sorted(FOLDER.glob("*.toml"))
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
