"""``launch/emps.launch.py`` under the real launch system, and the files it names.

Statically (``ast``): it names only real executables and parameter files. Under the real
``launch`` / ``launch_ros`` / ``launch_testing`` (``../shared/ros2_tools``; skipped with the
reason without it), against the session's colcon-built install: ``ros2 launch --show-args``,
the launch_testing test ``launch_tests/emps_launch.py`` run by ``launch_test`` (nodes up, loop
runs, every process ends with code 0, ``record:=true`` gives a complete bag), and Ctrl-C of
``ros2 launch`` with the overrides of the demo's disturbance run checked on the live nodes.
"""

from __future__ import annotations

import ast
import pathlib
import re
import subprocess

import pytest
from ros2_cli import LAUNCH_TEST, interrupt

from emps_control import compensation, demo_run, launching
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
    from emps_control.nodes import controller_node, plant_node, recorder_node, reference_node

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
    executables |= {s for s in strings if s in set(demo_run.NODE_NAMES)}
    assert set(demo_run.NODE_NAMES) <= executables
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
    assert set(defaults) == set(_node_module(executable).SCHEMA.rules)


@pytest.mark.ros
@pytest.mark.parametrize("executable", sorted(NODE_CONFIG))
@pytest.mark.parametrize("fault", ["lacks_a_parameter", "missing"])
def test_a_node_refuses_to_start_with_a_bad_parameter_file(executable, fault, monkeypatch,
                                                            capfd, ros_domain_id):
    """A stale file (a parameter missing) or no file: exit code 1 and a message naming it."""
    from emps_control.nodes import parameters

    config = NODE_CONFIG[executable]
    real = parameters.load_config

    def stale(name, node_name, overrides=()):
        defaults = real(name, node_name, overrides)
        del defaults[sorted(defaults)[-1]]
        return defaults

    def missing(name, node_name, overrides=()):
        raise FileNotFoundError(f"no such file: {name}.yaml")

    monkeypatch.setattr(parameters, "load_config",
                        stale if fault == "lacks_a_parameter" else missing)
    assert _node_module(executable).main([]) == 1
    err = capfd.readouterr().err
    expected = (f"config/{config}.yaml has no " if fault == "lacks_a_parameter"
                else f"cannot read config/{config}.yaml: no such file")
    assert "cannot start" in err and expected in err, err
    assert "Traceback" not in err


# -- under the real launch --------------------------------------------------------------------


def test_show_args_lists_every_argument_with_its_default(ros2_workspace):
    """``ros2 launch emps_control emps.launch.py --show-args``: the arguments and defaults."""
    result = ros2_workspace.ros2("launch", PACKAGE, "emps.launch.py", "--show-args")
    assert result.returncode == 0, result.stdout + result.stderr
    shown = dict(re.findall(r"'(\w+)':\n(?:.*\n)*?\s+\(default: '([^']*)'\)", result.stdout))
    assert REQUIRED_ARGUMENTS | {"record", "output_dir", "autostart"} <= set(shown), shown
    assert shown["timing_mode"] == "lockstep" and shown["record"] == "false"
    assert shown["compensation"] in compensation.NAMES


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("arguments", [
    "compensation:=injected profile:=reversal timing_mode:=lockstep",   # the README's
    "namespace:=axis2 record:=true"], ids=["readme", "namespace_record"])
def test_launch_testing(ros2_workspace, tmp_path, arguments):
    """``launch_test launch_tests/emps_launch.py``: up, loop runs, codes 0, the bag complete."""
    if "record:=true" in arguments:
        arguments += f" output_dir:={tmp_path / 'bag'}"
    env = dict(ros2_workspace.env, EMPS_LAUNCH_ARGS=arguments)
    result = subprocess.run([str(LAUNCH_TEST), str(REPO / "test" / "launch_tests" /
                                                   "emps_launch.py")],
                            env=env, cwd=tmp_path, stdin=subprocess.DEVNULL,
                            capture_output=True, text=True, timeout=300)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-6000:]
    # unittest -v: "test_x (module.Class.test_x)", its docstring, "... ok" / "... skipped 'why'"
    ran = re.findall(r"^(test_\w+) \(.*\)\n.*\.\.\. (ok|skipped.*)$", output, flags=re.M)
    expected = {"test_nodes_up_and_loop_runs", "test_exit_codes", "test_bag_complete"}
    assert {name for name, _ in ran} == expected, output[-4000:]
    if "record:=true" in arguments:
        assert all(verdict == "ok" for _, verdict in ran), ran


@pytest.mark.ros
@pytest.mark.slow
def test_ctrl_c_ends_ros2_launch_with_code_0(ros2_workspace, tmp_path):
    """``ros2 launch`` of the disturbance run: overrides applied, Ctrl-C ends all with 0."""
    ws = ros2_workspace
    expected = demo_run.node_overrides("disturbance", "linear")
    with launching.node_group(env=ws.env, log_dir=tmp_path) as group:
        launch = ws.start("launch", PACKAGE, "emps.launch.py", "namespace:=ctrl_c",
                          "compensation:=linear", "profile:=standstill", "step_force:=150",
                          "step_time:=0.01", name="ros2_launch", group=group)
        assert launch.wait_for_log(r"\[ctrl_c\.controller\]: ready", 90.0), launch.log_text()
        checks = {("plant_sim", "disturbance.step_force"): "Double value is: 150.0",
                  ("plant_sim", "disturbance.step_time"): "Double value is: 0.01",
                  ("controller", "compensation"): "String value is: linear",
                  ("reference_generator", "profile"): "String value is: standstill",
                  ("controller", "use_sim_time"): "Boolean value is: True"}
        assert (expected["plant_sim"]["disturbance.step_force"],
                expected["plant_sim"]["disturbance.step_time"]) == (150.0, 0.01)  # the demo's
        for (node, name), shown in checks.items():
            result = ws.ros2("param", "get", "--no-daemon", "--timeout", "10",
                             f"/ctrl_c/{node}", name)
            assert result.stdout.strip() == shown, (node, name, result.stdout + result.stderr)
        assert interrupt(launch) == 0, launch.log_text()[-4000:]
    log = launch.log_text()
    for node in ("plant_sim", "reference_generator", "controller"):
        assert re.search(rf"\[{node}-\d+\]: process has finished cleanly", log), log[-4000:]
