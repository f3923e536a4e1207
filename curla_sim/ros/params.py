"""A node's ROS parameters declared from a config dataclass (`curla_sim.configtools`).

One parameter per field: its default is the field's, its description the field's
docstring, so the YAML, the node and the core cannot disagree on a default.
"""

from rcl_interfaces.msg import ParameterDescriptor

from curla_sim.configtools import field_docs, param_defaults


def declare_config(node, cls, read_only: bool = False, names=None) -> dict:
    """Declare the fields of `cls` (or only `names`) as parameters; return {name: value}.

    `read_only`: fixed at start (a set-parameters request is refused by rclpy).
    """
    defaults, docs = param_defaults(cls), field_docs(cls)
    names = tuple(defaults) if names is None else tuple(names)
    for name in names:
        node.declare_parameter(name, defaults[name], ParameterDescriptor(
            description=docs.get(name, ''), read_only=read_only))
    return {name: node.get_parameter(name).value for name in names}


def config_from_node(node, cls, read_only: bool = False):
    """`cls` built from its parameters, declared with `declare_config`."""
    return cls(**declare_config(node, cls, read_only))
