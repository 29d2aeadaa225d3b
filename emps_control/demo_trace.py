"""From a run's bag to the per-sample arrays ``scenario.run`` computes (``emps_demo``).

Every message is placed by its header stamp (sample index = stamp / period), read back with the
one bag reader (:mod:`bag_reader`), so the demo's metrics are the offline metrics' arrays.
"""

from __future__ import annotations

import math

import numpy as np

from .bag_reader import read_series
from .config import load_config

RECORDED_TOPICS = tuple(load_config("recorder", "recorder")["topics"])  # config/recorder.yaml


def diagnostic_values(msg) -> dict[str, str]:
    """KeyValues of every status of a ``diagnostic_msgs/DiagnosticArray``, by key."""
    values = {}
    for status in msg.status:
        for kv in status.values:
            values[kv.key] = kv.value
    return values


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def count_value(values: dict, key: str) -> int:
    """Integer KeyValue ``key`` of a diagnostic status, -1 when missing."""
    value = _float(values.get(key))
    return int(value) if math.isfinite(value) else -1


def fill(values: np.ndarray) -> np.ndarray:
    """Forward-fill NaNs (then back-fill the start), for signals not stamped every sample."""
    out = values.copy()
    valid = np.flatnonzero(np.isfinite(out))
    if valid.size == 0:
        return out
    index = np.maximum.accumulate(np.where(np.isfinite(out), np.arange(out.size), -1))
    index[index < 0] = valid[0]
    return out[index]


def _measurement(msg) -> dict:
    names = list(msg.name)
    return {"measured_position": msg.position[names.index("carriage")],
            "motor_velocity": msg.velocity[names.index("motor")]}


def _command(msg) -> dict:
    return {"u_servo": msg.effort[list(msg.name).index("motor") if msg.name else 0]}


def _reference(msg) -> dict | None:
    if not msg.points:
        return None
    return {"ref_position": msg.points[0].positions[0],
            "ref_velocity": msg.points[0].velocities[0]}


def _ground_truth(msg) -> dict:
    return {"position": msg.position[list(msg.name).index("carriage")],
            "friction_torque": msg.effort[1], "load_force": msg.effort[2]}


def _controller_state(msg) -> dict:
    values = diagnostic_values(msg)
    fields = {key: _float(values.get(key)) for key in ("x_ed", "m_frs", "ms_pos", "ms_neg")}
    fields["adapt"] = 1.0 if str(values.get("adapt", "")).lower() in ("true", "1") else 0.0
    return fields


def _plant_state(msg) -> dict:
    return {"values": diagnostic_values(msg)}


FIELDS = {"measurement": _measurement, "command": _command, "reference": _reference,
          "ground_truth": _ground_truth, "controller_state": _controller_state,
          "plant_state": _plant_state}
"""The fields of the recorded topics the demo computes with; other topics are only counted."""


def _last_per_sample(series, period_ns: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices 0..n-1 the series' stamps fall on exactly, and which message (the last)."""
    k, rest = np.divmod(series.stamp_ns, period_ns)
    rows = np.flatnonzero((rest == 0) & (k >= 0) & (k < n))
    # the last message of each sample wins (a re-offered sample repeats the same message)
    _, first_from_end = np.unique(k[rows][::-1], return_index=True)
    rows = rows[::-1][first_from_end]
    return k[rows], rows


def bag_trace(path, samples: int, period: float) -> tuple[dict, dict]:
    """Per-sample arrays (keys as ``scenario.run``) of samples 0..n-1 from a run's bag.

    Every message is placed by its header stamp (sample index = stamp / period). Returns
    ``(data, info)``; info holds the message counts and the plant's last ``plant_state``.
    """
    period_ns = round(period * 1e9)
    extractors = {f"/{t.lstrip('/')}": FIELDS.get(t.lstrip("/"), lambda msg: {})
                  for t in RECORDED_TOPICS}
    bag = read_series(path, extractors, required=False)
    n = samples
    keys = ("ref_position", "ref_velocity", "position", "measured_position", "motor_velocity",
            "u_servo", "x_ed", "m_frs", "friction_torque", "ms_pos", "ms_neg", "load_force")
    data = {key: np.full(n, math.nan) for key in keys}
    data["time"] = np.arange(n) * period
    for topic in FIELDS:
        series = bag.get(f"/{topic}")
        if topic == "plant_state" or series is None or not len(series):
            continue
        k, rows = _last_per_sample(series, period_ns, n)
        for field, values in series.fields.items():
            if field in data:
                data[field][k] = values[rows]
    missing = {topic: np.flatnonzero(~np.isfinite(data[key]))[:5].tolist()
               for topic, key in (("measurement", "measured_position"), ("command", "u_servo"),
                                  ("reference", "ref_position"), ("ground_truth", "position"),
                                  ("controller_state", "x_ed"))}
    for key in ("x_ed", "m_frs", "ms_pos", "ms_neg"):
        data[key] = fill(data[key])
    data["error"] = data["ref_position"] - data["measured_position"]
    plant_state = bag.get("/plant_state")
    info = {"counts": {topic.lstrip("/"): series.count for topic, series in bag.items()},
            "plant_state": _run_end_state(plant_state),
            "missing": {topic: ks for topic, ks in missing.items() if ks},
            "complete": not any(missing.values())}
    return data, info


def _run_end_state(plant_state) -> dict:
    """Return the bag's ``plant_state`` as its run ended (the last one if the plant never ran).

    That is the state the plant published when it was deactivated: the first not running after
    one running. Later ones count the controller's answer to the plant's last sample, which
    arrives after the deactivation, as a late command, and on one graph the bag may end with
    the next run's reset (``demo_run.Graph``).
    """
    if not plant_state or not len(plant_state):
        return {}
    ran = False
    for values in plant_state["values"]:
        if values.get("running") == "true":
            ran = True
        elif ran:
            return values
    return plant_state["values"][-1]


def controller_state_series(path) -> dict[str, np.ndarray]:
    """``time`` (stamp, s), ``ms_pos``, ``ms_neg``, ``adapt`` of every controller_state."""
    series = read_series(path, {"controller_state": _controller_state},
                         required=False).get("controller_state")
    if series is None or not len(series):
        return {key: np.zeros(0) for key in ("time", "ms_pos", "ms_neg", "adapt")}
    return {"time": series.stamp_ns * 1e-9, "ms_pos": series["ms_pos"],
            "ms_neg": series["ms_neg"], "adapt": series["adapt"]}
