"""Tests for jaxves.presets: every seed case is a preset matching paper.json."""
import dataclasses
import json
import math

import pytest
import reference

from jaxves import presets
from jaxves.presets import Preset
from jaxves.pulses import Pulse


# paper.json case -> (preset names, expected pulse description)
EXPECTED_PULSES = {
    "dc-beta0.75": "DC",
    "dc-beta2": "DC",
    "up-half-tm": "UP(5.25)",
    "bp-half-tm": "BP(5.25,5.25)",
    "up-tm": "UP(10.5)",
    "bp-tm": "BP(10.5,10.5)",
    "up-2tm": "UP(21)",
    "two-step-late": "two-step(17,4,ratio=0.35)",
    "two-step-early": "two-step(3,7.5,ratio=0.35)",
    "sigma10-up-tm": "UP(0.6)",
    "dc-beta4.6-stressfree": "DC",
    "dc-beta4.6-spheroid": "DC",
    "conservation-beta4.6": "DC",
}


def test_names_and_get():
    names = presets.names()
    assert set(names) == set(EXPECTED_PULSES)
    assert len(set(names)) == len(names)
    for n in names:
        p = presets.get(n)
        assert isinstance(p, Preset) and isinstance(p.pulse, Pulse)
        assert p.name == n
        assert p.pulse.describe() == EXPECTED_PULSES[n]
        assert set(p.physics) == {"nu", "chi", "beta", "sigma_r", "lam", "eps_r"}
        assert p.physics["nu"] == 0.9 and p.physics["lam"] == 1.0 and p.physics["eps_r"] == 1.0
        assert p.branch == "prolate"
        assert p.t_end >= max(p.shape_times)
        assert p.expect and p.description


def test_unknown_name_lists_valid_names():
    with pytest.raises(KeyError) as info:
        presets.get("dc-beta3")
    msg = str(info.value)
    assert "dc-beta3" in msg and "valid names" in msg
    for n in presets.names():
        assert n in msg
    with pytest.raises(KeyError, match="dc-beta4.6-stressfree"):
        presets.get("dc-beta4.6-start")


def test_get_returns_fresh_frozen_objects():
    a = presets.get("up-tm")
    a.physics["beta"] = 99.0
    assert presets.get("up-tm").physics["beta"] == 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.t_end = 1.0
    b = presets.get("up-tm").replace(physics={"beta": 3.0}, t_end=30.0)
    assert b.physics["beta"] == 3.0 and b.physics["sigma_r"] == 0.1 and b.t_end == 30.0


def test_t_m_and_pulse_timing():
    assert presets.get("up-tm").t_m == pytest.approx(10.5)
    assert presets.get("sigma10-up-tm").t_m == pytest.approx(0.6)
    assert presets.get("up-tm").pulse.end_of_field() == pytest.approx(10.5)
    assert presets.get("up-2tm").pulse.end_of_field() == pytest.approx(21.0)
    assert presets.get("bp-tm").pulse.marks() == [(10.5, "reversal"), (21.0, "pulse end")]
    late = presets.get("two-step-late")
    assert late.pulse.marks() == [(17.0, "field reduced"), (21.0, "pulse end")]
    # beta_effective = beta e^2: 2 until 17, 0.7 until 21, then 0
    e2 = [float(late.pulse.amplitude(t)) ** 2 * late.physics["beta"] for t in (10.0, 18.0, 30.0)]
    assert e2 == pytest.approx([2.0, 0.7, 0.0], rel=1e-14, abs=1e-15)
    early = presets.get("two-step-early")
    assert early.pulse.marks() == [(3.0, "field reduced"), (10.5, "pulse end")]
    assert early.t_end == 44.0 and late.t_end == 44.0
    assert presets.get("sigma10-up-tm").t_end == 18.0
    assert presets.get("dc-beta0.75").pulse.end_of_field() == math.inf


def test_beta46_and_conservation_presets():
    sf, sph = presets.get("dc-beta4.6-stressfree"), presets.get("dc-beta4.6-spheroid")
    assert sf.start == "stress-free" and sph.start == "spheroid"
    assert sf.physics == sph.physics
    assert sph.physics["nu"] == 0.9 and sph.physics["chi"] == 0.02 and sph.physics["beta"] == 4.6
    c = presets.get("conservation-beta4.6")
    assert c.physics == dict(nu=0.9, chi=0.02, beta=4.6, sigma_r=0.1, lam=1.0, eps_r=1.0)
    assert c.t_end == pytest.approx(10.5) and c.start == "stress-free"
    assert c.pulse.describe() == "DC"
    assert c.shape_times == pytest.approx((0.0, 1.05, 5.25, 10.5))


def test_table_one_line_per_preset():
    t = presets.table()
    lines = t.splitlines()
    assert len(lines) == len(presets.names())
    for n, line in zip(presets.names(), lines):
        assert line.startswith(n)
        assert EXPECTED_PULSES[n] in line


def test_to_dict_is_json_serialisable():
    for n in presets.names():
        d = presets.get(n).to_dict()
        assert json.loads(json.dumps(d))["name"] == n


def test_preset_validation():
    p = presets.get("dc-beta2")
    with pytest.raises(ValueError, match="start"):
        p.replace(start="ellipsoid")
    with pytest.raises(ValueError, match="branch"):
        p.replace(branch="stomatocyte")


def test_presets_match_paper_json():
    paper = reference.load()
    cases = paper["cases"]
    assert {c["name"] for c in cases} == set(presets.PAPER_CASES)
    for case in cases:
        names = presets.PAPER_CASES[case["name"]]
        if case["name"] == "dc-beta4.6-start":
            assert {presets.get(n).start for n in names} == {"stress-free", "spheroid"}
        for n in names:
            p = presets.get(n)
            assert p.physics["beta"] == case["beta"], n
            assert p.physics["sigma_r"] == case["sigma_r"], n
            assert p.physics["chi"] == case["chi"], n
            assert p.shape_times == tuple(float(t) for t in case["shape_times"]), n
            if "t_end" in case:
                assert p.t_end == case["t_end"], n
            else:  # our documented choice: 44, or the last shape time when that is later / final
                assert p.t_end in (44.0, float(max(case["shape_times"]))), n
                assert p.t_end >= max(case["shape_times"]), n
            assert p.expect == case["expect"] or case["name"] == "dc-beta4.6-start", n
    # the conservation-table case
    cons = paper["conservation_table_beta4.6"]["setup"]
    c = presets.get("conservation-beta4.6")
    for key, val in (("nu", 0.9), ("chi", 0.02), ("beta", 4.6), ("sigma_r", 0.1), ("lam", 1.0)):
        assert f"{key}={val:g}" in cons.replace(" ", "")
        assert c.physics[key] == val
    t_m = 0.5 + 1.0 / 0.1
    assert c.t_end == pytest.approx(t_m)


def test_vendored_reference_is_complete_and_current():
    """tests/data/paper.json holds every section the tests read, and equals the shared reference byte for
    byte wherever the shared folder exists (a clean clone elsewhere has only the vendored copy)."""
    paper = reference.load()
    for key in ("cases", "dimensional_example", "stress_free_energy_over_8pi_kappa"):
        assert key in paper, key
    assert {c["name"] for c in paper["cases"]} == set(presets.PAPER_CASES)
    if reference.SHARED.exists():
        assert reference.VENDORED.read_bytes() == reference.SHARED.read_bytes()
