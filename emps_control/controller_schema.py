"""The controller's parameter schema and its error, shared by the design and the friction model.

Its own module, below both (``controller.py`` imports them): the rules of config/controller.yaml
are the schema's (emps_control/schema/controller.yaml), read once here.
"""

from __future__ import annotations

from emps_plant_sim.checks import ParameterError

from .config import node_schema

SCHEMA = node_schema("controller")


class ControllerParamError(ParameterError):
    """A controller parameter breaks a rule of its schema (the friction model's, the design's)."""

    owner = "controller"
