"""The ``recorder`` process writes bags that rosbags and the MCAP reader accept, and survives stops.

The recorder runs as a real process (started like ``ros2 run``); the test publishes from an
in-process node. Bags are read with ``rosbags`` and ``mcap`` only, never with our writer code.
"""

from __future__ import annotations

import pathlib
import signal
import struct
import time

import numpy as np
import pytest
import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.typesys import Stores, get_typestore

from emps_control.bag import BagWriter
from emps_control.bag_reader import read_bag
from emps_control.launching import ros_args

N = 120
JOINT_STATE = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _reliable_qos(depth: int):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    # Deep keep-last: nothing is overwritten before the recorder has acknowledged it.
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _joint_state(i: int, frame: str = "enc"):
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.header.stamp.sec = 100 + i
    msg.header.stamp.nanosec = 1000 * i
    msg.header.frame_id = frame
    msg.name = ["motor", "carriage"]
    msg.velocity = [0.5 * i, float("nan")]
    msg.position = [float("nan"), 1e-4 * i]
    msg.effort = [-0.25 * i]
    return msg


def _trajectory(i: int):
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory()
    msg.header.stamp.sec = 100 + i
    msg.joint_names = ["carriage"]
    for k in range(2):
        point = JointTrajectoryPoint()
        point.positions = [0.001 * (i + k)]
        point.velocities = [0.01 * (i + k)]
        point.accelerations = [0.1 * (i + k)]
        point.time_from_start.nanosec = 1_000_000 * k
        msg.points.append(point)
    return msg


def _start_recorder(nodes, bag: pathlib.Path, topics=("measurement", "reference"),
                    namespace=None, remaps=None, **params):
    params = {"output_dir": str(bag), "topics": list(topics), "progress_period": 0.2, **params}
    process = nodes.start("recorder", ros_args(namespace=namespace, remaps=remaps,
                                               params=params), name="recorder")
    assert process.wait_for_log(r"recording to ", timeout=30), process.log_text()
    return process


def _wait_recording(process, topics, timeout=30.0):
    for topic in topics:
        assert process.wait_for_log(rf"recording {topic} \[", timeout), process.log_text()


def _wait_count(process, count: int, timeout=30.0):
    assert process.wait_for_log(rf"recorded {count} messages", timeout), process.log_text()


def _publish(ros_node, spin_until, n: int, with_trajectory: bool = True):
    """Publish n JointStates on measurement (and n trajectories on reference) once matched."""
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    pubs = [ros_node.create_publisher(JointState, "measurement", _reliable_qos(n))]
    if with_trajectory:
        pubs.append(ros_node.create_publisher(JointTrajectory, "reference", _reliable_qos(n)))
    assert spin_until(ros_node, lambda: all(p.get_subscription_count() >= 1 for p in pubs), 30)
    for i in range(n):
        pubs[0].publish(_joint_state(i))
        if with_trajectory:
            pubs[1].publish(_trajectory(i))
    from rclpy.duration import Duration

    for pub in pubs:
        assert pub.wait_for_all_acked(Duration(seconds=10))
    return pubs


def _stop(process, sig) -> tuple[int, float]:
    start = time.monotonic()
    process.send_signal(sig)
    code = process.wait(10)
    return code, time.monotonic() - start


