"""``launch/emps.launch.py`` is valid, names only real executables, files and parameters.

There is no ``launch`` / ``launch_ros`` on PyPI, so the launch file is checked twice: statically
(``ast``) and by running ``generate_launch_description()`` against small test-local stand-ins
of the launch API that record every action's arguments. The nodes it starts, their parameter
files and overrides are compared with what ``emps_demo`` starts (``demo.node_overrides``) and
with the parameters the node modules declare.
"""

from __future__ import annotations

import ast
import importlib.util
import pathlib
import re
import sys
import types

import pytest
import yaml

from emps_control import demo
from emps_control.config import load_params

REPO = pathlib.Path(__file__).resolve().parent.parent
LAUNCH_FILE = REPO / "launch" / "emps.launch.py"
CONFIG = REPO / "config"
PACKAGE = "emps_control"
REQUIRED_ARGUMENTS = {"namespace", "compensation", "profile", "timing_mode"}
NODE_CONFIG = {"plant_sim": "plant", "reference_generator": "reference",
               "controller": "controller", "recorder": "recorder"}


def _console_scripts() -> set[str]:
    text = (REPO / "setup.py").read_text(encoding="utf-8")
    return set(re.findall(r"['\"]\s*([\w.-]+)\s*=\s*[\w.]+\s*:\s*\w+\s*['\"]", text))


def _node_module(executable: str):
    from emps_control.nodes import controller_node, recorder_node, reference_node
    from emps_plant_sim import node as plant_node

    return {"plant_sim": plant_node, "reference_generator": reference_node,
            "controller": controller_node, "recorder": recorder_node}[executable]


def _node_module_params(executable: str) -> set[str]:
    """Parameters a node declares: its config section plus the names its module declares."""
    names = set(load_params(CONFIG / f"{NODE_CONFIG[executable]}.yaml", executable))
    source = pathlib.Path(_node_module(executable).__file__).read_text(encoding="utf-8")
    tree = ast.parse(source)
    for node in ast.walk(tree):
        # declare("name", ...) / self.declare_parameter("name", ...)
        if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in ("declare", "declare_parameter"):
                names.add(node.args[0].value)
    return names


# -- static checks -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tree() -> ast.Module:
    """Parse the launch file (it must be valid Python)."""
    return ast.parse(LAUNCH_FILE.read_text(encoding="utf-8"), filename=str(LAUNCH_FILE))


def test_launch_file_is_installed_by_setup_py():
    """setup.py installs launch/*.launch.py into the share folder ``ros2 launch`` searches."""
    assert 'glob("launch/*.launch.py")' in (REPO / "setup.py").read_text(encoding="utf-8")


def test_defines_generate_launch_description(tree):
    """The entry point ``ros2 launch`` calls is a module-level function."""
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in names


