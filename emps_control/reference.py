"""Jerk-limited reference profiles y_r for the carriage (paper figs. 4 and 5).

A profile is a schedule of segments of constant jerk. The state (position, velocity,
acceleration) at every segment boundary is accumulated once; inside a segment the state is the
exact cubic/quadratic/linear polynomial, so sampling never integrates numerically and gives the
same answer at any sample rate.

Jerk convention: ``sample(t).jerk`` is the *mean* jerk over the coming sample,
``(a(t + Ts) - a(t)) / Ts``, so the controller can rebuild it exactly from two published samples.
Position, velocity and acceleration are the exact values at ``t``. Before ``t = 0`` the profile
holds its start state and after ``duration`` its end state (at rest).

This module knows nothing about the plant: the reference generator bounds its
``peak_acceleration`` parameter by what the drive can deliver.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from typing import NamedTuple

import numpy as np

from emps_plant_sim.checks import ParameterError

from .config import node_schema

SCHEMA = node_schema("reference_generator")
PROFILE_NAMES = ("unidirectional", "reversal", "standstill")
DEFAULT_SAMPLE_PERIOD = 0.001  # s, the control loop's period
# Relative round-off allowed when the builder snaps a transition's end onto its exact target.
_SNAP_TOLERANCE = 1e-9


class ReferenceParamError(ParameterError):
    """A reference parameter breaks a rule; the message names the parameter and the rule."""

    owner = "reference"


class ReferenceSample(NamedTuple):
    """Reference variables of the carriage at one instant, in SI units (m, m/s, m/s^2, m/s^3)."""

    position: float
    velocity: float
    acceleration: float
    jerk: float


@dataclasses.dataclass(frozen=True)
class Segment:
    """One constant-jerk piece, with the state it starts from (kept so sampling is closed form)."""

    start_time: float
    duration: float
    jerk: float
    position: float
    velocity: float
    acceleration: float


def _advance(p: float, v: float, a: float, jerk: float, tau: float):
    """Exact state after ``tau`` seconds of constant jerk, shared by the builder and sampling."""
    return (
        p + v * tau + a * tau**2 / 2.0 + jerk * tau**3 / 6.0,
        v + a * tau + jerk * tau**2 / 2.0,
        a + jerk * tau,
    )


def velocity_transition(v0: float, v1: float, a_max: float, j_max: float) -> list:
    """Jerk schedule ``[(duration, jerk), ...]`` taking the velocity from ``v0`` to ``v1``.

    The acceleration is a trapezoid of height ``a_max`` when ``|v1 - v0| >= a_max**2 / j_max``
    and a triangle of height ``sqrt(|v1 - v0| * j_max)`` otherwise, so the acceleration stays
    continuous and both limits hold. The schedule is symmetric in time, hence the distance
    travelled is ``(v0 + v1) / 2`` times its duration. Zero-length phases are kept so callers
    can rely on exactly three entries.
    """
    for name, value in (("v0", v0), ("v1", v1), ("a_max", a_max), ("j_max", j_max)):
        if not math.isfinite(value):
            raise ValueError(f"velocity_transition: {name} = {value!r} must be finite")
    if a_max <= 0.0 or j_max <= 0.0:
        raise ValueError("velocity_transition: a_max and j_max must be > 0")
    dv = v1 - v0
    if dv == 0.0:
        return [(0.0, 0.0), (0.0, 0.0), (0.0, 0.0)]
    sign = 1.0 if dv > 0.0 else -1.0
    if abs(dv) >= a_max**2 / j_max:
        t_jerk = a_max / j_max
        t_const = abs(dv) / a_max - t_jerk
    else:
        t_jerk = math.sqrt(abs(dv) / j_max)
        t_const = 0.0
    return [(t_jerk, sign * j_max), (t_const, 0.0), (t_jerk, -sign * j_max)]


class ProfileBuilder:
    """Assemble a profile phase by phase while tracking the exact boundary state."""

    def __init__(self, sample_period: float = DEFAULT_SAMPLE_PERIOD, start_position: float = 0.0):
        if not (math.isfinite(sample_period) and sample_period > 0.0):
            raise ValueError(f"sample_period = {sample_period!r} must be finite and > 0")
        self.sample_period = float(sample_period)
        self.time = 0.0
        self.state = (float(start_position), 0.0, 0.0)
        self._segments: list = []
        self._events: dict = {}
        self._v_scale = 0.0  # largest |v| and |a| so far: the size round-off is relative to
        self._a_scale = 0.0

    def jerk(self, duration: float, jerk: float) -> "ProfileBuilder":
        """Append a constant-jerk phase (zero-length phases are dropped)."""
        if duration < 0.0 or not math.isfinite(duration):
            raise ValueError(f"phase duration {duration!r} must be finite and >= 0")
        if duration == 0.0:
            return self
        self._segments.append(Segment(self.time, float(duration), float(jerk), *self.state))
        self.state = _advance(*self.state, float(jerk), float(duration))
        self._v_scale = max(self._v_scale, abs(self._segments[-1].velocity), abs(self.state[1]))
        self._a_scale = max(self._a_scale, abs(self._segments[-1].acceleration), abs(self.state[2]))
        self.time += float(duration)
        return self

    def hold(self, duration: float) -> "ProfileBuilder":
        """Keep the current velocity (a dwell at rest or a cruise); needs zero acceleration."""
        if self.state[2] != 0.0:
            raise ValueError("hold needs zero acceleration; finish the transition first")
        return self.jerk(duration, 0.0)

    def snap(self, velocity: float | None = None, acceleration: float | None = None):
        """Replace round-off in the boundary state by the exact value the schedule aims at."""
        p, v, a = self.state
        if velocity is not None:
            if abs(v - velocity) > _SNAP_TOLERANCE * max(self._v_scale, abs(velocity), 1e-12):
                raise ValueError(f"snap: velocity {v!r} is not {velocity!r}")
            v = float(velocity)
        if acceleration is not None:
            scale = max(self._a_scale, abs(acceleration), 1e-12)
            if abs(a - acceleration) > _SNAP_TOLERANCE * scale:
                raise ValueError(f"snap: acceleration {a!r} is not {acceleration!r}")
            a = float(acceleration)
        self.state = (p, v, a)
        return self

    def transition(self, v1: float, a_max: float, j_max: float) -> "ProfileBuilder":
        """Append a jerk-limited velocity change to ``v1``, ending with zero acceleration."""
        for duration, jerk in velocity_transition(self.state[1], v1, a_max, j_max):
            self.jerk(duration, jerk)
        return self.snap(velocity=v1, acceleration=0.0)

    def mark(self, name: str) -> "ProfileBuilder":
        """Record the current time as the named event."""
        self._events[name] = self.time
        return self

    def build(self, name: str = "custom") -> "Profile":
        """Freeze the schedule; the profile must end at rest so holding its end state is exact."""
        if self.state[1] != 0.0 or self.state[2] != 0.0:
            raise ValueError("a profile must end at rest (zero velocity and acceleration)")
        return Profile(name, self._segments, self._events, self.sample_period, self.state[0])


class Profile:
    """A frozen constant-jerk schedule that can be sampled anywhere in closed form."""

    def __init__(self, name, segments, events, sample_period, end_position):
        self.name = name
        self.segments = tuple(segments)
        self.events = dict(events)
        self.sample_period = float(sample_period)
        last = self.segments[-1] if self.segments else None
        self.duration = last.start_time + last.duration if last else 0.0
        self.end_position = float(end_position)
        if self.segments:
            self.start_position = self.segments[0].position
        else:
            self.start_position = self.end_position
        self._starts = np.array([s.start_time for s in self.segments])
        self._start_list = [s.start_time for s in self.segments]
        self._state0 = np.array(
            [[s.position, s.velocity, s.acceleration, s.jerk] for s in self.segments]
        ).reshape(-1, 4)

    @property
    def peak_acceleration(self) -> float:
        """Largest |a|: acceleration is piecewise linear, so segment boundaries suffice."""
        values = [0.0]
        for s in self.segments:
            values += [abs(s.acceleration), abs(s.acceleration + s.jerk * s.duration)]
        return max(values)

    @property
    def peak_velocity(self) -> float:
        """Largest |v|, checking boundaries and where a crosses zero inside a segment."""
        values = [0.0]
        for s in self.segments:
            taus = [0.0, s.duration]
            if s.jerk != 0.0:
                tau_zero = -s.acceleration / s.jerk
                if 0.0 < tau_zero < s.duration:
                    taus.append(tau_zero)
            for tau in taus:
                values.append(abs(_advance(s.position, s.velocity, s.acceleration, s.jerk, tau)[1]))
        return max(values)

    def _state(self, times: np.ndarray):
        """Exact position, velocity, acceleration at ``times`` (held outside [0, duration])."""
        times = np.asarray(times, dtype=float)
        p = np.full(times.shape, self.start_position)
        v = np.zeros(times.shape)
        a = np.zeros(times.shape)
        if not self.segments:
            return p, v, a
        inside = (times > 0.0) & (times < self.duration)
        after = times >= self.duration
        p[after] = self.end_position
        if np.any(inside):
            t_in = times[inside]
            index = np.searchsorted(self._starts, t_in, side="right") - 1
            p0, v0, a0, jerk = self._state0[index].T
            tau = t_in - self._starts[index]
            p[inside], v[inside], a[inside] = _advance(p0, v0, a0, jerk, tau)
        return p, v, a

    def sample_array(self, times) -> dict:
        """Vectorised :meth:`sample`: arrays ``time, position, velocity, acceleration, jerk``."""
        times = np.asarray(times, dtype=float)
        if not np.all(np.isfinite(times)):
            raise ValueError("sample times must be finite")
        p, v, a = self._state(times)
        a_next = self._state(times + self.sample_period)[2]
        jerk = (a_next - a) / self.sample_period
        return {"time": times, "position": p, "velocity": v, "acceleration": a, "jerk": jerk}

    def _state_at(self, t: float):
        """Scalar :meth:`_state`: plain floats and bisect, as the controller samples it live."""
        if not self.segments or t <= 0.0:
            return self.start_position, 0.0, 0.0
        if t >= self.duration:
            return self.end_position, 0.0, 0.0
        s = self.segments[bisect.bisect_right(self._start_list, t) - 1]
        return _advance(s.position, s.velocity, s.acceleration, s.jerk, t - s.start_time)

    def sample(self, t: float) -> ReferenceSample:
        """Return the reference at ``t`` (s from start), jerk averaged over the next sample."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError("sample times must be finite")
        p, v, a = self._state_at(t)
        a_next = self._state_at(t + self.sample_period)[2]
        return ReferenceSample(p, v, a, (a_next - a) / self.sample_period)

    def __repr__(self) -> str:
        return (
            f"Profile({self.name!r}, duration={self.duration:.6g} s, "
            f"events={self.events!r})"
        )


