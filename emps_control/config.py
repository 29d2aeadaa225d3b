"""Find the package's files and load its ROS 2 parameter files (nodes and tools share them).

The plant's parameters (``config/plant.yaml``) are loaded here, not in ``emps_plant_sim``: the
files are this package's, the physics only validates what it is given.

Also where the shipped EMPS benchmark record is (``data/emps_benchmark``) and each node's
parameter schema (package data: ``emps_control/schema``, plant_sim's in ``emps_plant_sim``).
"""

from __future__ import annotations

import os
import pathlib

import yaml

from emps_plant_sim import parameter_schema
from emps_plant_sim.params import PlantParams

PACKAGE = "emps_control"
SOURCE_ROOT = pathlib.Path(__file__).resolve().parent.parent   # the checkout, when run from one
SCHEMA_DIR = pathlib.Path(__file__).resolve().parent / "schema"
NODES = {"plant_sim": "plant", "controller": "controller",
         "reference_generator": "reference", "recorder": "recorder", "rig": "rig"}
"""Each schema's node name -> its parameter file config/<name>.yaml."""


def _package_dir(name: str) -> pathlib.Path:
    """Return ``<name>/``: the source tree's when run from it, else the installed share's."""
    source = SOURCE_ROOT / name
    if source.is_dir():
        return source
    from ament_index_python.packages import get_package_share_directory

    return pathlib.Path(get_package_share_directory(PACKAGE)) / name


def config_dir() -> pathlib.Path:
    """Return the config folder (source tree or installed share)."""
    return _package_dir("config")


def benchmark_file(name: str) -> pathlib.Path:
    """Path of a file of the shipped EMPS benchmark record (``data/emps_benchmark/<name>``)."""
    return _package_dir("data/emps_benchmark") / name


def config_file(name: str) -> pathlib.Path:
    """Path of ``config/<name>.yaml``."""
    return config_dir() / f"{name}.yaml"


def node_schema(node: str) -> parameter_schema.Schema:
    """Return the parameter schema of ``node`` (a key of :data:`NODES`)."""
    directory = parameter_schema.SCHEMA_DIR if node == "plant_sim" else SCHEMA_DIR
    return parameter_schema.load_schema(directory, node)


def _flatten(tree: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def load_params(path: str | os.PathLike, node_name: str) -> dict:
    """Read the ``ros__parameters`` of ``node_name`` (or ``/**``) as a flat ``{'a.b': value}``.

    Keys are matched the way rcl does for the simple cases we use: the node's name with or
    without a leading slash, the ``/**`` wildcard and ``/**/<node>`` (any namespace); later
    ones override earlier ones.
    """
    with open(path, encoding="utf-8") as handle:
        document = yaml.safe_load(handle) or {}
    if not isinstance(document, dict):
        raise ValueError(f"{path}: not a ROS 2 parameter file (top level must be a mapping)")
    params: dict = {}
    for key in ("/**", "/**/" + node_name.lstrip("/"), node_name, "/" + node_name.lstrip("/")):
        section = document.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ValueError(f"{path}: section '{key}' has no 'ros__parameters'")
        params.update(_flatten(section["ros__parameters"] or {}))
    return params


def load_config(name: str, node_name: str, overrides=()) -> dict:
    """Parameters of ``config/<name>.yaml`` for ``node_name``, updated by each override file."""
    params = load_params(config_file(name), node_name)
    for path in overrides or ():
        extra = load_params(path, node_name)
        unknown = sorted(set(extra) - set(params))
        if unknown:
            raise ValueError(f"{path}: unknown parameter(s) for {node_name}: {', '.join(unknown)}")
        params.update(extra)
    return params


def load_plant_params(overrides=()) -> PlantParams:
    """Plant parameters from config/plant.yaml, updated by override parameter files."""
    flat = load_config("plant", "plant_sim", overrides)
    return PlantParams.from_dict(flat)     # the drive's parameters; the node's are not its
