"""Tests of the run metrics on synthetic errors whose answers are known in closed form."""

import math

import numpy as np
import pytest

from emps_control.metrics import METRIC_KEYS, compute_metrics

TS = 1e-4  # s, fine grid so trapezoid and sample-based answers are close to the analytic ones
RES = 1.25e-6


def _run(duration=1.0, ts=TS):
    return np.arange(0.0, duration + ts / 2, ts)


def _decay(t, t0=0.2, e0=50e-6, tau=0.02):
    """Zero until t0, then a jump to e0 decaying with time constant tau."""
    e = np.where(t >= t0, e0 * np.exp(-(t - t0) / tau), 0.0)
    return e


def test_keys_and_types():
    """All seven metrics come back as floats (settle time may be None)."""
    t = _run()
    m = compute_metrics(t, _decay(t), np.zeros_like(t), 0.2)
    assert tuple(m) == METRIC_KEYS
    assert all(isinstance(v, float) for k, v in m.items())


def test_exponential_decay():
    """Peak, IAE, RMS and settle time of e0 exp(-(t - t0) / tau) match their formulas."""
    t0, e0, tau = 0.2, 50e-6, 0.02
    t = _run()
    u = np.sin(2 * np.pi * 3 * t) * 7.5
    m = compute_metrics(t, _decay(t, t0, e0, tau), u, t0)
    span = t[-1] - t0
    assert m["peak_error_um"] == pytest.approx(50.0, rel=1e-12)
    iae = e0 * tau * (1 - math.exp(-span / tau))  # m s
    # Trapezoid error is about TS^2 / (12 tau^2) = 2e-6 relative.
    assert m["iae_um_ms"] == pytest.approx(iae * 1e9, rel=1e-5)
    # RMS is the mean over the window's samples: a geometric series e0^2 r^k, k = 0 .. n-1.
    n = np.count_nonzero(t >= t0)
    r = math.exp(-2 * TS / tau)
    rms = e0 * math.sqrt((1 - r**n) / (1 - r) / n)
    assert m["rms_error_um"] == pytest.approx(rms * 1e6, rel=1e-6)
    # ... which tends to the time-continuous RMS as the grid gets finer.
    rms_continuous = math.sqrt(e0**2 * tau / 2 * (1 - math.exp(-2 * span / tau)) / span)
    assert m["rms_error_um"] == pytest.approx(rms_continuous * 1e6, rel=5e-3)
    settle = tau * math.log(e0 / RES)  # s after the event where |e| reaches the band
    assert m["settle_time_ms"] == pytest.approx(settle * 1e3, abs=TS * 1e3)
    assert m["settle_time_ms"] >= settle * 1e3
    assert m["residual_um"] == pytest.approx(e0 * math.exp(-(t[-1] - 0.3 - t0) / tau) * 1e6,
                                             rel=1e-2)
    assert m["final_error_um"] == pytest.approx(e0 * math.exp(-span / tau) * 1e6, rel=1e-9)
    assert m["max_abs_u_servo_v"] == pytest.approx(7.5, rel=1e-6)


def test_negative_errors_use_magnitude_but_final_is_signed():
    """Undershoot counts like overshoot; the final error keeps its sign."""
    t = _run()
    pos = compute_metrics(t, _decay(t), np.zeros_like(t), 0.2)
    neg = compute_metrics(t, -_decay(t), -np.ones_like(t) * 3, 0.2)
    for key in ("peak_error_um", "iae_um_ms", "rms_error_um", "settle_time_ms", "residual_um"):
        assert neg[key] == pytest.approx(pos[key], rel=1e-12)
    assert neg["final_error_um"] == pytest.approx(-pos["final_error_um"])
    assert neg["final_error_um"] < 0.0
    assert neg["max_abs_u_servo_v"] == 3.0


def test_limit_cycle_leaves_residual_and_never_settles():
    """A sustained oscillation beyond the band gives a residual and no settle time."""
    t = _run()
    e = 4e-6 * np.cos(2 * np.pi * 10 * t)  # ends at a crest, outside the band
    m = compute_metrics(t, e, np.zeros_like(t), 0.1)
    assert m["residual_um"] == pytest.approx(4.0, rel=1e-9)
    assert m["settle_time_ms"] is None
    assert m["rms_error_um"] == pytest.approx(4.0 / math.sqrt(2), rel=1e-2)


def test_limit_cycle_ending_in_band_settles_late():
    """Settling is judged on the samples there are: a cycle caught in the band settles late."""
    t = _run()
    e = 4e-6 * np.sin(2 * np.pi * 10 * t)  # ends at a zero crossing, inside the band
    m = compute_metrics(t, e, np.zeros_like(t), 0.1)
    # Last excursion above 1.25 um ends asin(1.25 / 4) / (2 pi 10) = 5.1 ms before the end.
    expected = (1.0 - math.asin(1.25 / 4.0) / (2 * math.pi * 10) - 0.1) * 1e3
    assert m["settle_time_ms"] == pytest.approx(expected, abs=TS * 1e3)
    assert m["residual_um"] == pytest.approx(4.0, rel=1e-3)


def test_never_settling_offset():
    """A constant error of two encoder counts never enters the band."""
    t = _run()
    m = compute_metrics(t, np.full_like(t, 2 * RES), np.zeros_like(t), 0.0)
    assert m["settle_time_ms"] is None
    assert m["residual_um"] == pytest.approx(2.5)
    assert m["iae_um_ms"] == pytest.approx(2.5 * 1000.0, rel=1e-9)


