"""Tests of the run metrics on synthetic errors whose answers are known in closed form."""

import math

import numpy as np
import pytest

from emps_control.metrics import METRIC_KEYS, compute_metrics

TS = 1e-4  # s, fine grid so trapezoid and sample-based answers are close to the analytic ones
RES = 1.25e-6


def _run(duration=1.0, ts=TS):
    return np.arange(0.0, duration + ts / 2, ts)


def _metrics(t, error, u_servo, *args, position=None, **kwargs):
    """compute_metrics with the carriage at rest at zero unless a position is given."""
    position = np.zeros_like(t) if position is None else position
    return compute_metrics(t, error, u_servo, *args, position=position, **kwargs)


def _decay(t, t0=0.2, e0=50e-6, tau=0.02):
    """Zero until t0, then a jump to e0 decaying with time constant tau."""
    e = np.where(t >= t0, e0 * np.exp(-(t - t0) / tau), 0.0)
    return e


def test_keys_and_types():
    """Every metric comes back as a float (settle time may be None), count changes as an int."""
    t = _run()
    m = _metrics(t, _decay(t), np.zeros_like(t), 0.2)
    assert tuple(m) == METRIC_KEYS
    assert isinstance(m.pop("residual_count_changes"), int)
    assert all(isinstance(v, float) for k, v in m.items())


def test_exponential_decay():
    """Peak, IAE, RMS and settle time of e0 exp(-(t - t0) / tau) match their formulas."""
    t0, e0, tau = 0.2, 50e-6, 0.02
    t = _run()
    u = np.sin(2 * np.pi * 3 * t) * 7.5
    m = _metrics(t, _decay(t, t0, e0, tau), u, t0)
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
    pos = _metrics(t, _decay(t), np.zeros_like(t), 0.2)
    neg = _metrics(t, -_decay(t), -np.ones_like(t) * 3, 0.2)
    for key in ("peak_error_um", "iae_um_ms", "rms_error_um", "settle_time_ms", "residual_um"):
        assert neg[key] == pytest.approx(pos[key], rel=1e-12)
    assert neg["final_error_um"] == pytest.approx(-pos["final_error_um"])
    assert neg["final_error_um"] < 0.0
    assert neg["max_abs_u_servo_v"] == 3.0


def test_limit_cycle_leaves_residual_and_never_settles():
    """A sustained oscillation beyond the band gives a residual and no settle time."""
    t = _run()
    e = 4e-6 * np.cos(2 * np.pi * 10 * t)  # ends at a crest, outside the band
    m = _metrics(t, e, np.zeros_like(t), 0.1)
    assert m["residual_um"] == pytest.approx(4.0, rel=1e-9)
    assert m["settle_time_ms"] is None
    assert m["rms_error_um"] == pytest.approx(4.0 / math.sqrt(2), rel=1e-2)


def test_limit_cycle_ending_in_band_settles_late():
    """Settling is judged on the samples there are: a cycle caught in the band settles late."""
    t = _run()
    e = 4e-6 * np.sin(2 * np.pi * 10 * t)  # ends at a zero crossing, inside the band
    m = _metrics(t, e, np.zeros_like(t), 0.1)
    # Last excursion above 1.25 um ends asin(1.25 / 4) / (2 pi 10) = 5.1 ms before the end.
    expected = (1.0 - math.asin(1.25 / 4.0) / (2 * math.pi * 10) - 0.1) * 1e3
    assert m["settle_time_ms"] == pytest.approx(expected, abs=TS * 1e3)
    assert m["residual_um"] == pytest.approx(4.0, rel=1e-3)


def test_never_settling_offset():
    """A constant error of two encoder counts never enters the band."""
    t = _run()
    m = _metrics(t, np.full_like(t, 2 * RES), np.zeros_like(t), 0.0)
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
    m = _metrics(t, e, np.zeros_like(t), 0.2)
    assert m["settle_time_ms"] == pytest.approx(300.0, abs=1e-6)
    e_out = np.where(t < 0.5, 10e-6, RES * 1.001)
    assert _metrics(t, e_out, np.zeros_like(t), 0.2)["settle_time_ms"] is None


def test_settled_before_event_is_zero():
    """An error that never leaves the band after the event settles at once."""
    t = _run()
    e = np.where(t < 0.3, 20e-6, 0.5e-6)  # large error only before the event
    m = _metrics(t, e, np.zeros_like(t), 0.4)
    assert m["settle_time_ms"] == 0.0
    assert m["peak_error_um"] == pytest.approx(0.5)