def _scan_mcap(path: pathlib.Path):
    """Recover what an MCAP file holds by scanning (no summary needed): header, chunks."""
    header, schemas, channels, chunks = None, {}, {}, []
    with open(path, "rb") as handle:
        try:
            for record in StreamReader(handle, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                    schemas.update({r.id: r for r in inner if isinstance(r, Schema)})
                    channels.update({r.id: r for r in inner if isinstance(r, Channel)})
                    chunks.append([r for r in inner if isinstance(r, Message)])
                elif header is None and type(record).__name__ == "Header":
                    header = record
        except (McapError, struct.error):
            pass  # truncated tail
    return header, schemas, channels, chunks


@pytest.mark.ros
def test_sigint_finalises_a_bag_that_rosbags_and_mcap_read(nodes, ros_node, spin_until,
                                                           tmp_path):
    """Ctrl-C: exit 0 quickly, metadata.yaml v9 and an indexed MCAP with all messages."""
    bag = tmp_path / "run1"
    recorder = _start_recorder(nodes, bag)
    _publish(ros_node, spin_until, N)
    _wait_count(recorder, 2 * N)
    code, elapsed = _stop(recorder, signal.SIGINT)
    assert code == 0, recorder.log_text()
    assert elapsed < 3.0

    # metadata.yaml as Jazzy's rosbag2 writes it
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run1_0.mcap"]
    assert (bag / "run1_0.mcap").is_file()
    assert info["message_count"] == 2 * N
    assert info["duration"]["nanoseconds"] >= 0
    assert info["starting_time"]["nanoseconds_since_epoch"] > 0
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == {"/measurement", "/reference"}
    for name, type_name in (("/measurement", JOINT_STATE), ("/reference", TRAJECTORY)):
        meta = topics[name]["topic_metadata"]
        assert topics[name]["message_count"] == N
        assert meta["type"] == type_name
        assert meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == TYPESTORE.hash_rihs01(type_name)
        (qos,) = meta["offered_qos_profiles"]
        assert qos["reliability"] == "reliable"
        assert qos["durability"] == "volatile"
        assert qos["deadline"] == {"sec": 9223372036, "nsec": 854775807}

    # contents, read back with rosbags
    messages = read_bag(bag)
    assert {k: len(v) for k, v in messages.items()} == {"/measurement": N, "/reference": N}
    for i, (stamp, msg) in enumerate(messages["/measurement"]):
        sent = _joint_state(i)
        assert stamp > 0
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (100 + i, 1000 * i)
        assert msg.header.frame_id == sent.header.frame_id
        assert msg.name == list(sent.name)
        np.testing.assert_array_equal(msg.velocity, sent.velocity)
        np.testing.assert_array_equal(msg.position, sent.position)
        np.testing.assert_array_equal(msg.effort, sent.effort)
    for i, (_, msg) in enumerate(messages["/reference"]):
        sent = _trajectory(i)
        assert msg.joint_names == ["carriage"]
        assert len(msg.points) == 2
        for got, want in zip(msg.points, sent.points):
            np.testing.assert_array_equal(got.positions, want.positions)
            np.testing.assert_array_equal(got.velocities, want.velocities)
            np.testing.assert_array_equal(got.accelerations, want.accelerations)
            assert got.time_from_start.nanosec == want.time_from_start.nanosec

    # the MCAP file itself, with the mcap reader
    with open(bag / "run1_0.mcap", "rb") as handle:
        reader = make_reader(handle)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == 2 * N
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            JOINT_STATE: "ros2msg", TRAJECTORY: "ros2msg"}
        definition = next(s for s in summary.schemas.values() if s.name == JOINT_STATE).data
        assert b"float64[] velocity" in definition
        assert b"\nMSG: std_msgs/Header\n" in definition
        assert b"\nMSG: builtin_interfaces/Time\n" in definition
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            (qos,) = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert qos["reliability"] == "reliable"
            schema = summary.schemas[channel.schema_id]
            assert channel.metadata["topic_type_hash"] == TYPESTORE.hash_rihs01(schema.name)
        rosbag2 = {m.name: m.metadata for m in reader.iter_metadata()}
        assert yaml.safe_load(rosbag2["rosbag2"]["serialized_metadata"])["message_count"] == 2 * N
        publish_times = [m.publish_time for _, c, m in reader.iter_messages(["/measurement"])]
    assert publish_times == [(100 + i) * 10**9 + 1000 * i for i in range(N)]


@pytest.mark.ros
def test_sigterm_finalises_too(nodes, ros_node, spin_until, tmp_path):
    """SIGTERM (what a process manager sends) also gives a complete bag and exit code 0."""
    bag = tmp_path / "term"
    recorder = _start_recorder(nodes, bag)
    _publish(ros_node, spin_until, 30)
    _wait_count(recorder, 60)
    code, elapsed = _stop(recorder, signal.SIGTERM)
    assert code == 0, recorder.log_text()
    assert elapsed < 3.0
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 60
    assert {k: len(v) for k, v in read_bag(bag).items()} == {"/measurement": 30, "/reference": 30}


