"""The one config toolkit of every package: enums, dicts and parameters <-> config dataclasses.

House rule: one frozen dataclass per component, defaults and a one-line docstring per field,
checked in `__post_init__`. Strings become objects only at the edge: `parse_enum` for one
value, `coerce_fields` in `__post_init__` for a whole config, `config_from_dict` for a dict
(JSON, YAML, a checkpoint), `section_config` for a node's parameter section. The nodes
declare their ROS parameters from the same fields (`curla_sim.ros.params`).

It lives in curla_sim, the bottom package, so the agent and the trainer can use it. Its
errors are the ConfigError of the package that defines the class in question, so a bad
agent mode is a CurlaAgentError like every other agent error.
"""

import array
import ast
import functools
import importlib
import inspect
import textwrap
import typing
from dataclasses import MISSING, asdict, fields
from enum import Enum

from curla_sim.errors import InvalidConfig


def config_error(cls: type) -> type[InvalidConfig]:
    """The ConfigError of the package that defines `cls` (InvalidConfig outside ours)."""
    package = cls.__module__.partition('.')[0]
    try:
        error = importlib.import_module(f'{package}.errors').ConfigError
    except (ImportError, AttributeError):
        return InvalidConfig
    return error if issubclass(error, InvalidConfig) else InvalidConfig


def parse_enum(enum_cls: type[Enum], value):
    """The member of `enum_cls` named by `value` (its value, any case) or the member itself.

    The error lists the valid names, so a typo on the command line or in YAML says what
    would have been accepted.
    """
    if isinstance(value, enum_cls):
        return value
    try:
        return enum_cls(value)
    except ValueError:
        pass
    if isinstance(value, str):
        try:
            return enum_cls(value.strip().lower())
        except ValueError:
            pass
    valid = ', '.join(repr(m.value) for m in enum_cls)
    raise config_error(enum_cls)(
        f'{enum_cls.__name__}: unknown value {value!r}; valid: {valid}') from None


def _enum_type(tp) -> type[Enum] | None:
    return tp if isinstance(tp, type) and issubclass(tp, Enum) else None


def _is_tuple(tp) -> bool:
    return tp is tuple or typing.get_origin(tp) is tuple


def coerce_fields(config) -> None:
    """In a frozen dataclass's `__post_init__`: enum fields from their names, arrays to tuples.

    So a config built from JSON, YAML or ROS parameters equals the one built in code.
    """
    for f in fields(config):
        value = getattr(config, f.name)
        enum_cls = _enum_type(f.type)
        if enum_cls is not None:
            object.__setattr__(config, f.name, parse_enum(enum_cls, value))
        elif _is_tuple(f.type) and isinstance(value, list | array.array):
            object.__setattr__(config, f.name, tuple(value))


def check(cls: type, checks) -> None:
    """Raise the ConfigError of `cls` with the message of the first failed (ok, message)."""
    for ok, message in checks:
        if not ok:
            raise config_error(cls)(message)


def config_to_dict(config) -> dict:
    """A config dataclass as a plain dict, enum fields as their string values."""
    return {k: v.value if isinstance(v, Enum) else v for k, v in asdict(config).items()}


def _param_value(value):
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, tuple):
        return [_param_value(v) for v in value]
    return value


def config_from_dict(cls, data: dict):
    """Inverse of `config_to_dict`; unknown keys raise the ConfigError listing the valid ones.

    Enum names and lists arrive as such; the dataclass's own `__post_init__` (with
    `coerce_fields`) turns them back.
    """
    valid = {f.name for f in fields(cls)}
    unknown = set(data) - valid
    if unknown:
        raise config_error(cls)(
            f'{cls.__name__}: unknown keys {sorted(unknown)}; valid: {sorted(valid)}')
    return cls(**data)


def section_config(cls, section: dict):
    """`cls` from the keys of a node's parameter section that are its fields (defaults else).

    A section holds the parameters of several components of one node, so keys of the
    others are not an error here; `config_from_dict` is the strict reader.
    """
    names = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in section.items() if k in names})


def field_defaults(cls) -> dict:
    """Each field's default (its default_factory called), in declaration order."""
    out = {}
    for f in fields(cls):
        if f.default is not MISSING:
            out[f.name] = f.default
        elif f.default_factory is not MISSING:
            out[f.name] = f.default_factory()
    return out


def param_defaults(cls) -> dict:
    """Field defaults as ROS parameter values (enums as names, tuples as lists)."""
    return {name: _param_value(value) for name, value in field_defaults(cls).items()}


@functools.cache
def field_docs(cls) -> dict[str, str]:
    """The one-line docstring under each field of a dataclass ({} when no source)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body
    docs = {}
    for node, following in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)):
            docs[node.target.id] = ' '.join(following.value.value.split())
    return docs
