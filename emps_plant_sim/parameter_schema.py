"""One parameter schema per node: what each parameter means and which values it may take.

The schemas are YAML files in generate_parameter_library's shape (a top-level key naming the
node, nested groups, and per parameter ``type``, ``description`` with its unit, ``read_only``
and ``validation`` with that library's built-in validators); the values stay in config/*.yaml.
The nodes turn a schema into descriptors and on-set checks (emps_control.nodes.parameters), the
offline tools validate their dicts with the same rules, and doc/parameters.md is generated
from it, so a rule is written once.

This reader is in emps_plant_sim, the lowest layer, because the plant's physical parameters
(:class:`emps_plant_sim.params.PlantParams`) are validated with it and emps_plant_sim imports
nothing of emps_control; emps_control reads its own schemas with the same code. Relations
between parameters that no built-in validator expresses (break-away >= Coulomb, ...) are
checked in code by a named check, and that name is in the parameter's description.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib

import yaml

from .checks import ParameterError, is_finite_number

SCHEMA_DIR = pathlib.Path(__file__).resolve().parent / "schema"
"""Where emps_plant_sim's schema (``plant_sim.yaml``) is: package data, found in any install."""

TYPES = ("bool", "int", "double", "string", "string_array")
_NUMERIC = ("int", "double")
_ARGUMENTS = {"gt<>": 1, "gt_eq<>": 1, "lt<>": 1, "lt_eq<>": 1, "bounds<>": 2, "one_of<>": 1,
              "not_empty<>": 0}
_KEYS = {"type", "description", "read_only", "validation"}


class SchemaError(ValueError):
    """A schema file is malformed: a bug of the package, reported at load."""


def _number(value) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


def _rule_text(validator: str, args: tuple) -> str:
    """Return the rule a validator states, as the error messages and the docs say it."""
    if validator == "bounds<>":
        return f"must be in [{_number(args[0])}, {_number(args[1])}]"
    if validator == "one_of<>":
        return "must be one of: " + ", ".join(args[0])
    if validator == "not_empty<>":
        return "must not be empty"
    sign = {"gt<>": ">", "gt_eq<>": ">=", "lt<>": "<", "lt_eq<>": "<="}[validator]
    return f"must be {sign} {_number(args[0])}"


def _holds(validator: str, args: tuple, value) -> bool:
    if validator == "bounds<>":
        return args[0] <= value <= args[1]
    if validator == "one_of<>":
        return value in args[0]
    if validator == "not_empty<>":
        return len(value) > 0
    bound = args[0]
    return {"gt<>": value > bound, "gt_eq<>": value >= bound, "lt<>": value < bound,
            "lt_eq<>": value <= bound}[validator]


@dataclasses.dataclass(frozen=True)
class Rule:
    """One parameter of a schema: its type, meaning (with unit), mutability and validators."""

    name: str
    type: str
    description: str
    read_only: bool
    validation: tuple      # ((validator, args), ...) in the schema's order

    def coerce(self, value):
        """Return the value as its type holds it (a double: a float, also from an int)."""
        return float(value) if self.type == "double" and is_finite_number(value) else value

    def problem(self, value) -> str:
        """Return the rule ``value`` breaks ('' if none): type first, then each validator."""
        kind = self.type
        if kind == "bool" and not isinstance(value, bool):
            return "must be a bool"
        if kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
            return "must be an integer"
        if kind == "double" and not is_finite_number(value):
            return "must be a finite number"
        if kind == "string" and not isinstance(value, str):
            return "must be a string"
        if kind == "string_array" and (not isinstance(value, (list, tuple))
                                       or not all(isinstance(v, str) for v in value)):
            return "must be a list of strings"
        for validator, args in self.validation:
            if not _holds(validator, args, value):
                return _rule_text(validator, args)
        return ""

    def interval(self) -> tuple[float, float] | None:
        """Return the closed range the validators allow (``+-inf``: open end; None: unbounded).

        A strict bound (``gt<>``) is the range's closed end: the descriptor cannot say
        "exclusive", the on-set check refuses the end value itself.
        """
        if self.type not in _NUMERIC:
            return None
        low, high = -math.inf, math.inf
        for validator, args in self.validation:
            if validator == "bounds<>":
                low, high = max(low, args[0]), min(high, args[1])
            elif validator in ("gt<>", "gt_eq<>"):
                low = max(low, args[0])
            elif validator in ("lt<>", "lt_eq<>"):
                high = min(high, args[0])
        return None if (low, high) == (-math.inf, math.inf) else (low, high)

    def choices(self) -> tuple:
        """Return the values ``one_of<>`` allows (empty if the rule has none)."""
        return next((tuple(args[0]) for v, args in self.validation if v == "one_of<>"), ())

    def constraints(self) -> str:
        """Return the validators in words (``"must be > 0"``), for descriptors and docs."""
        return "; ".join(_rule_text(v, a) for v, a in self.validation)


