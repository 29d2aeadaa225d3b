"""The plant's stepping policy (emps_control.nodes.plant_loop) and latency histogram, without ROS.

Every bad-input and timing case of ``plant_sim`` in milliseconds: the node only turns messages
and timer events into these calls (test_ros_graph.py / test_reliability.py keep the wiring).
Times are monotonic nanoseconds, passed in.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import pytest

from emps_control import scenario
from emps_control.config import load_plant_params
from emps_control.nodes.latency import LATENCY_BIN, LATENCY_BINS, LatencyHistogram
from emps_control.nodes.plant_loop import (
    ANSWER,
    DUPLICATE,
    IGNORE,
    INVALID,
    LATE,
    MISS,
    REOFFER,
    REOFFER_PERIOD,
    TICK,
    WATCHDOG,
    PlantLoop,
    command_problem,
)

MS = 1_000_000          # ns
TS = 1 * MS             # the shipped sample period, 1 ms


@pytest.fixture(scope="module")
def params():
    """Return the shipped plant parameters (Ts = 1 ms, command delay 1 ms, +-10 V)."""
    p = load_plant_params()
    assert round(p.sample_period * 1e9) == TS and p.saturation == 10.0
    return p


def _settings(mode="lockstep", command_timeout=0.003, drop=0.0, seed=0, lockstep_timeout=0.05):
    """Return the node's parameters the loop reads, by their schema names."""
    return {"timing_mode": mode, "command_timeout": command_timeout,
            "lockstep_timeout": lockstep_timeout, "fault.drop_measurement_fraction": drop,
            "fault.seed": seed, "disturbance.step_force": 0.0, "disturbance.step_time": 0.0}


def _loop(params, mode="lockstep", **kwargs):
    loop = PlantLoop(params, _settings(mode, **kwargs))
    loop.reset(0)
    return loop


def _running(params, mode="lockstep", **kwargs):
    """Return a started loop whose sample 0 went out at t = 0 (not yet answered)."""
    loop = _loop(params, mode, **kwargs)
    loop.start(0, 0)
    assert loop.offer(0, 0, reoffer=True)
    return loop


