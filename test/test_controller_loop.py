"""The controller node's per-sample logic without ROS (emps_control/nodes/controller_loop.py).

Bad inputs and timing faults hit a :class:`ControllerLoop` around the real controller core;
each outcome is compared with the core stepped by hand as the rule says it must be (the offline
loop's calls), so a wrong pairing, bridge, reset or substitute changes a command bit.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from emps_control.config import load_config
from emps_control.nodes import friction_switch
from emps_control.nodes.controller_loop import MAX_PENDING, ControllerLoop
from emps_control.reference import ReferenceSample
from emps_control.scenario import Setup

TS = 1_000_000   # ns
NAN = math.nan
LIMITS = {name: value for name, value in load_config("controller", "controller").items()
          if name.startswith(("limits.", "resync."))}


@pytest.fixture(scope="module")
def setup():
    """Return the default setup (designs in ~30 ms each)."""
    return Setup.load()


def controller(setup):
    """Return a fresh controller of the node's kind (injected compensation)."""
    return setup.build_controller("injected")


def loop_of(setup) -> ControllerLoop:
    """Return a loop around a fresh controller, plant run 'a' announced."""
    loop = ControllerLoop(controller(setup), TS)
    loop.plant_state("a")
    return loop


def meas(loop, k, velocity=0.0, position=0.0, names=("motor", "carriage"), ns=None,
         limits=LIMITS):
    """Hand the loop the measurement of sample ``k`` (JointState layout: nan where unused)."""
    return loop.measurement(k * TS if ns is None else ns, list(names), [NAN, position],
                            [velocity, NAN], limits)


def ref(loop, k, p=0.0, v=0.0, a=0.0, following=None, dt_ns=TS, names=("carriage",),
        limits=LIMITS):
    """Hand the loop the reference of sample ``k``: (p, v, a) now and ``following`` (at rest)."""
    p1, v1, a1 = following if following is not None else (p, v, a)
    points = [([p], [v], [a], 0), ([p1], [v1], [a1], dt_ns)]
    return loop.reference(k * TS, list(names), points, limits)


def rest(position=0.0):
    """Return the reference at rest at ``position``."""
    return ReferenceSample(position, 0.0, 0.0, 0.0)


def run_at_rest(loop, samples, position=0.0):
    """Step samples 0 .. samples-1 at rest (reference first, as the generator sends it)."""
    outs = []
    for k in range(samples):
        ref(loop, k, position)
        outs.append(meas(loop, k, position=position))
    return outs


def at_rest_at_20mm(setup, until=520):
    """Return a loop joined at rest at 20 mm at sample 500, stepped to ``until`` - 1; its twin."""
    loop, twin = loop_of(setup), controller(setup)
    twin.resync(0.0, 0.02)
    for k in range(500, until):
        ref(loop, k, 0.02)
        meas(loop, k, position=0.02)
        twin.step(0.0, 0.02, rest(0.02))
    return loop, twin


def started(setup, position=0.001, limits=LIMITS):
    """Return a loop and its twin core, each having stepped sample 0 towards ``position``."""
    loop, twin = loop_of(setup), controller(setup)
    ref(loop, 0, position)
    meas(loop, 0, limits=limits)
    twin.step(0.0, 0.0, rest(position))
    return loop, twin


def test_pairs_by_stamp_whichever_comes_second(setup):
    """The second of a sample's measurement and reference steps it, with the core's output."""
    loop, twin = loop_of(setup), controller(setup)
    first = meas(loop, 0, velocity=0.5, position=0.001)
    assert first.command is None and first.output is None          # waits for its reference
    out = ref(loop, 0, 0.002)
    assert out.command == twin.step(0.5, 0.001, rest(0.002)).u_servo
    ref(loop, 1, 0.002)                                            # one sample ahead
    out = meas(loop, 1, velocity=0.4, position=0.0011)
    assert out.ns == TS and out.output == twin.step(0.4, 0.0011, rest(0.002))
    assert loop.samples == 2 and loop.rejected == {"measurements": 0, "references": 0,
                                                   "stamps": 0}


