"""Dimensional <-> dimensionless conversion (the dimensionless model of Sec. II of the seed paper).

Scales
------
* length: a, the radius of the sphere of equal volume, a = (3 V / 4 pi)^(1/3)
* time: t_c = a C_m / sigma_e (membrane charging time scale)
* potential: E0 a (a dimensionless TMP phi_m is phi_m * E0 * a volts)
* stress: mu_e / t_c; velocity a / t_c

Dimensionless groups
--------------------
* beta = a C_m eps_e eps0 E0^2 / (sigma_e mu_e)   (= 1/t_h, field strength)
* chi = C_m kappa_b / (sigma_e mu_e a^2)          (= 1/t_b, bending rigidity)
* sigma_r = sigma_i / sigma_e, lam = mu_i / mu_e, eps_r = eps_i / eps_e
* t_m = 1/2 + 1/sigma_r (charging time of a spherical capacitor, in t_c)

All inputs are SI (``UNITS``): a [m], mu [Pa s], sigma [S/m], eps relative permittivities
(dimensionless, e.g. 80 for water), C_m [F/m^2], kappa_b [J], E0 [V/m].
Use :func:`kv_per_cm`, :func:`microseconds`, :func:`micrometers` for the usual
laboratory units, or ``DimensionalSetup.from_dict`` with quantity strings ('10 um',
'0.168 kV/cm'; ``jaxves.quantities``).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

from .quantities import to_si

__all__ = [
    "EPS0",
    "UNITS",
    "ALIASES",
    "RATIOS",
    "DimensionalSetup",
    "kv_per_cm",
    "microseconds",
    "milliseconds",
    "micrometers",
    "seed_typical",
]

#: vacuum permittivity [F/m] (CODATA 2022)
EPS0 = 8.8541878188e-12


def kv_per_cm(x):
    """Field in kV/cm -> V/m (1 kV/cm = 1e5 V/m)."""
    return x * 1.0e5


def microseconds(x):
    """Time in microseconds -> seconds."""
    return x * 1.0e-6


def milliseconds(x):
    """Time in milliseconds -> seconds."""
    return x * 1.0e-3


def micrometers(x):
    """Length in micrometres -> metres."""
    return x * 1.0e-6


_REQUIRED = ("a", "mu_e", "sigma_e", "sigma_i", "eps_e", "eps_i", "C_m", "kappa_b", "E0")

#: SI unit of every field (a number under the field's name is in it; ``jaxves.quantities``)
UNITS = {"a": "m", "mu_e": "Pa*s", "mu_i": "Pa*s", "sigma_e": "S/m", "sigma_i": "S/m", "eps_e": "1", "eps_i": "1",
         "C_m": "F/m^2", "kappa_b": "J", "E0": "V/m"}
#: alternative keys for from_dict: key -> (field, unit of a number under the key)
ALIASES = {
    "a_m": ("a", "m"),
    "a_um": ("a", "um"),
    "mu_e_Pa_s": ("mu_e", "Pa*s"),
    "mu_i_Pa_s": ("mu_i", "Pa*s"),
    "sigma_e_S_per_m": ("sigma_e", "S/m"),
    "sigma_i_S_per_m": ("sigma_i", "S/m"),
    "kappa_b_J": ("kappa_b", "J"),
    "C_m_F_per_m2": ("C_m", "F/m^2"),
    "E0_V_per_m": ("E0", "V/m"),
    "E0_kV_per_cm": ("E0", "kV/cm"),
}
#: ratio keys for from_dict: ratio -> (field, reference field)
RATIOS = {"sigma_r": ("sigma_i", "sigma_e"), "eps_r": ("eps_i", "eps_e"), "lam": ("mu_i", "mu_e")}


def _is_plain_number(x) -> bool:
    try:
        float(x)
    except Exception:  # tracers, arrays with more than one element, strings ...
        return False
    return not hasattr(x, "shape") or getattr(x, "shape", ()) == ()


@dataclasses.dataclass(frozen=True)
class DimensionalSetup:
    """A vesicle experiment in SI units.

    a: equivalent radius [m]; mu_e, mu_i: outer/inner viscosity [Pa s]
    (mu_i=None means mu_i = mu_e, lam = 1); sigma_e, sigma_i: outer/inner
    conductivity [S/m]; eps_e, eps_i: outer/inner relative permittivity [-];
    C_m: membrane capacitance [F/m^2]; kappa_b: bending modulus [J];
    E0: applied field amplitude [V/m].

    Every parameter must be positive and finite (ValueError naming it).
    """

    a: float
    mu_e: float
    sigma_e: float
    sigma_i: float
    eps_e: float
    eps_i: float
    C_m: float
    kappa_b: float
    E0: float
    mu_i: float | None = None

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.name == "mu_i":
                continue
            if isinstance(value, (str, bytes, bool)) or value is None:
                raise ValueError(
                    f"DimensionalSetup: {f.name} must be a positive finite number, got {value!r}"
                )
            if not _is_plain_number(value):
                continue  # arrays / tracers: left unchecked (differentiable use)
            v = float(value)
            if not math.isfinite(v) or v <= 0:
                raise ValueError(
                    f"DimensionalSetup: {f.name} must be a positive finite number (valid range "
                    f"(0, inf)), got {value!r}"
                )
            object.__setattr__(self, f.name, v)

    # -- scales -------------------------------------------------------------------
    @property
    def mu_i_value(self):
        """mu_i, with None meaning mu_e."""
        return self.mu_e if self.mu_i is None else self.mu_i

    @property
    def t_c(self):
        """Time scale a C_m / sigma_e [s]."""
        return self.a * self.C_m / self.sigma_e

    @property
    def potential_scale(self):
        """Volts per unit dimensionless potential / TMP: E0 a [V]."""
        return self.E0 * self.a

    @property
    def stress_scale(self):
        """Stress scale mu_e / t_c [Pa]."""
        return self.mu_e / self.t_c

    @property
    def velocity_scale(self):
        """Velocity scale a / t_c [m/s]."""
        return self.a / self.t_c

    # -- dimensionless groups -------------------------------------------------------
    @property
    def beta(self):
        """Field strength a C_m eps_e eps0 E0^2 / (sigma_e mu_e)."""
        return self.a * self.C_m * self.eps_e * EPS0 * self.E0**2 / (self.sigma_e * self.mu_e)

    @property
    def chi(self):
        """Bending rigidity C_m kappa_b / (sigma_e mu_e a^2)."""
        return self.C_m * self.kappa_b / (self.sigma_e * self.mu_e * self.a**2)

    @property
    def sigma_r(self):
        """sigma_i / sigma_e."""
        return self.sigma_i / self.sigma_e

    @property
    def eps_r(self):
        """eps_i / eps_e."""
        return self.eps_i / self.eps_e

    @property
    def lam(self):
        """mu_i / mu_e (1 when mu_i is None)."""
        return self.mu_i_value / self.mu_e

    @property
    def capillary_number(self):
        """Electric capillary number Ca_E = beta / chi = eps_e eps0 E0^2 a^3 / kappa_b."""
        return self.beta / self.chi

    @property
    def t_m(self):
        """Dimensionless membrane charging time 1/2 + 1/sigma_r."""
        return 0.5 + 1.0 / self.sigma_r

    # -- dimensional time scales of the seed (Sec. II) -------------------------------
    @property
    def t_m_seconds(self):
        """Charging time of a spherical capacitor t_c (1/2 + sigma_e/sigma_i) [s]."""
        return self.t_c * self.t_m

    @property
    def t_h_seconds(self):
        """Electrohydrodynamic time mu_e / (eps_e eps0 E0^2) [s]."""
        return self.mu_e / (self.eps_e * EPS0 * self.E0**2)

    @property
    def t_b_seconds(self):
        """Bending time mu_e a^3 / kappa_b [s]."""
        return self.mu_e * self.a**3 / self.kappa_b

    @property
    def charge_relaxation_seconds(self):
        """Bulk charge relaxation time eps_e eps0 / sigma_e [s] (neglected by the model)."""
        return self.eps_e * EPS0 / self.sigma_e

    @property
    def maxwell_wagner_seconds(self):
        """Maxwell-Wagner time eps0 (2 eps_e + eps_i) / (2 sigma_e + sigma_i) [s] (neglected)."""
        return EPS0 * (2.0 * self.eps_e + self.eps_i) / (2.0 * self.sigma_e + self.sigma_i)

    # -- conversions -------------------------------------------------------------------
    def to_physics(self, nu) -> dict:
        """Keyword arguments for jaxves.Physics: dict(nu, chi, beta, sigma_r, lam, eps_r)."""
        return dict(nu=nu, chi=self.chi, beta=self.beta, sigma_r=self.sigma_r, lam=self.lam,
                    eps_r=self.eps_r)

    def time_to_seconds(self, t):
        """Dimensionless time -> seconds (t * t_c); works on arrays."""
        return t * self.t_c

    def seconds_to_time(self, s):
        """Seconds -> dimensionless time (s / t_c); works on arrays."""
        return s / self.t_c

    def tmp_to_volts(self, phi_m):
        """Dimensionless potential / TMP -> volts (phi_m * E0 * a)."""
        return phi_m * self.potential_scale

    def volts_to_tmp(self, volts):
        """Volts -> dimensionless potential / TMP."""
        return volts / self.potential_scale

    def stress_to_pascal(self, tau):
        """Dimensionless stress -> Pa (tau * mu_e / t_c)."""
        return tau * self.stress_scale

    def length_to_meters(self, x):
        """Dimensionless length -> m (x * a)."""
        return x * self.a

    def field_for_beta(self, beta):
        """E0 [V/m] giving this beta with the other parameters (seed, Sec. IV):
        E0 = sqrt(beta sigma_e mu_e / (a C_m eps_e eps0))."""
        return (beta * self.sigma_e * self.mu_e / (self.a * self.C_m * self.eps_e * EPS0)) ** 0.5

    def with_beta(self, beta) -> "DimensionalSetup":
        """Copy with E0 set so that the dimensionless field strength is beta."""
        return dataclasses.replace(self, E0=self.field_for_beta(beta))

    def replace(self, **changes) -> "DimensionalSetup":
        """dataclasses.replace shortcut."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain dict of the SI fields (round trips through from_dict)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DimensionalSetup":
        """Build from a mapping of numbers or quantity strings.

        Keys: the field names (a number is SI: ``UNITS``), or the unit-suffixed names of
        paper.json's dimensional_example (``ALIASES``: a_um, E0_kV_per_cm, ...: a number is in
        the suffix's unit). Any key takes a quantity string of its dimension instead ('10 um',
        '0.5 uF/cm^2', '25 kT'; ``jaxves.quantities.to_si``). The ratios sigma_r, eps_r, lam may
        replace sigma_i, eps_i, mu_i. Unknown keys, duplicated quantities, lists (ranges), wrong
        dimensions and missing fields raise ValueError naming the key.
        """
        out: dict[str, Any] = {}
        ratios: dict[str, Any] = {}
        for key, value in d.items():
            if key in UNITS:
                name, unit = key, UNITS[key]
            elif key in ALIASES:
                name, unit = ALIASES[key]
            elif key in RATIOS:
                name, unit = None, "1"
            else:
                valid = sorted(set(UNITS) | set(ALIASES) | set(RATIOS))
                raise ValueError(f"DimensionalSetup.from_dict: unknown key {key!r}; valid keys: {valid}")
            if isinstance(value, (list, tuple)):
                raise ValueError(
                    f"DimensionalSetup.from_dict: {key} must be a single number, got {value!r} "
                    "(pick one value of a quoted range)"
                )
            try:
                si = None if value is None else to_si(key, value, unit)
            except ValueError as e:
                raise ValueError(f"DimensionalSetup.from_dict: {e}") from None
            if name is None:
                ratios[key] = si
            elif name in out:
                raise ValueError(f"DimensionalSetup.from_dict: {name} given twice (key {key!r})")
            else:
                out[name] = si
        for key, value in ratios.items():
            target, ref = RATIOS[key]
            if target in out and out[target] is not None:
                raise ValueError(f"DimensionalSetup.from_dict: give either {target} or {key}, not both")
            if ref not in out:
                raise ValueError(f"DimensionalSetup.from_dict: {key} needs {ref}")
            out[target] = value * out[ref]
        missing = [n for n in _REQUIRED if n not in out]
        if missing:
            raise ValueError(f"DimensionalSetup.from_dict: missing {missing}")
        return cls(**out)


def seed_typical(sigma_e: float = 1.0e-5, E0: float = 1.0e4, sigma_r: float = 0.1,
                 eps_r: float = 1.0, lam: float = 1.0) -> DimensionalSetup:
    """The seed's 'typical experiment' (Sec. IV): a = 10 um, mu_e = 1e-3 Pa s,
    sigma_e = 1e-5 .. 1e-4 S/m, eps_e = 80, kappa_b = 1e-19 J, C_m = 1e-2 F/m^2,
    E0 = 0.1 .. 1 kV/cm (defaults: lowest sigma_e, 0.1 kV/cm), with the
    paper's ratios sigma_r = 0.1, eps_r = 1, lam = 1."""
    return DimensionalSetup(a=10e-6, mu_e=1e-3, sigma_e=sigma_e, sigma_i=sigma_r * sigma_e,
                            eps_e=80.0, eps_i=eps_r * 80.0, C_m=1e-2, kappa_b=1e-19, E0=E0,
                            mu_i=None if lam == 1.0 else lam * 1e-3)
