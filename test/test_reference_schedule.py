"""The reference generator's scheduling (emps_control.nodes.reference_schedule), without ROS."""

from __future__ import annotations

import math

import pytest

from emps_control.config import load_config
from emps_control.nodes.reference_schedule import (
    DONE,
    ENDED,
    IDLE,
    RUNNING,
    STARTED,
    ReferenceSchedule,
)
from emps_control.nodes.supervisor import REJECT, REPEAT, RESET
from emps_control.reference import ProfileRun, build_profile

PERIOD_NS = 1_000_000


@pytest.fixture
def profile():
    """Return the shipped reversal profile."""
    flat = load_config("reference", "reference_generator")
    return build_profile("reversal", flat)


def _ks(answer):
    return [sample.k for sample in answer.samples]


def test_one_sample_ahead_and_the_first_sample_too(profile):
    """Measurement k is answered with k + 1; the run's first also with k itself."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    assert _ks(schedule.answer(0, True)) == [0, 1]
    assert _ks(schedule.answer(1, True)) == [2]
    assert _ks(schedule.answer(2, True)) == [3]


def test_a_lost_measurement_is_made_up_for(profile):
    """After a lost measurement of k - 1 the answer to k also holds sample k."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    for k in range(3):
        schedule.answer(k, True)
    assert _ks(schedule.answer(4, True)) == [4, 5]     # 3 never came: 4 was not sent yet


def test_older_samples_are_not_sent_after_several_lost(profile):
    """Two measurements lost: the answer holds only sample k and k + 1, not the stale k - 1."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    for k in range(3):
        schedule.answer(k, True)
    assert _ks(schedule.answer(5, True)) == [5, 6]


def test_a_profile_of_whole_samples_ends_at_its_last_one():
    """Standstill, 0.5 s: the sample at tau = duration is the end (tau >= duration)."""
    flat = load_config("reference", "reference_generator")
    standstill = build_profile("standstill", flat)
    assert standstill.duration == pytest.approx(0.5)
    schedule = ReferenceSchedule(standstill, PERIOD_NS, autostart=True)
    events = [e for k in range(510) for e in schedule.answer(k, True).events]
    assert events == [(STARTED, 0), (ENDED, 500)]


def test_the_samples_are_the_profile_at_their_time(profile):
    """Autostarted at sample 0: sample k is the profile at k Ts and (k + 1) Ts, no offset."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    samples = [s for k in range(400) for s in schedule.answer(k, True).samples]
    assert [s.k for s in samples] == list(range(401))
    for s in samples[::37]:
        assert s.now == profile.sample(s.k * 1e-3)
        assert s.following == profile.sample(s.k * 1e-3 + 1e-3)
        assert s.offset == 0.0


def test_start_and_end_events_and_the_hold_after(profile):
    """The profile starts at the first sample, ends at its duration and then holds its end."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    assert schedule.answer(0, True).events == ((STARTED, 0),)
    assert schedule.state == RUNNING and schedule.k_start == 0
    end = math.ceil(profile.duration / 1e-3)     # the first sample with tau >= duration
    events = [e for k in range(1, end + 5) for e in schedule.answer(k, True).events]
    assert events == [(ENDED, end)]
    assert schedule.state == DONE and schedule.hold == profile.end_position
    last = schedule.answer(end + 5, True).samples[-1]
    assert last.now.position == profile.end_position and last.now.velocity == 0.0


def test_without_autostart_it_holds_until_asked(profile):
    """Not autostarted: rest at the start position; ~/start begins at the next unsent sample."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=False)
    for k in range(5):
        answer = schedule.answer(k, True)
        assert answer.events == () and schedule.state == IDLE
        assert all(s.now.position == profile.start_position and s.now.velocity == 0.0
                   for s in answer.samples)
    assert schedule.request_start() is profile
    answer = schedule.answer(5, True)
    assert answer.events == ((STARTED, 6),) and schedule.k_start == 6


def test_a_second_profile_starts_where_the_first_ended(profile):
    """After a run, a new start offsets the profile to the held end position."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    end = round(profile.duration / 1e-3)
    for k in range(end + 3):
        schedule.answer(k, True)
    held = schedule.hold
    schedule.request_start()
    sample = schedule.answer(end + 3, True).samples[0]
    assert schedule.state == RUNNING
    assert sample.offset == pytest.approx(held - profile.start_position)


def test_a_profile_changed_while_running_applies_at_the_next_start(profile):
    """A new profile set during a run waits for the next start."""
    other = build_profile("unidirectional", load_config("reference", "reference_generator"))
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    schedule.answer(0, True)
    assert schedule.set_profile(other) is False and schedule.profile is profile
    end = round(profile.duration / 1e-3)
    for k in range(1, end + 3):
        schedule.answer(k, True)
    assert schedule.request_start() is other
    schedule.answer(end + 3, True)
    assert schedule.profile is other and schedule.pending_profile is None


def test_rejected_and_repeated_stamps_send_nothing_and_change_nothing(profile):
    """A stamp from the past (no reset announced) or an invalid first one: rejected, no state."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    assert schedule.answer(0, False).action == REJECT and schedule.state == IDLE
    for k in range(50):
        schedule.answer(k, True)
    state = (schedule.state, schedule.k_start, schedule.last_k)
    assert schedule.answer(49, True).action == REPEAT
    stale = schedule.answer(10, True)
    assert stale.action == REJECT and stale.samples == () and stale.events == ()
    assert (schedule.state, schedule.k_start, schedule.last_k) == state
    assert _ks(schedule.answer(50, True)) == [51]


