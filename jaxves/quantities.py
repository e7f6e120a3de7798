"""Physical quantities at the input: a number in a key's unit, or a quantity string such as
'10 um', '1.2 kV/cm', '0.5 uF/cm^2', '25 kT', '100 us', '1e-3 Pa*s', '5 mS/m', '2 kHz', as an SI float.

Every string goes through one pint ``UnitRegistry`` (pint's definitions: SI prefixes, 'u' and
'µ' for micro, '^' for powers), which also defines the thermal energy ``kT`` at
``KT_TEMPERATURE``. A string's unit wins over the unit a key's name implies (``a_um = "1 mm"``
is 1 mm); its dimension must be the key's (ValueError naming the key otherwise). Used by
``jaxves.units.DimensionalSetup.from_dict`` and the configuration reader (``jaxves.cli``).
"""
from __future__ import annotations

import functools
import numbers

__all__ = ["KT_TEMPERATURE", "DIMENSIONS", "to_si", "si_factor"]

#: temperature [K] of the energy unit kT: the IUPAC standard ambient temperature (SATP, 25 degC;
#: IUPAC Gold Book, "standard ambient temperature and pressure"), the reference temperature of
#: thermodynamic tables. Vesicle experiments run at room temperature, 20-25 degC, where kT differs
#: from this by under 2 %: 1 kT = k_B * 298.15 K = 4.116e-21 J (k_B exact since the 2019 SI)
KT_TEMPERATURE = 298.15

#: the dimensions the inputs have, for messages: SI unit -> (what it is, an example)
DIMENSIONS = {
    "m": ("a length", "10 um"),
    "s": ("a time", "100 us"),
    "Hz": ("a frequency", "2 kHz"),
    "V": ("a voltage", "0.258 V"),
    "V/m": ("an electric field", "1.2 kV/cm"),
    "Pa*s": ("a viscosity", "1e-3 Pa*s"),
    "S/m": ("a conductivity", "5 mS/m"),
    "F/m^2": ("a capacitance per area", "0.5 uF/cm^2"),
    "J": ("an energy", "25 kT"),
    "m^-2": ("a number per area", "1.5e9 m^-2"),
    "m^-2 s^-1": ("a rate per area", "1e9 m^-2 s^-1"),
    "1": ("a dimensionless number", "80"),
}


@functools.cache
def registry():
    """The one pint UnitRegistry (built on first use: importing pint costs ~0.5 s)."""
    import pint

    ureg = pint.UnitRegistry()
    ureg.define(f"kT = boltzmann_constant * {KT_TEMPERATURE!r} * kelvin")
    return ureg


@functools.cache
def _dimensionality(unit: str):
    return registry().Quantity(1.0, unit).dimensionality


@functools.cache
def si_factor(unit: str) -> float:
    """The SI value of one ``unit`` (1e-6 for 'um', 1e5 for 'kV/cm')."""
    return float(registry().Quantity(1.0, unit).to_base_units().magnitude)


def _name(dimensionality):
    """(what it is, an example) of a dimensionality in DIMENSIONS, or None."""
    return next((named for si, named in DIMENSIONS.items() if _dimensionality(si) == dimensionality), None)


def _expected(unit: str) -> str:
    """'a length (e.g. '10 um')' for the dimension of ``unit``."""
    named = _name(_dimensionality(unit))
    return f"{named[0]} (e.g. {named[1]!r})" if named else f"a quantity in {unit}"


def to_si(label: str, value, unit: str) -> float:
    """``value`` as an SI float: a number is in ``unit`` (e.g. 'um' for a key a_um, 'm' for a);
    a string is a quantity of unit's dimension ('10 um'). ValueError naming ``label`` (the key,
    e.g. '[dimensional] a') for anything else: an unknown unit, another dimension, no unit where
    ``unit`` has one, a value that is neither a number nor a string."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, str)):
        raise ValueError(f"{label} = {value!r} must be a number or a quantity string, {_expected(unit)}")
    if not isinstance(value, str):
        return float(value) * si_factor(unit)
    import pint

    try:
        quantity = registry().Quantity(value)
    except pint.UndefinedUnitError as e:
        raise ValueError(f"{label} = {value!r}: unknown unit {', '.join(map(repr, e.unit_names))}, expected "
                         f"{_expected(unit)}") from None
    except Exception:  # the tokenizer's and parser's errors (unbalanced brackets, a trailing '/', ...)
        raise ValueError(f"{label} = {value!r} is not a quantity, expected {_expected(unit)}") from None
    if quantity.dimensionality != _dimensionality(unit):
        named = _name(quantity.dimensionality)
        has = ("has no unit" if quantity.dimensionless else
               f"has dimension {quantity.dimensionality}" + (f" ({named[0]})" if named else ""))
        raise ValueError(f"{label} = {value!r}: {has}, expected {_expected(unit)}")
    return float(quantity.to_base_units().magnitude)
