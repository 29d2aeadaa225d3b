"""How a node declares its parameters: values from config/*.yaml, rules from its schema.

The schema (emps_control.config.node_schema) gives each parameter's descriptor (description,
read_only, range, the validators in words as additional_constraints) and is checked again in
an on-set callback, so a value the descriptor's range cannot refuse (a strict bound, a string
of the wrong choice) is refused with the message the offline tools give for it. The node
applies accepted changes in a post-set callback, as rclpy's parameter demos do.
"""

from __future__ import annotations

import math

import yaml
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

from emps_control.config import NODES, load_config
from emps_plant_sim.checks import ParameterError
from emps_plant_sim.parameter_schema import Rule, Schema

PARAMETER_ERRORS = (InvalidParameterTypeException, InvalidParameterValueException)
_INT64 = 2**63 - 1


class NodeStartError(RuntimeError):
    """The node cannot start with these parameters; the message is meant for the user."""


def node_defaults(schema: Schema, error: type[Exception]) -> dict:
    """Return the values of ``schema``'s node from its config file; ``error`` if unusable.

    The parameter files hold the values, the schema the parameters: a missing or broken file,
    or one that lacks a parameter of the schema or has one the schema does not know (an older
    install, a typo) is a clear error at start, not a traceback or a node with parameters
    missing.
    """
    config = NODES[schema.node]
    try:
        defaults = load_config(config, schema.node)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise error(f"cannot read config/{config}.yaml: {exc}") from None
    missing = [name for name in schema.rules if name not in defaults]
    if missing:
        raise error(f"config/{config}.yaml has no {', '.join(missing)} for node {schema.node}")
    unknown = sorted(set(defaults) - set(schema.rules))
    if unknown:
        raise error(f"config/{config}.yaml: {', '.join(unknown)} is no parameter of node "
                    f"{schema.node}")
    return defaults


def descriptor(rule: Rule, interval: tuple | None = None) -> ParameterDescriptor:
    """Return the descriptor of ``rule``: the schema's range, or ``interval`` if given."""
    result = ParameterDescriptor(description=rule.description, read_only=rule.read_only,
                                 additional_constraints=rule.constraints())
    low, high = interval or rule.interval() or (None, None)
    if rule.type == "int" and low is not None:
        result.integer_range = [IntegerRange(
            from_value=int(max(low, -_INT64)) if math.isfinite(low) else -_INT64,
            to_value=int(min(high, _INT64)) if math.isfinite(high) else _INT64, step=0)]
    elif rule.type == "double" and low is not None:
        result.floating_point_range = [FloatingPointRange(
            from_value=float(low), to_value=float(high), step=0.0)]
    return result


def _as_double(parameter: Parameter) -> Parameter:
    """Retype an integer value of a floating-point parameter as that double (1 -> 1.0)."""
    if parameter.type_ is Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    return parameter


def declare_parameters(node, schema: Schema, values: dict, error: type[ParameterError],
                       intervals: dict | None = None) -> None:
    """Declare each ``name: value`` with the descriptor of its schema rule.

    ``intervals`` narrows the range of some parameters (a relation to others, say what the
    drive can do). An integer given for a double parameter, as people type it (``-p x:=1``,
    ``x: 1`` in a ``--params-file``, ``ros2 param set N x 1``), is taken as that double, then
    range-checked like any other value. The on-set check registered here refuses a value
    that breaks the schema with the message ``error`` gives offline: a start value
    (declare_parameter raises InvalidParameterValueException with it) as a later one.
    """
    # One pre-set and one on-set callback per node: rclpy hands each registered pre-set one the
    # original list and concatenates their results, so a second would add the value again.
    rules = getattr(node, "_emps_rules", None)
    if rules is None:
        rules = node._emps_rules = {}
        node.add_pre_set_parameters_callback(lambda parameters: [
            _as_double(p) if p.name in rules and rules[p.name].type == "double" else p
            for p in parameters])
        node.add_on_set_parameters_callback(
            lambda parameters: _check(rules, error, parameters))
    # rclpy keeps the command line's and the files' values in _parameter_overrides and has no
    # public way to retype one before declare_parameter rejects it as the wrong type.
    overrides = getattr(node, "_parameter_overrides", {})
    for name, value in values.items():
        rule = schema.rules[name]
        rules[name] = rule
        value = rule.coerce(value)
        if rule.type == "double":
            if name in overrides:
                overrides[name] = _as_double(overrides[name])
        node.declare_parameter(name, value, descriptor(rule, (intervals or {}).get(name)))


def _check(rules: dict, error: type[ParameterError], parameters) -> SetParametersResult:
    """On-set: refuse the whole change if any value breaks its schema rule."""
    for parameter in parameters:
        rule = rules.get(parameter.name)
        reason = rule and rule.problem(parameter.value)
        if reason:
            return SetParametersResult(successful=False,
                                       reason=str(error(parameter.name, reason, parameter.value)))
    return SetParametersResult(successful=True)
