"""Tests of the jerk-limited reference profiles, since every closed-loop result rests on them."""

import math

import numpy as np
import pytest

from emps_control.config import config_file, load_params
from emps_control.reference import (
    Profile,
    ProfileBuilder,
    ReferenceParamError,
    ReferenceSample,
    build_profile,
    velocity_transition,
)
from emps_plant_sim.checks import ParameterError, whole_nanoseconds
from emps_plant_sim.params import PlantParamError

BASE = {
    "distance": 0.01,
    "peak_velocity": 0.05,
    "peak_acceleration": 1.0,
    "jerk": 200.0,
    "dwell_before": 0.05,
    "dwell_after": 0.4,
    "sample_period": 0.001,
    "standstill_duration": 0.5,
}
# Triangular acceleration: |dv| = 0.004 < a^2 / j = 0.005, so a_max is never reached.
TRIANGULAR = dict(BASE, peak_velocity=0.002, distance=0.001)
MOVING = ("unidirectional", "reversal")
CASES = [(name, params) for name in MOVING for params in (BASE, TRIANGULAR)]


def _boundaries(profile: Profile) -> list:
    return [s.start_time for s in profile.segments] + [profile.duration]


def _left_right(profile: Profile, t: float, eps: float = 1e-9):
    left = profile.sample_array(np.array([t - eps]))
    right = profile.sample_array(np.array([t + eps]))
    return left, right


@pytest.fixture(scope="module")
def yaml_params():
    """Defaults shipped in config/reference.yaml."""
    return load_params(config_file("reference"), "reference_generator")


def test_yaml_builds_every_profile(yaml_params):
    """The shipped defaults must be a valid configuration for each profile."""
    assert yaml_params["profile"] in ("unidirectional", "reversal", "standstill")
    assert yaml_params["sample_period"] == 0.001
    default = build_profile(None, yaml_params)
    assert default.name == yaml_params["profile"]
    for name in ("unidirectional", "reversal", "standstill"):
        profile = build_profile(name, yaml_params)
        assert profile.duration > 0.0
        assert {"start", "end"} <= set(profile.events)
    uni = build_profile("unidirectional", yaml_params)
    # The last 300 ms of a run must be at rest for the residual metric.
    assert uni.duration - uni.events["end"] >= 0.3
    assert uni.peak_acceleration <= 1.23    # m/s^2, within the drive's


def test_sample_type():
    """Samples are plain floats in a named tuple, ready to publish."""
    sample = build_profile("unidirectional", BASE).sample(0.1)
    assert isinstance(sample, ReferenceSample)
    assert all(isinstance(x, float) for x in sample)


def test_velocity_transition_shapes():
    """Trapezoid when a_max is reachable, triangle otherwise, both with the exact velocity step."""
    trap = velocity_transition(0.0, 0.05, 1.0, 200.0)
    assert trap[0] == pytest.approx((0.005, 200.0))
    assert trap[1] == pytest.approx((0.045, 0.0))
    assert trap[2] == pytest.approx((0.005, -200.0))
    tri = velocity_transition(0.01, 0.006, 1.0, 200.0)
    assert tri[0][0] == pytest.approx(math.sqrt(0.004 / 200.0))
    assert tri[0][1] == -200.0 and tri[1][0] == 0.0 and tri[2][1] == 200.0
    for schedule, dv in ((trap, 0.05), (tri, -0.004)):
        builder = ProfileBuilder()
        for duration, jerk in schedule:
            builder.jerk(duration, jerk)
        state = builder.state
        assert state[1] == pytest.approx(dv, abs=1e-15)
        assert state[2] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("name,params", CASES)
