from dataclasses import dataclass
from enum import Enum

import pytest

from curla_agent.errors import ConfigError as AgentConfigError
from curla_agent.errors import CurlaAgentError
from curla_agent.online import AgentMode
from curla_sim.configtools import (
    coerce_fields,
    config_from_dict,
    field_docs,
    param_defaults,
    parse_enum,
    section_config,
)
from curla_sim.errors import InvalidConfig


class Colour(Enum):
    RED = 'red'
    DARK_BLUE = 'dark_blue'


@dataclass(frozen=True)
class Paint:
    colour: Colour = Colour.RED
    """What it looks like."""
    layers: tuple[int, ...] = (1, 2)
    """Coats, bottom first."""

    def __post_init__(self):
        coerce_fields(self)


@pytest.mark.unit
def test_parse_enum_takes_members_values_and_any_case_and_lists_the_valid_ones():
    assert parse_enum(Colour, Colour.RED) is Colour.RED
    assert parse_enum(Colour, 'dark_blue') is parse_enum(Colour, ' DARK_BLUE') is Colour.DARK_BLUE
    with pytest.raises(InvalidConfig, match="Colour: unknown value 'green'; valid: 'red', "
                                            "'dark_blue'"):
        parse_enum(Colour, 'green')


@pytest.mark.unit
def test_errors_are_the_config_error_of_the_package_that_defines_the_class():
    with pytest.raises(AgentConfigError) as err:
        parse_enum(AgentMode, 'explore')
    assert isinstance(err.value, CurlaAgentError) and isinstance(err.value, InvalidConfig)


@pytest.mark.unit
def test_dicts_and_sections_build_the_same_config_as_code():
    assert config_from_dict(Paint, {'colour': 'dark_blue', 'layers': [3]}) == Paint(
        Colour.DARK_BLUE, (3,))
    with pytest.raises(InvalidConfig, match=r"Paint: unknown keys \['color'\]; valid: "
                                            r"\['colour', 'layers'\]"):
        config_from_dict(Paint, {'color': 'red'})
    assert section_config(Paint, {'layers': [4], 'other_node_key': 1}) == Paint(layers=(4,))


@pytest.mark.unit
def test_parameter_defaults_and_descriptions_come_from_the_fields():
    assert param_defaults(Paint) == {'colour': 'red', 'layers': [1, 2]}
    assert field_docs(Paint) == {'colour': 'What it looks like.', 'layers': 'Coats, bottom first.'}
