"""When the plant steps and with which command, in both timing modes (no rclpy here).

The plant node (``plant_sim``, see doc/nodes/plant_sim.md) turns messages and timer events
into calls of :class:`PlantLoop` and publishes what its :class:`Decision` says: the start-up
handshake (sample 0 offered again until it is answered), lockstep misses, late and duplicate
commands, realtime deadline misses, the command watchdog and its re-sync rule, the lost
measurements of the fault mode, and the validation of a command before anything acts on it.
Kept free of rclpy so that every bad-input and timing case is unit-tested in milliseconds;
times are passed in (monotonic ns), never read here.
"""

from __future__ import annotations

import dataclasses
import math
import uuid

from emps_control.nodes.latency import LatencyHistogram
from emps_plant_sim.checks import whole_nanoseconds
from emps_plant_sim.faults import MeasurementLoss
from emps_plant_sim.params import PlantParams
from emps_plant_sim.simulator import LoadStep

TIMING_MODES = ("lockstep", "realtime")
LOCKSTEP, REALTIME = TIMING_MODES
SENT_KEPT = 256         # samples whose publication time is kept for the latency of late commands
REOFFER_PERIOD = 0.1    # s wall time between offers of the first sample until it is answered
WATCHDOG = "watchdog"   # the node's timer of lockstep misses and re-offers (else TICK's)
# Actions of a Decision: a command that is invalid, a re-sent answer, late (or early), the
# answer to the current sample; a timer event that re-offers sample 0, misses a lockstep
# sample, ticks the realtime clock, or comes too late to matter (queued before a transition).
INVALID, DUPLICATE, LATE, ANSWER = "invalid", "duplicate", "late", "answer"
REOFFER, MISS, TICK, IGNORE = "reoffer", "miss", "tick", "ignore"
HOLDING = "holding the last command"


@dataclasses.dataclass(frozen=True)
class Decision:
    """What the node does after one event.

    ``step``: step the plant with :attr:`PlantLoop.u_held` and publish the next sample;
    ``close``: the run's first answer (run the sample clock from now: :meth:`PlantLoop.
    close_loop`); ``trip``: the watchdog tripped now, why; ``resumed``: a tripped watchdog let
    go; ``report``: a count worth a log line; ``reason``: what is wrong with an invalid command.
    The node logs ``warnings`` and ``info`` and publishes ``plant_state`` at once if
    ``publish_state`` (a trip, a reported miss).
    """

    action: str
    step: bool = False
    close: bool = False
    trip: str = ""
    resumed: bool = False
    report: bool = False
    reason: str = ""
    warnings: tuple[str, ...] = ()
    info: str = ""
    publish_state: bool = False


@dataclasses.dataclass
class Counts:
    """The counters of ``plant_state``, cumulative since start or reset."""

    lockstep_misses: int = 0       # lockstep: no command within lockstep_timeout, held
    deadline_misses: int = 0       # realtime: a tick without the command of its sample
    late_commands: int = 0         # a command for another sample than the latest
    invalid_commands: int = 0      # refused by command_problem, the held one kept
    duplicate_commands: int = 0    # a second answer to the sample just stepped
    reoffers: int = 0              # sample 0 offered again (start-up handshake)
    dropped_measurements: int = 0  # fault injection: not published
    watchdog_trips: int = 0        # zero torque after command_timeout without a command


def command_problem(names, efforts, saturation: float) -> tuple[float | None, str]:
    """(u_servo, '') of a command's joint names and efforts, or (None, what is wrong with it).

    Without names the first effort is the motor's; the amplifier range ``saturation`` (V) is
    a hard limit (1e-9 relative slack for rounding).
    """
    names = list(names)
    index = 0
    if names:
        if "motor" not in names:
            return None, f"no joint 'motor' in name {names}"
        index = names.index("motor")
        if len(efforts) != len(names):
            return None, f"{len(efforts)} effort value(s) for {len(names)} name(s)"
    if index >= len(efforts):
        return None, "no effort value"
    u = efforts[index]
    if not math.isfinite(u):
        return None, f"u_servo = {u!r} is not finite"
    if abs(u) > saturation * (1.0 + 1e-9):
        return None, f"u_servo = {u!r} V is outside the amplifier range +-{saturation:g} V"
    return float(u), ""


