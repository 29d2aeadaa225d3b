"""The package's dependency arrows run one way, read from the source (``ast``, nothing executed).

- ``emps_plant_sim`` is pure physics: none of its modules imports ``emps_control``.
- The nodes do not import the process launcher (``emps_control.launching``).
- The core imports no ROS client library (``rclpy``) nor ROS interface packages
  (``*_msgs``, ``*_srvs``, ``*_interfaces``), so the controller, the offline tools and the plant
  run and are tested without a ROS graph. The core is every module of both packages except the
  ROS side: the nodes (``emps_control/nodes/``) and ``emps_control/demo_driver.py``,
  ``emps_demo``'s own client node that drives the nodes (its rclpy imports are inside
  functions).
  ``launching.py`` (starts node processes, no rclpy), ``bag.py`` (rosbags, no rclpy) and
  ``config.py`` (``ament_index_python`` only when installed) are core by this rule.

An import inside a function counts as much as one at the top: both are arrows.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
ROS_SIDE = ("emps_control/nodes/", "emps_control/demo_driver.py")
ROS_INTERFACE_SUFFIXES = ("_msgs", "_srvs", "_interfaces")


def _modules(package: str) -> list[pathlib.Path]:
    return sorted((REPO / package).rglob("*.py"))


def _imported(path: pathlib.Path) -> set[str]:
    """Dotted names of the absolute imports in ``path``, each with its parents.

    ``from a.b import c`` gives ``a``, ``a.b`` and ``a.b.c`` (``c`` may be a module); relative
    imports stay inside their package and are left out.
    """
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            dotted = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            dotted = [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        for name in dotted:
            parts = name.split(".")
            names.update(".".join(parts[:end]) for end in range(1, len(parts) + 1))
    return names


def _is_ros(name: str) -> bool:
    top = name.split(".")[0]
    return top == "rclpy" or top.endswith(ROS_INTERFACE_SUFFIXES)


def _core_modules() -> list[pathlib.Path]:
    modules = _modules("emps_control") + _modules("emps_plant_sim")
    return [path for path in modules
            if not str(path.relative_to(REPO)).startswith(ROS_SIDE)]


def test_the_walk_sees_every_kind_of_import(tmp_path):
    """Top-level, in-function, ``from`` and dotted imports are found; relative ones are not."""
    source = tmp_path / "probe.py"
    source.write_text("import os.path\nfrom . import sibling\n"
                      "def f():\n    from rclpy.node import Node\n    import sensor_msgs.msg\n")
    assert _imported(source) == {"os", "os.path", "rclpy", "rclpy.node", "rclpy.node.Node",
                                 "sensor_msgs", "sensor_msgs.msg"}


@pytest.mark.parametrize("path", _modules("emps_plant_sim"),
                         ids=lambda p: str(p.relative_to(REPO)))
def test_plant_sim_imports_nothing_of_emps_control(path):
    """The physics stands alone: the arrow runs from emps_control to emps_plant_sim only."""
    assert "emps_control" not in _imported(path)


@pytest.mark.parametrize("path", _core_modules(), ids=lambda p: str(p.relative_to(REPO)))
def test_core_modules_import_no_ros_client_library(path):
    """Outside the ROS side nothing imports rclpy or a ROS interface package."""
    assert sorted(name for name in _imported(path) if _is_ros(name)) == []


@pytest.mark.parametrize("path", _modules("emps_control/nodes"),
                         ids=lambda p: str(p.relative_to(REPO)))
def test_nodes_do_not_import_the_process_launcher(path):
    """The launcher starts nodes for tests, demo and benchmarks; a node needs none of it."""
    assert "emps_control.launching" not in _imported(path)


def test_the_exempt_tool_does_import_ros():
    """The exemption of single modules is not stale (the nodes' folder may hold pure helpers)."""
    for name in ROS_SIDE:
        if name.endswith(".py"):
            assert any(_is_ros(imported) for imported in _imported(REPO / name)), name