def test_executables_are_console_scripts(tree):
    """Every ``executable=`` names a console script of setup.py; all four nodes are there."""
    scripts = _console_scripts()
    strings = {n.value for n in ast.walk(tree)
               if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    executables = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "executable" \
                and isinstance(node.value, ast.Constant):
            executables.add(node.value.value)
    # the helper passes executable=<name>: the names come as string arguments of node(...)
    executables |= {s for s in strings if s in set(demo.NODE_NAMES)}
    assert set(demo.NODE_NAMES) <= executables
    assert executables <= scripts, executables - scripts


def test_named_config_files_exist(tree):
    """Every ``*.yaml`` the launch file names is in config/."""
    yamls = {n.value for n in ast.walk(tree)
             if isinstance(n, ast.Constant) and isinstance(n.value, str)
             and n.value.endswith(".yaml")}
    assert yamls == {"plant.yaml", "reference.yaml", "controller.yaml", "recorder.yaml"}
    for name in yamls:
        assert (CONFIG / name).is_file(), name


@pytest.mark.parametrize("executable", sorted(NODE_CONFIG))
def test_config_holds_the_default_of_every_node_parameter(executable):
    """config/*.yaml is the one source of truth: a default for each parameter a node declares.

    The nodes take every default from their file (none in code; ``executor`` aside, common to
    all).
    """
    config = NODE_CONFIG[executable]
    defaults = load_params(CONFIG / f"{config}.yaml", executable)
    assert set(defaults) == set(_node_module(executable).PARAMETERS)


@pytest.mark.ros
@pytest.mark.parametrize("executable", sorted(NODE_CONFIG))
@pytest.mark.parametrize("fault", ["lacks_a_parameter", "missing"])
def test_a_node_refuses_to_start_with_a_bad_parameter_file(executable, fault, monkeypatch,
                                                            capfd, ros_domain_id):
    """A stale file (a parameter missing) or no file: exit code 1 and a message naming it."""
    from emps_control.nodes import common

    config = NODE_CONFIG[executable]
    real = common.load_config

    def stale(name, node_name, overrides=()):
        defaults = real(name, node_name, overrides)
        del defaults[sorted(defaults)[-1]]
        return defaults

    def missing(name, node_name, overrides=()):
        raise FileNotFoundError(f"no such file: {name}.yaml")

    monkeypatch.setattr(common, "load_config", stale if fault == "lacks_a_parameter" else missing)
    assert _node_module(executable).main([]) == 1
    err = capfd.readouterr().err
    expected = (f"config/{config}.yaml has no " if fault == "lacks_a_parameter"
                else f"cannot read config/{config}.yaml: no such file")
    assert "cannot start" in err and expected in err, err
    assert "Traceback" not in err


# -- executing it against stand-ins of launch / launch_ros ---------------------------------


class _Action:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration:
    """Stand-in of launch.substitutions.LaunchConfiguration: remembers the argument name."""

    def __init__(self, name, default=None):
        self.name, self.default = name, default

    def __repr__(self):
        return f"LaunchConfiguration({self.name!r})"


class ParameterValue:
    """Stand-in of launch_ros.parameter_descriptions.ParameterValue."""

    def __init__(self, value, value_type=None):
        self.value, self.value_type = value, value_type


class LaunchDescription:
    """Stand-in of launch.LaunchDescription: a list of actions."""

    def __init__(self, entities=()):
        self.entities = list(entities)


class DeclareLaunchArgument(_Action):
    """Stand-in of launch.actions.DeclareLaunchArgument."""


class IfCondition(_Action):
    """Stand-in of launch.conditions.IfCondition."""


class Node(_Action):
    """Stand-in of launch_ros.actions.Node."""


def _module(name: str, **attrs) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    return module


@pytest.fixture
def description(monkeypatch, tmp_path):
    """``generate_launch_description()`` run against the stand-ins, with a fake share folder."""
    share = tmp_path / "share" / PACKAGE
    share.mkdir(parents=True)
    (share / "config").symlink_to(CONFIG, target_is_directory=True)
    shares = []

    def get_package_share_directory(package):
        shares.append(package)
        return str(share)

    modules = {
        "launch": _module("launch", LaunchDescription=LaunchDescription, __path__=[]),
        "launch.actions": _module("launch.actions", DeclareLaunchArgument=DeclareLaunchArgument),
        "launch.conditions": _module("launch.conditions", IfCondition=IfCondition),
        "launch.launch_description": _module("launch.launch_description",
                                             LaunchDescription=LaunchDescription),
        "launch.substitutions": _module("launch.substitutions",
                                        LaunchConfiguration=LaunchConfiguration),
        "launch_ros": _module("launch_ros", __path__=[]),
        "launch_ros.actions": _module("launch_ros.actions", Node=Node),
        "launch_ros.parameter_descriptions": _module("launch_ros.parameter_descriptions",
                                                     ParameterValue=ParameterValue),
        "ament_index_python": _module("ament_index_python", __path__=[]),
        "ament_index_python.packages": _module(
            "ament_index_python.packages",
            get_package_share_directory=get_package_share_directory),
    }
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("emps_launch_under_test", LAUNCH_FILE)
    launch_module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_module)
    result = launch_module.generate_launch_description()
    assert isinstance(result, LaunchDescription)
    assert shares == [PACKAGE]
    return result, share


def _nodes(description) -> dict[str, Node]:
    nodes = {}
    for entity in description.entities:
        if isinstance(entity, Node):
            executable = entity.kwargs["executable"]
            assert executable not in nodes, f"{executable} started twice"
            nodes[executable] = entity
    return nodes


def _arguments(description) -> dict[str, dict]:
    return {e.args[0] if e.args else e.kwargs["name"]: e.kwargs
            for e in description.entities if isinstance(e, DeclareLaunchArgument)}


def _overrides(node: Node) -> dict:
    merged = {}
    for entry in node.kwargs["parameters"]:
        if isinstance(entry, dict):
            merged.update(entry)
    return merged


def _files(node: Node) -> list[pathlib.Path]:
    return [pathlib.Path(e) for e in node.kwargs["parameters"] if isinstance(e, str)]