class PlantLoop:
    """The stepping state of one plant: held command, watchdog, counters, handshake.

    ``k`` (the current, last published sample) is the simulator's and passed in; the loop's
    own clock is sample ``k``'s stamp ``k * period_ns``. The run-time parameters may change at
    any time (:meth:`apply`).
    """

    def __init__(self, params: PlantParams, settings: dict):
        """Check that the loop can work; ``settings``: the node's parameters (schema names)."""
        mode = settings["timing_mode"]
        if mode not in TIMING_MODES:
            raise ValueError(f"timing_mode '{mode}': choose one of {', '.join(TIMING_MODES)}")
        if mode == REALTIME and params.command_delay < params.sample_period * (1 - 1e-9):
            # A command is applied at the tick after the sample it answers: with less delay
            # the simulation would apply it before it could have arrived.
            raise ValueError(f"timing_mode realtime needs amplifier.command_delay >= "
                             f"sample_period ({params.sample_period:g} s), got "
                             f"{params.command_delay:g} s")
        self.period_ns = whole_nanoseconds(params.sample_period)
        self.mode = mode
        self.sample_period = params.sample_period
        self.saturation = params.saturation
        self.fault_seed = int(settings["fault.seed"])
        self.load = LoadStep()
        self.running = False
        self.apply(settings)
        self.reset(0)

    def apply(self, values: dict) -> bool:
        """Take the run-time parameters among ``values`` (schema names; others are not ours).

        Return whether the node must re-arm its watchdog (a new ``lockstep_timeout`` while the
        watchdog runs).
        """
        for name, value in values.items():
            if name == "lockstep_timeout":
                self.lockstep_timeout = float(value)
            elif name == "command_timeout":
                self.command_timeout = float(value)
            elif name == "fault.drop_measurement_fraction":
                self.drop_fraction = float(value)
            elif name == "disturbance.step_force":
                self.load = self.load._replace(force=float(value))
            elif name == "disturbance.step_time":
                self.load = self.load._replace(time=float(value))
        clock = self.clock()
        return "lockstep_timeout" in values and clock is not None and clock[0] == WATCHDOG

    def clock(self) -> tuple[str, float] | None:
        """Return the node's timer now (its kind, period in s of wall time); None if stopped.

        The realtime sample clock (TICK) runs from the run's first answer; before it, and all
        along in lockstep, the WATCHDOG (the re-offer period while sample 0 is unanswered).
        """
        if not self.running:
            return None
        if self.closed:
            return (TICK, self.sample_period) if self.mode == REALTIME \
                else (WATCHDOG, self.lockstep_timeout)
        return WATCHDOG, min(REOFFER_PERIOD, self.lockstep_timeout)

    def reset(self, now: int) -> None:
        """Start a new run at rest (sample 0): new ``run`` id, counters zero, nothing held."""
        self.run_id = uuid.uuid4().hex     # announced in plant_state: a new run begins
        self.counts = Counts()
        self.latency = LatencyHistogram()
        self.watchdog_trip_delay = 0.0   # s wall time from the last valid command to the trip
        self.tripped = False     # commanding 0 V until a command answers the current sample
        self.closed = False      # a command has answered a sample since start / reset
        self.u_held = 0.0
        self.watchdog = "ok" if self.running else "idle"
        self.rate = 0.0
        self.max_tick_gap = 0.0  # s, longest time between two realtime ticks
        self._sent: dict[int, int] = {}   # sample stamp ns -> monotonic ns of its measurement
        self._loss = MeasurementLoss(self.fault_seed)
        self._last_command = now
        self._missed_in_row = 0
        self._u_stamp_ns = -1
        self._answered = False
        self._rate_mark = (now, 0)
        self._last_tick: int | None = None

    def start(self, k: int, now: int) -> None:
        """Run from sample ``k``: the node offers it next, re-offering until it is answered."""
        self.running = True
        self.watchdog = "ok"
        self._rate_mark = (now, k)

    def stop(self) -> None:
        """Stop stepping and hold 0 V (zero torque); a start goes on from the same sample."""
        self.running = self.closed = False
        self.u_held, self._u_stamp_ns = 0.0, -1   # nothing held: the start's answer is new
        self.watchdog = "inactive, u_servo = 0 V"

    def offer(self, k: int, now: int, reoffer: bool = False) -> bool:
        """Sample ``k`` is published now: whether its measurement goes out (or is lost).

        The fault mode's :class:`~emps_plant_sim.faults.MeasurementLoss`; a re-offer draws no
        number of it and is never lost.
        """
        self._answered = False
        if not reoffer and self._loss.lost(k, self.drop_fraction):
            self.counts.dropped_measurements += 1
            return False
        self._sent[k * self.period_ns] = now
        if len(self._sent) > SENT_KEPT:
            del self._sent[next(iter(self._sent))]
        return True

    def close_loop(self, now: int) -> None:
        """Count the watchdog's wall time from now, the run's first answer."""
        self.closed = True
        self._last_command = now

    def on_command(self, stamp_ns: int, names, efforts, k: int, now: int) -> Decision:
        """Decide on a command stamped ``stamp_ns`` that arrived while sample ``k`` is current."""
        u, problem = command_problem(names, efforts, self.saturation)
        if u is None:
            self.counts.invalid_commands += 1
            return Decision(INVALID, reason=problem, warnings=(
                f"invalid command rejected (stamp {stamp_ns * 1e-9:.6f} s): {problem}; "
                f"{self.counts.invalid_commands} so far",))
        if stamp_ns == self._u_stamp_ns:
            # An answer re-sent for a re-offered sample, or a second one for the sample held
            # (never newer than the current sample: answered, it is the held one).
            self.counts.duplicate_commands += 1
            return Decision(DUPLICATE)
        sent = self._sent.pop(stamp_ns, None)
        if sent is not None:
            self.latency.add((now - sent) * 1e-9)
        current = k * self.period_ns
        if not self.running or stamp_ns != current:
            self.counts.late_commands += 1
            late = self.counts.late_commands
            # Realtime holds the latest command: a late one still replaces an older one, never
            # one stamped ahead of the plant (of a run before a reset), and after a watchdog
            # trip only if it answers a sample at most command_timeout old (a stale queued
            # command does not resume control).
            fresh = current - stamp_ns <= self.command_timeout * 1e9
            resumed = False
            if self.running and self.mode == REALTIME and self._u_stamp_ns < stamp_ns < current \
                    and (fresh or not self.tripped):
                resumed = self._accept(u, stamp_ns, now)
            report = late == 1 or late % 1000 == 0
            return Decision(LATE, resumed=resumed, report=report, info=self._resumed(resumed, k),
                            warnings=(f"late command for t = {stamp_ns * 1e-9:.6f} s at sample "
                                      f"{k} (t = {k * self.sample_period:.6f} s); {late} so "
                                      "far",) if report else ())
        resumed = self._accept(u, stamp_ns, now)
        self._answered = True
        return Decision(ANSWER, step=self.mode == LOCKSTEP, close=not self.closed,
                        resumed=resumed, info=self._resumed(resumed, k))

    def on_timeout(self, k: int, now: int) -> Decision:
        """Decide on the node's watchdog timer: re-offer sample 0 or (lockstep) miss a sample."""
        if not self.running:
            return Decision(IGNORE)
        if not self.closed:
            # Start-up handshake: until the first answer nothing is held yet, and the sample
            # may have gone out before the controller's endpoints were matched: offer it again.
            self.counts.reoffers += 1
            reoffers = self.counts.reoffers
            report = reoffers == 1 or reoffers % 50 == 0
            return Decision(REOFFER, report=report, info=(
                f"no answer to sample {k} yet; offering it again ({reoffers})" if report else ""))
        if self.mode != LOCKSTEP:     # queued before the loop closed
            return Decision(IGNORE)
        self.counts.lockstep_misses += 1
        self._missed_in_row += 1
        # A miss holds the last command; once the missed samples span command_timeout of sim
        # time the watchdog commands 0 V (the controller is gone or stuck).
        trip = ""
        if self._missed_in_row * self.sample_period >= self.command_timeout - 1e-12:
            trip = self._trip(f"no command for {self._missed_in_row} sample(s), each within "
                              f"{self.lockstep_timeout:g} s", now)
        else:
            self.watchdog = HOLDING
        misses = self.counts.lockstep_misses
        report = misses == 1 or misses % 100 == 0
        warnings = (self._tripped(trip, k),) if trip else ()
        if report:
            warnings += (f"no command for sample {k} (t = {k * self.sample_period:.6f} s) within "
                         f"{self.lockstep_timeout:g} s: u = {self.u_held:g} V; {misses} miss(es)",)
        return Decision(MISS, step=True, trip=trip, report=report, warnings=warnings,
                        publish_state=bool(trip) or report)

    def on_tick(self, k: int, now: int) -> Decision:
        """Decide on a realtime tick: step with the latched command, check the watchdog."""
        if not self.closed:           # queued before deactivate or reset (stopped the ticks)
            return Decision(IGNORE)
        if self._last_tick is not None:
            self.max_tick_gap = max(self.max_tick_gap, (now - self._last_tick) * 1e-9)
        self._last_tick = now
        if not self._answered:
            self.counts.deadline_misses += 1
            if not self.tripped:
                self.watchdog = HOLDING
        trip = ""
        if not self.tripped and (now - self._last_command) * 1e-9 > self.command_timeout:
            trip = self._trip(f"no valid command for more than {self.command_timeout:g} s", now)
        return Decision(TICK, step=True, trip=trip, publish_state=bool(trip),
                        warnings=(self._tripped(trip, k),) if trip else ())

    def measure_rate(self, k: int, now: int) -> None:
        """Update ``rate`` (samples per second of wall time) since the last call."""
        mark_time, mark_samples = self._rate_mark
        if self.running and now > mark_time and k >= mark_samples:
            self.rate = (k - mark_samples) / ((now - mark_time) * 1e-9)
        self._rate_mark = (now, k)

    def values(self) -> dict:
        """Return the loop's part of ``plant_state``: counters, watchdog, command, latencies."""
        return {
            "running": self.running, "run": self.run_id, "timing_mode": self.mode,
            **dataclasses.asdict(self.counts),
            "watchdog_tripped": self.tripped, "watchdog_trip_delay": self.watchdog_trip_delay,
            "command_timeout": self.command_timeout, "watchdog": self.watchdog,
            "u_held": self.u_held, "sample_rate_hz": self.rate,
            "max_tick_gap": self.max_tick_gap, "latency_commands": self.latency.count,
            "latency_p50": self.latency.quantile(0.5),
            "latency_p99": self.latency.quantile(0.99), "latency_max": self.latency.max,
            "latency_histogram_10us": self.latency.text(),
        }

    def summary(self) -> tuple[bool, str]:
        """Return whether the watchdog is fine (else ``plant_state`` warns) and a one-liner."""
        c = self.counts
        return (self.watchdog in ("ok", "idle"),
                f"{'running' if self.running else 'idle'}, {self.mode}, "
                f"{c.lockstep_misses + c.deadline_misses} miss(es), {c.late_commands} late")

    def start_refusal(self, active: bool, k: int, t: float) -> str:
        """Return why ``~/start`` is refused ('' if the run may start)."""
        if not active:
            return "not active: `ros2 lifecycle set plant_sim activate` first"
        if self.running:
            return f"already running ({self.mode}) at sample {k}, t = {t:.6f} s"
        return ""

    def reset_text(self, k: int, t: float) -> str:
        """Return ``~/reset``'s answer: the run that ends here, what follows (call before reset)."""
        c = self.counts
        return (f"reset to rest at sample 0, t = 0 (clock restarted); was sample {k}, "
                f"t = {t:.6f} s, {c.lockstep_misses} lockstep miss(es), {c.deadline_misses} "
                f"deadline miss(es), {c.late_commands} late command(s)"
                f"{'; running' if self.running else '; waiting for ~/start'}")

    def _accept(self, u: float, stamp_ns: int, now: int) -> bool:
        """Hold ``u``; return whether this ends a watchdog trip."""
        self.u_held, self._u_stamp_ns = u, stamp_ns
        self._missed_in_row = 0
        self._last_command = now
        resumed, self.tripped = self.tripped, False
        self.watchdog = "ok"
        return resumed

    @staticmethod
    def _tripped(reason: str, k: int) -> str:
        return (f"command watchdog at sample {k}: {reason}; motor torque commanded to zero "
                "until a command answers the current sample")

    @staticmethod
    def _resumed(resumed: bool, k: int) -> str:
        return f"command for the current sample {k} again: control resumed" if resumed else ""

    def _trip(self, reason: str, now: int) -> str:
        """Command 0 V until a command answers the sample; ``reason`` if this is a new trip."""
        self.u_held = 0.0
        self.watchdog = f"timeout, u_servo = 0 V ({reason})"
        if self.tripped:
            return ""
        self.tripped = True
        self.counts.watchdog_trips += 1
        self.watchdog_trip_delay = (now - self._last_command) * 1e-9
        return reason


LOAD_FORCE_FACTOR = 4.0  # |step_force| <= this x (max motor torque / i): "a few times over"


def step_force_within_drive(params: PlantParams) -> dict:
    """Return the range of ``disturbance.step_force``: the drive's (a relation check).

    Up to LOAD_FORCE_FACTOR times what the full motor torque holds: the saturation tests need
    more than the motor can hold, a million newtons only throw the carriage off the screw.
    """
    force = LOAD_FORCE_FACTOR * params.max_load_force
    return {"disturbance.step_force": (-force, force)}