def test_an_announced_reset_restarts_the_run_at_rest(profile):
    """A new plant run (announced in plant_state) going back to 0: a fresh autostarted run."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    schedule.supervisor.plant_state("run-a")
    for k in range(100):
        schedule.answer(k, True)
    schedule.supervisor.plant_state("run-b")
    answer = schedule.answer(0, True)
    assert answer.action == RESET
    assert _ks(answer) == [0, 1] and answer.events == ((STARTED, 0),)
    assert answer.samples[0].offset == 0.0 and schedule.k_start == 0


def test_a_spoofed_stamp_ahead_does_not_restart_the_run():
    """One measurement 0.1 s ahead, then the plant's own samples: no reset, no restart at rest.

    Confirmed as a clock jump back, they restarted the run at the profile's start position,
    away from where the last run left the carriage.
    """
    profile = build_profile("unidirectional", load_config("reference", "reference_generator"))
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    schedule.supervisor.plant_state("run-a")
    end = math.ceil(profile.duration / 1e-3)
    for k in range(end + 20):
        schedule.answer(k, True)
    hold = schedule.hold
    assert hold != profile.start_position
    schedule.answer(end + 120, True)                   # spoofed
    actions = {schedule.answer(k, True).action for k in range(end + 20, end + 120)}
    assert actions == {REJECT} and schedule.state == DONE and schedule.hold == hold
    assert schedule.answer(end + 121, True).samples[-1].now.position == hold


@pytest.mark.parametrize("ns, sample", [
    (7 * PERIOD_NS, (7, True)),
    (7 * PERIOD_NS + 1, (7, False)),
    (7 * PERIOD_NS - 1, (7, False)),
    (7 * PERIOD_NS + PERIOD_NS // 2, (8, False)),     # half way: the later sample
    (7 * PERIOD_NS + PERIOD_NS // 2 - 1, (7, False)),
])
def test_a_stamp_is_taken_as_its_nearest_sample(profile, ns, sample):
    """An off-grid stamp is answered as the sample it is nearest to (and said to be off)."""
    assert ReferenceSchedule(profile, PERIOD_NS, autostart=True).sample_of(ns) == sample


def test_profile_state_counts_rejected_stamps_and_says_when(profile):
    """Only a REJECT counts (not a repeat); start and end times follow the start sample."""
    schedule = ReferenceSchedule(profile, PERIOD_NS, autostart=True)
    for k in range(20):
        schedule.answer(k, True)
    schedule.answer(19, True)                        # a repeat
    schedule.answer(5, True)                         # stale
    schedule.answer(5000, True)                      # far future
    values = dict(schedule.state_values())
    assert values["rejected_stamps"] == 2
    assert values["state"] == RUNNING and values["profile"] == profile.name
    assert values["start_time"] == 0.0 and values["end_time"] == profile.duration
    assert values["hold_position"] == profile.start_position
    idle = dict(ReferenceSchedule(profile, PERIOD_NS, autostart=False).state_values())
    assert idle["state"] == IDLE and math.isnan(idle["start_time"])


def test_the_offline_restarted_profile_is_the_generator_to_the_bit(profile):
    """The demo's offline twin of repeated ``~/start`` (``StartedProfile``) is exact.

    It gives the very position, velocity, acceleration and jerk the controller takes from the
    generator's messages, at every sample of three runs in a row (the adaptation run's check).
    """
    from emps_control.reference import StartedProfile

    ts = profile.sample_period
    schedule = ReferenceSchedule(profile, round(ts * 1e9), autostart=False)
    sent, starts = {}, []
    cycle = int(1.1 * profile.duration / ts)
    for k in range(100 + 3 * cycle):
        if k in (100, 100 + cycle, 100 + 2 * cycle):
            schedule.request_start()
        for sample in schedule.answer(k, True).samples:
            sent[sample.k] = sample
        if schedule.k_start is not None and schedule.k_start not in starts:
            starts.append(schedule.k_start)
    assert len(starts) == 3
    offline = StartedProfile(profile, [k * ts for k in starts])
    for k, sample in sorted(sent.items()):
        jerk = (sample.following.acceleration - sample.now.acceleration) / (round(ts * 1e9) * 1e-9)
        got = (sample.now.position + sample.offset, sample.now.velocity, sample.now.acceleration,
               jerk)
        assert got == tuple(offline.sample(k * ts)), k


def test_a_run_counts_whole_samples_from_its_start_and_starts_where_the_last_ended(profile):
    """ProfileRun, the generator's run and its offline twin's, on its own.

    Time (k - k_start) * Ts (k * Ts - k_start * Ts rounds off: 1.0000000000000009 ms after
    k_start 123), positions offset from the rest position the run starts at.
    """
    ts = profile.sample_period
    run = ProfileRun(profile, 123, hold=0.25)
    assert run.time(124, ts) == 0.001 and run.time(123 + 400, ts) == 400 * ts
    assert run.offset == 0.25 - profile.start_position
    assert run.end_hold == profile.end_position + run.offset
    again = ProfileRun(profile, 9000, run.end_hold)
    assert again.offset == run.end_hold - profile.start_position
