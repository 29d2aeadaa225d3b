"""The hand-written CDR of controller_state against rclpy's serialization of the same message."""

from __future__ import annotations

import pytest

from emps_control.nodes.messages import status_array, status_array_cdr
from emps_control.nodes.stamps import stamp_of

VALUES = [("x_ed", -0.0123456789012345), ("m_frs", 0.036), ("enable", True), ("adapt", False),
          ("samples", 12345), ("compensation", "injected"), ("last_rejection", ""),
          ("unicode", "µm·ms"), ("nan", float("nan")), ("big", 1e300)]


@pytest.mark.parametrize("name", ["", "/c", "/co", "/con", "/controller", "/ns/controller"])
@pytest.mark.parametrize("ok", [True, False])
@pytest.mark.parametrize("stamp_ns", [0, 1, 999_999_999, 1_000_000_000, 123_456_789_012_345])
def test_status_array_cdr_is_what_rclpy_serializes(name, ok, stamp_ns):
    """Every alignment case (strings of length 0..n), both levels, stamps at the second's edges."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message, serialize_message

    for cut in range(len(VALUES) + 1):
        values = VALUES[:cut]
        ours = status_array_cdr(name, "injected", values, stamp_ns, ok)
        theirs = status_array(name, "injected", values, stamp_of(stamp_ns), ok)
        # the same length as rclpy's (whose padding bytes are not zeroed: not the same bytes)
        assert len(ours) == len(serialize_message(theirs))
        got = deserialize_message(ours, DiagnosticArray)
        # NaN != NaN: compare the texts, which is what the message carries
        assert [(kv.key, kv.value) for kv in got.status[0].values] == \
            [(kv.key, kv.value) for kv in theirs.status[0].values]
        got.status[0].values = theirs.status[0].values = []
        assert got == theirs