def test_reaches_distance_and_limits(name, params):
    """Commanded travel, peak velocity and acceleration limits hold on a fine grid."""
    profile = build_profile(name, params)
    t = np.linspace(-0.01, profile.duration + 0.01, 200001)
    s = profile.sample_array(t)
    vp, am = params["peak_velocity"], params["peak_acceleration"]
    assert np.max(np.abs(s["velocity"])) <= vp * (1 + 1e-12)
    assert np.max(np.abs(s["acceleration"])) <= am * (1 + 1e-12)
    assert np.max(np.abs(s["jerk"])) <= params["jerk"] * (1 + 1e-9)
    assert profile.peak_velocity == pytest.approx(vp, rel=1e-12)
    assert profile.peak_acceleration <= am * (1 + 1e-12)
    if params is BASE:
        assert profile.peak_acceleration == pytest.approx(am, rel=1e-12)
    else:
        assert profile.peak_acceleration < am
    if name == "unidirectional":
        assert profile.end_position == pytest.approx(params["distance"], abs=1e-15)
        assert np.max(s["position"]) == pytest.approx(params["distance"], abs=1e-15)
        assert np.all(np.diff(s["position"]) >= -1e-18)  # never moves backwards
    else:
        forward = profile.sample(profile.events["reversal"]).position
        assert forward == pytest.approx(params["distance"], abs=1e-15)
        # The reversal instant is the farthest point; the grid only comes close to it.
        assert np.max(s["position"]) <= params["distance"] + 1e-15
        assert np.max(s["position"]) == pytest.approx(params["distance"], abs=1e-8)
        assert profile.end_position == pytest.approx(0.0, abs=1e-15)
    # Dwell lengths and rest before/after the motion.
    assert profile.events["start"] == pytest.approx(params["dwell_before"])
    assert profile.duration - profile.events["end"] == pytest.approx(params["dwell_after"])
    rest = (t <= profile.events["start"]) | (t >= profile.events["end"])
    assert np.all(s["velocity"][rest] == pytest.approx(0.0, abs=1e-15))
    assert np.all(s["acceleration"][rest] == pytest.approx(0.0, abs=1e-12))


@pytest.mark.parametrize("name,params", CASES)
def test_continuity_at_boundaries(name, params):
    """Position, velocity and acceleration are continuous across every segment boundary."""
    profile = build_profile(name, params)
    eps = 1e-9
    for tb in _boundaries(profile):
        left, right = _left_right(profile, tb, eps)
        at = profile.sample(tb)
        j = params["jerk"]
        assert abs(right["acceleration"][0] - left["acceleration"][0]) <= 2 * j * eps + 1e-12
        assert abs(right["velocity"][0] - left["velocity"][0]) <= 2 * eps * 1.0 + 1e-15
        assert abs(right["position"][0] - left["position"][0]) <= 2 * eps * 0.05 + 1e-15
        assert abs(at.acceleration - left["acceleration"][0]) <= j * eps + 1e-12
        assert abs(at.velocity - left["velocity"][0]) <= eps + 1e-15


@pytest.mark.parametrize("name,params", CASES + [("standstill", BASE)])
def test_jerk_convention(name, params):
    """Published jerk times Ts rebuilds a(t + Ts) - a(t) exactly, as the controller needs."""
    profile = build_profile(name, params)
    ts = params["sample_period"]
    t = np.concatenate([np.arange(-0.005, profile.duration + 0.005, ts), _boundaries(profile)])
    now = profile.sample_array(t)
    nxt = profile.sample_array(t + ts)
    assert np.max(np.abs(now["jerk"] * ts - (nxt["acceleration"] - now["acceleration"]))) <= 1e-12
    scalar = profile.sample(t[123])
    assert scalar.jerk * ts == pytest.approx(
        profile.sample(t[123] + ts).acceleration - scalar.acceleration, abs=1e-12
    )


def test_jerk_uses_sample_period():
    """The averaging interval follows the sample_period parameter."""
    fine = build_profile("unidirectional", dict(BASE, sample_period=1e-4))
    assert fine.sample_period == 1e-4
    t = fine.events["start"]
    assert fine.sample(t).jerk == pytest.approx(200.0, rel=1e-9)
    coarse = build_profile("unidirectional", BASE)
    # Over 1 ms starting 1 ms before the plateau ends, jerk is the mean of 0 and -200 phases.
    t_plateau_end = coarse.events["cruise_start"] - 0.005
    assert coarse.sample(t_plateau_end - 0.0005).jerk == pytest.approx(-100.0, rel=1e-9)


