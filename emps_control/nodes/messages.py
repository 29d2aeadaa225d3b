"""Small helpers for the nodes' messages: diagnostics key-values, the plant's run id, listeners."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue


def listened(publisher) -> bool:
    """Whether a volatile per-sample topic has a subscriber.

    If not, building and sending the message is skipped (nobody could ever receive it), which
    keeps unobserved diagnostics off the loop's CPU budget.
    """
    return publisher.get_subscription_count() > 0


def kv(key: str, value) -> KeyValue:
    """Return a DiagnosticStatus KeyValue: bools as true/false, floats as ``repr`` (exact)."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = repr(value)
    else:
        text = str(value)
    return KeyValue(key=key, value=text)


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