def _number(params: dict, name: str, *, default=None, rule: str | None = None) -> float:
    """Fetch a parameter checked by the schema's rule ``rule`` (default: ``name``'s)."""
    if name not in params:
        if default is not None:
            return float(default)
        raise ReferenceParamError(name, "is required", None)
    value = params[name]
    problem = SCHEMA.rules[rule or name].problem(value)
    if problem:
        raise ReferenceParamError(name, problem, value)
    return float(value)


def _motion_params(params: dict) -> dict:
    """Validate the parameters common to the moving profiles."""
    out = {
        key: _number(params, key)
        for key in ("distance", "peak_velocity", "peak_acceleration", "jerk", "dwell_before",
                    "dwell_after")
    }
    return out


def distance_reaches_peak_velocity(p: dict, min_distance: float, when: str) -> None:
    """Refuse a ``distance`` too short to reach ``peak_velocity`` (``when``: before what)."""
    if p["distance"] < min_distance:
        raise ReferenceParamError(
            "distance",
            f"too short to reach peak_velocity {p['peak_velocity']} m/s{when}; minimum distance "
            f"is {min_distance:.6g} m (or lower peak_velocity)",
            p["distance"],
        )


def _unidirectional(p: dict, ts: float) -> Profile:
    """Dwell, move +distance with a cruise at peak velocity, stop, dwell (paper fig. 4)."""
    vp, am, jm = p["peak_velocity"], p["peak_acceleration"], p["jerk"]
    accel_time = sum(d for d, _ in velocity_transition(0.0, vp, am, jm))
    # Symmetric acceleration and deceleration each cover vp / 2 * accel_time.
    min_distance = vp * accel_time
    distance_reaches_peak_velocity(p, min_distance, "")
    cruise = (p["distance"] - min_distance) / vp
    b = ProfileBuilder(ts)
    b.hold(p["dwell_before"]).mark("start").transition(vp, am, jm).mark("cruise_start")
    b.hold(cruise).mark("decel_start").transition(0.0, am, jm).mark("end")
    b.hold(p["dwell_after"])
    return b.build("unidirectional")