def test_late_excursion_resets_settling():
    """Settling means staying in the band for the rest of the run, not merely entering it."""
    t = _run()
    e = np.zeros_like(t)
    e[(t >= 0.2) & (t < 0.25)] = 5e-6
    e[(t >= 0.75) & (t < 0.77)] = 3e-6  # outside the window below, but not the rest of the run
    m = _metrics(t, e, np.zeros_like(t), 0.2, window_end=0.4)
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
    m = _metrics(t, e, np.zeros_like(t), 0.2, window_end=0.6)
    assert m["peak_error_um"] == pytest.approx(2.0)
    assert m["iae_um_ms"] == pytest.approx(200.0, rel=2e-3)
    n = np.count_nonzero((t >= 0.2) & (t <= 0.6))
    assert m["rms_error_um"] == pytest.approx(2.0 * math.sqrt(1000 / n), rel=1e-9)
    assert m["residual_um"] == pytest.approx(7.0)
    assert m["settle_time_ms"] is None
    full = _metrics(t, e, np.zeros_like(t), 0.2)
    assert full["peak_error_um"] == pytest.approx(7.0)


def test_max_u_over_whole_run():
    """Saturation before the event still shows in the control-signal peak."""
    t = _run()
    u = np.where(t < 0.05, -10.0, 1.0)
    m = _metrics(t, np.zeros_like(t), u, 0.5)
    assert m["max_abs_u_servo_v"] == 10.0
    assert m["settle_time_ms"] == 0.0


def test_short_run_residual_uses_whole_run():
    """A run shorter than 300 ms takes its residual over every sample."""
    t = _run(0.1, 1e-3)
    e = np.linspace(3e-6, 1e-6, t.size)
    m = _metrics(t, e, np.zeros_like(t), 0.0)
    assert m["residual_um"] == pytest.approx(3.0)
    assert _metrics(t, e, np.zeros_like(t), 0.0, residual_span=0.0)["residual_um"] == \
        pytest.approx(1.0)


def test_single_sample_window():
    """A window holding one sample has zero IAE and its RMS is that sample."""
    t = _run(0.01, 1e-3)
    e = np.full_like(t, -3e-6)
    m = _metrics(t, e, np.zeros_like(t), t[-1])
    assert m["iae_um_ms"] == 0.0
    assert m["rms_error_um"] == pytest.approx(3.0)
    assert m["settle_time_ms"] is None


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"error": np.zeros(5)}, "same length"),
        ({"u_servo": np.zeros(12)}, "same length"),
        ({"position": np.zeros(10)}, "same length"),
        ({"position": np.r_[np.zeros(10), np.inf]}, "position: non-finite"),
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
        "position": np.zeros(11),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        compute_metrics(**args)


def test_window_edges_are_the_event_and_end_samples():
    """The window is exactly the samples from event_time to window_end, both included.

    One-sample pulses just inside and just outside each edge: a window shifted by even one
    sample (let alone 50 ms) changes the peak, the IAE or the RMS.
    """
    t = _run()
    k_event, k_end = 2000, 6000
    e = np.zeros_like(t)
    e[k_event - 1], e[k_event] = 9e-6, 3e-6
    e[k_end], e[k_end + 1] = 2e-6, 8e-6
    m = _metrics(t, e, np.zeros_like(t), t[k_event], window_end=t[k_end])
    assert m["peak_error_um"] == pytest.approx(3.0)
    # Trapezoid: half a sample period of each edge pulse inside the window.
    assert m["iae_um_ms"] == pytest.approx((3.0 + 2.0) / 2 * TS * 1e3, rel=1e-9)
    assert m["rms_error_um"] == pytest.approx(math.sqrt((9.0 + 4.0) / (k_end - k_event + 1)),
                                              rel=1e-9)