def test_a_repeated_measurement_is_answered_again_without_a_second_step(setup):
    """The plant re-offering its first sample gets the same command; the core steps once."""
    loop = loop_of(setup)
    ref(loop, 0, 0.001)
    out = meas(loop, 0, velocity=0.1)
    again = meas(loop, 0, velocity=0.1)
    assert again.command == out.command and again.output is None
    twin = controller(setup)
    twin.step(0.1, 0.0, rest(0.001))
    assert loop.samples == 1 and np.array_equal(loop.controller.observer.x, twin.observer.x)


@pytest.mark.parametrize("stamp", [0, 50 * TS, 99 * TS])
def test_a_stale_or_spoofed_stamp_is_rejected_and_changes_nothing(setup, stamp):
    """Stamp 0 (a spoofed reset), stale and replayed: no command, no reset, no state change."""
    loop = loop_of(setup)
    run_at_rest(loop, 101, 0.02)
    x = loop.controller.observer.x.copy()
    out = meas(loop, 0, position=0.0, ns=stamp)
    assert out.command is None and out.output is None
    assert loop.resets == 0 and loop.rejected["stamps"] == 1
    assert "announced no reset" in loop.last_rejection and out.rejected
    assert np.array_equal(loop.controller.observer.x, x)
    ref(loop, 101, 0.02)
    assert meas(loop, 101, position=0.02).command is not None     # the loop goes on


def test_an_off_grid_stamp_is_rejected(setup):
    """A stamp between two samples is no sample: rejected, counted."""
    loop = loop_of(setup)
    run_at_rest(loop, 3)
    out = meas(loop, 0, ns=3 * TS + 1)
    assert out.command is None and loop.rejected["stamps"] == 1
    assert "not on the sample grid" in loop.last_rejection


def test_a_rejected_measurement_is_no_reset(setup):
    """After the plant announced a new run, an empty measurement at 0 resets nothing."""
    loop = loop_of(setup)
    run_at_rest(loop, 50, 0.02)
    loop.plant_state("b")
    out = meas(loop, 0, names=())                          # `ros2 topic pub ... "{}"`
    assert out.command is None and loop.resets == 0
    assert "lack 'motor'" in loop.last_rejection and loop.rejected["stamps"] == 1
    out = meas(loop, 0, position=0.0)                      # the plant's real first sample
    assert loop.resets == 1 and out.notes and "new plant run" in out.notes[0]
    twin = controller(setup)
    assert ref(loop, 0, 0.0).command == twin.step(0.0, 0.0, rest(0.0)).u_servo
    assert loop.resyncs == 0                               # a reset starts like offline


def test_an_announced_reset_is_taken_only_at_sample_0(setup):
    """After the new run id, a replayed measurement of the old run (sample 200) is no reset.

    A new run begins at sample 0. Taken as the reset, the replay put the last stamp at 200:
    the new run's sample 0 was then rejected each time the plant offered it again, and the
    loop never closed.
    """
    loop, twin = loop_of(setup), controller(setup)
    run_at_rest(loop, 500, 0.02)
    loop.plant_state("b")
    meas(loop, 200, position=0.02)                         # replayed
    for _ in range(3):
        meas(loop, 0)                                      # the new run's, offered again
    out = ref(loop, 0)
    assert out.command == twin.step(0.0, 0.0, rest(0.0)).u_servo
    assert loop.resets == 1 and loop.rejected["stamps"] == 1


def test_a_reset_drops_what_is_pending_of_the_old_run(setup):
    """A reference kept for the old run is not used in the new one."""
    loop = loop_of(setup)
    run_at_rest(loop, 10, 0.02)
    ref(loop, 10, 0.02)                                    # the old run's next reference
    loop.plant_state("b")
    meas(loop, 0)
    assert meas(loop, 10).command is None                  # waits for the new run's reference


