"""A run's first answer waits until the writers match every reader the graph shows."""

import math
import types

import pytest

rclpy_qos = pytest.importorskip("rclpy.qos")

from emps_control.nodes.matching import ReaderMatch, unmatched_readers  # noqa: E402

VOLATILE = rclpy_qos.DurabilityPolicy.VOLATILE
LATCHED = rclpy_qos.DurabilityPolicy.TRANSIENT_LOCAL


class FakeGraph:
    """A node's graph view and log, and a writer whose matched count the test sets."""

    def __init__(self, readers, matched):
        self.readers, self.matched, self.warnings = readers, matched, []

    def get_subscriptions_info_by_topic(self, topic):
        """Return the graph's readers of ``topic`` (their QoS durability only)."""
        return [types.SimpleNamespace(qos_profile=types.SimpleNamespace(durability=d))
                for d in self.readers]

    def get_logger(self):
        """Return a logger that keeps its warnings."""
        return types.SimpleNamespace(warning=self.warnings.append)

    def publisher(self):
        """Return the writer, matched with ``self.matched`` readers."""
        return types.SimpleNamespace(topic_name="/command",
                                     get_subscription_count=lambda: self.matched)


def test_readers_that_cannot_match_a_volatile_writer_are_not_waited_for():
    """Two volatile readers and a latched one in the graph, one matched: one missing."""
    graph = FakeGraph([VOLATILE, VOLATILE, LATCHED], matched=1)
    assert unmatched_readers(graph, graph.publisher()) == 1
    graph.matched = 2
    assert unmatched_readers(graph, graph.publisher()) == 0


def test_the_first_answer_waits_until_matched_then_goes_out():
    """Not ready while a reader is unmatched; ready as soon as it is, without a warning."""
    now = [0.0]
    graph = FakeGraph([VOLATILE, VOLATILE], matched=1)
    match = ReaderMatch(graph, [graph.publisher()], wait=2.0, clock=lambda: now[0])
    assert not match.ready()
    now[0] = 1.9
    assert not match.ready()
    graph.matched = 2
    assert match.ready() and graph.warnings == []


def test_a_reader_that_never_matches_holds_the_run_at_most_wait_then_warns():
    """After ``wait`` the answer goes out, loudly; the next run waits afresh."""
    now = [10.0]
    graph = FakeGraph([VOLATILE], matched=0)
    match = ReaderMatch(graph, [graph.publisher()], wait=2.0, clock=lambda: now[0])
    assert not match.ready()
    now[0] = 12.0
    assert match.ready()
    assert len(graph.warnings) == 1 and "/command" in graph.warnings[0]
    now[0] = 20.0
    assert not match.ready()


@pytest.mark.ros
def test_a_held_back_sample_0_keeps_its_controller_state(rclpy_context):
    """The controller's state of sample 0 goes out with the answer once the readers match.

    The controller steps on the first offer of sample 0 but holds its answer back; the plant's
    re-offer is answered with the same command and no new output. The held-back output must
    still be published then, once: a recorder gets ``controller_state`` from sample 0 on.
    """
    from builtin_interfaces.msg import Duration
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from emps_control.nodes.controller_node import ControllerNode

    node = ControllerNode(context=rclpy_context)
    try:
        sent = {"command": [], "controller_state": []}
        for attr, topic in (("_pub_command", "command"), ("_pub_state", "controller_state")):
            setattr(node, attr, types.SimpleNamespace(publish=sent[topic].append,
                                                      get_subscription_count=lambda: 1))
        matched = [False]
        node._first_answer = types.SimpleNamespace(ready=lambda: matched[0])
        measurement = JointState(name=["motor", "carriage"], position=[math.nan, 0.0],
                                 velocity=[0.0, math.nan])
        points = [JointTrajectoryPoint(positions=[0.0], velocities=[0.0], accelerations=[0.0],
                                       time_from_start=Duration(nanosec=ns))
                  for ns in (0, 1_000_000)]
        node._on_reference(JointTrajectory(joint_names=["carriage"], points=points))
        node._on_measurement(measurement)
        assert sent == {"command": [], "controller_state": []}      # held back
        node._on_measurement(measurement)                           # offered again, held
        matched[0] = True
        node._on_measurement(measurement)                           # offered again, answered
        assert len(sent["command"]) == 1 and len(sent["controller_state"]) == 1
        node._on_measurement(measurement)                           # a later repeat
        assert len(sent["command"]) == 2 and len(sent["controller_state"]) == 1
    finally:
        node.destroy_node()