def _reversal_builder(p: dict, ts: float, cruise: float) -> ProfileBuilder:
    """Reversal schedule for a given cruise time each way (equal, so it ends where it began)."""
    vp, am, jm = p["peak_velocity"], p["peak_acceleration"], p["jerk"]
    b = ProfileBuilder(ts)
    b.hold(p["dwell_before"]).mark("start").transition(vp, am, jm).mark("cruise_start")
    b.hold(cruise).mark("reversal_start")
    # Split +vp -> -vp at its midpoint: the schedule is symmetric, so v = 0 exactly there.
    (t_jerk, j_down), (t_const, _), (_, j_up) = velocity_transition(vp, -vp, am, jm)
    b.jerk(t_jerk, j_down).jerk(t_const / 2.0, 0.0).snap(velocity=0.0).mark("reversal")
    b.jerk(t_const / 2.0, 0.0).jerk(t_jerk, j_up).snap(velocity=-vp, acceleration=0.0)
    b.mark("reversal_end").hold(cruise).mark("decel_start").transition(0.0, am, jm).mark("end")
    b.hold(p["dwell_after"])
    return b


def _reversal(p: dict, ts: float) -> Profile:
    """Forward by ``distance``, reverse through zero velocity without stopping, return (fig. 5).

    The velocity profile is odd about the reversal instant, so position is even about it and the
    carriage ends where it started (to round-off, ~1e-18 m).
    """
    vp = p["peak_velocity"]
    trial = _reversal_builder(p, ts, 0.0)
    # Forward travel before the reversal grows by vp per second of cruise.
    trial_profile = trial.build()
    min_distance = trial_profile.sample(trial_profile.events["reversal"]).position
    distance_reaches_peak_velocity(p, min_distance, " before reversing")
    cruise = (p["distance"] - min_distance) / vp
    return _reversal_builder(p, ts, cruise).build("reversal")