def test_a_late_reference_of_the_old_run_is_not_used_in_the_new_one(setup):
    """After a reset, the old run's answer to its last measurement comes late (500, at 20 mm).

    When the new run, at rest at 0, got there after two lost measurements (nothing before to
    check it against), it was used: +10 V towards 20 mm. It is the old run's: rejected; the
    sample waits for the generator's answer to its measurement.
    """
    loop, twin = loop_of(setup), controller(setup)
    run_at_rest(loop, 500, 0.02)
    loop.plant_state("b")
    meas(loop, 0)                                          # the new run: a reset
    late = ref(loop, 500, 0.02)                            # the old run's answer to 499, late
    twin.step(0.0, 0.0, rest(0.0))
    assert ref(loop, 0).command is not None
    for k in range(1, 498):
        ref(loop, k)
        meas(loop, k)
        twin.step(0.0, 0.0, rest(0.0))
    assert meas(loop, 500).command is None                 # 498, 499 lost
    twin.hold_step()
    twin.hold_step()
    out = ref(loop, 500, 0.0)                              # the generator's answer to it
    assert out.command == twin.step(0.0, 0.0, rest(0.0)).u_servo and abs(out.command) < 0.01
    assert "the last run's" in late.rejected[0] and loop.rejected["references"] == 1


@pytest.mark.parametrize("keep", [True, False])
def test_a_reset_keeps_the_adapted_breakaway_only_if_told(setup, keep):
    """resync.keep_adapted decides whether the adapted M_S+ survives a plant reset."""
    loop = loop_of(setup)
    run_at_rest(loop, 5)
    fm = loop.controller.friction_model
    initial = fm.ms_pos
    fm.ms_pos = initial * 2.0
    loop.plant_state("b")
    meas(loop, 0, limits={**LIMITS, "resync.keep_adapted": keep})
    assert fm.ms_pos == (initial * 2.0 if keep else initial)


def test_a_jump_back_or_forward_needs_three_valid_samples_in_a_row(setup):
    """A clock jump back is a reset, one forward is taken, each after three in a row."""
    loop = loop_of(setup)
    run_at_rest(loop, 400)
    for k in (100, 101):
        ref(loop, k)
        assert meas(loop, k).command is None
    ref(loop, 102)
    out = meas(loop, 102)
    assert loop.resets == 1 and out.command is None        # the old run's reference is gone
    assert ref(loop, 102).command is not None
    forward = [meas(loop, k).rejected for k in (103 + 2000, 103 + 2001)]
    assert all(forward) and loop.rejected["stamps"] == 4
    assert "after the last measurement" in ref(loop, 2105).rejected[0]   # not yet confirmed
    assert meas(loop, 2105).rejected == [] and loop.resets == 1          # the third: taken
    assert ref(loop, 2105).command is not None
    assert loop.missing_samples == 2002                    # bridged over (past the limit)


def test_a_spoofed_stamp_ahead_is_no_reset_when_the_plant_goes_on(setup):
    """Carriage at rest at 20 mm; one measurement stamped 0.1 s ahead (answered by the generator).

    The plant's next samples go back into the samples it skipped: rejected, never confirmed as
    a clock jump back (that reset restarted the generator at its start position, 0 mm), until
    the plant's clock passes the spoofed stamp and the loop goes on.
    """
    loop = loop_of(setup)
    run_at_rest(loop, 520, 0.02)
    ref(loop, 620, 0.02)
    meas(loop, 620, position=0.02)
    outs = [meas(loop, k, position=0.02) for k in range(520, 620)]
    assert loop.resets == 0 and all(out.command is None and out.rejected for out in outs)
    assert meas(loop, 620, position=0.02).command is not None     # answered again
    ref(loop, 621, 0.02)
    out = meas(loop, 621, position=0.02)
    assert out.rejected == [] and abs(out.command) < 0.01 and loop.resets == 0


def test_references_of_past_stepped_and_far_future_samples(setup):
    """The stepped sample's is a repeat, an older one stale, one > 1 s ahead rejected."""
    loop = loop_of(setup)
    run_at_rest(loop, 10)
    assert ref(loop, 9, 0.1).rejected == [] and loop.rejected["references"] == 0   # a repeat
    assert "stale" in ref(loop, 5).rejected[0]
    assert "stale" in ref(loop, 8).rejected[0]
    assert "after the last measurement" in ref(loop, 9 + 1001).rejected[0]
    assert ref(loop, 9 + 1000).rejected == []              # within the window
    assert loop.rejected["references"] == 3


