"""Waiting for the readers' acknowledgements of reliable writers (lockstep pacing).

In lockstep the plant waits every ``ACK_PACE`` samples until every reliable reader of its
writers has acknowledged all it sent, so a slow reader (the recorder) slows the loop instead of
losing samples the writer's history has overwritten.
"""

from __future__ import annotations

import time

from rclpy.duration import Duration

ACK_SLICE = 0.05        # s wall time of one wait for the readers' acknowledgements


def unacknowledged(publishers, timeout: float, context, k: int) -> list[str]:
    """Wait up to ``timeout`` (s) per publisher for its readers; warn of those not all acked.

    ``publisher.wait_for_all_acked`` in slices, so that a shutdown of ``context`` cuts the
    wait short: one wait of the whole timeout kept the main thread in C for up to 5 s after a
    SIGTERM (the other nodes, stopping at the same time, no longer acknowledge).
    """
    late = []
    for publisher in publishers:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if publisher.wait_for_all_acked(Duration(seconds=max(0.0, min(ACK_SLICE, left)))):
                break
            if left <= ACK_SLICE or not context.ok():
                late.append(f"a reader of {publisher.topic_name} has not acknowledged sample "
                            f"{k} within {timeout:g} s: it may lose samples")
                break
    return late
