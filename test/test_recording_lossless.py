"""Lossless recording (issue #12): lockstep bags hold every sample, losses are counted exactly.

The lockstep cycles run ``benchmarks/record_stress.py`` (the big stress run uses the same code)
as a process; the loss accounting and the stop's cut are checked on the take loop itself, with
scripted sequence numbers (no middleware): written plus reported lost must be what was sent.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import time

import pytest

from emps_control.bag_reader import read_bag
from emps_control.nodes.recorder_node import TopicTally

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("order,pause", [("demo", 0.0), ("running", 0.0), ("running", 3.0)])
def test_lockstep_runs_are_recorded_without_a_gap(ros_domain_id, order, pause):
    """Stopped as emps_demo does, or with ~/stop mid-run: every sample on every topic.

    With ``pause`` the recorder is SIGSTOPped for 3 s mid-run, > 1000 samples of the loop:
    without the plant's wait for acknowledgements every 500 samples its writers overwrite
    ~750-1500 samples the recorder never got (seen with the wait disabled).
    """
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "record_stress.py"), "--cycles", "2",
         "--order", order, "--pause-recorder", str(pause), "--domain-id", str(ros_domain_id)],
        capture_output=True, text=True, timeout=300, env=dict(os.environ))
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    assert "2 cycles" in result.stdout and "0 incomplete" in result.stdout


class _ScriptedSubscription:
    """Stands in for a raw rclpy subscription: hands out scripted (CDR, message info) pairs."""

    msg_type = None

    def __init__(self, sequence_numbers, source_ns=0):
        self._queue = [(_clock_cdr(seq), {"source_timestamp": source_ns, "received_timestamp": seq,
                                          "publication_sequence_number": seq})
                       for seq in sequence_numbers]
        self.handle = self

    def take_message(self, msg_type, raw):
        return self._queue.pop(0) if self._queue else None

    def get_publisher_count(self):
        return 1


def _clock_cdr(seq: int) -> bytes:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    clock = store.types["rosgraph_msgs/msg/Clock"]
    time_type = store.types["builtin_interfaces/msg/Time"]
    return bytes(store.serialize_cdr(clock(clock=time_type(sec=seq, nanosec=0)),
                                     "rosgraph_msgs/msg/Clock"))


def test_take_loop_writes_everything_and_counts_each_lost_sample(tmp_path):
    """Sequence numbers 1-3, 6, 7, 10: 6 written, 4 lost, each gap reported at once."""
    from emps_control.bag import BagWriter
    from emps_control.nodes.recorder_node import TakeLoop

    class SystemClock:
        ros_time_is_active = False

    gaps = []
    writer = BagWriter(tmp_path / "scripted")
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    loop = TakeLoop(writer, SystemClock(), 0.0, on_error=gaps.append,
                    on_gap=lambda topic, missing, tally: gaps.append((topic, missing)))
    loop.add("/clock", _ScriptedSubscription([1, 2, 3, 6, 7, 10]), publishers=1)
    assert loop.drain(quiet=0.05, timeout=2.0) == []
    writer.close()
    assert gaps == [("/clock", 2), ("/clock", 2)]
    assert loop.tallies["/clock"].report(writer.counts["/clock"], drained=True) == {
        "messages": 6, "lost": 4, "drained": True, "gaps": [[4, 2], [8, 2]]}
    assert [m.clock.sec for _, m in read_bag(tmp_path / "scripted")["/clock"]] == \
        [1, 2, 3, 6, 7, 10]


def test_samples_sent_after_the_stop_are_not_written(tmp_path):
    """The stop is a cut: a sample stamped later by its writer ends the drain, unwritten."""
    from emps_control.bag import BagWriter
    from emps_control.nodes.recorder_node import TakeLoop

    class SystemClock:
        ros_time_is_active = False

    writer = BagWriter(tmp_path / "cut")
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    loop = TakeLoop(writer, SystemClock(), 0.0, on_error=None, on_gap=lambda *a: None)
    loop.add("/clock", _ScriptedSubscription([1]), publishers=1)
    time.sleep(0.1)   # sample 1 taken while recording
    loop._subscriptions["/clock"] = _ScriptedSubscription([2], source_ns=2**62)
    assert loop.drain(quiet=60.0, timeout=5.0) == []   # drained by the cut, not by quiet
    writer.close()
    tally = loop.tallies["/clock"]
    assert tally.past_cut and tally.after_stop == 1
    assert writer.counts["/clock"] == 1


def test_tally_counts_gaps_restarts_and_skips_shared_topics():
    """A jump is a loss; going back is a new publisher; with two publishers nothing is counted."""
    tally = TopicTally()
    assert [tally.count(seq) for seq in (5, 6, 9, 10, 1, 2, 4)] == [0, 0, 2, 0, 0, 0, 1]
    assert tally.lost == 3
    assert tally.gaps == [[7, 2], [3, 1]]
    shared = TopicTally(publishers=2)
    assert [shared.count(seq) for seq in (1, 5, 2, 9)] == [0, 0, 0, 0]
    assert shared.lost == 0
    assert shared.report(4, drained=True) == {"messages": 4, "lost": 0, "drained": True,
                                              "publishers": 2}
