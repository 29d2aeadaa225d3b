"""The loop's stamp rule without ROS: what a measurement stamp means before a node acts on it."""

from __future__ import annotations

import math

import pytest

from emps_control.nodes.supervisor import (
    NEXT,
    REJECT,
    REPEAT,
    RESET,
    SampleSupervisor,
    measurement_problem,
    measurement_values,
    reference_values,
)

TS = 1_000_000   # ns


def running(k: int = 100) -> SampleSupervisor:
    """Return a supervisor that has accepted samples 0..k of plant run 'a'."""
    sup = SampleSupervisor(TS)
    sup.plant_state("a")
    for j in range(k + 1):
        assert sup.decide(j * TS, True).action == NEXT
    return sup


def test_in_order_samples_and_repeats():
    """Samples in order are taken, a re-offered one is a repeat, an invalid one a step."""
    sup = running(3)
    assert sup.decide(3 * TS, True).action == REPEAT      # the plant re-offering a sample
    assert sup.decide(5 * TS, False).action == NEXT       # invalid values: a prediction step
    assert sup.last == 5 * TS


@pytest.mark.parametrize("stamp", [0, 50 * TS, 99 * TS, 100 * TS - 1])
@pytest.mark.parametrize("valid", [True, False])
def test_one_stamp_back_changes_nothing(stamp, valid):
    """Stale, replayed, stamp-0 or empty messages: rejected, the last stamp stays."""
    sup = running()
    decision = sup.decide(stamp, valid)
    assert decision.action == REJECT and "announced no reset" in decision.reason
    assert sup.last == 100 * TS
    assert sup.decide(101 * TS, True).action == NEXT


def test_reset_only_when_the_plant_announces_it():
    """A new run id lets the next valid stamp going back reset, once."""
    sup = running()
    sup.plant_state("a")                                   # the same run again: nothing
    assert sup.decide(0, True).action == REJECT
    sup.plant_state("b")                                   # ~/reset or a restarted plant
    assert sup.decide(150 * TS, True).action == NEXT       # a straggler of the old run
    assert sup.decide(0, False).action == REJECT           # an empty message cannot reset
    assert sup.decide(0, True).action == RESET
    assert sup.decide(0, True).action == REPEAT            # announced once, used once
    assert sup.decide(1 * TS, True).action == NEXT
    assert sup.decide(0, True).action == REJECT


def test_reset_at_the_sample_it_is_at():
    """A reset announced at sample 0 restarts sample 0 (not a repeat of the old one)."""
    sup = running(0)
    sup.plant_state("b")
    assert sup.decide(0, True).action == RESET


def test_the_first_plant_state_announces_nothing():
    """The run a node joins is no reset, even if its plant_state comes late."""
    sup = SampleSupervisor(TS)
    for j in range(10):
        sup.decide(j * TS, True)
    sup.plant_state("a")
    assert sup.decide(0, True).action == REJECT


def test_a_join_uses_up_an_announced_run_only_at_its_first_sample():
    """Re-activated (the run kept) as a new one is announced: joined at 0, that is the run.

    Joined at a later stamp (a straggler of the old run), the new run's sample 0 still resets.
    """
    for first, then in ((0, REJECT), (500, RESET)):
        sup = SampleSupervisor(TS)
        sup.run = "a"                                      # as ControllerLoop.forget leaves it
        sup.plant_state("b")
        assert sup.decide(first * TS, True).action == NEXT
        assert sup.decide(first * TS + TS, True).action == NEXT
        assert sup.decide(0, True).action == then


def test_a_jump_back_needs_as_many_confirmations_as_a_jump_forward():
    """Three valid stamps of consecutive samples in a row, back or forward."""
    sup = running(1000)
    # two in a row are not enough, and an invalid one does not count
    assert [sup.decide(k * TS, True).action for k in (300, 301)] == [REJECT, REJECT]
    assert sup.decide(302 * TS, False).action == REJECT
    assert sup.last == 1000 * TS
    assert sup.decide(1001 * TS, True).action == NEXT      # a real sample breaks the run
    assert [sup.decide(k * TS, True).action for k in (400, 401, 402)] == [REJECT, REJECT, RESET]
    assert sup.last == 402 * TS
    forward = [sup.decide(k * TS, True).action for k in (5000, 5001, 5002)]
    assert forward == [REJECT, REJECT, NEXT]
    # not consecutive samples: stale, spoofed and replayed stamps in some order
    assert [sup.decide(k * TS, True).action for k in (4100, 4300, 4500)] == [REJECT] * 3


def test_the_plant_going_on_after_two_spoofed_stamps_ahead_is_no_reset():
    """Stamps 0.1 s, then 0.38 s ahead (the second taken from the first): no jump back.

    Only the last gap was kept, from the first spoofed stamp on: the plant's own samples,
    before both, were confirmed as a clock jump back at the third.
    """
    sup = running(519)
    assert [sup.decide(k * TS, True).action for k in (620, 900)] == [NEXT, NEXT]
    assert {sup.decide(k * TS, True).action for k in range(520, 900)} == {REJECT}
    assert sup.decide(901 * TS, True).action == NEXT


def test_scattered_replays_never_confirm():
    """Old messages replayed between real samples never add up to a jump."""
    sup = running()
    for k in range(101, 200):
        assert sup.decide(k * TS, True).action == NEXT
        assert sup.decide((k - 50) * TS, True).action == REJECT


