"""How a node declares its parameters: defaults from config/*.yaml, descriptors, start errors."""

from __future__ import annotations

import dataclasses

import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

from emps_control.config import load_config

PARAMETER_ERRORS = (InvalidParameterTypeException, InvalidParameterValueException)


class NodeStartError(RuntimeError):
    """The node cannot start with these parameters; the message is meant for the user."""


@dataclasses.dataclass(frozen=True)
class Spec:
    """How one parameter is declared: meaning with unit, range, whether it needs a restart."""

    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = True
    constraints: str = ""


def node_defaults(config: str, node_name: str, specs: dict, error: type[Exception]) -> dict:
    """Return the defaults of ``node_name`` from ``config/<config>.yaml``; ``error`` if unusable.

    The parameter files are the defaults' one source of truth: a missing or broken file, or a
    stale one (an older install) that lacks a parameter the node declares, is a clear error at
    start, not a traceback or a node with parameters missing.
    """
    try:
        defaults = load_config(config, node_name)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise error(f"cannot read config/{config}.yaml: {exc}") from None
    missing = sorted(set(specs) - set(defaults))
    if missing:
        raise error(f"config/{config}.yaml has no {', '.join(missing)} for node {node_name}")
    return defaults


def _as_double(parameter: Parameter) -> Parameter:
    """Retype an integer value of a floating-point parameter as that double (1 -> 1.0)."""
    if parameter.type_ is Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    return parameter


def declare_parameters(node, defaults: dict, specs: dict, fallback: Spec) -> None:
    """Declare each ``name: default`` with the descriptor of its spec (``fallback`` if none).

    The range follows the default's type (integer or floating point; none for bools); an
    integer default of a floating-point range is declared as a float, so that a YAML ``1``
    does not make the parameter an integer. An integer given for a floating-point parameter,
    as people type it (``-p x:=1``, ``x: 1`` in a ``--params-file``, ``ros2 param set N x 1``),
    is taken as that double, then range-checked like any other value.
    """
    # One pre-set callback per node: rclpy hands each registered one the original list and
    # concatenates their results, so a second callback would add the unconverted value again.
    doubles = getattr(node, "_emps_double_parameters", None)
    first_call = doubles is None
    if first_call:
        doubles = node._emps_double_parameters = set()
    # rclpy keeps the command line's and the files' values in _parameter_overrides and has no
    # public way to retype one before declare_parameter rejects it as the wrong type.
    overrides = getattr(node, "_parameter_overrides", {})
    for name, default in defaults.items():
        spec = specs.get(name, fallback)
        if isinstance(spec.low, float) and isinstance(default, int) \
                and not isinstance(default, bool):
            default = float(default)
        if isinstance(default, float):
            doubles.add(name)
            if name in overrides:
                overrides[name] = _as_double(overrides[name])
        descriptor = ParameterDescriptor(description=spec.description,
                                         read_only=spec.read_only,
                                         additional_constraints=spec.constraints)
        if spec.low is not None and not isinstance(default, bool):
            if isinstance(default, int):
                descriptor.integer_range = [IntegerRange(from_value=int(spec.low),
                                                         to_value=int(spec.high), step=0)]
            elif isinstance(default, float):
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
        node.declare_parameter(name, default, descriptor)
    if first_call:
        node.add_pre_set_parameters_callback(
            lambda parameters: [_as_double(p) if p.name in doubles else p for p in parameters])


AUTOACTIVATE = Spec("Configure and activate at start, so that `ros2 run` and the launch file "
                    "give a working node; false: wait for `ros2 lifecycle set` (bool)")
