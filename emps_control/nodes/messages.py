"""Small helpers for the nodes' messages: diagnostics key-values, the plant's run id, listeners."""

from __future__ import annotations

import struct

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue


def listened(publisher) -> bool:
    """Whether a volatile per-sample topic has a subscriber.

    If not, building and sending the message is skipped (nobody could ever receive it), which
    keeps unobserved diagnostics off the loop's CPU budget.
    """
    return publisher.get_subscription_count() > 0


def value_text(value) -> str:
    """Return a KeyValue's value: bools as true/false, floats as ``repr`` (exact), else str."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def kv(key: str, value) -> KeyValue:
    """Return a DiagnosticStatus KeyValue (:func:`value_text`)."""
    return KeyValue(key=key, value=value_text(value))


def status_array(name: str, message: str, values, stamp=None, ok: bool = True,
                 hardware_id: str = "emps_control") -> DiagnosticArray:
    """Return a DiagnosticArray of one status, OK (else WARN); ``values``: (key, value)s."""
    msg = DiagnosticArray(status=[DiagnosticStatus(
        level=DiagnosticStatus.OK if ok else DiagnosticStatus.WARN, name=name,
        hardware_id=hardware_id, message=message,
        values=[kv(key, value) for key, value in values])])
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


_U32 = struct.Struct("<I").pack
_PAD = (b"", b"\x00\x00\x00", b"\x00\x00", b"\x00")   # to 4-byte alignment, by length % 4
_CDR_LE = b"\x00\x01\x00\x00"      # encapsulation header: plain CDR, little endian


def _cdr_string(buf: bytearray, text: str) -> None:
    buf += _PAD[len(buf) & 3]   # aligned from the body, which starts after the 4-byte header
    data = text.encode()
    buf += _U32(len(data) + 1)
    buf += data
    buf += b"\x00"


def status_array_cdr(name: str, message: str, values, stamp_ns: int, ok: bool = True,
                     hardware_id: str = "emps_control") -> bytes:
    """Return :func:`status_array`'s message serialized (CDR), for ``Publisher.publish``.

    Written by hand for the per-sample controller_state: rclpy builds and converts 24
    KeyValue objects at ~300 µs a sample (measured), which at 1 kHz is a third of a core on
    the loop's critical path once something records it; this takes about half. Pinned
    to rclpy's own serialization by test_messages.
    """
    buf = bytearray(_CDR_LE)
    buf += struct.pack("<iI", *divmod(stamp_ns, 1_000_000_000))
    _cdr_string(buf, "")                  # header.frame_id
    buf += _PAD[len(buf) & 3]
    buf += _U32(1)                        # one status
    buf += DiagnosticStatus.OK if ok else DiagnosticStatus.WARN     # level, one octet
    for text in (name, message, hardware_id):
        _cdr_string(buf, text)
    values = list(values)
    buf += _PAD[len(buf) & 3]
    buf += _U32(len(values))
    for key, value in values:
        _cdr_string(buf, key)
        _cdr_string(buf, value_text(value))
    return bytes(buf)


def readers_key(topic: str) -> str:
    """Key in ``plant_state`` of the readers the plant's writer of ``topic`` has matched."""
    return f"{topic.rsplit('/', 1)[-1]}_readers"


def plant_run(msg) -> str:
    """Return the ``run`` of a ``plant_state`` message ("" if none): new at each start, reset."""
    for status in msg.status[:1]:
        for value in status.values:
            if value.key == "run":
                return value.value
    return ""
