"""emps_demo's bag-to-arrays step (demo_trace) on a small bag written by our recorder's writer."""

from __future__ import annotations

import math

import numpy as np
from rosbags.typesys import Stores, get_typestore

from emps_control.bag import BagWriter
from emps_control.demo_trace import bag_trace, controller_state_series

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
PERIOD_NS = 1_000_000
N = 6


def _header(ns: int):
    stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id="")


def _cdr(msg) -> bytes:
    return bytes(STORE.serialize_cdr(msg, msg.__msgtype__))


def _joints(ns: int, names, position, velocity, effort):
    return _cdr(T["sensor_msgs/msg/JointState"](
        header=_header(ns), name=names, position=np.array(position, float),
        velocity=np.array(velocity, float), effort=np.array(effort, float)))


def _reference(ns: int, q: float):
    point = T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.array([q]), velocities=np.array([2 * q]), accelerations=np.zeros(1),
        effort=np.zeros(0),
        time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0))
    return _cdr(T["trajectory_msgs/msg/JointTrajectory"](
        header=_header(ns), joint_names=["carriage"], points=[point]))


def _diagnostics(ns: int, values: dict):
    kvs = [T["diagnostic_msgs/msg/KeyValue"](key=k, value=str(v)) for k, v in values.items()]
    status = T["diagnostic_msgs/msg/DiagnosticStatus"](level=b"\x00"[0], name="s", message="",
                                                        hardware_id="", values=kvs)
    return _cdr(T["diagnostic_msgs/msg/DiagnosticArray"](header=_header(ns), status=[status]))


def _write(path, skip_command=(), resend=None):
    with BagWriter(path) as writer:
        for topic, type_name in (("/measurement", "sensor_msgs/msg/JointState"),
                                 ("/command", "sensor_msgs/msg/JointState"),
                                 ("/reference", "trajectory_msgs/msg/JointTrajectory"),
                                 ("/ground_truth", "sensor_msgs/msg/JointState"),
                                 ("/controller_state", "diagnostic_msgs/msg/DiagnosticArray"),
                                 ("/plant_state", "diagnostic_msgs/msg/DiagnosticArray")):
            writer.add_topic(topic, type_name)
        log = 10**9
        for k in range(N):
            ns = k * PERIOD_NS
            log += 1
            writer.write("/measurement", _joints(ns, ["motor", "carriage"], [0, k * 1e-3],
                                                 [k * 0.5, 0], []), log)
            if k not in skip_command:
                writer.write("/command", _joints(ns, ["motor"], [], [], [0.1 * k]), log)
            writer.write("/reference", _reference(ns, k * 2e-3), log)
            writer.write("/ground_truth", _joints(ns, ["motor", "screw", "carriage"],
                                                  [0, 0, k * 1e-3 + 1e-6], [0, 0, 0],
                                                  [0, 0.01 * k, 5.0]), log)
            values = {"x_ed": k, "ms_pos": 0.04, "ms_neg": -0.05, "adapt": k >= 4}
            if k % 2 == 0:   # m_frs every other sample: the gaps are filled forward
                values["m_frs"] = -k
            writer.write("/controller_state", _diagnostics(ns, values), log)
        writer.write("/measurement", _joints(PERIOD_NS // 2, ["motor", "carriage"], [0, 9.0],
                                             [9.0, 0], []), log + 1)   # off the grid: ignored
        writer.write("/reference", _cdr(T["trajectory_msgs/msg/JointTrajectory"](
            header=_header(0), joint_names=[], points=[])), log + 1)  # no point: counted only
        if resend is not None:     # a re-offered sample comes again later: the last one counts
            writer.write("/measurement", _joints(resend * PERIOD_NS, ["motor", "carriage"],
                                                 [0, 7.0], [7.0, 0], []), log + 2)
        writer.write("/plant_state", _diagnostics(0, {"lockstep_misses": 0}), log + 3)
        writer.write("/plant_state", _diagnostics(0, {"lockstep_misses": 3}), log + 4)


def test_arrays_by_stamp_with_counts_and_last_plant_state(tmp_path):
    """Each topic's fields land on the sample of their stamp; info counts every message."""
    _write(tmp_path / "bag", resend=2)
    data, info = bag_trace(tmp_path / "bag", N, PERIOD_NS * 1e-9)
    k = np.arange(N)
    expected_q = k * 1e-3
    expected_q[2] = 7.0
    np.testing.assert_array_equal(data["measured_position"], expected_q)
    np.testing.assert_array_equal(data["u_servo"], 0.1 * k)
    np.testing.assert_array_equal(data["ref_position"], k * 2e-3)
    np.testing.assert_array_equal(data["ref_velocity"], k * 4e-3)
    np.testing.assert_array_equal(data["position"], k * 1e-3 + 1e-6)
    np.testing.assert_array_equal(data["friction_torque"], 0.01 * k)
    np.testing.assert_array_equal(data["x_ed"], k)
    np.testing.assert_array_equal(data["m_frs"], [0, 0, -2, -2, -4, -4])   # filled forward
    np.testing.assert_array_equal(data["error"], data["ref_position"] - expected_q)
    assert info["counts"] == {"measurement": N + 2, "command": N, "reference": N + 1,
                              "ground_truth": N, "controller_state": N, "plant_state": 2}
    assert info["plant_state"] == {"lockstep_misses": "3"}
    assert info["complete"] and info["missing"] == {}


def test_missing_samples_are_named(tmp_path):
    """A sample without a command is missing (first five per topic); nothing is filled in."""
    _write(tmp_path / "bag", skip_command=(3, 4))
    data, info = bag_trace(tmp_path / "bag", N, PERIOD_NS * 1e-9)
    assert not info["complete"] and info["missing"] == {"command": [3, 4]}
    assert math.isnan(data["u_servo"][3])


def test_controller_state_series(tmp_path):
    """Stamp time, break-away levels and the adapt flag of every controller_state."""
    _write(tmp_path / "bag")
    series = controller_state_series(tmp_path / "bag")
    np.testing.assert_array_equal(series["time"], np.arange(N) * PERIOD_NS * 1e-9)
    np.testing.assert_array_equal(series["ms_pos"], [0.04] * N)
    np.testing.assert_array_equal(series["adapt"], [0, 0, 0, 0, 1, 1])