def test_invalid_first_measurement_is_not_taken():
    """Nothing to predict from: an invalid first measurement is rejected."""
    sup = SampleSupervisor(TS)
    assert sup.decide(7 * TS, False).action == REJECT
    assert sup.last is None


@pytest.mark.parametrize("names, positions, velocities, problem", [
    (["motor", "carriage"], [math.nan, 0.02], [0.0, math.nan], ""),
    ([], [], [], "lack"),
    (["motor", "screw"], [0.0, 0.0], [0.0, 0.0], "lack"),
    (["motor", "carriage"], [0.0], [0.0, 0.0], "1 position(s)"),
    (["motor", "carriage"], [0.0, math.inf], [0.0, 0.0], "carriage position inf"),
])
def test_measurement_problem(names, positions, velocities, problem):
    """The shape and finiteness check both nodes apply before a stamp may reset."""
    found = measurement_problem(names, positions, velocities)
    assert (problem in found) if problem else found == ""


LIMITS = {"limits.travel": 0.5, "limits.max_velocity": 2.0, "limits.max_acceleration": 100.0,
          "limits.max_jerk": 1000.0}


def reference(points=((0.02, 0.0, 0.0), (0.02, 0.0, 0.0)), dt_ns=TS, names=("carriage",)):
    """Return (joint names, points) of a reference: ``points`` (position, velocity, accel)."""
    return list(names), [([p], [v], [a], j * dt_ns) for j, (p, v, a) in enumerate(points)]


@pytest.mark.parametrize("msg, announced, problem", [
    (reference(), None, ""),
    (reference(), (0.02, 0.0, 0.0), ""),
    (reference(((0.02 + 1e-13, 0.0, 0.0), (0.02, 0.0, 0.0))), (0.02, 0.0, 0.0), ""),  # rounding
    (reference(dt_ns=1), None, "1 ns apart, not the sample period"),
    (reference(dt_ns=2 * TS), None, "2000000 ns apart"),
    (reference(((0.0, 0.0, 0.0), (0.0, 0.0, 90.0)), dt_ns=TS), None, "jerk 90000.0"),
    (reference(((0.0, 0.0, 0.0), (0.0, 5e-4, 1.0))), None, ""),                  # 1000 m/s^3
    (reference(((0.0, 0.0, 0.0), (0.0, 5.05e-4, 1.01))), None, "jerk"),
    (reference(((0.02, 0.0, 0.0), (0.02, 0.01, 0.0))), None, "does not follow"),
    (reference(((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))), None, "does not follow"),
    (reference(((0.0, 0.1, 0.0), (1e-4, 0.1 + 2.5e-4, 0.0))), None, ""),  # a jerk kink
    (reference(((0.0, 0.0, 0.0),)), None, "need two points"),
    (reference(names=("x",)), None, "lack 'carriage'"),
    (reference(((0.9, 0.0, 0.0), (0.9, 0.0, 0.0))), None, "position 0.9 m beyond"),
    (reference(((0.0, 2.5, 0.0), (0.0, 2.5, 0.0))), None, "velocity 2.5 m/s beyond"),
    (reference(((0.0, math.nan, 0.0), (0.0, 0.0, 0.0))), None, "non-finite"),
    (reference(((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))), (0.02, 0.0, 0.0),
     "position 0.0 m, but the reference of the sample before gave 0.02 m"),     # spoofed
    (reference(((0.02, 0.05, 0.0), (0.02, 0.05, 0.0))), (0.02, 0.0, 0.0), "velocity 0.05"),
])
def test_reference_values(msg, announced, problem):
    """Time step, jerk, limits and continuity with what the sample before announced."""
    parsed, found = reference_values(*msg, TS, LIMITS, announced)
    assert (problem in found) if problem else found == "", found
    assert (parsed is None) == bool(problem)


def test_reference_values_rebuild_the_jerk_and_the_next_point():
    """The reference of the stamp has jerk (a1 - a0) / Ts; the next point is the second one."""
    (ref, following), problem = reference_values(
        *reference(((0.01, 0.1, 0.5), (0.0101, 0.1005, 0.6))), TS, LIMITS, None)
    assert problem == ""
    assert tuple(ref) == (0.01, 0.1, 0.5, (0.6 - 0.5) / 1e-3)
    assert following == (0.0101, 0.1005, 0.6)


def test_reference_values_need_the_three_arrays():
    """A point without accelerations is refused, not an IndexError."""
    names, points = reference()
    points = [(p, v, [], t) for p, v, _, t in points]
    assert reference_values(names, points, TS, LIMITS, None) == (
        None, "need two points with positions, velocities, accelerations of 'carriage'")


MEASUREMENT_LIMITS = {"limits.measured_position": 0.5, "limits.max_motor_velocity": 100.0}


@pytest.mark.parametrize("position, velocity, problem", [
    (0.02, 1.5, ""),
    (0.5, -100.0, ""),                                       # the limits themselves pass
    (0.5000001, 0.0, "carriage position 0.5000001 m beyond +-0.5 m"),
    (0.0, -100.5, "motor velocity -100.5 rad/s beyond +-100 rad/s"),
    (math.nan, 0.0, "carriage position nan"),
])
def test_measurement_values(position, velocity, problem):
    """Finite values within the limits give (motor velocity, carriage position)."""
    values, found = measurement_values(["motor", "carriage"], [math.nan, position],
                                       [velocity, math.nan], MEASUREMENT_LIMITS)
    assert (problem in found) if problem else found == "", found
    assert values == (None if problem else (velocity, position))
