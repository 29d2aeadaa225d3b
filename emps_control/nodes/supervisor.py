"""What a loop message's stamp means, decided before a node acts on it (no rclpy here).

The controller and the reference generator follow the plant's time through the measurement
stamps. One stale, replayed, empty or spoofed message must not restart their run: a stamp that
goes back is a new plant run only when the plant announces one (a new ``run`` in its
``plant_state``, taken by the run's sample 0) or when ``CONFIRM`` valid measurements of
consecutive samples come in a row, the same confirmation a jump forward needs. Everything else
that goes back is rejected, and a rejected message changes nothing: the nodes validate first
(stamp and values) and act after.

Kept free of rclpy so that the rule is unit-tested in milliseconds and both nodes answer the
same samples.
"""

from __future__ import annotations

import dataclasses
import math

from emps_control.reference import ReferenceSample

FUTURE_WINDOW = 1.0  # s: a stamp further ahead than this is a jump ...
CONFIRM = 3          # ... taken only once this many valid ones follow each other sample by sample
NEXT, REPEAT, RESET, REJECT = "next", "repeat", "reset", "reject"
# A reference's first point is the profile sample its predecessor gave as the second point,
# computed again: equal to float rounding (relative; absolute 1e-3 of it, i.e. 1e-12 m).
CONTINUITY_TOLERANCE = 1e-9


@dataclasses.dataclass(frozen=True)
class Decision:
    """What to do with a measurement: ``action`` (NEXT, REPEAT, RESET, REJECT) and why not."""

    action: str
    reason: str = ""


def measurement_problem(names, positions, velocities) -> str:
    """'' if a JointState has a finite motor velocity and carriage position, else what is wrong."""
    names = list(names)
    if "motor" not in names or "carriage" not in names:
        return f"joint names {names} lack 'motor' / 'carriage'"
    if len(velocities) != len(names) or len(positions) != len(names):
        return (f"{len(positions)} position(s), {len(velocities)} velocity(ies) for "
                f"{len(names)} name(s)")
    velocity = velocities[names.index("motor")]
    position = positions[names.index("carriage")]
    if not (math.isfinite(velocity) and math.isfinite(position)):
        return f"motor velocity {velocity!r}, carriage position {position!r}"
    return ""


def measurement_values(names, positions, velocities, limits: dict) -> tuple[tuple | None, str]:
    """((motor velocity, carriage position), '') of a JointState, or (None, what is wrong).

    ``limits``: the controller's ``limits.measured_position`` and ``limits.max_motor_velocity``.
    """
    problem = measurement_problem(names, positions, velocities)
    if problem:
        return None, problem
    names = list(names)
    velocity = velocities[names.index("motor")]
    position = positions[names.index("carriage")]
    if abs(position) > limits["limits.measured_position"]:
        return None, (f"carriage position {position!r} m beyond "
                      f"+-{limits['limits.measured_position']:g} m")
    if abs(velocity) > limits["limits.max_motor_velocity"]:
        return None, (f"motor velocity {velocity!r} rad/s beyond "
                      f"+-{limits['limits.max_motor_velocity']:g} rad/s")
    return (float(velocity), float(position)), ""


def reference_values(names, points, period_ns: int, limits: dict,
                     announced: tuple | None) -> tuple[tuple | None, str]:
    """Return ((reference of the stamp, next point), "") of a reference, or (None, the problem).

    ``points``: the message's points as (positions, velocities, accelerations, time_from_start
    in ns); the jerk is rebuilt as (a1 - a0) / Ts, as :attr:`ReferenceSample.jerk` is defined,
    and the next point is (position, velocity, acceleration) of ``carriage``. ``limits``: the
    controller's ``limits.travel``, ``limits.max_velocity``, ``limits.max_acceleration``,
    ``limits.max_jerk`` (also bounding how far the second point may be from the first).
    ``announced``: (position, velocity, acceleration) that the valid reference of the sample
    before gave for this one as its second point, or None.
    """
    names = list(names)
    if "carriage" not in names:
        return None, f"joint names {names} lack 'carriage'"
    index = names.index("carriage")
    try:
        pva = [(p[0][index], p[1][index], p[2][index]) for p in points[:2]]
    except IndexError:
        pva = []
    if len(pva) < 2:
        return None, "need two points with positions, velocities, accelerations of 'carriage'"
    values = [v for point in pva for v in point]
    if not all(math.isfinite(v) for v in values):
        return None, f"non-finite values {values}"
    dt_ns = points[1][3] - points[0][3]
    if dt_ns != period_ns:
        return None, f"points {dt_ns} ns apart, not the sample period {period_ns} ns"
    checks = (("position", 0, "m", "limits.travel"),
              ("velocity", 1, "m/s", "limits.max_velocity"),
              ("acceleration", 2, "m/s^2", "limits.max_acceleration"))
    for what, i, unit, limit in checks:
        for point in pva:
            if abs(point[i]) > limits[limit]:
                return None, f"{what} {point[i]!r} {unit} beyond +-{limits[limit]:g} {unit}"
    jerk = (pva[1][2] - pva[0][2]) / (period_ns * 1e-9)
    if abs(jerk) > limits["limits.max_jerk"]:
        return None, f"jerk {jerk!r} m/s^3 beyond +-{limits['limits.max_jerk']:g} m/s^3"
    # The second point is what the next reference must go on from: not further from the first
    # than a jerk within the limit takes it in one sample (at rest: 1.7e-7 m, under a count).
    ts = period_ns * 1e-9
    (p0, v0, a0), (p1, v1, a1) = pva
    reach = ts * (abs(v0) + ts * (abs(a0) / 2 + ts * limits["limits.max_jerk"] / 6))
    if abs(p1 - p0) > reach:
        return None, (f"second point {p1!r} m is {abs(p1 - p0)!r} m from the first, more than "
                      f"it can move in one sample ({reach:.3g} m)")
    # Its velocity is the integral of an acceleration going from a0 to a1 with a jerk within
    # the limit: the trapezoid rule is off by at most max_jerk Ts^2 / 4 (2.5e-4 m/s; reached by
    # a jerk reversing mid-sample), to rounding.
    slack = (1 + CONTINUITY_TOLERANCE) * ts * ts * limits["limits.max_jerk"] / 4
    if abs(v1 - v0 - ts * (a0 + a1) / 2) > slack:
        return None, (f"second point's velocity {v1!r} m/s does not follow from the "
                      f"accelerations {a0!r}, {a1!r} m/s^2 and the first's {v0!r} m/s "
                      f"(within {slack:.3g} m/s)")
    if announced is not None:
        problem = continuity_problem(pva[0], announced)
        if problem:
            return None, problem
    return (ReferenceSample(float(p0), float(v0), float(a0), float(jerk)),
            tuple(float(v) for v in pva[1])), ""


