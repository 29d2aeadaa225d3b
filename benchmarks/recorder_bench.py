"""Recorder benchmark: how many messages/s the ``recorder`` process takes and writes.

``flood`` (this file run as a process) publishes ``N`` JointStates shaped like the plant's
``measurement`` (serialised once, published raw) round-robin on six topics (the realtime loop
has six per-sample topics), reliable keep-all, as fast as flow control lets it, and waits until
the recorder has acknowledged all. ``messages_per_s`` is the recorder's message count over the
span of its log times (receive times) in the finalised bag, read with the mcap reader: a lower
bound of its capacity, since the delivery may be the slower end. ``capacity_per_cpu_s`` is
messages per CPU second of the recorder process (its polling included), what it would take
with a core of its own.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import VENV_BIN, cpu_seconds, log  # noqa: E402,I001
from emps_control import launching  # noqa: E402

TOPICS = tuple(f"flood{i}" for i in range(6))


def flood(count: int) -> dict:
    """Publish ``count`` messages over TOPICS once the recorder matched them all."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("flood")
    # Keep-all: a writer that runs ahead waits for the recorder (flow control) rather than
    # overwriting what it has not taken, so the flood measures the recorder, never loses.
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pubs = [node.create_publisher(JointState, topic, qos) for topic in TOPICS]
    deadline = time.monotonic() + 60.0
    while not all(p.get_subscription_count() for p in pubs):
        if time.monotonic() > deadline:
            return {"error": "the recorder did not subscribe"}
        time.sleep(0.05)
    time.sleep(1.0)     # both ends matched
    # Serialised once and published raw: the publisher should not be the slower end.
    data = serialize_message(JointState(name=["motor", "carriage"],
                                        position=[float("nan"), 0.0],
                                        velocity=[0.0, float("nan")]))
    start = time.monotonic()
    for i in range(count):
        pubs[i % len(pubs)].publish(data)
    published = time.monotonic() - start
    acked = all(p.wait_for_all_acked(Duration(seconds=60)) for p in pubs)
    node.destroy_node()
    rclpy.shutdown()
    return {"published": count, "publish_s": published, "acked": acked}


def recorder_throughput(env: dict, logs: Path, count: int = 60000) -> dict:
    """Start a recorder on TOPICS, flood it, stop it; return its rate and CPU share."""
    from mcap.reader import make_reader

    from emps_control.bag_reader import read_metadata

    bag = logs / "recorder_throughput_bag"
    topics = "[" + ", ".join(TOPICS) + "]"
    with launching.node_group(env=env, log_dir=logs) as group:
        recorder = group.start(VENV_BIN / "recorder", [
            "--ros-args", "-p", f"topics:={topics}", "-p", f"output_dir:={bag}",
            "-p", "progress_period:=0.0"], name="recorder_throughput")
        publisher = group.start(sys.executable, [__file__, "flood", str(count)],
                                name="recorder_flood")
        cpu_start, wall_start = None, None
        deadline = time.monotonic() + 180.0
        while publisher.running and time.monotonic() < deadline:
            if cpu_start is None and "all topics found" in recorder.log_text():
                cpu_start, wall_start = cpu_seconds(recorder.pid), time.monotonic()
            time.sleep(0.1)
        cpu = (cpu_seconds(recorder.pid) or 0.0) - (cpu_start or 0.0)
        wall = time.monotonic() - (wall_start or time.monotonic())
        result = next((json.loads(line) for line in publisher.log_text().splitlines()
                       if line.startswith("{")), {"error": "flood did not finish"})
        code = recorder.stop(timeout=20.0)
    if "error" in result or not (bag / "metadata.yaml").exists():
        return {**result, "recorder_exit": code, "log": recorder.log_text()[-1500:]}
    with open(bag / f"{bag.name}_0.mcap", "rb") as handle:
        stats = make_reader(handle).get_summary().statistics
    span = (stats.message_end_time - stats.message_start_time) * 1e-9
    custom = read_metadata(bag).get("custom_data") or {}
    lost = sum(t["lost"] for t in json.loads(custom.get("emps_recorder.topics", "{}")).values())
    return {**result, "recorder_exit": code, "messages": stats.message_count,
            "span_s": span, "messages_per_s": stats.message_count / span if span > 0 else None,
            "lost": lost, "recorder_cpu_share": cpu / wall if wall > 0 else None,
            "recorder_cpu_us_per_message": cpu / stats.message_count * 1e6,
            "capacity_per_cpu_s": stats.message_count / cpu if cpu > 0 else None}


def main() -> int:
    """``flood N`` (the publisher role) or, alone, the throughput figure as JSON."""
    if sys.argv[1:2] == ["flood"]:
        print(json.dumps(flood(int(sys.argv[2]))), flush=True)
        return 0
    import tempfile

    from common import ros_bench_env

    logs = Path(tempfile.mkdtemp(prefix="emps_bench_recorder_"))
    log(f"recorder throughput, logs in {logs}")
    print(json.dumps(recorder_throughput(ros_bench_env(), logs), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