@pytest.mark.parametrize("fault, reason", [
    (dict(dt_ns=1), "1 ns apart"),
    (dict(following=(0.02, 0.0, 2.0)), "jerk 2000.0"),     # |a1 - a0| / Ts beyond 1000 m/s^3
    (dict(p=0.0, following=(0.0, 0.0, 0.0)), "but the reference of the sample before gave"),
    (dict(p=0.9, following=(0.9, 0.0, 0.0)), "position 0.9 m beyond"),
    (dict(names=("x",)), "lack 'carriage'"),
])
def test_a_bad_reference_is_replaced_by_the_held_one(setup, fault, reason):
    """Carriage at rest at 20 mm: a bad reference gives exactly the command of the held one."""
    loop, twin = at_rest_at_20mm(setup)
    out = ref(loop, 520, **{"p": 0.02, **fault})
    assert out.rejected and reason in out.rejected[0]
    out = meas(loop, 520, position=0.02)
    assert out.command == twin.step(0.0, 0.02, rest(0.02)).u_servo
    assert abs(out.command) < 0.01                       # the carriage stays at rest
    assert loop.rejected["references"] == 1


@pytest.mark.parametrize("how", ["joining", "after a reset"])
def test_a_bad_first_reference_holds_the_carriage_where_it_is_measured(setup, how):
    """With no reference before it to go on from, the substitute is the measured position.

    Not the last run's position (a plant reset put the carriage back to 0 from 20 mm), not 0
    (a controller joining a drive at rest at 20 mm): either would drive the carriage away.
    """
    loop, twin = loop_of(setup), controller(setup)
    if how == "after a reset":
        run_at_rest(loop, 20, 0.02)
        loop.plant_state("b")
        k, position = 0, 0.0
    else:
        k, position = 500, 0.02
    assert meas(loop, k, position=position).command is None    # (after a reset: the reset)
    out = ref(loop, k, p=position, dt_ns=1)                      # its points 1 ns apart
    assert out.rejected
    twin.resync(0.0, position)
    assert out.command == twin.step(0.0, position, rest(position)).u_servo
    assert abs(out.command) < 0.01


@pytest.mark.parametrize("announced, reason", [
    ((0.0, 0.0, 0.0), "more than it can move in one sample"),
    ((0.0, 1e-9, 0.0), "more than it can move in one sample"),
    ((0.02, 0.01, 0.0), "does not follow from the accelerations"),
    ((0.02, 1e-3, 0.0), "does not follow from the accelerations"),
])
def test_a_reference_announcing_what_one_sample_cannot_reach_is_refused(setup, announced,
                                                                       reason):
    """Carriage at rest at 20 mm: a copy going on from it but announcing a jump is refused.

    Taken, the generator's next reference no longer went on from it and was substituted with
    the announced point: announcing 0 mm, the carriage was driven to 0 (and, at rest there,
    held at 0 for good); announcing 0.01 m/s with no acceleration, +10 V for one sample.
    """
    loop, twin = at_rest_at_20mm(setup)
    ref(loop, 520, 0.02)
    spoofed = ref(loop, 520, 0.02, following=announced)  # a copy after the real one
    assert meas(loop, 520, position=0.02).command == twin.step(0.0, 0.02, rest(0.02)).u_servo
    ref(loop, 521, 0.02)
    out = meas(loop, 521, position=0.02)
    assert out.command == twin.step(0.0, 0.02, rest(0.02)).u_servo
    assert abs(out.command) < 0.01 and out.rejected == []
    assert reason in spoofed.rejected[0]