@pytest.mark.parametrize("name,params", CASES)
def test_integrals_are_consistent(name, params):
    """Position integrates velocity and velocity integrates acceleration (fine trapezoid grid)."""
    profile = build_profile(name, params)
    t = np.linspace(0.0, profile.duration, 400001)
    s = profile.sample_array(t)
    dt = t[1] - t[0]

    def cumtrapz(y):
        return np.concatenate([[0.0], np.cumsum((y[1:] + y[:-1]) * dt / 2.0)])

    pos = s["position"][0] + cumtrapz(s["velocity"])
    vel = s["velocity"][0] + cumtrapz(s["acceleration"])
    # Trapezoid error ~ duration * dt^2 * max|a''| / 12; far below the encoder's 1.25 um.
    assert np.max(np.abs(pos - s["position"])) < 1e-12
    assert np.max(np.abs(vel - s["velocity"])) < 1e-9
    # Acceleration integrates the (mean-over-sample) jerk at sample resolution.
    ts = profile.sample_period
    grid = np.arange(0.0, profile.duration, ts)
    g = profile.sample_array(grid)
    acc = g["acceleration"][0] + np.concatenate([[0.0], np.cumsum(g["jerk"][:-1] * ts)])
    assert np.max(np.abs(acc - g["acceleration"])) < 1e-12


@pytest.mark.parametrize("params", [BASE, TRIANGULAR])
def test_reversal_changes_sign_once(params):
    """Velocity goes through zero without stopping, exactly once, at events['reversal']."""
    profile = build_profile("reversal", params)
    ev = profile.events
    assert ev["start"] < ev["cruise_start"] < ev["reversal_start"] < ev["reversal"]
    assert ev["reversal"] < ev["reversal_end"] < ev["decel_start"] < ev["end"]
    at = profile.sample(ev["reversal"])
    assert at.velocity == 0.0
    assert at.acceleration == pytest.approx(-profile.peak_acceleration, rel=1e-12)
    t = np.linspace(ev["start"], ev["end"], 100001)[1:-1]
    t = t[np.abs(t - ev["reversal"]) > 1e-9]
    v = profile.sample_array(t)["velocity"]
    assert np.all(v[t < ev["reversal"]] > 0.0)
    assert np.all(v[t > ev["reversal"]] < 0.0)
    signs = np.sign(v)
    assert np.count_nonzero(np.diff(signs)) == 1
    # Cruises at +/- peak velocity on both legs; the motion is symmetric about the reversal.
    assert profile.sample(0.5 * (ev["cruise_start"] + ev["reversal_start"])).velocity == \
        pytest.approx(params["peak_velocity"])
    assert profile.sample(0.5 * (ev["reversal_end"] + ev["decel_start"])).velocity == \
        pytest.approx(-params["peak_velocity"])
    tau = np.linspace(0.0, ev["reversal"] - ev["start"], 1001)
    before = profile.sample_array(ev["reversal"] - tau)
    after = profile.sample_array(ev["reversal"] + tau)
    assert np.max(np.abs(before["position"] - after["position"])) < 1e-15
    assert np.max(np.abs(before["velocity"] + after["velocity"])) < 1e-14


def test_unidirectional_events():
    """Events bracket the phases of the move."""
    profile = build_profile("unidirectional", BASE)
    ev = profile.events
    assert ev["start"] < ev["cruise_start"] < ev["decel_start"] < ev["end"] < profile.duration
    assert "reversal" not in ev
    assert profile.sample(ev["cruise_start"]).velocity == pytest.approx(0.05, abs=1e-15)
    assert profile.sample(ev["end"]).position == pytest.approx(0.01, abs=1e-15)


def test_standstill_is_all_zeros():
    """The disturbance test's reference never moves."""
    profile = build_profile("standstill", BASE)
    assert profile.duration == 0.5
    assert profile.events == {"start": 0.0, "end": 0.0}
    s = profile.sample_array(np.linspace(-0.1, 0.7, 801))
    for key in ("position", "velocity", "acceleration", "jerk"):
        assert np.all(s[key] == 0.0)
    assert profile.peak_velocity == 0.0 and profile.peak_acceleration == 0.0
    alias = build_profile("standstill", {"duration": 0.2})
    assert alias.duration == 0.2


def test_outside_the_profile_holds_end_state():
    """Before 0 and after duration the reference rests at its start and end positions."""
    profile = build_profile("unidirectional", BASE)
    before = profile.sample(-1.0)
    after = profile.sample(profile.duration + 5.0)
    assert before == ReferenceSample(0.0, 0.0, 0.0, 0.0)
    assert after.position == pytest.approx(0.01, abs=1e-15)
    assert after.velocity == after.acceleration == after.jerk == 0.0


def test_zero_dwells_are_allowed():
    """Dwells may be zero; motion then starts at t = 0 and ends at duration."""
    profile = build_profile("reversal", dict(BASE, dwell_before=0.0, dwell_after=0.0))
    assert profile.events["start"] == 0.0
    assert profile.events["end"] == pytest.approx(profile.duration)


