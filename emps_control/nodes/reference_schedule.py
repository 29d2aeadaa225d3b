"""Which reference samples the generator sends for a measurement, and its profile's run (no rclpy).

The generator follows the plant's time through the measurement stamps and answers the
measurement of sample k with the reference of sample k + 1 (one sample ahead, so the controller
holds it before the plant's next measurement); at the start of a run, or after a lost
measurement, also sample k. The stamp rule is :class:`~emps_control.nodes.supervisor.
SampleSupervisor`'s, the controller's own, so both answer the same samples. Kept free of rclpy
so that scheduling, starts, ends and resets are unit-tested in milliseconds; the node only turns
an :class:`Answer` into messages and log lines.
"""

from __future__ import annotations

import dataclasses
import math

from emps_control.nodes.supervisor import REJECT, REPEAT, RESET, SampleSupervisor
from emps_control.reference import Profile, ProfileRun, ReferenceSample

IDLE, RUNNING, DONE = "idle", "running", "done"
STARTED, ENDED = "started", "ended"


@dataclasses.dataclass(frozen=True)
class Sample:
    """The reference of sample ``k``: the profile at ``t_k`` and at ``t_k + Ts``, plus offset."""

    k: int
    now: ReferenceSample
    following: ReferenceSample
    offset: float      # m added to both positions (a profile runs from where the last ended)


@dataclasses.dataclass(frozen=True)
class Answer:
    """What to do for one measurement.

    ``action`` is the supervisor's (NEXT, REPEAT: send the last samples again, RESET, REJECT:
    send nothing, ``reason`` says why); ``samples`` to send, in order; ``events`` (STARTED or
    ENDED, sample) of the profile on the way, in order.
    """

    action: str
    reason: str = ""
    samples: tuple[Sample, ...] = ()
    events: tuple[tuple[str, int], ...] = ()


class ReferenceSchedule:
    """The generator's state: the profile, its run (idle, running, done) and what was sent."""

    def __init__(self, profile: Profile, period_ns: int, autostart: bool):
        self.profile = profile
        self.period_ns = period_ns
        self.sample_period = period_ns * 1e-9
        self.autostart = autostart
        self.supervisor = SampleSupervisor(period_ns)
        self.state = IDLE
        self.run: ProfileRun | None = None   # the running (or last) run of a profile
        self.hold = profile.start_position   # position at rest (m)
        self.pending_profile: Profile | None = None
        self._start_requested = False
        self._next_k: int | None = None      # first sample not yet sent (None: a new run)
        self.last_k: int | None = None       # sample of the last measurement answered
        self.rejected_stamps = 0             # measurements not answered (stamp rule)

    @property
    def k_start(self) -> int | None:
        """Return the sample the running (or last) profile started at."""
        return self.run.k_start if self.run is not None else None

    def sample_of(self, ns: int) -> tuple[int, bool]:
        """Return the sample nearest to stamp ``ns`` and whether ``ns`` is exactly on it."""
        k, rest = divmod(ns + self.period_ns // 2, self.period_ns)
        return k, rest == self.period_ns // 2

    def request_start(self) -> Profile:
        """Start the profile (the pending one if any) at the next sample not yet sent."""
        self._start_requested = True
        return self.pending_profile or self.profile

    def set_profile(self, profile: Profile) -> bool:
        """Use ``profile`` now, or from the next start while one runs; whether it applies now."""
        if self.state == RUNNING:
            self.pending_profile = profile
            return False
        self.profile = profile
        return True

    def answer(self, k: int, valid: bool) -> Answer:
        """Return what to send for the measurement of sample ``k`` (``valid``: its values)."""
        decision = self.supervisor.decide(k * self.period_ns, valid)
        if decision.action in (REJECT, REPEAT):
            self.rejected_stamps += decision.action == REJECT
            return Answer(decision.action, decision.reason)
        events: list[tuple[str, int]] = []
        self.last_k = k
        if decision.action == RESET:
            self.state, self.run = IDLE, None
            self.hold = self.profile.start_position
            self._next_k = None
        first = k if self._next_k is None else max(self._next_k, k)
        samples = tuple(self._sample(j, events) for j in range(first, k + 2))
        self._next_k = k + 2
        return Answer(decision.action, samples=samples, events=tuple(events))

    def state_values(self) -> list[tuple]:
        """(key, value) of profile_state: the run, the profile and its times (s)."""
        profile = self.profile
        start = self.k_start * self.sample_period if self.k_start is not None else math.nan
        return [("state", self.state), ("profile", profile.name),
                ("duration", profile.duration), ("start_time", start),
                ("end_time", start + profile.duration), ("hold_position", self.hold),
                ("events", {name: float(t) for name, t in profile.events.items()}),
                ("rejected_stamps", self.rejected_stamps)]

    def _sample(self, k: int, events: list) -> Sample:
        """Return the reference of sample k; start and end the profile on the way."""
        if self.state != RUNNING and (self._start_requested
                                      or (self.autostart and self._next_k is None)):
            if self.pending_profile is not None:
                self.profile, self.pending_profile = self.pending_profile, None
            self._start_requested = False
            self.run = ProfileRun(self.profile, k, self.hold)
            self.state = RUNNING
            events.append((STARTED, k))
        if self.state != RUNNING:
            rest = ReferenceSample(self.hold, 0.0, 0.0, 0.0)
            return Sample(k, rest, rest, 0.0)
        run = self.run
        tau = run.time(k, self.sample_period)
        sample = Sample(k, run.profile.sample(tau), run.profile.sample(tau + self.sample_period),
                        run.offset)
        if tau >= run.profile.duration:
            self.state = DONE
            self.hold = run.end_hold
            events.append((ENDED, k))
        return sample