def test_a_rejected_reference_does_not_replace_a_valid_one(setup):
    """A bad copy of a sample's reference after the real one leaves the real one."""
    loop, twin = loop_of(setup), controller(setup)
    ref(loop, 0)
    meas(loop, 0)
    twin.step(0.0, 0.0, rest())
    ref(loop, 1, following=(0.0, 2.5e-4, 0.5))           # starts to move: jerk 500 m/s^3
    ref(loop, 1, dt_ns=1)                                # a spoofed copy after the real one
    expected = twin.step(0.0, 0.0, ReferenceSample(0.0, 0.0, 0.0, 0.5 / 1e-3)).u_servo
    assert abs(expected) > 1.0                           # not the substitute's (at rest)
    assert meas(loop, 1).command == expected


def test_a_moving_reference_goes_on_only_from_what_the_one_before_announced(setup):
    """Continuity is checked again at the step: a reference kept early may not fit."""
    loop, twin = loop_of(setup), controller(setup)
    moving = (0.0, 5e-4, 1.0)
    ref(loop, 0, 0.0, 0.0, 0.0, following=moving)
    ref(loop, 1, 0.0, 0.0, 0.0)        # arrives early; sample 0 then announces ``moving``
    meas(loop, 0)
    twin.step(0.0, 0.0, ReferenceSample(0.0, 0.0, 0.0, 1.0 / 1e-3))
    out = meas(loop, 1)
    assert "but the reference of the sample before gave" in out.rejected[0]
    assert out.command == twin.step(0.0, 0.0, ReferenceSample(*moving, 0.0)).u_servo
    # The substitute moves: it announces nothing, so sample 2 is taken as it comes.
    ref(loop, 2, 0.5e-5, 0.01, 1.0)
    assert meas(loop, 2).rejected == []


def test_lost_measurements_are_bridged_with_the_held_command(setup):
    """Samples never received: one hold_step each, as the plant held the last command."""
    loop, twin = started(setup)
    ref(loop, 3, 0.001)
    out = meas(loop, 3, position=0.0001)
    twin.hold_step()
    twin.hold_step()
    assert out.output == twin.step(0.0, 0.0001, rest(0.001))
    assert loop.missing_samples == 2 and loop.predicted_samples == 0


def test_a_reference_after_a_lost_sample_still_goes_on_from_the_one_before(setup):
    """Carriage at rest at 20 mm, a measurement lost: a spoofed reference after it is refused.

    The lost sample's reference (the generator's answer to the sample before) announces the
    next one; it was not used, so nothing was checked, and the spoofed reference was taken.
    """
    loop, twin = at_rest_at_20mm(setup)
    ref(loop, 520, 0.02)                                 # the answer to 519; 520 is lost
    ref(loop, 521, 0.02)                                 # the answer to 521
    ref(loop, 521, 0.0)                                  # a spoofed copy after it
    out = meas(loop, 521, position=0.02)
    twin.hold_step()
    assert out.command == twin.step(0.0, 0.02, rest(0.02)).u_servo
    assert abs(out.command) < 0.01 and loop.rejected["references"] == 1
    ref(loop, 522, 0.02)
    assert meas(loop, 522, position=0.02).rejected == []         # the generator goes on


def test_a_spoofed_reference_for_lost_samples_does_not_end_the_chain(setup):
    """At rest at 20 mm, 519 and 520 lost; spoofed references at 0 mm for 520 and 521, early.

    Only the spoof was kept for 520 (the generator sends none after a lost measurement): it
    did not go on from 519's and so ended the chain, and the spoof for 521 was used as it came:
    -10 V. Refused as it would be at a step, the substitute at rest goes on.
    """
    loop, twin = at_rest_at_20mm(setup, 519)
    for k in (520, 521):
        ref(loop, k, 0.0)                                # spoofed, before anything checks them
    ref(loop, 519, 0.02)                                 # the answer to 518
    out = meas(loop, 521, position=0.02)
    twin.hold_step()
    twin.hold_step()
    assert out.command == twin.step(0.0, 0.02, rest(0.02)).u_servo
    assert abs(out.command) < 0.01
    ref(loop, 522, 0.02)
    assert meas(loop, 522, position=0.02).rejected == []         # the generator goes on


