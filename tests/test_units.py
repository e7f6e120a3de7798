"""Tests for jaxves.units against hand-computed values and the seed's Sec. II / IV numbers.

Hand calculation (paper.json dimensional_example; eps0 = 8.8541878188e-12 F/m):
  a = 1e-5 m, mu_e = 1e-3 Pa s, eps_e = 80, kappa_b = 1e-19 J, C_m = 1e-2 F/m^2.
  t_c = a C_m / sigma_e      = 1e-7 / sigma_e      -> 1e-2 s (sigma_e = 1e-5), 1e-3 s (1e-4)
  chi = C_m kappa_b / (sigma_e mu_e a^2) = 1e-21 / (1e-13 sigma_e)
                                                  -> 1e-3 (sigma_e = 1e-5),  1e-4 (1e-4)
  beta = a C_m eps_e eps0 E0^2 / (sigma_e mu_e)
       = 7.08335025504e-17 E0^2 / (1e-3 sigma_e)
       E0 = 1e4 V/m (0.1 kV/cm): 0.708335025504 (sigma_e = 1e-5), 0.0708335025504 (1e-4)
       E0 = 1e5 V/m (1 kV/cm):   70.8335025504  (sigma_e = 1e-5), 7.08335025504   (1e-4)
  E0(beta = 2, sigma_e = 1e-5) = sqrt(2e-8 / 7.08335025504e-17) = 16803.34... V/m
  t_b = mu_e a^3 / kappa_b = 1e-18 / 1e-19 = 10 s (the seed: "t_b ~ 10 s").
"""
import dataclasses
import math

import pytest
import reference

from jaxves import quantities, units
from jaxves.units import EPS0, DimensionalSetup, kv_per_cm, microseconds, seed_typical



def setup_for(sigma_e=1e-5, E0=1e4, sigma_r=0.1):
    return DimensionalSetup(a=1e-5, mu_e=1e-3, sigma_e=sigma_e, sigma_i=sigma_r * sigma_e,
                            eps_e=80.0, eps_i=80.0, C_m=1e-2, kappa_b=1e-19, E0=E0)


def test_unit_helpers():
    assert kv_per_cm(1.0) == 1e5
    assert kv_per_cm(0.1) == pytest.approx(1e4, rel=1e-15)
    assert microseconds(250.0) == pytest.approx(2.5e-4, rel=1e-15)
    assert units.micrometers(10.0) == pytest.approx(1e-5, rel=1e-15)
    assert units.milliseconds(3.0) == pytest.approx(3e-3, rel=1e-15)


@pytest.mark.parametrize("sigma_e, t_c, chi", [(1e-5, 1e-2, 1e-3), (1e-4, 1e-3, 1e-4)])
def test_hand_values_tc_chi(sigma_e, t_c, chi):
    s = setup_for(sigma_e=sigma_e)
    assert s.t_c == pytest.approx(t_c, rel=1e-14)
    assert s.chi == pytest.approx(chi, rel=1e-14)
    assert s.sigma_r == pytest.approx(0.1, rel=1e-15)
    assert s.eps_r == 1.0 and s.lam == 1.0
    assert s.t_m == pytest.approx(10.5, rel=1e-14)
    assert s.t_m_seconds == pytest.approx(10.5 * t_c, rel=1e-14)
    assert s.stress_scale == pytest.approx(1e-3 / t_c, rel=1e-14)
    assert s.velocity_scale == pytest.approx(1e-5 / t_c, rel=1e-14)


@pytest.mark.parametrize(
    "sigma_e, E0_kv, beta",
    [(1e-5, 0.1, 0.708335025504), (1e-4, 0.1, 0.0708335025504),
     (1e-5, 1.0, 70.8335025504), (1e-4, 1.0, 7.08335025504)])
def test_hand_values_beta(sigma_e, E0_kv, beta):
    s = setup_for(sigma_e=sigma_e, E0=kv_per_cm(E0_kv))
    assert s.beta == pytest.approx(beta, rel=1e-10)
    assert s.capillary_number == pytest.approx(s.beta / s.chi, rel=1e-14)


def test_potential_scale():
    s = setup_for(E0=1e4)
    # phi_m = 1 dimensionless <-> E0 a = 1e4 * 1e-5 = 0.1 V; Schwan's 1.5 -> 0.15 V
    assert s.potential_scale == pytest.approx(0.1, rel=1e-15)
    assert s.tmp_to_volts(1.5) == pytest.approx(0.15, rel=1e-15)
    assert s.volts_to_tmp(0.15) == pytest.approx(1.5, rel=1e-15)
    assert s.stress_to_pascal(2.0) == pytest.approx(2 * 1e-3 / 1e-2, rel=1e-14)
    assert s.length_to_meters(2.0) == pytest.approx(2e-5, rel=1e-15)