def continuity_problem(point, announced) -> str:
    """'' if ``point`` (p, v, a) is what the sample before ``announced`` for it (to rounding)."""
    for what, unit, value, before in zip(("position", "velocity", "acceleration"),
                                         ("m", "m/s", "m/s^2"), point, announced):
        if not math.isclose(value, before, rel_tol=CONTINUITY_TOLERANCE,
                            abs_tol=CONTINUITY_TOLERANCE * 1e-3):
            return (f"{what} {value!r} {unit}, but the reference of the sample before gave "
                    f"{before!r} {unit} for this one")
    return ""


class SampleSupervisor:
    """The stamp rule of one node: the last accepted stamp, the plant's run, jump confirmation.

    Call :meth:`plant_state` with the ``run`` and stamp of every ``plant_state`` received and
    :meth:`decide` with every measurement stamp and whether its values are valid. Only
    :meth:`decide` moves the last stamp, and only for a valid measurement (or an invalid one
    of the next samples, which the controller bridges with a prediction-only step).
    """

    def __init__(self, period_ns: int, future_window: float = FUTURE_WINDOW,
                 confirm: int = CONFIRM):
        self.period_ns = period_ns
        self.window_ns = round(future_window * 1e9)
        self.confirm = confirm
        self.last: int | None = None        # last accepted measurement stamp (ns)
        self.run: str | None = None         # the plant's run id, as last announced
        self.reset_announced = False        # the plant began a new run not yet seen here
        self._jump: list[int] = []          # valid stamps of a jump not yet confirmed
        self._skipped: tuple[int, int] | None = None   # (before, after) the last gap(s)

    def plant_state(self, run: str) -> None:
        """Take the plant's run id: a new one announces a reset (or a restarted plant).

        The first one seen announces nothing (it is the run this node joins, as far as it can
        tell: a plant_state may arrive after the first measurements).
        """
        if not run:
            return
        if self.run is not None and run != self.run:
            self.reset_announced = True
        self.run = run

    def decide(self, ns: int, valid: bool) -> Decision:
        """Decide what the measurement stamped ``ns`` is, and accept it unless REJECT."""
        last = self.last
        if last is None:
            if not valid:
                return Decision(REJECT, "is the first one and its values are invalid")
            if ns == 0:
                # Joined at a run's first sample: a new run announced is this one. (Joined at a
                # later one, which may be a straggler of the old run, its sample 0 resets.)
                self.reset_announced = False
            return self._accept(ns, NEXT)
        if ns == last and not self.reset_announced:
            return Decision(REPEAT)
        if ns <= last:
            if valid and self.reset_announced and ns == 0:
                # A new run begins at sample 0: a stamp going back elsewhere is a replay.
                return self._accept(ns, RESET)
            skipped = self._skipped
            if skipped is not None and skipped[0] < ns <= skipped[1]:
                # Back into samples a stamp ahead skipped: the plant's clock going on after a
                # spoofed stamp, never a jump back to confirm (only a reset announced).
                return Decision(REJECT, f"is from the past ({(last - ns) * 1e-9:.6f} s before "
                                        "the last one), among the samples the stamp "
                                        f"{skipped[1] * 1e-9:.6f} s skipped")
            if valid and self._confirmed(ns):
                return self._accept(ns, RESET)
            return Decision(REJECT, f"is from the past ({(last - ns) * 1e-9:.6f} s before the "
                                    "last one) and the plant announced no reset")
        if ns - last > self.window_ns:
            if valid and self._confirmed(ns):
                return self._accept(ns, NEXT)
            return Decision(REJECT, f"is far in the future ({(ns - last) * 1e-9:.6f} s after "
                                    "the last one)")
        return self._accept(ns, NEXT)

    def _confirmed(self, ns: int) -> bool:
        """Count ``ns`` into the jump being confirmed; whether it now has ``confirm`` stamps."""
        jump = self._jump
        if jump and ns - jump[-1] == self.period_ns:
            jump.append(ns)
        else:
            jump[:] = [ns]
        return len(jump) >= self.confirm

    def _accept(self, ns: int, action: str) -> Decision:
        if action == RESET:
            self.reset_announced = False
            self._skipped = None
        elif self.last is not None and ns - self.last > self.period_ns:
            skipped = self._skipped
            # A gap right after one not yet gone through: the plant's clock is still before both.
            start = skipped[0] if skipped is not None and skipped[1] == self.last else self.last
            self._skipped = (start, ns)
        self.last = ns
        self._jump = []
        return Decision(action)