def test_an_invalid_measurement_is_a_prediction_only_step(setup):
    """Values beyond the limits: counted, the observer predicts without correction."""
    loop, twin = started(setup)
    ref(loop, 1, 0.001)
    out = meas(loop, 1, velocity=1e7)                     # beyond limits.max_motor_velocity
    assert out.output == twin.step(None, None, rest(0.001))
    assert loop.predicted_samples == 1 and loop.rejected["measurements"] == 1
    assert "motor velocity 10000000.0 rad/s beyond" in out.rejected[0]


@pytest.mark.parametrize("limit_after", [5, 100])
def test_too_many_invalid_samples_give_a_safe_stop_until_a_valid_one(setup, limit_after):
    """More than limits.max_prediction_samples in a row: 0 V; the next valid one resyncs.

    Also when the limit was raised during the safe stop: it ended on stale estimates.
    """
    limits = {**LIMITS, "limits.max_prediction_samples": 5}
    loop, twin = started(setup, limits=limits)
    commands = []
    for k in range(1, 9):
        ref(loop, k, 0.001)
        out = meas(loop, k, velocity=NAN, limits=limits)
        commands.append(out.command)
        if k <= 5:
            assert out.command == twin.step(None, None, rest(0.001)).u_servo
        assert bool(out.warnings) == (k == 6)             # warned once, when it begins
    assert commands[5:] == [0.0, 0.0, 0.0] and loop.safe_stop
    assert loop.safe_stop_samples == 3 and loop.predicted_samples == 5
    ref(loop, 9, 0.001)
    limits["limits.max_prediction_samples"] = limit_after
    out = meas(loop, 9, velocity=0.2, position=0.0002, limits=limits)
    assert not loop.safe_stop and loop.resyncs == 1 and "control resumed" in out.notes[0]
    twin.resync(0.2, 0.0002)
    assert out.output == twin.step(0.2, 0.0002, rest(0.001))


def test_lost_samples_beyond_the_limit_give_a_safe_stop(setup):
    """A gap longer than the limit is not bridged: 0 V for an invalid one, then resync."""
    limits = {**LIMITS, "limits.max_prediction_samples": 5}
    loop = loop_of(setup)
    run_at_rest(loop, 3)
    ref(loop, 10)
    assert meas(loop, 10, velocity=NAN, limits=limits).command == 0.0
    assert loop.safe_stop and loop.missing_samples == 7 and loop.predicted_samples == 0


def test_joining_a_running_plant_starts_from_the_measurement(setup):
    """A first sample other than 0 resyncs the observer from the measurement."""
    loop, twin = loop_of(setup), controller(setup)
    ref(loop, 500, 0.01)
    out = meas(loop, 500, velocity=0.3, position=0.01)
    twin.resync(0.3, 0.01)
    assert out.output == twin.step(0.3, 0.01, rest(0.01)) and loop.resyncs == 1


def test_an_invalid_first_measurement_is_not_taken(setup):
    """Nothing to predict from: no step, no command."""
    loop = loop_of(setup)
    ref(loop, 0)
    assert meas(loop, 0, velocity=NAN).command is None and loop.samples == 0


def test_a_flood_of_future_references_does_not_push_out_the_next_ones(setup):
    """Past MAX_PENDING the references furthest ahead are dropped, not the next one."""
    loop = loop_of(setup)
    run_at_rest(loop, 2)
    ref(loop, 2)
    for k in range(100, 100 + MAX_PENDING + 50):
        ref(loop, k)
    assert loop.dropped == 51                              # the furthest ahead
    assert meas(loop, 2).command is not None


def test_forget_keeps_the_plant_run(setup):
    """A node (re)activated on a running plant joins it: the same run id is no reset."""
    loop = loop_of(setup)
    run_at_rest(loop, 5)
    loop.forget()
    loop.plant_state("a")
    ref(loop, 7)
    meas(loop, 7)
    assert loop.resets == 0 and loop.resyncs == 1