def test_round_trips():
    s = setup_for(sigma_e=3e-5, E0=2.5e4)
    for t in (0.0, 1.0, 10.5, 44.0):
        assert s.seconds_to_time(s.time_to_seconds(t)) == pytest.approx(t, rel=1e-15, abs=0)
    assert s.time_to_seconds(10.5) == pytest.approx(10.5 * 1e-7 / 3e-5, rel=1e-14)
    assert s.field_for_beta(s.beta) == pytest.approx(2.5e4, rel=1e-14)
    for beta in (0.75, 2.0, 4.6):
        assert s.with_beta(beta).beta == pytest.approx(beta, rel=1e-14)
    assert DimensionalSetup.from_dict(s.to_dict()) == s
    # arrays work for conversions
    import numpy as np
    np.testing.assert_allclose(s.seconds_to_time(s.time_to_seconds(np.array([1.0, 2.0]))), [1.0, 2.0])


def test_field_for_beta_hand_value_and_seed_formula():
    s = setup_for(sigma_e=1e-5)
    # seed: E0 = [beta sigma_e mu_e / (a C_m eps_e eps0)]^(1/2)
    assert s.field_for_beta(2.0) == pytest.approx(math.sqrt(2e-8 / (1e-7 * 80 * EPS0)), rel=1e-14)
    assert s.field_for_beta(2.0) == pytest.approx(16803.34, rel=1e-5)


def test_to_physics_dict():
    s = DimensionalSetup(a=1e-5, mu_e=1e-3, sigma_e=1e-5, sigma_i=1e-4, eps_e=80.0, eps_i=40.0,
                         C_m=1e-2, kappa_b=1e-19, E0=1e4, mu_i=2e-3)
    d = s.to_physics(0.9)
    assert set(d) == {"nu", "chi", "beta", "sigma_r", "lam", "eps_r"}
    assert d["nu"] == 0.9
    assert d["sigma_r"] == pytest.approx(10.0) and d["lam"] == pytest.approx(2.0)
    assert d["eps_r"] == pytest.approx(0.5)
    assert d["chi"] == pytest.approx(1e-3) and d["beta"] == pytest.approx(0.708335025504)


# ----------------------------------------------------------- the seed's ranges
def test_seed_quoted_ranges():
    """Seed Sec. IV: a ~ 10 um, mu_e ~ 1e-3, sigma_e ~ 1-10 x 1e-5 S/m, eps_e ~ 80,
    kappa_b ~ 1e-19 J, C_m ~ 1e-2 F/m^2 give E0 = sqrt(beta sigma_e mu_e /
    (a C_m eps_e eps0)) ~ 0.1-1 kV/cm for the paper's beta values, and the
    paper's chi = 0.01 'seems to be a little high'.  Sec. II: t_c ~ 1e-3 s,
    t_h ~ 1e-3 s, t_b ~ 10 s, charge relaxation and Maxwell-Wagner times
    ~ 1e-5 s, much smaller than the others."""
    lo, hi = seed_typical(sigma_e=1e-5), seed_typical(sigma_e=1e-4)
    # E0 for beta in {0.75, 2, 4.6} over the sigma_e range: 0.103 .. 0.806 kV/cm
    fields = [s.field_for_beta(b) / kv_per_cm(1.0) for s in (lo, hi) for b in (0.75, 2.0, 4.6)]
    assert min(fields) == pytest.approx(0.1029, rel=1e-3)
    assert max(fields) == pytest.approx(0.8060, rel=1e-3)
    assert all(0.1 <= f <= 1.0 for f in fields)
    # chi of the typical experiment: 1e-4 .. 1e-3 < 0.01 ("a little high")
    assert hi.chi == pytest.approx(1e-4) and lo.chi == pytest.approx(1e-3)
    assert max(lo.chi, hi.chi) < 0.01
    # time scales
    assert hi.t_c == pytest.approx(1e-3) and lo.t_c == pytest.approx(1e-2)
    assert lo.t_b_seconds == pytest.approx(10.0, rel=1e-14)
    for s in (lo, hi):
        for E0 in (kv_per_cm(0.1), kv_per_cm(1.0)):
            t_h = s.replace(E0=E0).t_h_seconds
            assert 1e-4 < t_h < 2e-2  # 1.4e-2 s at 0.1 kV/cm, 1.4e-4 s at 1 kV/cm
            # t_h in units of t_c is 1/beta
            assert t_h / s.t_c == pytest.approx(1.0 / s.replace(E0=E0).beta, rel=1e-13)
        assert s.t_b_seconds / s.t_c == pytest.approx(1.0 / s.chi, rel=1e-13)
        assert 5e-6 < s.charge_relaxation_seconds < 1e-4
        assert s.charge_relaxation_seconds < 0.02 * s.t_c
        assert s.maxwell_wagner_seconds < 0.02 * s.t_c
    # the beta range at 0.1-1 kV/cm covers the paper's betas 0.75 .. 4.6
    betas = [s.replace(E0=kv_per_cm(e)).beta for s in (lo, hi) for e in (0.1, 1.0)]
    assert min(betas) < 0.75 and max(betas) > 4.6


