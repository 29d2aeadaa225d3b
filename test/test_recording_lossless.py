"""Lossless recording (issue #12): lockstep bags hold every sample, losses are counted exactly.

The lockstep cycles run ``benchmarks/record_stress.py`` (the big stress run uses the same code)
as a process; the loss accounting and the stop's cut are checked on the take loop itself, with
scripted sequence numbers (no middleware): written plus reported lost must be what was sent.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from emps_control import bag_reader, launching
from emps_control.bag_reader import read_bag
from emps_control.recording import TopicTally, skipped

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("order,pause", [("demo", 0.0), ("running", 0.0), ("running", 3.0)])
def test_lockstep_runs_are_recorded_without_a_gap(ros_domain_id, order, pause):
    """Stopped as emps_demo does, or with ~/stop mid-run: every sample on every topic.

    With ``pause`` the recorder is SIGSTOPped for 3 s mid-run, > 1000 samples of the loop:
    without the plant's wait for acknowledgements every 500 samples its writers overwrite
    ~750-1500 samples the recorder never got (seen with the wait disabled). No ``plant_state``
    is lost either: the plant defers it while the recorder lacks the last one.
    """
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "record_stress.py"), "--cycles", "2",
         "--order", order, "--pause-recorder", str(pause), "--domain-id", str(ros_domain_id)],
        capture_output=True, text=True, timeout=300, env=dict(os.environ))
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    assert "2 cycles" in result.stdout and "0 incomplete" in result.stdout


def _stopped_recorder(nodes, ros_node, spin_until, bag_dir, plant_params=None,
                      while_stopped=None):
    """Run an idle lockstep plant and a recorder of plant_state and flood; stop it 3 s, flooded.

    The flood (another of the recorder's topics) fills its socket, so what the plant sends
    meanwhile is dropped and must be repaired from the writer's history. ``while_stopped`` is
    called meanwhile. Return the recorder's per-topic counts from metadata.yaml.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    recorder = nodes.start("recorder", launching.ros_args(params={
        "topics": ["plant_state", "flood"], "output_dir": str(bag_dir)}), name="recorder")
    plant = nodes.start("plant_sim", launching.ros_args(params={
        "autostart": False, **(plant_params or {})}), name="plant_sim")
    flood = ros_node.create_publisher(JointState, "flood",
                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    assert plant.wait_for_log(r"\]: ready", 60.0), nodes.logs()
    assert recorder.wait_for_log("all topics found", 60.0), nodes.logs()
    time.sleep(1.0)
    recorder.send_signal(signal.SIGSTOP)
    big = JointState(position=[0.0] * 4000)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        flood.publish(big)
        time.sleep(0.002)
    if while_stopped is not None:
        while_stopped()
    recorder.send_signal(signal.SIGCONT)
    time.sleep(1.5)
    assert _trigger(spin_until, ros_node, "/recorder/stop").done(), nodes.logs()
    return json.loads(bag_reader.read_metadata(bag_dir)["custom_data"]["emps_recorder.topics"])


def _trigger(spin_until, ros_node, service, timeout=30.0):
    """Call a Trigger ``service``; return its future (done unless ``timeout`` s passed)."""
    from std_srvs.srv import Trigger

    client = ros_node.create_client(Trigger, service)
    assert client.wait_for_service(20.0), service
    future = client.call_async(Trigger.Request())
    spin_until(ros_node, future.done, timeout)
    return future


@pytest.mark.ros
@pytest.mark.slow
def test_a_stopped_recorder_loses_no_plant_state(nodes, ros_node, spin_until, tmp_path):
    """In lockstep the latched plant_state is deferred for a SIGSTOPped recorder: none lost.

    Its writer keeps one state (a late joiner must not get old run ids). An idle lockstep plant
    publishes one every 0.5 s: ~5 were lost (counted, bag incomplete) until the plant deferred
    a periodic state while a reliable reader lacked the last one.
    """
    counts = _stopped_recorder(nodes, ros_node, spin_until, tmp_path / "bag")
    assert counts["/flood"]["lost"] > 0, counts     # the flood did fill the recorder's socket
    assert counts["/plant_state"]["lost"] == 0, counts
    assert counts["/plant_state"]["messages"] >= 4, counts      # before and after the stop


@pytest.mark.ros
@pytest.mark.slow
def test_a_stopped_plant_state_reader_does_not_hold_up_the_plant_services(nodes, ros_node,
                                                                         spin_until, tmp_path):
    """A reset while the recorder is stopped is answered at once, not after lockstep_timeout.

    A plant that waited for the readers' acknowledgement before an event's state blocked its
    executor (services, watchdog) for up to lockstep_timeout (here 30 s).
    """
    answered = []

    def reset():
        started = time.monotonic()
        future = _trigger(spin_until, ros_node, "/plant_sim/reset", timeout=20.0)
        answered.append((future.done(), time.monotonic() - started))

    _stopped_recorder(nodes, ros_node, spin_until, tmp_path / "bag", {"lockstep_timeout": 30.0},
                      reset)
    assert answered[0][0] and answered[0][1] < 10.0, answered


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


class _SystemClock:
    ros_time_is_active = False


def _recording(writer, gaps=None, finalised=None):
    from emps_control.recording import Recording

    return Recording(writer, _SystemClock(), 0.0, on_error=print,
                     on_gap=lambda topic, missing, seq, bag: (gaps if gaps is not None
                                                              else []).append((topic, missing)),
                     on_finalised=(finalised.append if finalised is not None else print))


def _source(subscription):
    from emps_control.recording import Source

    return Source(subscription, "rosgraph_msgs/msg/Clock", [], None, publishers=1)


def test_take_loop_writes_everything_and_counts_each_lost_sample(tmp_path):
    """Sequence numbers 1-3, 6, 7, 10: 6 written, 4 lost, each gap reported at once."""
    from emps_control.bag import BagWriter

    gaps = []
    recording = _recording(BagWriter(tmp_path / "scripted"), gaps)
    recording.add("/clock", _source(_ScriptedSubscription([1, 2, 3, 6, 7, 10])))
    bag = recording.stop(quiet=0.05, timeout=2.0)
    assert bag.undrained == [] and bag.writer.closed
    assert gaps == [("/clock", 2), ("/clock", 2)]
    assert bag.report(recording.sources)["/clock"] == {
        "messages": 6, "lost": 4, "drained": True, "gaps": [[4, 2], [8, 2]]}
    assert [m.clock.sec for _, m in read_bag(tmp_path / "scripted")["/clock"]] == \
        [1, 2, 3, 6, 7, 10]
    recording.shutdown(0.0, 0.0)


def test_samples_sent_after_the_stop_are_not_written(tmp_path):
    """The stop is a cut: a sample stamped later by its writer ends the drain, unwritten."""
    from emps_control.bag import BagWriter

    recording = _recording(BagWriter(tmp_path / "cut"))
    recording.add("/clock", _source(_ScriptedSubscription([1])))
    time.sleep(0.1)   # sample 1 taken while recording
    recording.sources["/clock"].subscription = _ScriptedSubscription([2], source_ns=2**62)
    bag = recording.stop(quiet=60.0, timeout=5.0)
    assert bag.undrained == []       # drained by the cut, not by quiet
    tally = bag.tallies["/clock"]
    assert tally.past_cut and tally.after_stop == 1
    assert bag.writer.counts["/clock"] == 1
    recording.shutdown(0.0, 0.0)


def test_next_bag_splits_at_the_cut_without_a_loss_or_a_wait(tmp_path):
    """Samples sent before ``next_bag`` go to the old bag, later ones to the new: none twice.

    The old bag is finalised by the thread as soon as a sample sent after the cut arrives
    (not after ``quiet``, 60 s here); sequence numbers run on across the bags, so a sample
    lost at the boundary is counted in the new one.
    """
    from emps_control.bag import BagWriter

    finalised = []
    gaps = []
    recording = _recording(BagWriter(tmp_path / "first"), gaps, finalised)
    source = _source(_ScriptedSubscription([1, 2]))
    recording.add("/clock", source)
    time.sleep(0.1)
    started = time.monotonic()
    new, old = recording.next_bag(lambda: BagWriter(tmp_path / "second"), quiet=60.0,
                                  timeout=30.0)
    cut = old.cut_ns
    # sent before the cut but taken after it, then two sent after, one lost between them
    source.subscription = _ScriptedSubscription([3], source_ns=cut - 1)
    time.sleep(0.05)
    source.subscription = _ScriptedSubscription([4, 6], source_ns=cut + 1)
    assert old.drained.wait(5.0) and time.monotonic() - started < 5.0
    assert finalised == [old] and old.complete()
    last = recording.stop(quiet=0.05, timeout=2.0)
    assert last is new and new.tallies["/clock"].lost == 1 and gaps == [("/clock", 1)]
    first = [m.clock.sec for _, m in read_bag(tmp_path / "first")["/clock"]]
    second = [m.clock.sec for _, m in read_bag(tmp_path / "second")["/clock"]]
    assert (first, second) == ([1, 2, 3], [4, 6])
    recording.shutdown(0.0, 0.0)


def test_next_bag_is_refused_while_the_last_one_drains(tmp_path):
    """A second ``next_bag`` before the cut bag has drained changes nothing, makes nothing."""
    from emps_control.bag import BagWriter
    from emps_control.recording import RecordingError

    recording = _recording(BagWriter(tmp_path / "a"))
    recording.add("/clock", _source(_ScriptedSubscription([1])))
    recording.next_bag(lambda: BagWriter(tmp_path / "b"), quiet=60.0, timeout=60.0)
    with pytest.raises(RecordingError, match="still draining"):
        recording.next_bag(lambda: BagWriter(tmp_path / "c"), quiet=60.0, timeout=60.0)
    assert not (tmp_path / "c").exists()
    assert recording.bag.path == tmp_path / "b"
    assert len(recording.shutdown(0.0, 0.0)) == 2


def test_tally_counts_gaps_restarts_and_skips_shared_topics():
    """A jump is a loss; going back is a new publisher; with two publishers nothing is counted."""
    last, counted = None, []
    for seq in (5, 6, 9, 10, 1, 2, 4):
        counted.append(skipped(last, seq, publishers=1))
        last = seq
    assert counted == [0, 0, 2, 0, 0, 0, 1]
    assert [skipped(a, b, publishers=2) for a, b in ((1, 5), (5, 2), (2, 9))] == [0, 0, 0]
    tally = TopicTally(publishers=2)
    tally.lose(7, 2)
    assert tally.report(4, drained=True) == {"messages": 4, "lost": 2, "drained": True,
                                             "gaps": [[7, 2]], "publishers": 2}


def test_a_bag_opened_during_a_pass_gets_the_samples_sent_after_it(tmp_path):
    """The take thread looked the bags up, then ``next_bag`` cut: a later sample is the new one's.

    Scripted race: the subscription calls ``next_bag`` from inside the take (the pass has
    already looked up the bags), then hands out a sample sent after the cut. It must be
    written to the new bag, not dropped as sent after the old one's cut.
    """
    from emps_control.bag import BagWriter

    recording = _recording(BagWriter(tmp_path / "old"))

    class Racing(_ScriptedSubscription):
        def take_message(self, msg_type, raw):
            if not self._queue:
                return None
            recording.next_bag(lambda: BagWriter(tmp_path / "new"), quiet=0.05, timeout=2.0)
            data, info = self._queue.pop(0)
            return data, {**info, "source_timestamp": time.time_ns()}

    recording.add("/clock", _source(Racing([7])))
    time.sleep(0.2)     # taken, the bag changed
    assert recording.stop(quiet=0.05, timeout=2.0).path == tmp_path / "new"
    recording.shutdown(0.0, 0.0)
    assert read_bag(tmp_path / "old")["/clock"] == []
    assert [m.clock.sec for _, m in read_bag(tmp_path / "new")["/clock"]] == [7]