BAD = [
    ("distance", 0.0),
    ("distance", -0.01),
    ("peak_velocity", 0.0),
    ("peak_velocity", -1.0),
    ("peak_acceleration", 0.0),
    ("jerk", -5.0),
    ("jerk", float("nan")),
    ("distance", float("nan")),
    ("peak_velocity", float("inf")),
    ("dwell_before", -0.1),
    ("dwell_after", float("nan")),
    ("sample_period", 0.0),
    ("distance", "far"),
    ("jerk", True),
]


@pytest.mark.parametrize("name", MOVING)
@pytest.mark.parametrize("key,value", BAD)
def test_bad_parameters_raise(name, key, value):
    """Each broken rule is reported with the parameter's name."""
    with pytest.raises(ReferenceParamError, match=f"'{key}'") as info:
        build_profile(name, dict(BASE, **{key: value}))
    assert info.value.name == key
    assert isinstance(info.value, ValueError)


def test_reference_and_plant_parameter_errors_read_alike():
    """One base (emps_plant_sim.checks.ParameterError): owner, name, value and rule."""
    errors = (ReferenceParamError("jerk", "must be > 0", -1.0),
              PlantParamError("motor.inertia", "must be > 0", -1.0))
    assert [str(e) for e in errors] == ["reference parameter 'jerk' = -1.0: must be > 0",
                                        "plant parameter 'motor.inertia' = -1.0: must be > 0"]
    for error in errors:
        assert isinstance(error, ParameterError) and isinstance(error, ValueError)
        assert error.rule == "must be > 0"


@pytest.mark.parametrize("seconds, ns", [(0.001, 1_000_000), (1e-6, 1000), (0.0125, 12_500_000)])
def test_a_sample_period_on_the_nanosecond_grid_is_its_nanoseconds(seconds, ns):
    """The one rule of the plant's and the generator's sample_period: integer stamps."""
    assert whole_nanoseconds(seconds) == ns


def test_a_sample_period_off_the_nanosecond_grid_is_refused_saying_so():
    """Its stamps k * period_ns would drift from the sim time k * Ts."""
    with pytest.raises(ValueError, match=r"^sample_period 0.0010000000001 s is not a whole "
                       r"number of nanoseconds \(stamps would drift\)$"):
        whole_nanoseconds(1.0000000001e-3)


@pytest.mark.parametrize("name", MOVING)
def test_missing_parameter(name):
    """A missing key is named rather than failing with KeyError."""
    params = dict(BASE)
    del params["jerk"]
    with pytest.raises(ReferenceParamError, match="'jerk'.*required"):
        build_profile(name, params)


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_bad_standstill_duration(value):
    """The standstill length must be positive and finite."""
    with pytest.raises(ReferenceParamError, match="'standstill_duration'"):
        build_profile("standstill", dict(BASE, standstill_duration=value))


def test_unknown_profile():
    """Typos in the profile name are caught, listing the valid names."""
    with pytest.raises(ReferenceParamError, match="'profile'.*reversal"):
        build_profile("sinusoid", BASE)
    with pytest.raises(ReferenceParamError, match="'profile'"):
        build_profile(None, BASE)


@pytest.mark.parametrize("name", MOVING)
def test_distance_too_short(name):
    """Too short a travel for the peak velocity names the minimum distance."""
    # Accelerating to 0.05 m/s takes 55 ms and 1.375 mm; the stop or reversal needs as much.
    with pytest.raises(ReferenceParamError, match=r"'distance'.*minimum distance is") as info:
        build_profile(name, dict(BASE, distance=0.002))
    minimum = float(str(info.value).split("minimum distance is ")[1].split(" ")[0])
    if name == "unidirectional":
        assert minimum == pytest.approx(0.05 * 0.055)
    # The minimum itself is feasible (no cruise phase).
    profile = build_profile(name, dict(BASE, distance=minimum * (1 + 1e-9)))
    assert profile.peak_velocity == pytest.approx(0.05)


def test_builder_requires_rest_at_end():
    """A profile ending in motion could not hold its end state consistently."""
    builder = ProfileBuilder().transition(0.01, 1.0, 200.0)
    with pytest.raises(ValueError, match="rest"):
        builder.build()
    with pytest.raises(ValueError, match="acceleration"):
        ProfileBuilder().jerk(0.001, 200.0).hold(0.1)