def test_paper_json_dimensional_example():
    ex = reference.load()["dimensional_example"]
    for sigma_e in ex["sigma_e_S_per_m"]:
        for E0_kv in ex["E0_kV_per_cm"]:
            s = DimensionalSetup.from_dict({
                "a_m": ex["a_m"], "mu_e_Pa_s": ex["mu_e_Pa_s"], "sigma_e_S_per_m": sigma_e,
                "eps_e": ex["eps_e"], "kappa_b_J": ex["kappa_b_J"], "C_m_F_per_m2": ex["C_m_F_per_m2"],
                "E0_kV_per_cm": E0_kv, "sigma_r": 0.1, "eps_r": 1.0,
            })
            assert s == seed_typical(sigma_e=sigma_e, E0=kv_per_cm(E0_kv))
            assert s.t_c == pytest.approx(1e-7 / sigma_e, rel=1e-14)
            assert s.chi == pytest.approx(1e-21 / (1e-13 * sigma_e), rel=1e-13)
            assert s.beta == pytest.approx(7.08335025504e-17 * (E0_kv * 1e5) ** 2 / (1e-3 * sigma_e), rel=1e-10)
            # E0_formula in paper.json
            assert s.field_for_beta(s.beta) == pytest.approx(E0_kv * 1e5, rel=1e-13)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("name", ["a", "mu_e", "sigma_e", "sigma_i", "eps_e", "eps_i", "C_m", "kappa_b",
                                  "E0", "mu_i"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_positivity_errors(name, bad):
    kw = setup_for().to_dict()
    kw[name] = bad
    with pytest.raises(ValueError) as info:
        DimensionalSetup(**kw)
    assert name in str(info.value) and "positive" in str(info.value)


def test_frozen_and_mu_i_default():
    s = setup_for()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.a = 1.0
    assert s.mu_i is None and s.lam == 1.0
    with pytest.raises(ValueError, match="E0"):
        DimensionalSetup(a=1e-5, mu_e=1e-3, sigma_e=1e-5, sigma_i=1e-6, eps_e=80, eps_i=80,
                         C_m=1e-2, kappa_b=1e-19, E0="1e4")


def test_from_dict_errors():
    base = setup_for().to_dict()
    with pytest.raises(ValueError, match="unknown key 'foo'"):
        DimensionalSetup.from_dict({**base, "foo": 1.0})
    with pytest.raises(ValueError, match="single number"):
        DimensionalSetup.from_dict({**base, "sigma_e": [1e-5, 1e-4]})
    missing = dict(base)
    del missing["kappa_b"]
    with pytest.raises(ValueError, match="missing"):
        DimensionalSetup.from_dict(missing)
    with pytest.raises(ValueError, match="either sigma_i or sigma_r"):
        DimensionalSetup.from_dict({**base, "sigma_r": 0.1})
    with pytest.raises(ValueError, match="given twice"):
        DimensionalSetup.from_dict({**base, "a_m": 1e-5})


# ------------------------------------------------------------ quantity strings (jaxves.quantities)
K_B = 1.380649e-23  # J/K, exact since the 2019 SI


@pytest.mark.parametrize("text, unit, si", [
    ("10 um", "m", 1e-5), ("10 µm", "m", 1e-5), ("0.51 nm", "m", 5.1e-10),
    ("1.2 kV/cm", "V/m", 1.2e5), ("0.168 kV/cm", "V/m", 16800.0),
    ("0.5 uF/cm^2", "F/m^2", 5e-3), ("1 uF/cm**2", "F/m^2", 1e-2),
    ("25 kT", "J", 25 * K_B * 298.15), ("1e-18 J", "J", 1e-18),
    ("100 us", "s", 1e-4), ("5 ms", "s", 5e-3),
    ("1e-3 Pa*s", "Pa*s", 1e-3), ("1 mPa s", "Pa*s", 1e-3),
    ("5 mS/m", "S/m", 5e-3), ("10 uS/m", "S/m", 1e-5),
    ("2 kHz", "Hz", 2e3), ("0.258 V", "V", 0.258),
    ("1.5e9 m^-2", "m^-2", 1.5e9), ("1e9 m^-2 s^-1", "m^-2 s^-1", 1e9), ("80", "1", 80.0),
])
def test_quantity_strings_give_si_values(text, unit, si):
    assert quantities.to_si("[dimensional] x", text, unit) == pytest.approx(si, rel=1e-15)


def test_kT_is_declared_at_one_temperature():
    assert quantities.KT_TEMPERATURE == 298.15
    assert quantities.to_si("kappa_b", "1 kT", "J") == pytest.approx(4.11640e-21, rel=1e-5)  # k_B * 298.15 K
    assert quantities.to_si("kappa_b", "1 kT", "J") == pytest.approx(K_B * quantities.KT_TEMPERATURE, rel=1e-15)


def test_numbers_are_in_the_unit_of_the_key():
    assert quantities.to_si("a", 1e-5, "m") == 1e-5  # SI: unchanged, bitwise
    assert quantities.to_si("a_um", 10, "um") == 10 * 1e-6
    assert quantities.to_si("E0_kV_per_cm", 0.168, "kV/cm") == 0.168 * 1e5
    assert quantities.to_si("width_us", 105000, "us") == 105000 * 1e-6
    assert quantities.to_si("a_um", "1 mm", "um") == pytest.approx(1e-3, rel=1e-15)  # a string's unit wins


@pytest.mark.parametrize("value, unit, message", [
    ("10 kV", "m", "[dimensional] a = '10 kV': has dimension [mass] * [length] ** 2 / [time] ** 3 / [current] "
                   "(a voltage), expected a length (e.g. '10 um')"),
    ("1 m^3", "m", "[dimensional] a = '1 m^3': has dimension [length] ** 3, expected a length (e.g. '10 um')"),
    ("10", "m", "[dimensional] a = '10': has no unit, expected a length (e.g. '10 um')"),
    ("3 furlongz", "V/m", "[dimensional] a = '3 furlongz': unknown unit 'furlongz', expected an electric field "
                          "(e.g. '1.2 kV/cm')"),
    ("10 um (", "m", "[dimensional] a = '10 um (' is not a quantity, expected a length (e.g. '10 um')"),
    ("2 kHz", "s", "[dimensional] a = '2 kHz': has dimension 1 / [time] (a frequency), expected a time (e.g. '100 us')"),
    (True, "m", "[dimensional] a = True must be a number or a quantity string, a length (e.g. '10 um')"),
    ([1e-5], "m", "[dimensional] a = [1e-05] must be a number or a quantity string"),
])
def test_bad_quantities_name_the_key(value, unit, message):
    with pytest.raises(ValueError) as info:
        quantities.to_si("[dimensional] a", value, unit)
    assert str(info.value).startswith(message)


def test_units_cover_every_field():
    assert set(units.UNITS) == {f.name for f in dataclasses.fields(DimensionalSetup)}
    assert {field for field, _ in units.ALIASES.values()} <= set(units.UNITS)


def test_from_dict_takes_quantity_strings():
    s = DimensionalSetup.from_dict({"a": "10 um", "mu_e": "1 mPa*s", "sigma_e": "10 uS/m", "sigma_r": 0.1,
                                    "eps_e": 80, "eps_r": "1", "C_m": "1 uF/cm^2", "kappa_b": "1e-19 J",
                                    "E0": "0.1 kV/cm"})
    typical = seed_typical()
    for name, value in typical.to_dict().items():
        assert getattr(s, name) == (None if value is None else pytest.approx(value, rel=1e-15)), name
    assert DimensionalSetup.from_dict({**typical.to_dict(), "kappa_b": "24.3 kT"}).kappa_b == pytest.approx(
        24.3 * K_B * 298.15, rel=1e-15)
    with pytest.raises(ValueError, match=r"^DimensionalSetup.from_dict: E0 = '1 kV': has dimension .*, expected an "
                                         r"electric field \(e.g. '1.2 kV/cm'\)$"):
        DimensionalSetup.from_dict({**typical.to_dict(), "E0": "1 kV"})
    with pytest.raises(ValueError, match="C_m must be a positive finite number"):  # the field's own check
        DimensionalSetup.from_dict({**typical.to_dict(), "C_m": "-1 uF/cm^2"})