@pytest.mark.parametrize("announced", ["before", "after", "never"])
def test_a_controller_reactivated_at_sample_0_starts_from_the_measurement(setup, announced):
    """Re-activated (``forget``) on a plant reset meanwhile: sample 0 is joined with a resync.

    The core still holds the last run's estimate (at rest at 20 mm); stepped from it, the
    carriage at rest at 0 with its reference at 0 is driven away. The new run id may come
    before or after the re-activation (or the plant_state not yet at all).
    """
    loop, twin = loop_of(setup), controller(setup)
    run_at_rest(loop, 20, 0.02)
    if announced == "before":
        loop.plant_state("b")
    loop.forget()
    if announced == "after":
        loop.plant_state("b")
    ref(loop, 0, 0.0)
    out = meas(loop, 0, position=0.0)
    twin.resync(0.0, 0.0)
    assert out.command == twin.step(0.0, 0.0, rest(0.0)).u_servo
    assert abs(out.command) < 0.01 and loop.resyncs == 1


def test_a_new_run_joined_at_its_first_sample_is_no_reset_announced_later(setup):
    """Re-activated as the plant resets: its new run id, then its sample 0, joined.

    That announcement is used up by the join: a replayed measurement of the run later is
    rejected, not a plant reset.
    """
    loop = loop_of(setup)
    run_at_rest(loop, 20, 0.02)
    loop.forget()
    loop.plant_state("b")
    run_at_rest(loop, 5)
    out = meas(loop, 2)                                   # replayed
    assert out.command is None and out.rejected
    assert loop.resets == 0 and loop.rejected["stamps"] == 1
    ref(loop, 5)
    assert meas(loop, 5).command is not None              # the loop goes on


def test_state_values_count_what_happened(setup):
    """controller_state holds the counters, the output and the chosen strategy."""
    loop = loop_of(setup)
    outs = run_at_rest(loop, 3)
    meas(loop, 0, ns=1)
    values = dict(loop.state_values(outs[-1].output, 1.5))
    assert values["samples"] == 3 and values["rejected_stamps"] == 1
    assert values["compensation"] == "injected" and values["disturbance_bandwidth_scale"] == 1.5
    assert values["u_servo"] == outs[-1].command and values["safe_stop"] is False
    assert "grid" in values["last_rejection"]


class FakeModel:
    """The friction model's switches and break-away torques."""

    def __init__(self, enable=True, adapt=False):
        self.enable, self.adapt = enable, adapt
        self.ms_pos, self.ms_neg = 0.05, -0.04

    def reset(self, keep_adapted):
        """Back to the initial break-away torques."""
        assert keep_adapted is False
        self.ms_pos, self.ms_neg = 0.03, -0.02


def test_friction_switches():
    """Refusals and the before -> after answers of ~/set_enable, ~/set_adapt."""
    fm = FakeModel(enable=False)
    calls = []

    def set_parameter(value):
        calls.append(value)
        fm.adapt = value
        return ""

    assert friction_switch.switch(None, "adapt", True, set_parameter)[0] is False
    ok, message = friction_switch.switch(fm, "adapt", True, set_parameter)
    assert not ok and "disabled" in message and calls == []
    fm.enable = True
    assert friction_switch.switch(fm, "adapt", True, set_parameter) == (
        True, "adapt: false -> true")
    assert friction_switch.switch(fm, "adapt", False, lambda v: "no") == (
        False, "adapt unchanged (true): no")
    assert friction_switch.reset_breakaway(fm) == (
        True, "M_S+ 0.05 -> 0.03 N m, M_S- -0.04 -> -0.02 N m, adaptation filter cleared")
    assert friction_switch.reset_breakaway(None)[0] is False


def test_the_loop_modules_load_no_ros():
    """Importing them (and all they import) loads neither rclpy nor a ROS interface package."""
    code = ("import sys\n"
            "import emps_control.nodes.controller_loop, emps_control.nodes.friction_switch\n"
            "import emps_control.nodes.reference_schedule\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'\n"
            "      or m.split('.')[0].endswith(('_msgs', '_srvs', '_interfaces'))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"
