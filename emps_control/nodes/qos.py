"""The QoS of the nodes' topics and services, defined once: both ends of a topic must agree."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def reliable_qos(depth: int, transient_local: bool = False) -> QoSProfile:
    """Reliable keep-last QoS: the loop must lose nothing; latched for state topics."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                                  else DurabilityPolicy.VOLATILE))


# The QoS both ends of a topic must agree on, so it is defined once.
# measurement, reference, command: reliable. The writers keep 1000 samples so that an observer
# of the loop (the recorder, a test, rqt) lagging by up to 1 s of a 1 kHz run loses nothing (a
# reliable keep-last writer drops its oldest sample, acknowledged or not, when its history is
# full); in lockstep the plant also waits for its readers every ACK_PACE samples, so a slower
# observer slows the loop instead (issue #12). Not keep-all: a keep-all writer with a reader
# that was SIGKILLed (matched until its lease ends, ~20 s) blocks in publish for 100 ms and then
# fails, once its ~5000 samples are full (measured: after 6 s at 1 kHz). The loop's own readers
# keep 10: a controller that fell behind drops stale samples instead of working through a
# second of queued ones (depth is no part of QoS matching).
LOOP_QOS = reliable_qos(1000)
LOOP_READ_QOS = reliable_qos(10)
# Per-sample diagnostics (ground_truth, /clock, controller_state): as the loop's writers, so
# that a recorder gets every one.
TRACE_QOS = LOOP_QOS
ACK_PACE = 500   # lockstep: samples between waits for the readers' acknowledgements (< 1000)
STATE_QOS = reliable_qos(1, transient_local=True)    # latched state (plant_state, profile_state)
# The nodes' services: rclpy's default service QoS keeps 10 requests (and responses), so the
# 11th of a burst of concurrent calls was dropped without an answer. 1000 answers any burst a
# user can plausibly send (tested with 300 in flight); each request is still served in turn.
SERVICE_QOS = reliable_qos(1000)


def subscription_qos(offers: list, depth: int) -> QoSProfile:
    """Return a QoS that connects to all offering publishers, as rosbag2 adapts it.

    Reliable / transient-local only if every publisher offers it (else best-effort / volatile,
    which match everybody). Reliable is keep-all: the reader never drops a sample it has not
    handed over, and a full one stops acknowledging, which the lockstep plant waits for
    (``ACK_PACE``). Best effort is keep-last ``depth``: nothing holds its writers back anyway.
    """
    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