def test_band_edge_counts_as_inside():
    """An error of exactly one count (even with float round-off) is settled."""
    t = _run()
    # reference - quantised position, as the loop computes it: 1.2500000000004e-06, not 1.25e-6.
    one_count = 0.01 - (0.01 - RES)
    assert one_count != RES
    e = np.where(t < 0.5, 10e-6, one_count)
    m = compute_metrics(t, e, np.zeros_like(t), 0.2)
    assert m["settle_time_ms"] == pytest.approx(300.0, abs=1e-6)
    e_out = np.where(t < 0.5, 10e-6, RES * 1.001)
    assert compute_metrics(t, e_out, np.zeros_like(t), 0.2)["settle_time_ms"] is None


def test_settled_before_event_is_zero():
    """An error that never leaves the band after the event settles at once."""
    t = _run()
    e = np.where(t < 0.3, 20e-6, 0.5e-6)  # large error only before the event
    m = compute_metrics(t, e, np.zeros_like(t), 0.4)
    assert m["settle_time_ms"] == 0.0
    assert m["peak_error_um"] == pytest.approx(0.5)


def test_late_excursion_resets_settling():
    """Settling means staying in the band for the rest of the run, not merely entering it."""
    t = _run()
    e = np.zeros_like(t)
    e[(t >= 0.2) & (t < 0.25)] = 5e-6
    e[(t >= 0.75) & (t < 0.77)] = 3e-6  # outside the window below, but not the rest of the run
    m = compute_metrics(t, e, np.zeros_like(t), 0.2, window_end=0.4)
    assert m["settle_time_ms"] == pytest.approx(570.0, abs=1e-6)
    assert m["peak_error_um"] == pytest.approx(5.0)
    assert m["residual_um"] == pytest.approx(3.0)


def test_window_excludes_earlier_and_later_errors():
    """Peak, IAE and RMS see only [event_time, window_end]; the residual sees the run's tail."""
    t = _run()
    e = np.zeros_like(t)
    e[t < 0.1] = 100e-6  # before the event
    e[(t >= 0.3) & (t < 0.4)] = 2e-6  # inside the window: 0.1 s at 2 um -> 200 um ms
    e[t >= 0.8] = 7e-6  # after the window, in the last 300 ms
    m = compute_metrics(t, e, np.zeros_like(t), 0.2, window_end=0.6)
    assert m["peak_error_um"] == pytest.approx(2.0)
    assert m["iae_um_ms"] == pytest.approx(200.0, rel=2e-3)
    n = np.count_nonzero((t >= 0.2) & (t <= 0.6))
    assert m["rms_error_um"] == pytest.approx(2.0 * math.sqrt(1000 / n), rel=1e-9)
    assert m["residual_um"] == pytest.approx(7.0)
    assert m["settle_time_ms"] is None
    full = compute_metrics(t, e, np.zeros_like(t), 0.2)
    assert full["peak_error_um"] == pytest.approx(7.0)


def test_max_u_over_whole_run():
    """Saturation before the event still shows in the control-signal peak."""
    t = _run()
    u = np.where(t < 0.05, -10.0, 1.0)
    m = compute_metrics(t, np.zeros_like(t), u, 0.5)
    assert m["max_abs_u_servo_v"] == 10.0
    assert m["settle_time_ms"] == 0.0


def test_short_run_residual_uses_whole_run():
    """A run shorter than 300 ms takes its residual over every sample."""
    t = _run(0.1, 1e-3)
    e = np.linspace(3e-6, 1e-6, t.size)
    m = compute_metrics(t, e, np.zeros_like(t), 0.0)
    assert m["residual_um"] == pytest.approx(3.0)
    assert compute_metrics(t, e, np.zeros_like(t), 0.0, residual_span=0.0)["residual_um"] == \
        pytest.approx(1.0)


def test_single_sample_window():
    """A window holding one sample has zero IAE and its RMS is that sample."""
    t = _run(0.01, 1e-3)
    e = np.full_like(t, -3e-6)
    m = compute_metrics(t, e, np.zeros_like(t), t[-1])
    assert m["iae_um_ms"] == 0.0
    assert m["rms_error_um"] == pytest.approx(3.0)
    assert m["settle_time_ms"] is None


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"error": np.zeros(5)}, "same length"),
        ({"u_servo": np.zeros(12)}, "same length"),
        ({"t": np.r_[0.0, 0.1, 0.1, np.arange(3, 11) / 10]}, "strictly increasing"),
        ({"t": np.arange(11)[::-1] / 10}, "strictly increasing"),
        ({"error": np.r_[np.zeros(10), np.nan]}, "error: non-finite"),
        ({"u_servo": np.r_[np.inf, np.zeros(10)]}, "u_servo: non-finite"),
        ({"t": np.r_[np.arange(10) / 10, np.nan]}, "t: non-finite"),
        ({"t": np.zeros((11, 1))}, "one-dimensional"),
        ({"t": []}, "empty"),
        ({"error": ["a"] * 11}, "error: not a numeric"),
        ({"event_time": 2.0}, "event_time"),
        ({"event_time": -0.1}, "event_time"),
        ({"event_time": float("nan")}, "event_time"),
        ({"window_end": 0.1}, "window_end"),
        ({"window_end": 5.0}, "window_end"),
        ({"resolution": 0.0}, "resolution"),
        ({"event_time": 0.51, "window_end": 0.59}, "no sample"),
    ],
)
def test_invalid_inputs(kwargs, match):
    """Bad inputs raise ValueErrors that say what is wrong."""
    args = {
        "t": np.arange(11) / 10,
        "error": np.zeros(11),
        "u_servo": np.zeros(11),
        "event_time": 0.2,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        compute_metrics(**args)
