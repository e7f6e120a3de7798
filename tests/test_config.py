"""The valid values of Physics and Numerics are declared once (jaxves.config.RANGES, CHOICES) and the
constructors, the configuration-file reader and the command line all apply them."""
import math
import re

import pytest

import jaxves
from jaxves import cli, config
from jaxves._checks import format_interval

PHYSICS = set(config.PHYSICS_FIELDS)


def _outside(name):
    """A value just outside each finite end of the field's range (the end itself where it is open)."""
    low, high, low_open, high_open = config.RANGES[name]
    values = []
    if math.isfinite(low):
        values.append(low if low_open else low - (1 if config.FIELD_TYPES[name] is int else 1e-3))
    if math.isfinite(high):
        values.append(high if high_open else high + (1 if config.FIELD_TYPES[name] is int else 1e-3))
    return values


def test_every_field_has_a_declared_range_or_choices():
    for name, kind in config.FIELD_TYPES.items():
        assert (name in config.RANGES) != (name in config.CHOICES) or kind is bool, name
    assert set(config.RANGES) | set(config.CHOICES) <= set(config.FIELD_TYPES)
    assert config.CHOICES["scheme"] == config.SCHEMES and config.CHOICES["symmetry"] == config.SYMMETRIES


@pytest.mark.parametrize("name", sorted(config.RANGES))
def test_constructors_and_config_files_reject_the_same_values(name):
    interval = format_interval(*config.RANGES[name])
    section = "physics" if name in PHYSICS else "numerics"
    make = jaxves.Physics if name in PHYSICS else jaxves.Numerics
    for value in _outside(name):
        with pytest.raises(ValueError, match=f"{name} = .* is outside the valid range {re.escape(interval)}"):
            make(**{name: value})
        data = {section: {name: value}, "run": {"t_end": 1.0}}
        with pytest.raises(cli.ConfigError) as info:
            cli.spec_from_config(data)
        assert str(info.value).startswith(f"[{section}] {name} = ") and str(info.value).endswith(
            f"is outside the valid range {interval}")


def test_n_is_a_multiple_and_choices_are_checked_everywhere():
    with pytest.raises(ValueError, match=f"n = 10 must be a multiple of {config.N_MULTIPLE}"):
        jaxves.Numerics(n=10)
    with pytest.raises(cli.ConfigError, match=r"\[numerics\] n = 10 must be a multiple of 4 in \[8, inf\)"):
        cli.spec_from_config({"numerics": {"n": 10}, "run": {"t_end": 1.0}})
    with pytest.raises(cli.ConfigError, match=r"\[numerics\] nodes_per_panel = 3 is not one of 1, 2, 4"):
        cli.spec_from_config({"numerics": {"nodes_per_panel": 3}, "run": {"t_end": 1.0}})
    with pytest.raises(cli.ConfigError, match=r"\[numerics\] reparametrize = 1 must be true or false"):
        cli.spec_from_config({"numerics": {"reparametrize": 1}, "run": {"t_end": 1.0}})
    parser = cli.build_parser()
    for command in (["run", "up-2tm", "--out", "x"], ["sweep", "--out", "x.nc"]):
        action = next(a for a in parser._subparsers._group_actions[0].choices[command[0]]._actions
                      if a.dest == "scheme")
        assert tuple(action.choices) == config.SCHEMES
        assert parser.parse_args(command + ["--n", "16"]).n == 16


def test_physics_accepts_arrays_and_tracers():
    import jax
    import jax.numpy as jnp

    assert jaxves.Physics(beta=jnp.asarray([0.5, 2.0])).beta.shape == (2,)
    with pytest.raises(ValueError, match="beta = .* is outside the valid range"):
        jaxves.Physics(beta=jnp.asarray([0.5, -2.0]))
    assert float(jax.jit(lambda b: jaxves.Physics(beta=b).beta)(3.0)) == 3.0  # tracers are not checked
