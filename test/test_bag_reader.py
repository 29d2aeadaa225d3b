"""The one bag reader (emps_control.bag_reader) on bags written by our recorder's writer."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from emps_control.bag import BagWriter
from emps_control.bag_reader import BagReadError, read_bag, read_series, recorded_samples

STORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
CLOCK = "rosgraph_msgs/msg/Clock"
# large stamps, where sec + 1e-9 * nanosec and stamp_ns * 1e-9 round differently
STAMPS_NS = [1_765_000_000_123_456_789 + k * 1_000_003 for k in range(6)]


def _time(ns: int):
    return STORE.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _joint_state(ns: int, position: float) -> bytes:
    msg = STORE.types[JOINT_STATE](
        header=STORE.types["std_msgs/msg/Header"](stamp=_time(ns), frame_id=""),
        name=["motor", "screw", "carriage"], position=np.array([0.0, 0.0, position]),
        velocity=np.zeros(3), effort=np.array([2.0 * position, 0.0, 0.0]))
    return bytes(STORE.serialize_cdr(msg, JOINT_STATE))


def _trajectory(ns: int, points: int) -> bytes:
    point = STORE.types["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.array([1.5]), velocities=np.zeros(1), accelerations=np.zeros(1),
        effort=np.zeros(0),
        time_from_start=STORE.types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0))
    msg = STORE.types[TRAJECTORY](
        header=STORE.types["std_msgs/msg/Header"](stamp=_time(ns), frame_id=""),
        joint_names=["carriage"], points=[point] * points)
    return bytes(STORE.serialize_cdr(msg, TRAJECTORY))


@pytest.fixture()
def bag(tmp_path):
    """Write a bag: ground_truth written out of log-time order, reference with one empty message."""
    path = tmp_path / "bag"
    with BagWriter(path) as writer:
        writer.add_topic("/ground_truth", JOINT_STATE)
        writer.add_topic("/reference", TRAJECTORY)
        writer.add_topic("/clock", CLOCK)
        writer.add_topic("/rig/ground_truth", JOINT_STATE)
        for k in (0, 2, 1, 3, 5, 4):
            writer.write("/ground_truth", _joint_state(STAMPS_NS[k], 0.1 * k), 1000 + k)
            writer.write("/reference", _trajectory(STAMPS_NS[k], 0 if k == 3 else 1), 1000 + k)
            writer.write("/clock", bytes(STORE.serialize_cdr(
                STORE.types[CLOCK](clock=_time(STAMPS_NS[k])), CLOCK)), 1000 + k)
        writer.write("/rig/ground_truth", _joint_state(STAMPS_NS[0], 7.0), 999)
    return path


def _carriage(msg):
    return {"q": float(msg.position[2]), "torque": float(msg.effort[0])}


def test_series_holds_stamps_log_times_and_fields_in_log_time_order(bag):
    """Stamps and log times are exact ints; stamp_s is sec + 1e-9 * nanosec bit for bit."""
    series = read_series(bag, {"/ground_truth": _carriage})["/ground_truth"]
    assert series.topic == "/ground_truth" and series.count == len(series) == 6
    np.testing.assert_array_equal(series.log_time_ns, 1000 + np.arange(6))
    assert series.log_time_ns.dtype == series.stamp_ns.dtype == np.int64
    np.testing.assert_array_equal(series.stamp_ns, STAMPS_NS)
    np.testing.assert_array_equal(series["q"], 0.1 * np.arange(6))
    np.testing.assert_array_equal(series["torque"], 0.2 * np.arange(6))
    assert series.stamp_s.tolist() == [ns // 10**9 + 1e-9 * (ns % 10**9) for ns in STAMPS_NS]
    assert series.log_time_s.tolist() == [1e-9 * (1000 + k) for k in range(6)]


def test_skipped_messages_are_counted_but_not_in_the_arrays(bag):
    """An extractor returning None leaves the message out of the arrays, not the count."""
    def first_point(msg):
        return {"q_ref": msg.points[0].positions[0]} if msg.points else None

    series = read_series(bag, {"reference": first_point})["reference"]
    assert series.count == 6 and len(series) == 5
    np.testing.assert_array_equal(series.stamp_ns, [STAMPS_NS[k] for k in (0, 1, 2, 4, 5)])


def test_non_numeric_fields_are_object_arrays(bag):
    """Numbers become float arrays, anything else object arrays; a Clock's stamp is read."""
    series = read_series(bag, {"/clock": lambda msg: {"stamp": msg.clock, "n": 1}})["/clock"]
    assert series["stamp"].dtype == object and series["stamp"][0].sec == STAMPS_NS[0] // 10**9
    assert series["n"].dtype == float
    np.testing.assert_array_equal(series.stamp_ns, STAMPS_NS)   # a Clock's stamp is its clock


def test_missing_topic_is_a_clear_error_or_left_out(bag):
    """A missing topic is named in a ValueError, or with required=False left out."""
    with pytest.raises(BagReadError, match=r"no topic 'command' in the bag"):
        read_series(bag, {"/ground_truth": _carriage, "command": _carriage})
    assert issubclass(BagReadError, ValueError)
    found = read_series(bag, {"command": _carriage, "/clock": lambda msg: {}}, required=False)
    assert list(found) == ["/clock"]
    in_bag_order = read_series(bag, {"/clock": lambda msg: {}, "/reference": lambda msg: {}})
    assert list(in_bag_order) == ["/reference", "/clock"]   # as the recorder added them


def test_relative_names_prefer_the_root_topic_and_find_a_namespaced_one(tmp_path, bag):
    """Relative names: the root topic first, else the one namespaced topic, never a merge."""
    assert read_series(bag, {"ground_truth": _carriage})["ground_truth"].topic == "/ground_truth"
    assert "/rig/ground_truth" not in read_bag(bag, ["/ground_truth"])
    only_namespaced = tmp_path / "ns"
    with BagWriter(only_namespaced) as writer:
        for name in ("/a/ground_truth", "/b/ground_truth"):
            writer.add_topic(name, JOINT_STATE)
            writer.write(name, _joint_state(STAMPS_NS[0], 1.0), 5)
    with pytest.raises(BagReadError, match="ambiguous.*/a/ground_truth, /b/ground_truth"):
        read_series(only_namespaced, {"ground_truth": _carriage})
    series = read_series(only_namespaced, {"/b/ground_truth": _carriage})["/b/ground_truth"]
    assert series.count == 1
    with pytest.raises(BagReadError, match="no topic '/ground_truth'"):
        read_series(only_namespaced, {"/ground_truth": _carriage})


def test_a_directory_that_is_no_bag_is_a_clear_error(tmp_path):
    """A directory without metadata.yaml is a BagReadError, not a rosbags internal error."""
    with pytest.raises(BagReadError, match="not a readable bag"):
        read_series(tmp_path, {"ground_truth": _carriage})


def test_recorded_samples_by_stamp(bag):
    """Sample indices from header stamps and Clock messages alike."""
    samples = recorded_samples(bag, 1_000_003, ["clock", "/reference"])
    first = STAMPS_NS[0] // 1_000_003
    assert samples == {"/clock": set(range(first, first + 6)),
                       "/reference": set(range(first, first + 6))}