@pytest.mark.ros
def test_sigkill_loses_at_most_the_chunk_in_progress(nodes, ros_node, spin_until, tmp_path):
    """Killed mid-run (no footer, no metadata.yaml), the MCAP file is recovered by scanning."""
    bag = tmp_path / "killed"
    recorder = _start_recorder(nodes, bag, topics=["measurement"], chunk_size=4096,
                               flush_period=0.0)
    n = 400
    _publish(ros_node, spin_until, n, with_trajectory=False)
    _wait_count(recorder, n)
    recorder.kill()
    assert not (bag / "metadata.yaml").exists()

    header, schemas, channels, chunks = _scan_mcap(bag / "killed_0.mcap")
    assert header is not None and header.profile == "ros2"
    assert len(chunks) >= 2
    recovered = [m for chunk in chunks for m in chunk]
    assert n - len(recovered) <= max(len(c) for c in chunks)
    (channel,) = channels.values()
    assert channel.topic == "/measurement"
    assert schemas[channel.schema_id].encoding == "ros2msg"
    for i, message in enumerate(recovered):
        msg = TYPESTORE.deserialize_cdr(message.data, JOINT_STATE)
        assert msg.header.stamp.sec == 100 + i


@pytest.mark.ros
def test_sigkill_after_a_flush_period_loses_nothing(nodes, ros_node, spin_until, tmp_path):
    """With the default periodic flush, data older than the flush period is on disk."""
    bag = tmp_path / "flushed"
    recorder = _start_recorder(nodes, bag, topics=["measurement"], flush_period=0.3)
    _publish(ros_node, spin_until, 50, with_trajectory=False)
    _wait_count(recorder, 50)
    time.sleep(1.0)
    recorder.kill()
    _, _, _, chunks = _scan_mcap(bag / "flushed_0.mcap")
    assert sum(len(c) for c in chunks) == 50


@pytest.mark.ros
def test_stop_service_finalises_and_reports_counts(nodes, ros_node, spin_until, tmp_path):
    """``~/stop`` finalises the bag, answers with the counts, and the recorder exits 0."""
    from std_srvs.srv import Trigger

    bag = tmp_path / "stopped"
    recorder = _start_recorder(nodes, bag)
    _publish(ros_node, spin_until, 20)
    _wait_count(recorder, 40)
    client = ros_node.create_client(Trigger, "/recorder/stop")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(Trigger.Request())
    assert spin_until(ros_node, future.done, 10)
    response = future.result()
    assert response.success, response.message
    assert "40 messages" in response.message
    assert "/measurement 20" in response.message
    assert recorder.wait(10) == 0
    assert {k: len(v) for k, v in read_bag(bag).items()} == {"/measurement": 20, "/reference": 20}