def _standstill(params: dict, ts: float) -> Profile:
    """Rest at position 0: the reference for the disturbance-step test."""
    # 'duration' is accepted as a short alias when the yaml's 'standstill_duration' is absent.
    key = "standstill_duration"
    if key not in params and "duration" in params:
        key = "duration"
    duration = _number(params, key, rule="standstill_duration")
    return ProfileBuilder(ts).mark("start").mark("end").hold(duration).build("standstill")


def build_profile(name: str | None, params: dict) -> Profile:
    """Build a named profile from flat parameters (``config/reference.yaml``); extra keys ignored.

    ``name`` may be None to take ``params['profile']``. Events (s from profile start):
    ``start`` motion begins, ``end`` motion has ended (carriage at rest), and for ``reversal``
    also ``reversal`` where the velocity changes sign; plus the phase marks ``cruise_start``,
    ``decel_start`` (both moving profiles), ``reversal_start`` and ``reversal_end``. A
    standstill has ``start = end = 0``.
    """
    if name is None:
        name = params.get("profile")
    if name not in PROFILE_NAMES:
        rule = f"unknown profile; choose one of {PROFILE_NAMES}"
        raise ReferenceParamError("profile", rule, name)
    ts = _number(params, "sample_period", default=DEFAULT_SAMPLE_PERIOD)
    if name == "standstill":
        return _standstill(params, ts)
    motion = _motion_params(params)
    if name == "unidirectional":
        return _unidirectional(motion, ts)
    return _reversal(motion, ts)


@dataclasses.dataclass(frozen=True)
class ProfileRun:
    """One run of ``profile`` from sample ``k_start``, starting at rest at ``hold`` (m).

    The reference generator's rule for a run started by ``~/start``, which its offline twin
    :class:`StartedProfile` follows to the bit: the profile's time is ``(k - k_start) * Ts`` of
    whole samples (not ``t - start``, which rounds differently), and a run starts where the
    last ended: its positions are offset by ``hold - start_position`` (a reversal ends 2e-18 m
    off its start).
    """

    profile: Profile
    k_start: int
    hold: float

    @property
    def offset(self) -> float:
        """Return what is added to the profile's positions (m)."""
        return self.hold - self.profile.start_position

    @property
    def end_hold(self) -> float:
        """Return the rest position after the run (m): where the next one starts."""
        return self.profile.end_position + self.offset

    def time(self, k: int, sample_period: float) -> float:
        """Return the profile's time at sample ``k`` (s)."""
        return (k - self.k_start) * sample_period


class StartedProfile:
    """A profile run again from each of ``starts`` (s), holding in between.

    As the reference generator does when ``~/start`` is called repeatedly, to the bit (each a
    :class:`ProfileRun`). Before the first start it holds the profile's start state.
    """

    def __init__(self, profile: Profile, starts):
        self.profile = profile
        self.sample_period = ts = profile.sample_period
        self.start_samples = sorted(round(float(t) / ts) for t in starts)
        self.duration = (self.start_samples[-1] * ts if self.start_samples else 0.0) \
            + profile.duration
        self.runs, hold = [], profile.start_position
        for k in self.start_samples:
            self.runs.append(ProfileRun(profile, k, hold))
            hold = self.runs[-1].end_hold

    def sample(self, t: float) -> ReferenceSample:
        """Return the reference at ``t``: the profile since the last start at or before it."""
        k = round(t / self.sample_period)
        index = bisect.bisect_right(self.start_samples, k) - 1
        if index < 0:
            return self.profile.sample(-1.0)
        run = self.runs[index]
        ref = self.profile.sample(run.time(k, self.sample_period))
        return ref._replace(position=ref.position + run.offset)
