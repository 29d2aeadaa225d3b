"""The package as a ROS user drives it: ``ros2 run``, ``param``, ``service``, ``topic``, ``node``.

Everything goes through the real ``ros2`` command line (``../shared/ros2_tools``) against the
colcon-built install of the session (``ros2_workspace``, see ``ros2_cli.py``); without the
tools these tests skip with the reason. The drive is started as the README's "node by node"
recipe starts it; the parameter files are the installed ones, or edited copies of them.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess

import pytest
import yaml
from ros2_cli import interrupt

from emps_control import launching

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture(scope="module")
def drive(ros2_workspace, tmp_path_factory):
    """plant_sim, reference_generator and controller, each by ``ros2 run`` (README recipe)."""
    ws = ros2_workspace
    config = ws.config
    with launching.node_group(env=ws.env, log_dir=tmp_path_factory.mktemp("drive")) as group:
        nodes = {
            "plant_sim": ws.run_node("plant_sim", "--ros-args", "--params-file",
                                     str(config / "plant.yaml"), group=group, wait=False),
            "reference_generator": ws.run_node(
                "reference_generator", "--ros-args", "--params-file",
                str(config / "reference.yaml"), "-p", "use_sim_time:=true", group=group,
                wait=False),
            "controller": ws.run_node("controller", "--ros-args", "--params-file",
                                      str(config / "controller.yaml"), "-p",
                                      "use_sim_time:=true", group=group, wait=False),
        }
        for process in nodes.values():
            assert process.wait_for_log(r"\bready\b", 60.0), group.logs()
        yield ws, group, nodes


def param(ws, verb: str, *args: str):
    """``ros2 param VERB ARGS``, waiting up to 10 s for the node (a fresh ros2 discovers it)."""
    return ws.ros2("param", verb, "--no-daemon", "--timeout", "10", *args)


def _value(output: str) -> str:
    """Return the value of ``ros2 param get``'s "<Type> value is: <value>" line."""
    match = re.search(r"(\w+) value is: (.*)", output)
    assert match, output
    return f"{match.group(1)} {match.group(2).strip()}"


def test_pkg_prefix_share_holds_the_config(ros2_workspace):
    """``P=$(ros2 pkg prefix --share emps_control)/config`` is the installed config folder."""
    result = ros2_workspace.ros2("pkg", "prefix", "--share", "emps_control")
    assert result.stdout.strip() == str(ros2_workspace.share), result.stdout + result.stderr
    assert (ros2_workspace.share / "config" / "controller.yaml").is_file()