def test_declares_the_launch_arguments(description):
    """namespace, compensation, profile, timing_mode (and record, output_dir), with defaults."""
    arguments = _arguments(description[0])
    assert REQUIRED_ARGUMENTS | {"record", "output_dir"} <= set(arguments)
    for name, kwargs in arguments.items():
        assert "default_value" in kwargs, name
        assert kwargs.get("description"), name
    assert arguments["timing_mode"]["default_value"] == "lockstep"
    assert arguments["compensation"]["default_value"] in demo.compensation.NAMES
    assert arguments["profile"]["default_value"] in ("unidirectional", "reversal", "standstill")
    assert arguments["record"]["default_value"] in ("true", "false")


def test_starts_the_four_nodes_of_the_package(description):
    """Package emps_control, the four console scripts, all in the ``namespace`` argument."""
    nodes = _nodes(description[0])
    assert set(nodes) == set(demo.NODE_NAMES)
    scripts = _console_scripts()
    for executable, node in nodes.items():
        assert node.kwargs["package"] == PACKAGE
        assert executable in scripts
        namespace = node.kwargs.get("namespace")
        assert isinstance(namespace, LaunchConfiguration) and namespace.name == "namespace"
        assert ("/clock", "clock") in node.kwargs.get("remappings", [])
    condition = nodes["recorder"].kwargs.get("condition")
    assert isinstance(condition, IfCondition)
    assert isinstance(condition.args[0], LaunchConfiguration)
    assert condition.args[0].name == "record"


def test_parameter_files_come_from_the_share_folder(description):
    """Each node gets its config/<name>.yaml from the package's share folder."""
    result, share = description
    for executable, node in _nodes(result).items():
        files = _files(node)
        assert files == [share / "config" / f"{NODE_CONFIG[executable]}.yaml"], executable
        for path in files:
            assert path.is_file()
            # the file has a section for this node (so it is not silently ignored)
            document = yaml.safe_load(path.read_text(encoding="utf-8"))
            assert executable in document


def _resolved(value, arguments: dict):
    """Return the value a parameter gets with the launch arguments' defaults."""
    if isinstance(value, ParameterValue):
        inner = _resolved(value.value, arguments)
        if value.value_type is bool:
            return yaml.safe_load(inner) if isinstance(inner, str) else bool(inner)
        return value.value_type(inner) if value.value_type else yaml.safe_load(inner)
    if isinstance(value, LaunchConfiguration):
        return yaml.safe_load(arguments[value.name]["default_value"])
    return value


def test_overrides_exist_and_mirror_the_demo(description):
    """Overridden parameters are declared by the nodes; keys and values match emps_demo's."""
    result, _ = description
    arguments = _arguments(result)
    nodes = _nodes(result)
    # the demo's overrides of the launch defaults' run: reversal in the default compensation
    expected = demo.node_overrides("reversal", arguments["compensation"]["default_value"],
                                   output_dir="bags/x")
    for executable, node in nodes.items():
        overrides = _overrides(node)
        declared = _node_module_params(executable)
        unknown = set(overrides) - declared
        assert not unknown, f"{executable} does not declare {unknown}"
        assert set(overrides) == set(expected[executable]), executable
        for name, value in overrides.items():
            if name in ("autostart",) and executable == "plant_sim":
                continue        # the launch file autostarts; the demo calls ~/start itself
            if name == "output_dir":
                continue
            assert _resolved(value, arguments) == expected[executable][name], (executable, name)
    # the launch arguments feed the overrides they are named after
    plant = _overrides(nodes["plant_sim"])
    assert plant["timing_mode"].value.name == "timing_mode"
    assert _overrides(nodes["controller"])["compensation"].value.name == "compensation"
    assert _overrides(nodes["reference_generator"])["profile"].value.name == "profile"
    assert _overrides(nodes["recorder"])["output_dir"].value.name == "output_dir"
    assert _resolved(plant["autostart"], arguments) is True


def test_disturbance_arguments_give_the_demo_disturbance_run(description):
    """step_force / step_time are typed doubles; the demo's disturbance values parse as such."""
    result, _ = description
    plant = _overrides(_nodes(result)["plant_sim"])
    expected = demo.node_overrides("disturbance", "injected")["plant_sim"]
    for name, argument in (("disturbance.step_force", "step_force"),
                           ("disturbance.step_time", "step_time")):
        value = plant[name]
        assert isinstance(value, ParameterValue) and value.value_type is float
        assert value.value.name == argument
        # `step_force:=150` on the command line must still give a double
        assert value.value_type(str(int(expected[name]) if expected[name] == int(expected[name])
                                    else expected[name])) == pytest.approx(expected[name])