def _hunting_run(duration=3.0, ts=1e-3, half_period=10):
    """At rest at zero reference; the position toggles 0 / +1 count every ``half_period``."""
    t = _run(duration, ts)
    k = np.arange(t.size)
    counts = (k // half_period) % 2
    return t, k, counts * RES


def test_hunting_at_rest_is_caught_although_inside_the_band():
    """A +-1 count limit cycle at rest: residual and settle time look fine, hunting does not."""
    t, k, position = _hunting_run()
    u = 3.0 + 2.0 * np.sin(2 * np.pi * 50 * t)      # swings about a steady 3 V
    m = _metrics(t, -position, u, 0.0, position=position)
    assert m["residual_um"] <= 1.25 * (1 + 1e-9)      # the one-count band hides it ...
    assert m["settle_time_ms"] == 0.0
    tail = k[t >= t[-1] - 0.3]
    # ... the count changes do not: one at every multiple of 10 after the tail's first sample.
    expected = int(np.count_nonzero(tail[1:] % 10 == 0))
    assert expected >= 29
    assert m["residual_count_changes"] == expected
    # 15 whole periods of the 50 Hz swing in the last 300 ms: RMS amplitude / sqrt(2).
    assert m["residual_u_ac_rms_v"] == pytest.approx(2.0 / math.sqrt(2), rel=1e-2)


def test_still_drive_does_not_hunt():
    """At rest on one count (round-off below a count) holding a load with a steady voltage."""
    t = _run(1.0, 1e-3)
    jitter = 1e-3 * RES * np.sin(np.arange(t.size))
    position = 7 * RES + jitter
    m = _metrics(t, 0.3e-6 - position, np.full_like(t, 4.0), 0.0, position=position)
    assert m["residual_count_changes"] == 0
    assert m["residual_u_ac_rms_v"] == pytest.approx(0.0, abs=1e-12)
    assert m["max_abs_u_servo_v"] == 4.0


def test_hunting_looks_only_at_the_residual_span():
    """Count changes and u swings before the last 300 ms are motion, not hunting."""
    t = _run(1.0, 1e-3)
    position = np.where(t < 0.69, 5 * RES, 6 * RES)
    u = np.where(t < 0.69, np.sin(2 * np.pi * 20 * t), 0.5)
    early = _metrics(t, -position, u, 0.0, position=position)
    assert early["residual_count_changes"] == 0
    assert early["residual_u_ac_rms_v"] == pytest.approx(0.0, abs=1e-12)
    late = np.where(t < 0.75, 5 * RES, 6 * RES)
    assert _metrics(t, -late, u, 0.0, position=late)["residual_count_changes"] == 1
    # A shorter residual span ending before the change no longer sees it.
    assert _metrics(t, -late, u, 0.0, position=late,
                    residual_span=0.2)["residual_count_changes"] == 0


@pytest.fixture(scope="module")
def setup():
    """Load the default configuration (profiles and encoder resolution)."""
    from emps_control.scenario import Setup
    return Setup.load()


@pytest.mark.parametrize("name", ["reversal", "disturbance"])
def test_scenario_window_starts_at_the_event_and_lasts_100_ms(setup, name):
    """The transient window opens at the first sample of the event itself, found from outside.

    Reversal: the first sample whose reference velocity is no longer positive; disturbance:
    the first sample the load force acts. One-sample pulses on each side of both edges.
    """
    from emps_control.scenario import load_force_of, metrics
    profile = setup.profile(name)
    ts = profile.sample_period
    t = np.arange(int(round(profile.duration / ts)) + 1) * ts
    if name == "reversal":
        velocity = np.array([profile.sample(x).velocity for x in t])
        k_event = int(np.flatnonzero((t > profile.events["cruise_start"]) & (velocity <= 0))[0])
        assert velocity[k_event + 1] < 0.0 < velocity[k_event - 1]
        instant = profile.events["reversal"]      # the sign change, between two samples
        assert t[k_event - 1] < instant <= t[k_event]
    else:
        force = load_force_of(name)
        k_event = int(np.flatnonzero([force(x) != 0.0 for x in t])[0])
        instant = t[k_event]
    k_end = int(np.flatnonzero(t <= instant + 0.1 + 1e-12)[-1])
    e = np.zeros_like(t)
    e[k_event - 1], e[k_event] = 9e-6, 3e-6
    e[k_end], e[k_end + 1] = 2e-6, 8e-6
    data = {"time": t, "error": e, "u_servo": np.zeros_like(t),
            "measured_position": np.zeros_like(t)}
    m = metrics(name, profile, data, RES)
    assert m["peak_error_um"] == pytest.approx(3.0)
    assert m["iae_um_ms"] == pytest.approx((3.0 + 2.0) / 2 * ts * 1e3, rel=1e-9)


def test_unidirectional_window_is_the_motion_and_the_rest_after_it(setup):
    """Peak from the start of motion to the end of the run; settling judged from the stop."""
    from emps_control.scenario import metrics
    profile = setup.profile("unidirectional")
    ts = profile.sample_period
    t = np.arange(int(round(profile.duration / ts)) + 1) * ts
    velocity = np.array([profile.sample(x).velocity for x in t])
    moving = np.flatnonzero(velocity != 0.0)
    k_start, k_stop = int(moving[0]) - 1, int(moving[-1]) + 1   # last rest / first rest sample
    e = np.zeros_like(t)
    e[k_start - 1] = 9e-6               # before the motion: outside
    e[k_start + 5] = 3e-6               # during the motion: inside, settles before the stop
    e[k_stop + 7] = 2e-6                # after the stop: the last excursion
    e[-1] = 2.5e-6                      # the last sample is in the window too
    data = {"time": t, "error": e, "u_servo": np.zeros_like(t),
            "measured_position": np.zeros_like(t)}
    m = metrics("unidirectional", profile, data, RES)
    assert m["peak_error_um"] == pytest.approx(3.0)
    assert m["settle_time_ms"] is None      # the last sample is outside the band
    e[-1] = 0.0
    m = metrics("unidirectional", profile, data, RES)
    assert m["peak_error_um"] == pytest.approx(3.0)
    stop = profile.events["end"]
    assert m["settle_time_ms"] == pytest.approx((t[k_stop + 8] - stop) * 1e3, abs=1e-9)
