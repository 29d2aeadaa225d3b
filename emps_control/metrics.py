"""Position-error metrics of one run, so controllers can be compared by numbers, not plots.

Window convention: peak, IAE and RMS look only at the samples with
``event_time <= t <= window_end`` (``window_end`` defaults to the last sample), i.e. at the
transient caused by the event (start of motion, reversal, disturbance step); errors before the
event do not count. No interpolation is done at the window edges: the window is the set of
samples inside it. Settle time, residual, final error and the control-signal peak are not
windowed: settle time asks whether the error stays inside the band for the *rest of the run*,
the residual looks at the run's last ``residual_span`` (300 ms), the final error at its last
sample and ``max_abs_u_servo_v`` at the whole run (saturation anywhere matters).

Hunting (a limit cycle at rest of about one count, which the one-count band hides) is measured
over the same last ``residual_span``: ``residual_count_changes`` counts the samples whose
encoder count differs from the previous sample's, and ``residual_u_ac_rms_v`` is the RMS of
``u_servo`` about its mean there. The mean is taken out because holding a load or resting
inside the stiction band needs a steady voltage, which is not hunting; a swinging one is.

The settle band is ``|e| <= resolution`` (on the band counts as inside, as an error of one
encoder count cannot be told from zero); a relative slack of 1e-9 absorbs the float round-off
of ``reference - quantised position``, which would otherwise put exact one-count errors outside.
Settling is judged on the samples there are: a limit cycle whose last samples happen to lie in
the band counts as settled late, so read ``settle_time_ms`` together with ``residual_um``.
"""

from __future__ import annotations

import math

import numpy as np

ENCODER_RESOLUTION = 1.25e-6  # m, one encoder count of the paper's EMPS
RESIDUAL_SPAN = 0.3  # s, tail of the run that must be at standstill for the residual metric
_BAND_SLACK = 1e-9  # relative, see module docstring
METRIC_KEYS = (
    "peak_error_um",
    "iae_um_ms",
    "rms_error_um",
    "settle_time_ms",
    "residual_um",
    "final_error_um",
    "max_abs_u_servo_v",
    "residual_count_changes",
    "residual_u_ac_rms_v",
)


def _as_signal(name: str, values) -> np.ndarray:
    """Turn an input into a finite 1-D float array, naming it when it is not."""
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: not a numeric sequence ({err})") from None
    if array.ndim != 1:
        raise ValueError(f"{name}: must be one-dimensional, got shape {array.shape}")
    if array.size == 0:
        raise ValueError(f"{name}: is empty")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise ValueError(f"{name}: non-finite value {array[bad[0]]!r} at index {bad[0]}")
    return array


def _as_time(name: str, value) -> float:
    """Turn a scalar time into a finite float, naming it when it is not."""
    if isinstance(value, bool):
        raise ValueError(f"{name} = {value!r}: must be a finite number")
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}: must be a finite number") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} = {value!r}: must be a finite number")
    return value


def compute_metrics(
    t,
    error,
    u_servo,
    event_time: float,
    window_end: float | None = None,
    resolution: float = ENCODER_RESOLUTION,
    *,
    position,
    residual_span: float = RESIDUAL_SPAN,
    settle_end: float | None = None,
) -> dict:
    """Summarise a run's position error ``e = reference - carriage position`` (see module doc).

    ``t`` in s (strictly increasing), ``error`` in m, ``u_servo`` in V and ``position`` (the
    measured carriage position, a whole number of ``resolution``) in m, all the same length;
    ``event_time`` and ``window_end`` in s within the run; ``resolution`` in m is the
    half-width of the settle band (and the count of ``position``). Returns floats in the
    units the keys name, ``residual_count_changes`` an int;
    ``settle_time_ms`` is None when the error is still outside the band at the last sample,
    and 0.0 when it never leaves the band after the event. ``settle_end`` (default: end of
    run) limits the settle judgement to ``[event_time, settle_end]``, for events followed by
    another one (a reversal before the final stop).
    """
    t = _as_signal("t", t)
    e = _as_signal("error", error)
    u = _as_signal("u_servo", u_servo)
    x = _as_signal("position", position)
    if not (e.size == t.size and u.size == t.size and x.size == t.size):
        raise ValueError(
            "t, error, u_servo and position must have the same length, got "
            f"{t.size}, {e.size}, {u.size}, {x.size}"
        )
    if t.size > 1:
        steps = np.diff(t)
        if np.any(steps <= 0.0):
            index = int(np.flatnonzero(steps <= 0.0)[0])
            raise ValueError(
                f"t must be strictly increasing; t[{index + 1}] = {t[index + 1]!r} "
                f"<= t[{index}] = {t[index]!r}"
            )
    event_time = _as_time("event_time", event_time)
    window_end = t[-1] if window_end is None else _as_time("window_end", window_end)
    resolution = _as_time("resolution", resolution)
    residual_span = _as_time("residual_span", residual_span)
    if resolution <= 0.0:
        raise ValueError(f"resolution = {resolution!r}: must be > 0")
    if residual_span < 0.0:
        raise ValueError(f"residual_span = {residual_span!r}: must be >= 0")
    if not t[0] <= event_time <= t[-1]:
        raise ValueError(f"event_time = {event_time!r} s lies outside the run [{t[0]}, {t[-1]}] s")
    if not event_time <= window_end <= t[-1]:
        raise ValueError(
            f"window_end = {window_end!r} s must lie in [event_time, end of run] = "
            f"[{event_time}, {t[-1]}] s"
        )
    in_window = (t >= event_time) & (t <= window_end)
    if not np.any(in_window):
        raise ValueError(
            f"no sample lies in the window [{event_time}, {window_end}] s; widen it"
        )
    abs_e = np.abs(e)
    t_w, e_w = t[in_window], abs_e[in_window]
    iae = float(np.sum((e_w[1:] + e_w[:-1]) * np.diff(t_w)) / 2.0) if t_w.size > 1 else 0.0

    # Settling: the first sample after the last one outside the band (from the event on).
    settle_end = t[-1] if settle_end is None else _as_time("settle_end", settle_end)
    after = np.flatnonzero((t >= event_time) & (t <= settle_end))
    outside = after[abs_e[after] > resolution * (1.0 + _BAND_SLACK)]
    if outside.size == 0:
        settle_ms = 0.0
    elif outside[-1] == after[-1]:
        settle_ms = None
    else:
        settle_ms = float((t[outside[-1] + 1] - event_time) * 1e3)

    tail = t >= t[-1] - residual_span
    counts = np.rint(x[tail] / resolution)
    u_tail = u[tail]
    return {
        "peak_error_um": float(np.max(e_w) * 1e6),
        "iae_um_ms": iae * 1e9,
        "rms_error_um": float(np.sqrt(np.mean(e[in_window] ** 2)) * 1e6),
        "settle_time_ms": settle_ms,
        "residual_um": float(np.max(abs_e[tail]) * 1e6),
        "final_error_um": float(e[-1] * 1e6),
        "max_abs_u_servo_v": float(np.max(np.abs(u))),
        "residual_count_changes": int(np.count_nonzero(np.diff(counts))),
        "residual_u_ac_rms_v": float(np.std(u_tail)),
    }