def test_installed_tools_read_the_shipped_benchmark_record(ros2_workspace):
    """``ros2 run emps_control emps_identify``: the record installed to share/ is found."""
    result = ros2_workspace.ros2("run", "emps_control", "emps_identify", timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    record = ros2_workspace.share / "data" / "emps_benchmark" / "DATA_EMPS.mat"
    assert f"reading {record}" in result.stderr and "Fc" in result.stdout, result.stderr


def test_topic_echo_and_hz_see_the_closed_loop(drive):
    """``ros2 topic echo --once`` shows a measurement; ``ros2 topic hz`` measures a running loop."""
    ws, group, _ = drive
    echo = ws.ros2("topic", "echo", "--once", "--no-daemon", "/measurement",
                   "sensor_msgs/msg/JointState", timeout=60)
    assert echo.returncode == 0 and "carriage" in echo.stdout, echo.stdout + echo.stderr
    hz = ws.start("topic", "hz", "/measurement", "--window", "100", name="topic_hz",
                  group=group)
    match = hz.wait_for_log(r"average rate: ([\d.]+)", 60.0)
    assert interrupt(hz) is not None
    assert match and float(match.group(1)) > 50.0, hz.log_text()


def test_node_info_lists_the_controllers_interfaces(drive):
    """``ros2 node info /controller``: the loop topics and the services of the README."""
    ws, _, _ = drive
    info = ws.ros2_until("node", "info", "/controller", "--no-daemon", expect="Service Servers")
    sections, section = {}, None
    for line in info.splitlines():
        if re.match(r"  \w", line):
            section = sections.setdefault(line.strip().rstrip(":"), [])
        elif line.startswith("    ") and section is not None:
            section.append(line.strip())
    assert "/measurement: sensor_msgs/msg/JointState" in sections["Subscribers"], info
    assert "/reference: trajectory_msgs/msg/JointTrajectory" in sections["Subscribers"], info
    assert "/command: sensor_msgs/msg/JointState" in sections["Publishers"], info
    for service in ("set_adapt", "set_enable"):
        assert f"/controller/{service}: std_srvs/srv/SetBool" in sections["Service Servers"]
    assert "/controller/reset_friction_model: std_srvs/srv/Trigger" in \
        sections["Service Servers"], info


def test_param_get_set_describe_dump(drive, tmp_path):
    """Param get / set (bumpless switch) / describe / dump of the controller; bad: refused."""
    ws, _, _ = drive
    get = ("get", "/controller", "compensation")
    assert _value(param(ws, *get).stdout) == "String injected"
    result = param(ws, "set", "/controller", "compensation", "switched")
    assert "Set parameter successful" in result.stdout, result.stdout + result.stderr
    assert _value(param(ws, *get).stdout) == "String switched"
    refused = param(ws, "set", "/controller", "compensation", "magic")
    assert "Setting parameter failed" in refused.stderr, refused.stdout + refused.stderr
    assert "'compensation' = 'magic': must be one of: none, linear" in refused.stderr
    assert _value(param(ws, *get).stdout) == "String switched"
    param(ws, "set", "/controller", "compensation", "injected")
    # A strict bound of the schema (gt<> 0): the offline loader's message, word for word.
    refused = param(ws, "set", "/controller", "friction_model.adaptation_window", "0.0")
    assert "controller parameter 'friction_model.adaptation_window' = 0.0: must be > 0" in \
        refused.stderr, refused.stdout + refused.stderr

    describe = param(ws, "describe", "/controller",
                       "disturbance_bandwidth_scale").stdout
    assert "Type: double" in describe, describe
    assert re.search(r"Min value: 0\.01", describe) and re.search(r"Max value: 20\.0", describe)
    assert "Additional constraints: must be in [0.01, 20]" in describe, describe

    dump = param(ws, "dump", "/controller")
    assert dump.returncode == 0, dump.stderr
    dumped = yaml.safe_load(dump.stdout)["/controller"]["ros__parameters"]
    assert dumped["compensation"] == "injected"
    assert dumped["friction_model"]["ms_pos_init"] == pytest.approx(0.043)


def test_service_call_switches_adaptation(drive):
    """``ros2 service call /controller/set_adapt std_srvs/srv/SetBool "{data: true}"``."""
    ws, _, _ = drive
    for data in ("true", "false"):
        result = ws.ros2("service", "call", "/controller/set_adapt", "std_srvs/srv/SetBool",
                         f"{{data: {data}}}")
        assert result.returncode == 0 and "success=True" in result.stdout, \
            result.stdout + result.stderr


def test_integer_for_a_double_with_param_set(drive):
    """``ros2 param set /controller disturbance_bandwidth_scale 1`` sets 1.0; range still holds."""
    ws, _, _ = drive
    name = ("/controller", "disturbance_bandwidth_scale")
    for typed, expected in (("2", "Double 2.0"), ("1", "Double 1.0")):
        result = param(ws, "set", *name, typed)
        assert "Set parameter successful" in result.stdout, result.stdout + result.stderr
        assert _value(param(ws, "get", *name).stdout) == expected
    refused = param(ws, "set", *name, "1000")
    assert "Setting parameter failed" in refused.stderr, refused.stdout + refused.stderr
    assert _value(param(ws, "get", *name).stdout) == "Double 1.0"


def test_topic_pub_of_a_bad_measurement_is_rejected(drive):
    """``ros2 topic pub --once /measurement ... "{}"``: rejected and warned, the nodes live on."""
    ws, _, nodes = drive
    # -w 2: both loop readers (controller, reference_generator) matched before it publishes
    result = ws.ros2("topic", "pub", "--once", "-w", "2", "/measurement",
                     "sensor_msgs/msg/JointState", "{}")
    assert result.returncode == 0, result.stdout + result.stderr
    assert nodes["controller"].wait_for_log(r"rejected .*measurement", 10.0), \
        nodes["controller"].log_text()[-2000:]
    assert all(process.running for process in nodes.values())


def test_ctrl_c_ends_ros2_run_with_code_0(drive):
    """Ctrl-C in each ``ros2 run`` terminal ends the node with exit code 0 (last: a fixture end)."""
    _, _, nodes = drive
    codes = {name: interrupt(process) for name, process in reversed(list(nodes.items()))}
    assert codes == dict.fromkeys(nodes, 0), codes


def test_realtime_plant_at_real_time_priority(ros2_workspace, tmp_path):
    """``ros2 run --prefix 'chrt -f 20' emps_control plant_sim ... timing_mode:=realtime``."""
    ws = ros2_workspace
    if subprocess.run(["chrt", "-f", "20", "true"], capture_output=True).returncode != 0:
        pytest.skip("chrt -f 20 is not permitted here (needs root or CAP_SYS_NICE)")
    with launching.node_group(env=ws.env, log_dir=tmp_path) as group:
        plant = ws.start("run", "--prefix", "chrt -f 20", "emps_control", "plant_sim",
                         "--ros-args", "-r", "__ns:=/rt", "-p", "timing_mode:=realtime",
                         name="plant_rt", group=group)
        assert plant.wait_for_log(r"ready: realtime", 60.0), plant.log_text()
        pids = subprocess.run(["pgrep", "-g", str(plant.pid)], capture_output=True,
                              text=True).stdout.split()
        policies = {pid: os.sched_getscheduler(int(pid)) for pid in pids
                    if "plant_sim" in pathlib.Path(f"/proc/{pid}/cmdline").read_text()}
        assert os.SCHED_FIFO in policies.values(), policies
        assert interrupt(plant) == 0, plant.log_text()[-2000:]


# -- parameters from the command line and files, in a namespace ------------------------------

EDITS = {   # node: (file, parameter, value as written in the file, `ros2 param get` shows)
    "controller": ("controller", "compensation", "linear", "String linear"),
    "reference_generator": ("reference", "profile", "unidirectional", "String unidirectional"),
    "plant_sim": ("plant", "lockstep_timeout", "2", "Double 2.0"),   # an integer, too
    "recorder": ("recorder", "discovery_timeout", "7.5", "Double 7.5"),
}


def _edited_copy(source, folder, parameter: str, value: str):
    """Write the installed file with one parameter changed, as a user edits a copy of it."""
    text = source.read_text(encoding="utf-8")
    edited, count = re.subn(rf"(?m)^(\s+{re.escape(parameter)}:)\s*[^\s#]+", rf"\1 {value}", text)
    assert count == 1, (source, parameter)
    path = folder / f"my_{source.name}"
    path.write_text(edited, encoding="utf-8")
    return path


def test_edited_parameter_files_apply_in_a_namespace(ros2_workspace, tmp_path):
    """An edited copy of each config file, ``--params-file my.yaml -r __ns:=/axis3``: applied."""
    ws = ros2_workspace
    with launching.node_group(env=ws.env, log_dir=tmp_path / "logs") as group:
        processes = {}
        for node, (file, parameter, value, _) in EDITS.items():
            path = _edited_copy(ws.config / f"{file}.yaml", tmp_path, parameter, value)
            extra = ["-p", f"output_dir:={tmp_path / 'bag'}"] if node == "recorder" else []
            processes[node] = ws.run_node(node, "--ros-args", "--params-file", str(path),
                                          "-r", "__ns:=/axis3", "-r", "/clock:=clock", *extra,
                                          group=group, wait=False)
        for node, process in processes.items():
            assert process.wait_for_log(r"\bready\b|recording|topics", 60.0), process.log_text()
        for node, (_, parameter, _, shown) in EDITS.items():
            output = param(ws, "get", f"/axis3/{node}", parameter).stdout
            assert _value(output) == shown, (node, output)
        assert processes["controller"].wait_for_log(r"ready: compensation linear", 5.0)


def test_integers_for_doubles_on_the_command_line_and_in_a_file(ros2_workspace, tmp_path):
    """``-p disturbance_bandwidth_scale:=1`` and ``disturbance_bandwidth_scale: 2`` in a file.

    Both start and give doubles; an integer out of range (``:=1000``) is refused at start
    with exit code 1 and the reason, as a double would be.
    """
    ws = ros2_workspace
    config = str(ws.config / "controller.yaml")
    path = _edited_copy(ws.config / "controller.yaml", tmp_path, "disturbance_bandwidth_scale",
                        "2")
    with launching.node_group(env=ws.env, log_dir=tmp_path / "logs") as group:
        starts = {
            "/int_arg": ("--params-file", config, "-p", "disturbance_bandwidth_scale:=1"),
            "/int_file": ("--params-file", str(path)),
            "/int_bad": ("--params-file", config, "-p", "disturbance_bandwidth_scale:=1000"),
        }
        processes = {ns: ws.run_node("controller", "--ros-args", "-r", f"__ns:={ns}", *args,
                                     name=f"controller{ns.replace('/', '_')}", group=group,
                                     wait=False)
                     for ns, args in starts.items()}
        assert processes["/int_bad"].wait(60.0) == 1, processes["/int_bad"].log_text()
        assert re.search(r"cannot start: .*disturbance_bandwidth_scale",
                         processes["/int_bad"].log_text()), processes["/int_bad"].log_text()
        for ns, shown in (("/int_arg", "Double 1.0"), ("/int_file", "Double 2.0")):
            assert processes[ns].wait_for_log(r"\bready\b", 60.0), processes[ns].log_text()
            output = param(ws, "get", f"{ns}/controller", "disturbance_bandwidth_scale").stdout
            assert _value(output) == shown, (ns, output)