def _rule(name: str, entry: dict, path) -> Rule:
    unknown = set(entry) - _KEYS
    if unknown or entry.get("type") not in TYPES or not isinstance(entry.get("description"), str):
        raise SchemaError(f"{path}: parameter '{name}' needs a type of {TYPES} and a "
                          f"description, and no other keys than {sorted(_KEYS)}")
    validation = []
    for validator, args in (entry.get("validation") or {}).items():
        args = tuple(args or ())
        if _ARGUMENTS.get(validator) != len(args):
            raise SchemaError(f"{path}: parameter '{name}': unknown validator or wrong "
                              f"arguments: {validator} {list(args)}")
        if validator not in ("one_of<>", "not_empty<>") \
                and not all(is_finite_number(a) for a in args):
            raise SchemaError(f"{path}: parameter '{name}': {validator} needs numbers, "
                              f"not {list(args)}")
        validation.append((validator, args))
    return Rule(name, entry["type"], " ".join(entry["description"].split()),
                bool(entry.get("read_only", False)), tuple(validation))


def _rules(tree: dict, path, prefix: str = "") -> dict:
    rules = {}
    for key, entry in tree.items():
        name = prefix + key
        if not isinstance(entry, dict):
            raise SchemaError(f"{path}: '{name}' is neither a parameter nor a group")
        if "type" in entry:
            rules[name] = _rule(name, entry, path)
        else:
            rules.update(_rules(entry, path, name + "."))
    return rules


@dataclasses.dataclass(frozen=True)
class Schema:
    """The parameters of one node, by flat name (``friction.viscous``), in the file's order."""

    node: str
    rules: dict

    @classmethod
    def load(cls, path: str | pathlib.Path) -> "Schema":
        """Read a schema file: one top-level key, the node's name, over its parameters."""
        with open(path, encoding="utf-8") as handle:
            document = yaml.safe_load(handle)
        if not isinstance(document, dict) or len(document) != 1:
            raise SchemaError(f"{path}: a schema has one top-level key, the node's name")
        (node, tree), = document.items()
        return cls(node, _rules(tree or {}, path))

    def __contains__(self, name: str) -> bool:
        return name in self.rules

    def validate(self, flat: dict, error: type[ParameterError], names=None) -> dict:
        """Return ``flat``'s values of ``names`` (default: all) coerced, or raise ``error``.

        ``error`` is a :class:`ParameterError` class (whose message names the owner, the
        parameter, the value and the rule): the nodes' on-set checks refuse with its message.
        """
        values = {}
        for name in self.rules if names is None else names:
            if name not in flat:
                raise error(name, "is missing")
            values[name] = self.checked(name, flat[name], error)
        return values

    def checked(self, name: str, value, error: type[ParameterError]):
        """Return ``value`` coerced to parameter ``name``'s type, or raise ``error``."""
        rule = self.rules[name]
        reason = rule.problem(value)
        if reason:
            raise error(name, reason, value)
        return rule.coerce(value)


@functools.cache
def load_schema(directory: pathlib.Path, node: str) -> Schema:
    """Return the schema ``<directory>/<node>.yaml`` (read once per process)."""
    schema = Schema.load(directory / f"{node}.yaml")
    if schema.node != node:
        raise SchemaError(f"{directory / node}.yaml describes node '{schema.node}'")
    return schema