@pytest.mark.ros
def test_a_burst_of_stop_calls_is_answered_in_full(nodes, ros_node, spin_until, tmp_path):
    """30 ``~/stop`` calls in flight: one finalises, 29 say it is done (none dropped).

    rclpy's default service QoS keeps 10 requests: the 11th of a burst went unanswered.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger

    recorder = _start_recorder(nodes, tmp_path / "burst", exit_on_stop=False)
    _publish(ros_node, spin_until, 5)
    _wait_count(recorder, 10)
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    client = ros_node.create_client(Trigger, "/recorder/stop", qos_profile=deep)
    assert client.wait_for_service(timeout_sec=10)
    spin_until(ros_node, lambda: False, 0.5)      # the server has matched the client
    futures = [client.call_async(Trigger.Request()) for _ in range(30)]
    spin_until(ros_node, lambda: all(f.done() for f in futures), 20.0)
    answered = [f.result() for f in futures if f.done()]
    assert len(answered) == 30, f"{len(answered)} of 30 answered"
    assert [r.success for r in answered] == [True] + [False] * 29
    assert all(" already finalised: " in r.message for r in answered[1:])


def _call(ros_node, spin_until, srv_type, name, request):
    client = ros_node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=10), name
    future = client.call_async(request)
    assert spin_until(ros_node, future.done, 20), name
    return future.result()


def _set_output_dir(ros_node, spin_until, value: str):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    request = SetParameters.Request(parameters=[Parameter("output_dir", value=value)
                                                .to_parameter_msg()])
    (result,) = _call(ros_node, spin_until, SetParameters, "/recorder/set_parameters",
                      request).results
    return result


@pytest.mark.ros
def test_next_bag_records_on_into_a_new_bag_without_a_loss(nodes, ros_node, spin_until,
                                                           tmp_path):
    """``~/next_bag``: the first bag ends with what was sent before it, the next holds the rest.

    The next bag's ``output_dir`` is a runtime parameter, refused while it exists (nothing
    changed: the bag being written goes on); the cut bag is finalised, complete, without
    waiting out ``drain_quiet`` (60 s here) once the next samples flow.
    """
    from std_srvs.srv import Trigger

    first, second = tmp_path / "first", tmp_path / "second"
    recorder = _start_recorder(nodes, first, exit_on_stop=False, drain_quiet=60.0,
                               drain_timeout=120.0)
    pubs = _publish(ros_node, spin_until, 20)
    _wait_count(recorder, 40)
    refused = _set_output_dir(ros_node, spin_until, str(first))
    assert not refused.successful and "exists already" in refused.reason
    assert _set_output_dir(ros_node, spin_until, str(second)).successful
    started = time.monotonic()
    response = _call(ros_node, spin_until, Trigger, "/recorder/next_bag", Trigger.Request())
    assert response.success, response.message
    assert f"recording to {second}" in response.message
    for i in range(20, 30):
        pubs[0].publish(_joint_state(i))
        pubs[1].publish(_trajectory(i))
    from rclpy.duration import Duration

    for pub in pubs:
        assert pub.wait_for_all_acked(Duration(seconds=10))
    assert spin_until(ros_node, lambda: (first / "metadata.yaml").is_file(), 20)
    assert time.monotonic() - started < 20
    again = _call(ros_node, spin_until, Trigger, "/recorder/next_bag", Trigger.Request())
    assert not again.success and "nothing changed" in again.message   # second exists
    # The stop is drained by a sample sent after it (not by 60 s of quiet); it is not written.
    client = ros_node.create_client(Trigger, "/recorder/stop")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(Trigger.Request())
    spin_until(ros_node, future.done, 1.0)
    pubs[0].publish(_joint_state(30))
    pubs[1].publish(_trajectory(30))
    assert spin_until(ros_node, future.done, 20)
    stopped = future.result()
    assert stopped.success, stopped.message
    for bag, indices in ((first, range(20)), (second, range(20, 30))):
        messages = read_bag(bag)
        assert [m.header.stamp.sec - 100 for _, m in messages["/measurement"]] == list(indices)
        assert len(messages["/reference"]) == len(indices)
        custom = yaml.safe_load((bag / "metadata.yaml").read_text())[
            "rosbag2_bagfile_information"]["custom_data"]
        assert custom["emps_recorder.complete"] == "true", custom
    assert recorder.running


@pytest.mark.ros
@pytest.mark.parametrize("case", ["under_proc", "file_in_the_way", "exists"])
def test_unusable_output_dir_is_a_clear_error_at_start(nodes, tmp_path, case):
    """No bag can be made there: exit code 1 at once with a message that says why."""
    blocker = tmp_path / "blocker"
    blocker.write_text("not a directory")
    existing = tmp_path / "existing"
    existing.mkdir()
    target, reason = {
        "under_proc": ("/proc/emps_no_such_dir/bag", "cannot create bag directory"),
        "file_in_the_way": (str(blocker / "bag"), "cannot create bag directory"),
        "exists": (str(existing), "exists already"),
    }[case]
    recorder = nodes.start("recorder", ros_args(params={"output_dir": target}), name="recorder")
    assert recorder.wait(20) == 1, recorder.log_text()
    log = recorder.log_text()
    assert "cannot start" in log and reason in log and target in log
    assert "Traceback" not in log
    assert list(existing.iterdir()) == []


@pytest.mark.ros
def test_ctrl_c_during_start_up_leaves_a_finalised_bag(rclpy_context, tmp_path, monkeypatch):
    """A KeyboardInterrupt once the bag exists (still in ``__init__``) closes it: it reads."""
    from rclpy.parameter import Parameter

    from emps_control.nodes import recorder_node

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(recorder_node.RecorderNode, "_discover", interrupted)
    bag = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        recorder_node.RecorderNode(context=rclpy_context, parameter_overrides=[
            Parameter("output_dir", value=str(bag))])
    assert read_bag(bag) == {}                   # rosbags opens it: finalised, empty
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 0


@pytest.mark.ros
def test_a_callback_cut_off_by_a_signal_is_not_an_error(rclpy_context, tmp_path):
    """SIGINT shuts the context down while discovery asks the graph: the callback ends quietly.

    The recorder polls the graph every 0.1 s while a topic has no publisher; a signal landing
    during that query raised "rcl node's context is invalid" out of the executor, and the
    recorder exited 1 (seen in a stress run). Checked on the callback itself: undecorated it
    raises on a shut-down context, as the recorder runs it, it does not.
    """
    import rclpy
    from rclpy.parameter import Parameter

    from emps_control.nodes import recorder_node

    node = recorder_node.RecorderNode(context=rclpy_context, parameter_overrides=[
        Parameter("output_dir", value=str(tmp_path / "bag")),
        Parameter("topics", value=["no_publisher_here"])])
    rclpy.try_shutdown(context=rclpy_context)    # what rclpy's signal handler does
    with pytest.raises(Exception, match="context is invalid"):
        recorder_node.RecorderNode._discover.__wrapped__(node)
    assert node._discover() is None
    node.finalise(log=False)


@pytest.mark.ros
def test_namespaced_recorder_follows_its_own_sim_clock(nodes, rclpy_context, spin_until,
                                                       tmp_path):
    """Two drives side by side: ``-r __ns:=/axis1 -r /clock:=clock`` sees only /axis1.

    The recorder runs with ``use_sim_time``, so its receive times come from the clock its
    TimeSource subscribed to: they must be axis1's (1000 s...), never axis2's (2000 s...).
    """
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    bag = tmp_path / "axis1"
    recorder = _start_recorder(nodes, bag, topics=["measurement", "/clock"], namespace="/axis1",
                               remaps={"/clock": "clock"}, use_sim_time=True)
    axes = {}
    for axis, base in (("axis1", 1000), ("axis2", 2000)):
        node = Node(f"plant_{axis}", namespace=f"/{axis}", context=rclpy_context)
        axes[axis] = (node, base, node.create_publisher(Clock, "clock", _reliable_qos(200)),
                      node.create_publisher(JointState, "measurement", _reliable_qos(200)))
    node1 = axes["axis1"][0]
    assert spin_until(node1, lambda: all(p.get_subscription_count() >= 1
                                         for p in axes["axis1"][2:]), 30)
    _wait_recording(recorder, ["/axis1/measurement", "/axis1/clock"])

    def tick(k: int) -> None:
        for axis, (_, base, clock_pub, measurement_pub) in axes.items():
            clock = Clock()
            clock.clock.sec = base + k
            clock_pub.publish(clock)
            if k >= 10:
                measurement_pub.publish(_joint_state(k, frame=axis))

    for k in range(10):
        tick(k)
    _wait_count(recorder, 10)
    for k in range(10, 60):
        tick(k)
        time.sleep(0.002)
    _wait_count(recorder, 110)
    code, _ = _stop(recorder, signal.SIGINT)
    assert code == 0, recorder.log_text()
    for node, *_ in axes.values():
        node.destroy_node()

    messages = read_bag(bag)
    assert set(messages) == {"/axis1/measurement", "/axis1/clock"}
    assert [m.clock.sec for _, m in messages["/axis1/clock"]] == list(range(1000, 1060))
    measurements = messages["/axis1/measurement"]
    assert len(measurements) == 50
    assert {m.header.frame_id for _, m in measurements} == {"axis1"}
    assert all(1000e9 <= stamp < 2000e9 for stamp, _ in measurements)


def _rss_anon_kib(pid: int) -> int:
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("RssAnon:"):
            return int(line.split()[1])
    raise AssertionError(f"no RssAnon for pid {pid}")


@pytest.mark.ros
@pytest.mark.slow
def test_recorder_memory_does_not_grow_with_the_messages(nodes, ros_node, spin_until,
                                                         tmp_path):
    """Tens of thousands of messages after a warm-up leave the recorder's heap flat.

    Regression test for issue #5: ``rclpy.spin_until_future_complete`` (Jazzy) kept a callback
    per message taken, ~250-300 B each (+7-9 MB here). Bursts of ``burst`` messages, each
    recorded completely before the next, so the middleware's queues peak in the warm-up already.
    """
    from sensor_msgs.msg import JointState

    burst, warmup_bursts, measured_bursts = 5000, 2, 6
    bag = tmp_path / "long"
    recorder = _start_recorder(nodes, bag, topics=["measurement"], queue_depth=2 * burst)
    pub = ros_node.create_publisher(JointState, "measurement", _reliable_qos(2 * burst))
    assert spin_until(ros_node, lambda: pub.get_subscription_count() >= 1, 30)
    _wait_recording(recorder, ["/measurement"])
    msg = _joint_state(0)
    sent = 0

    def publish_burst() -> None:
        nonlocal sent
        for _ in range(burst):
            sent += 1
            msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + sent, sent
            pub.publish(msg)
        _wait_count(recorder, sent, timeout=60)

    for _ in range(warmup_bursts):
        publish_burst()
    time.sleep(1.5)  # a flush period: the chunk in progress is written, buffers reset
    before = _rss_anon_kib(recorder.pid)
    for _ in range(measured_bursts):
        publish_burst()
    time.sleep(1.5)
    growth = _rss_anon_kib(recorder.pid) - before
    per_message = growth * 1024 / (measured_bursts * burst)
    print(f"recorder RssAnon {before} KiB {growth:+d} KiB over {measured_bursts * burst} "
          f"messages: {per_message:+.1f} B/message")
    assert per_message < 50, f"recorder heap grew {growth} KiB: {per_message:.0f} B/message"
    code, _ = _stop(recorder, signal.SIGINT)
    assert code == 0, recorder.log_text()
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == sent


def test_bag_writer_alone_round_trips_through_rosbags(tmp_path):
    """The writer works without ROS (offline tools); rosbags reads what it wrote."""
    header = TYPESTORE.types["std_msgs/msg/Header"]
    time_type = TYPESTORE.types["builtin_interfaces/msg/Time"]
    joint_state = TYPESTORE.types[JOINT_STATE]
    with BagWriter(tmp_path / "offline", chunk_size=2048) as writer:
        writer.add_topic("/measurement", JOINT_STATE)
        for i in range(30):
            msg = joint_state(header=header(stamp=time_type(sec=5, nanosec=i), frame_id=""),
                              name=["motor"], position=np.array([float(i)]),
                              velocity=np.array([], float), effort=np.array([], float))
            writer.write("/measurement", bytes(TYPESTORE.serialize_cdr(msg, JOINT_STATE)),
                         log_time_ns=10**9 + i)
    info = yaml.safe_load((tmp_path / "offline" / "metadata.yaml").read_text())
    info = info["rosbag2_bagfile_information"]
    assert info["message_count"] == 30
    assert info["duration"]["nanoseconds"] == 29
    assert info["starting_time"]["nanoseconds_since_epoch"] == 10**9
    (msgs,) = read_bag(tmp_path / "offline").values()
    assert [stamp for stamp, _ in msgs] == [10**9 + i for i in range(30)]
    assert [m.position[0] for _, m in msgs] == [float(i) for i in range(30)]
    with open(tmp_path / "offline" / "offline_0.mcap", "rb") as handle:
        publish_times = [m.publish_time for _, _, m in make_reader(handle).iter_messages()]
    assert publish_times == [5 * 10**9 + i for i in range(30)]


def test_bag_writer_refuses_a_nearly_full_disk(tmp_path):
    """Too little free space is reported at creation, and no half-made bag is left behind."""
    from emps_control.bag import BagError

    with pytest.raises(BagError, match="free on the file system"):
        BagWriter(tmp_path / "full", min_free_bytes=2**62)
    assert not (tmp_path / "full").exists()