def _closed(params, mode="lockstep", u=2.0, **kwargs):
    """Return a running loop whose sample 0 was answered with ``u`` at t = 0.1 ms."""
    loop = _running(params, mode, **kwargs)
    decision = loop.on_command(0, ["motor"], [u], 0, MS // 10)
    assert decision.action == ANSWER and decision.close
    loop.close_loop(MS // 10)
    return loop


def _answer(loop, k, now, u=2.0):
    """Answer sample k at ``now`` after it went out at ``now`` - 0.1 ms; return the decision."""
    loop.offer(k, now - MS // 10)
    return loop.on_command(k * TS, ["motor"], [u], k, now)


# -- command validation -----------------------------------------------------------------------

@pytest.mark.parametrize("names, efforts, problem", [
    (["screw"], [1.0], "no joint 'motor'"),
    (["motor", "x"], [1.0], "1 effort value(s) for 2 name(s)"),
    (["motor"], [1.0, 2.0], "2 effort value(s) for 1 name(s)"),
    ([], [], "no effort value"),
    (["motor"], [math.nan], "not finite"),
    (["motor"], [math.inf], "not finite"),
    (["motor"], [-math.inf], "not finite"),
    (["motor"], [10.001], "outside the amplifier range +-10 V"),
    (["motor"], [-50.0], "outside the amplifier range +-10 V"),
])
def test_a_bad_command_is_refused_saying_why(names, efforts, problem):
    """Each kind of bad command is refused with what is wrong with it."""
    u, reason = command_problem(names, efforts, 10.0)
    assert u is None and problem in reason, reason


@pytest.mark.parametrize("names, efforts, u", [
    (["motor"], [10.0], 10.0),               # the range is inclusive
    (["motor"], [-10.0], -10.0),
    ([], [3.5], 3.5),                        # no names: the first effort is the motor's
    (["screw", "motor"], [9.0, -1.5], -1.5),
])
def test_a_good_command_gives_its_servo_voltage(names, efforts, u):
    """The motor's effort is u_servo, up to and including the amplifier range."""
    assert command_problem(names, efforts, 10.0) == (u, "")


def test_an_invalid_command_is_counted_and_changes_nothing_else(params):
    """Validate first: a refused command leaves the held one and every other count."""
    loop = _closed(params, u=2.0)
    before = dataclasses.asdict(loop.counts)
    decision = loop.on_command(0, ["motor"], [math.nan], 0, 2 * MS)
    assert decision.action == INVALID and not decision.step and "not finite" in decision.reason
    assert loop.u_held == 2.0 and loop.counts.invalid_commands == 1
    assert {**dataclasses.asdict(loop.counts), "invalid_commands": 0} == before
    # ... not even the duplicate rule: the answer to the current sample still steps.
    assert _answer(loop, 1, 3 * MS, 3.0).step and loop.u_held == 3.0


# -- start-up handshake -----------------------------------------------------------------------

def test_sample_0_is_offered_again_until_it_is_answered(params):
    """Start-up handshake: timer events re-offer sample 0, nothing steps, nothing is missed."""
    loop = _running(params)
    decisions = [loop.on_timeout(0, k * 100 * MS) for k in range(1, 51)]
    assert all(d.action == REOFFER and not d.step for d in decisions)
    assert loop.counts.reoffers == 50 and loop.u_held == 0.0
    assert [i + 1 for i, d in enumerate(decisions) if d.report] == [1, 50]
    assert loop.counts.lockstep_misses == 0 and not loop.closed
    answer = loop.on_command(0, ["motor"], [1.0], 0, 6 * 1000 * MS)
    assert answer.action == ANSWER and answer.close and answer.step and loop.u_held == 1.0


def test_a_re_sent_answer_to_a_re_offered_sample_is_a_duplicate(params):
    """The same stamp answered again is counted a duplicate and not applied."""
    loop = _closed(params, u=2.0)
    decision = loop.on_command(0, ["motor"], [5.0], 0, MS)
    assert decision.action == DUPLICATE and not decision.step
    assert loop.counts.duplicate_commands == 1 and loop.u_held == 2.0
    assert loop.counts.late_commands == 0


def test_a_realtime_answer_closes_the_loop_without_stepping(params):
    """Realtime steps on its ticks only; the first answer starts them."""
    loop = _running(params, "realtime")
    decision = loop.on_command(0, ["motor"], [1.0], 0, MS)
    assert decision.action == ANSWER and decision.close and not decision.step


def test_nothing_happens_while_not_running(params):
    """Events queued before a start (or after a stop) change nothing."""
    loop = _loop(params)
    assert loop.on_timeout(0, MS).action == IGNORE
    assert loop.on_tick(0, MS).action == IGNORE
    decision = loop.on_command(0, ["motor"], [1.0], 0, MS)
    assert decision.action == LATE and not decision.step and loop.u_held == 0.0


# -- lockstep ---------------------------------------------------------------------------------

def test_a_command_for_another_sample_is_late_and_ignored_in_lockstep(params):
    """Lockstep steps only with the answer to the current sample."""
    loop = _closed(params, u=2.0)
    loop.offer(1, MS)
    for stamp in (5 * TS, 2 * TS, TS // 2):   # ahead, one ahead, between samples
        decision = loop.on_command(stamp, ["motor"], [4.0], 1, 2 * MS)
        assert decision.action == LATE and not decision.step
    assert loop.counts.late_commands == 3 and loop.u_held == 2.0
    assert loop.on_command(TS, ["motor"], [4.0], 1, 2 * MS).step


def test_late_commands_are_reported_at_the_first_and_every_thousandth(params):
    """The log is told of late commands sparingly."""
    loop = _closed(params)
    reported = [n for n in range(1, 2001)
                if loop.on_command(7 * TS + n, ["motor"], [1.0], 1, MS).report]
    assert reported == [1, 1000, 2000]


def test_a_lockstep_miss_holds_the_command_until_the_misses_span_command_timeout(params):
    """command_timeout 3 ms = 3 samples: misses 1 and 2 hold 2 V, the third zeroes it."""
    loop = _closed(params, u=2.0, command_timeout=0.003)
    first, second, third, fourth = (loop.on_timeout(0, n * 50 * MS) for n in range(1, 5))
    assert all(d.action == MISS and d.step for d in (first, second, third, fourth))
    assert not first.trip and not second.trip and first.report and not second.report
    assert third.trip == "no command for 3 sample(s), each within 0.05 s"
    assert not fourth.trip                   # one trip, however long it lasts
    assert loop.u_held == 0.0 and loop.tripped and loop.counts.watchdog_trips == 1
    assert loop.counts.lockstep_misses == 4
    assert loop.watchdog_trip_delay == pytest.approx(0.15 - 0.0001)


def test_a_lockstep_miss_after_the_held_command_holds_it(params):
    """A single miss holds the last command, and says so."""
    loop = _closed(params, u=2.0, command_timeout=0.003)
    loop.on_timeout(0, 50 * MS)
    assert loop.u_held == 2.0 and not loop.tripped
    assert loop.watchdog == "holding the last command"


def test_an_answer_resets_the_run_of_misses(params):
    """Only misses in a row count towards the watchdog."""
    loop = _closed(params, u=2.0, command_timeout=0.003)
    for n in range(1, 3):
        loop.on_timeout(0, n * 50 * MS)
    assert _answer(loop, 3, 200 * MS).action == ANSWER
    for n in range(1, 3):                    # two more misses: still below three in a row
        assert not loop.on_timeout(0, (200 + n * 50) * MS).trip
    assert loop.u_held == 2.0 and loop.counts.watchdog_trips == 0


def test_an_answer_to_the_current_sample_resumes_control_after_a_trip(params):
    """After a lockstep trip the answer to the current sample resumes control."""
    loop = _closed(params, u=2.0, command_timeout=0.003)
    for n in range(1, 4):
        loop.on_timeout(0, n * 50 * MS)
    assert loop.tripped
    decision = _answer(loop, 4, 300 * MS, 1.5)
    assert decision.action == ANSWER and decision.resumed and decision.step
    assert loop.u_held == 1.5 and not loop.tripped and loop.watchdog == "ok"
    assert loop.counts.watchdog_trips == 1
    assert not _answer(loop, 5, 301 * MS).resumed


def test_trips_and_resumes_are_logged_with_their_sample(params):
    """The log lines tools parse (test_reliability's kill test): trip and resume, sample k."""
    loop = _closed(params, u=2.0, command_timeout=0.003)
    for k in range(1, 3):
        loop.on_timeout(k, k * 50 * MS)
    trip = loop.on_timeout(3, 150 * MS)
    assert trip.publish_state and trip.warnings[0] == (
        "command watchdog at sample 3: no command for 3 sample(s), each within 0.05 s; motor "
        "torque commanded to zero until a command answers the current sample")
    loop.offer(4, 199 * MS)
    resume = loop.on_command(4 * TS, ["motor"], [1.0], 4, 200 * MS)
    assert resume.info == "command for the current sample 4 again: control resumed"
    miss = loop.on_timeout(4, 250 * MS)       # not the first, nor the 100th
    assert not miss.warnings and not miss.publish_state and not miss.info


def test_a_realtime_timer_event_queued_before_the_loop_closed_is_ignored(params):
    """A realtime plant counts no lockstep misses."""
    loop = _closed(params, "realtime")
    assert loop.on_timeout(0, MS).action == IGNORE
    assert loop.counts.lockstep_misses == 0 and loop.counts.reoffers == 0


# -- realtime ---------------------------------------------------------------------------------

def test_a_tick_without_its_own_command_is_a_deadline_miss(params):
    """A realtime tick whose sample has no answer counts a deadline miss."""
    loop = _closed(params, "realtime", u=2.0, command_timeout=0.005)
    loop.offer(1, MS)
    decision = loop.on_tick(0, 2 * MS)
    assert decision.action == TICK and decision.step and not decision.trip
    assert loop.counts.deadline_misses == 1 and loop.u_held == 2.0
    assert loop.watchdog == "holding the last command"
    loop.offer(2, 2 * MS)
    assert loop.on_command(2 * TS, ["motor"], [2.5], 2, int(2.5 * MS)).action == ANSWER
    loop.on_tick(0, 3 * MS)
    assert loop.counts.deadline_misses == 1 and loop.u_held == 2.5


def test_the_realtime_watchdog_trips_after_command_timeout_of_wall_time(params):
    """Last valid command at 0.1 ms, command_timeout 5 ms: not at 5.1 ms, at the tick after."""
    loop = _closed(params, "realtime", u=2.0, command_timeout=0.005)
    assert not loop.on_tick(0, 5 * MS + MS // 10).trip           # exactly command_timeout
    decision = loop.on_tick(0, 6 * MS)
    assert decision.trip == "no valid command for more than 0.005 s" and decision.step
    assert loop.u_held == 0.0 and loop.counts.watchdog_trips == 1
    assert loop.watchdog_trip_delay == pytest.approx(0.0059)
    assert not loop.on_tick(0, 7 * MS).trip and loop.counts.watchdog_trips == 1


def test_the_realtime_watchdog_counts_from_the_runs_first_answer(params):
    """Sample 0 answered 50 ms after the start (the handshake): no trip until 5 ms after that."""
    loop = _running(params, "realtime", command_timeout=0.005)
    assert loop.on_command(0, ["motor"], [1.0], 0, 50 * MS).close
    loop.close_loop(50 * MS)
    assert not loop.on_tick(0, 55 * MS).trip
    assert loop.on_tick(0, 56 * MS).trip and loop.counts.watchdog_trips == 1


def test_a_late_realtime_command_is_latched_if_newer_than_the_held_one(params):
    """Realtime latches the newest command: a late one only if newer than the held one."""
    loop = _closed(params, "realtime", u=2.0, command_timeout=0.005)
    for k in (1, 2, 3):
        loop.offer(k, k * MS)
    newer = loop.on_command(2 * TS, ["motor"], [3.0], 3, int(3.2 * MS))
    assert newer.action == LATE and loop.u_held == 3.0 and not newer.step
    older = loop.on_command(TS, ["motor"], [4.0], 3, int(3.3 * MS))
    assert older.action == LATE and loop.u_held == 3.0
    assert loop.counts.late_commands == 2


def test_after_a_trip_only_a_command_within_command_timeout_resumes_control(params):
    """The re-sync window: a stale queued command is not applied, a fresh late one is."""
    loop = _closed(params, "realtime", u=2.0, command_timeout=0.005)
    for k in range(1, 20):
        loop.on_tick(0, k * MS)
        loop.offer(k, k * MS)
    assert loop.tripped
    stale = loop.on_command(13 * TS, ["motor"], [3.0], 19, int(19.5 * MS))   # 6 samples old
    assert stale.action == LATE and not stale.resumed
    assert loop.u_held == 0.0 and loop.tripped
    fresh = loop.on_command(14 * TS, ["motor"], [3.0], 19, int(19.6 * MS))   # 5 samples old
    assert fresh.action == LATE and fresh.resumed
    assert loop.u_held == 3.0 and not loop.tripped


def test_once_the_current_sample_is_answered_another_command_for_it_is_not_applied(params):
    """Realtime holds the answer to the current sample until its tick.

    A second command stamped with it is a duplicate, one stamped ahead of the plant is late;
    neither is held.
    """
    loop = _closed(params, "realtime", u=2.0, command_timeout=0.005)
    loop.offer(1, MS)
    assert loop.on_command(TS, ["motor"], [1.0], 1, int(1.1 * MS)).action == ANSWER
    again = loop.on_command(TS, ["motor"], [4.0], 1, int(1.2 * MS))
    ahead = loop.on_command(3 * TS, ["motor"], [3.0], 1, int(1.3 * MS))
    assert (again.action, ahead.action) == (DUPLICATE, LATE) and not (again.step or ahead.step)
    assert loop.u_held == 1.0
    assert (loop.counts.duplicate_commands, loop.counts.late_commands) == (1, 1)


def test_a_queued_command_of_the_run_before_a_reset_is_not_held(params):
    """Stamped ahead of the new run (sample 4998 at sample 2): late and not latched.

    Held, it would act at the next tick and every genuine late command after it would be older
    than it, refused: the new run's late command for sample 1 is latched.
    """
    loop = _closed(params, "realtime", u=2.0, command_timeout=0.005)
    loop.reset(10 * MS)
    loop.offer(0, 10 * MS, reoffer=True)
    assert loop.on_command(0, ["motor"], [1.0], 0, int(10.1 * MS)).close
    loop.close_loop(int(10.1 * MS))
    for k in (1, 2):
        loop.on_tick(k - 1, (10 + k) * MS)
        loop.offer(k, (10 + k) * MS)
    old = loop.on_command(4998 * TS, ["motor"], [3.0], 2, int(12.2 * MS))
    assert old.action == LATE and not old.step and loop.u_held == 1.0
    late = loop.on_command(TS, ["motor"], [1.5], 2, int(12.3 * MS))
    assert late.action == LATE and loop.u_held == 1.5


def test_a_tick_queued_before_a_reset_does_not_step_the_handshake(params):
    """~/reset destroys the ticker; a tick already queued is ignored until the loop closes."""
    loop = _closed(params, "realtime", u=2.0, command_timeout=0.005)
    loop.reset(5 * MS)
    loop.offer(0, 5 * MS, reoffer=True)
    tick = loop.on_tick(0, 60 * MS)
    assert tick.action == IGNORE and not tick.step and not tick.trip
    assert loop.counts.deadline_misses == 0 and loop.max_tick_gap == 0.0


def test_a_realtime_start_after_a_stop_closes_on_the_answer_to_its_first_sample(params):
    """Stopped after sample 0 was answered, before its tick, then started again at sample 0.

    The answer to it closes the run's loop: no duplicate of the one the stop dropped.
    """
    loop = _closed(params, "realtime", u=2.0)
    loop.stop()
    loop.start(0, 2 * MS)
    loop.offer(0, 2 * MS, reoffer=True)
    answer = loop.on_command(0, ["motor"], [1.5], 0, 3 * MS)
    assert answer.action == ANSWER and answer.close and loop.u_held == 1.5


def test_before_a_trip_an_old_late_command_is_still_latched(params):
    """The re-sync window applies only after a trip."""
    loop = _closed(params, "realtime", u=2.0, command_timeout=0.005)
    for k in range(1, 4):
        loop.offer(k, k * MS)
        loop.on_tick(0, k * MS)
    old = loop.on_command(TS, ["motor"], [3.0], 30, int(3.5 * MS))
    assert old.action == LATE and loop.u_held == 3.0 and not loop.tripped


# -- the node's timer, run-time parameters ---------------------------------------------------

@pytest.mark.parametrize("lockstep_timeout, reoffer", [(1.0, REOFFER_PERIOD), (0.05, 0.05)])
def test_the_watchdog_runs_until_the_realtime_clock_takes_over(params, lockstep_timeout,
                                                               reoffer):
    """Re-offers at most every REOFFER_PERIOD, then lockstep's watchdog or realtime's ticks."""
    for mode, closed in (("lockstep", (WATCHDOG, lockstep_timeout)), ("realtime", (TICK, 1e-3))):
        loop = _loop(params, mode, lockstep_timeout=lockstep_timeout)
        assert loop.clock() is None                          # not started
        loop.start(0, 0)
        assert loop.clock() == (WATCHDOG, reoffer)           # the start-up handshake
        loop.on_command(0, ["motor"], [1.0], 0, MS)
        loop.close_loop(MS)
        assert loop.clock() == closed
        loop.reset(2 * MS)
        assert loop.clock() == (WATCHDOG, reoffer)           # the handshake again
        loop.stop()
        assert loop.clock() is None


def test_run_time_parameters_apply_at_once(params):
    """The run-time parameters by their schema names; other names are not the loop's."""
    loop = _running(params, command_timeout=0.003)
    assert not loop.apply({"command_timeout": 0.02, "fault.drop_measurement_fraction": 0.5,
                           "disturbance.step_force": 7.5, "disturbance.step_time": 0.25,
                           "use_sim_time": True, "fault.seed": 9})
    assert (loop.command_timeout, loop.drop_fraction, loop.fault_seed) == (0.02, 0.5, 0)
    assert loop.load(0.25) == 7.5 and loop.load(0.2) == 0.0
    assert loop.apply({"lockstep_timeout": 0.02})            # the watchdog runs: re-arm it
    assert loop.lockstep_timeout == 0.02 and loop.clock() == (WATCHDOG, 0.02)


def test_a_new_lockstep_timeout_re_arms_only_a_running_watchdog(params):
    """Stopped, or on realtime's ticks, there is no watchdog to re-arm."""
    assert not _loop(params).apply({"lockstep_timeout": 0.5})
    assert not _closed(params, "realtime").apply({"lockstep_timeout": 0.5})
    assert _running(params, "realtime").apply({"lockstep_timeout": 0.5})


def test_the_load_step_comes_from_the_settings(params):
    """disturbance.step_force from disturbance.step_time on (sim time)."""
    settings = {**_settings(), "disturbance.step_force": -3.0, "disturbance.step_time": 0.5}
    loop = PlantLoop(params, settings)
    assert loop.load(0.499) == 0.0 and loop.load(0.5) == -3.0


# -- lost measurements, latency, reset --------------------------------------------------------

def test_lost_measurements_follow_the_offline_pattern(params):
    """The fault mode loses exactly the measurements scenario.measurement_drops does."""
    loop = _running(params, drop=0.3, seed=7)
    lost = scenario.measurement_drops(0.3, 7)
    sent = [loop.offer(k, k * MS) for k in range(1, 400)]
    assert sent == [not lost(k) for k in range(1, 400)]
    assert loop.counts.dropped_measurements == sum(not s for s in sent) > 50


def test_sample_0_and_re_offers_are_never_lost(params):
    """The handshake's sample always goes out, and draws no number of the pattern."""
    loop = _loop(params, drop=0.9, seed=1)
    assert all(loop.offer(0, n) for n in range(50))
    assert all(loop.offer(5, n, reoffer=True) for n in range(50))
    assert loop.counts.dropped_measurements == 0
    # ... and draw nothing: the pattern of the samples after is the offline one.
    lost = scenario.measurement_drops(0.9, 1)
    assert [loop.offer(k, 0) for k in range(1, 100)] == [not lost(k) for k in range(1, 100)]


def test_the_drop_fraction_can_change_during_a_run(params):
    """The run-time parameter acts from the next sample."""
    loop = _running(params, drop=0.0, seed=3)
    assert all(loop.offer(k, 0) for k in range(1, 100))
    loop.drop_fraction = 0.9
    assert sum(not loop.offer(k, 0) for k in range(100, 200)) > 70


def test_the_latency_of_an_answer_is_counted_from_its_measurement(params):
    """Latency: from the publication of a sample to the arrival of its answer."""
    loop = _running(params)
    loop.on_command(0, ["motor"], [1.0], 0, 250_000)        # sample 0 went out at 0
    assert loop.latency.count == 1 and loop.latency.bins == {25: 1}
    loop.close_loop(250_000)
    loop.offer(1, 2 * MS)
    loop.on_command(3 * TS, ["motor"], [1.0], 1, 3 * MS)     # never sent: no latency
    assert loop.latency.count == 1
    loop.on_command(TS, ["motor"], [1.0], 1, 2 * MS + 300_000)
    assert loop.latency.bins == {25: 1, 30: 1}


def test_only_the_latest_publication_times_are_kept(params):
    """A bounded memory: an answer to a sample 256 or more samples old counts no latency."""
    loop = _closed(params, "realtime")
    for k in range(1, 301):
        loop.offer(k, k * MS)
    count = loop.latency.count
    loop.on_command(44 * TS, ["motor"], [1.0], 300, 301 * MS)
    assert loop.latency.count == count
    loop.on_command(45 * TS, ["motor"], [1.0], 300, 301 * MS)
    assert loop.latency.count == count + 1


def test_a_reset_starts_a_new_run_at_rest(params):
    """A reset: new run id, counters zero, nothing held, the handshake again."""
    loop = _closed(params, u=2.0, command_timeout=0.003)
    for n in range(1, 4):
        loop.on_timeout(0, n * 50 * MS)
    loop.on_command(TS // 2, ["motor"], [1.0], 3, 200 * MS)
    run = loop.run_id
    loop.reset(300 * MS)
    assert loop.run_id != run and loop.counts == type(loop.counts)()
    assert not loop.tripped and not loop.closed and loop.u_held == 0.0
    assert loop.watchdog == "ok" and loop.latency.count == 0
    assert loop.on_timeout(0, 301 * MS).action == REOFFER     # the handshake again


def test_stop_holds_zero_volts_and_a_start_offers_again(params):
    """Deactivated: 0 V, no ticks; a new start re-offers its first sample."""
    loop = _closed(params, u=2.0)
    loop.stop()
    assert loop.u_held == 0.0 and not loop.running and loop.watchdog.startswith("inactive")
    assert loop.on_tick(0, MS).action == IGNORE
    loop.start(7, 2 * MS)
    assert loop.on_timeout(0, 3 * MS).action == REOFFER


def test_the_state_values_carry_every_counter(params):
    """plant_state's keys come from the loop."""
    loop = _closed(params)
    values = loop.values()
    for key in ("running", "run", "timing_mode", "lockstep_misses", "deadline_misses",
                "late_commands", "invalid_commands", "duplicate_commands", "reoffers",
                "dropped_measurements", "watchdog_trips", "watchdog_tripped", "u_held",
                "latency_histogram_10us", "max_tick_gap", "sample_rate_hz"):
        assert key in values, key
    assert values["u_held"] == 2.0 and values["running"] is True


def test_the_sample_rate_is_samples_per_wall_second(params):
    """sample_rate_hz is samples per second of wall time between two calls."""
    loop = _running(params)
    loop.measure_rate(0, 0)
    loop.measure_rate(500, 500 * MS)
    assert loop.rate == pytest.approx(1000.0)


@pytest.mark.parametrize("mode, change, message", [
    ("step", {}, "timing_mode 'step'"),
    ("realtime", {"command_delay": 0.0005}, "needs amplifier.command_delay >= sample_period"),
    ("lockstep", {"sample_period": 1.0000000001e-3}, "not a whole number of nanoseconds"),
])
def test_a_loop_that_cannot_work_is_refused(params, mode, change, message):
    """Unknown mode, an acausal realtime delay, a drifting period: refused, saying why."""
    with pytest.raises(ValueError, match=message):
        PlantLoop(dataclasses.replace(params, **change), _settings(mode))


# -- latency histogram ------------------------------------------------------------------------

def test_the_latency_histogram_round_trips_and_subtracts():
    """plant_state's histogram text parses back; a window is the difference of two."""
    histogram = LatencyHistogram()
    for latency in (5e-6, 15e-6, 15.5e-6, 0.5, 2e-3):
        histogram.add(latency)
    assert histogram.bins == {0: 1, 1: 2, 200: 1, LATENCY_BINS - 1: 1}
    parsed = LatencyHistogram.parse(histogram.text(), histogram.max)
    assert parsed.bins == histogram.bins and parsed.count == 5 and parsed.max == 0.5
    earlier = LatencyHistogram.parse("0:1 1:1")
    window = parsed.since(earlier)
    assert window.bins == {1: 1, 200: 1, LATENCY_BINS - 1: 1} and window.count == 3
    assert histogram.quantile(0.5) == 2 * LATENCY_BIN          # upper edge of the bin
    assert histogram.quantile(1.0) == 0.5                      # the maximum in the last bin
    assert math.isnan(LatencyHistogram().quantile(0.5))


# -- no ROS -----------------------------------------------------------------------------------

def test_the_loop_modules_load_without_ros():
    """The loop, histogram and stall guard import no rclpy and no ROS interface package."""
    code = ("import sys\n"
            "import emps_control.nodes.plant_loop, emps_control.nodes.latency, "
            "emps_control.nodes.stall_guard\n"
            "ros = sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy' "
            "or m.split('.')[0].endswith(('_msgs', '_srvs', '_interfaces')))\n"
            "print(ros)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
