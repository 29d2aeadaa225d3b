"""Hold a run's first answer until this node's writers have matched every reader in the graph.

A DDS writer sends nothing to a reader it has not matched, and matching is not symmetric: a
recorder whose reader has found the controller's writer may still be unknown to that writer
(under load one side lagged the other by up to 2.7 s). Sample 0 of a run is offered again by
the plant until it is answered (the start-up handshake), so the controller and the reference
generator can simply not answer it yet: the loop starts only once their writers reach every
reader, and a recorder gets a run from its first sample by construction. A reader that never
matches (a process that hangs in discovery) holds the run for at most ``wait`` seconds, then
the answer goes out with a warning naming the topic: loud, not stuck.
"""

from __future__ import annotations

import time

from rclpy.qos import DurabilityPolicy


def unmatched_readers(node, publisher) -> int:
    """Return how many readers of the publisher's topic the graph shows that it has not matched.

    Readers that cannot match a volatile writer (transient local) are not counted.
    """
    readers = sum(1 for info in node.get_subscriptions_info_by_topic(publisher.topic_name)
                  if info.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL)
    return max(0, readers - publisher.get_subscription_count())


class ReaderMatch:
    """Whether a run's first answer may go out now (see the module docstring)."""

    def __init__(self, node, publishers, wait: float = 2.0, clock=time.monotonic):
        self.node, self.publishers, self.wait, self.clock = node, list(publishers), wait, clock
        self._since = None

    def ready(self) -> bool:
        """Return True once every writer has matched the graph's readers, or after ``wait``."""
        late = [p.topic_name for p in self.publishers if unmatched_readers(self.node, p)]
        now = self.clock()
        if not late:
            self._since = None
            return True
        if self._since is None:
            self._since = now
        if now - self._since < self.wait:
            return False
        self.node.get_logger().warning(
            f"answering a run's first sample although {', '.join(late)} has not matched every "
            f"reader the graph shows after {self.wait:g} s: those readers miss its start")
        self._since = None
        return True
