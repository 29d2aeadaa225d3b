"""The stall guard of a realtime loop: a main loop blocked too long ends the process, loudly.

``faulthandler``'s timer runs in a C thread that needs neither the GIL nor the main thread, so
it fires also when the main loop is blocked in the middleware with the GIL held (issue #12: in
rcl_publish, ignoring SIGTERM): it writes every thread's stack to the log and ends the process
with exit code 1: no plant, no torque, loud. No rclpy here.
"""

from __future__ import annotations

import faulthandler
import math
import time


class StallGuard:
    """Re-armed at each pass of the loop; ``timeout`` (s of wall time) <= 0 disables it."""

    def __init__(self, timeout: float):
        self.timeout = timeout
        self._armed = -math.inf

    def passed(self) -> None:
        """Note a pass of the loop: the process ends if it does not pass again within ``timeout``.

        Re-armed every quarter of the timeout (starting the timer's thread costs ~0.1 ms).
        """
        if self.timeout <= 0:
            return
        now = time.monotonic()
        if now - self._armed >= self.timeout / 4:
            faulthandler.dump_traceback_later(self.timeout, exit=True)
            self._armed = now

    def cancel(self) -> None:
        """Disarm while the loop stops on purpose, until it passes again."""
        faulthandler.cancel_dump_traceback_later()
        self._armed = -math.inf
