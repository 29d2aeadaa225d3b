"""Message stamps as integer nanoseconds, the loop's sample clock (no rclpy here).

Integers, not float seconds: sample k of the loop is stamped exactly ``k * Ts`` and compared
for equality. Free of rclpy so that the rclpy-free supervisor uses the same conversion.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time

NS_PER_S = 1_000_000_000


def stamp_of(ns: int) -> Time:
    """Return a ``builtin_interfaces/Time`` for ``ns`` nanoseconds."""
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def ns_of(stamp) -> int:
    """Return the nanoseconds of a ``builtin_interfaces/Time`` (or ``Duration``)."""
    return stamp.sec * NS_PER_S + stamp.nanosec
