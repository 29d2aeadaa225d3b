"""The controller node's per-sample logic, one :class:`Outcome` per message (no rclpy here).

Why a class of its own: pairing measurement and reference by stamp, the stamp rule, the input
checks, bridging of lost samples, the safe stop and the substitute reference decide whether a
carriage moves, so they are unit-tested in milliseconds (test/test_controller_loop.py) instead
of through node processes. The node only turns messages into calls and outcomes into messages
and log lines. What each rule does for a user: doc/nodes/controller.md.
"""

from __future__ import annotations

import dataclasses

from emps_control.controller import Controller, ControllerOutput
from emps_control.nodes.supervisor import (
    REJECT,
    REPEAT,
    RESET,
    SampleSupervisor,
    continuity_problem,
    measurement_values,
    reference_values,
)
from emps_control.reference import ReferenceSample

SAFE_OUTPUT = ControllerOutput(0.0, 0.0, 0.0, 0.0, 0.0, "safe_stop")
# Unpaired measurements / references kept: the oldest measurements are dropped, the references
# furthest ahead (the next samples' are the ones the loop waits for; a flood of spoofed
# future ones must not push them out).
MAX_PENDING = 100


@dataclasses.dataclass
class Outcome:
    """What the node does for one message.

    ``command``: u_servo (V) to command for sample ``ns`` (None: nothing); ``output``: the new
    step's output for controller_state (None for no step, or for a command answered again);
    ``rejected``: a warning for each input rejected (and counted); ``notes`` and ``warnings``:
    other log lines.
    """

    ns: int
    command: float | None = None
    output: ControllerOutput | None = None
    rejected: list[str] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)
    warnings: list[str] = dataclasses.field(default_factory=list)


class ReferenceChain:
    """What the reference used for a sample announced for the next one, and the substitute.

    Only a substitute at rest gives the next sample something to be checked against: a
    spoofed reference never moves a carriage at rest, a restarted generator's is refused until
    a plant reset. One chain per run: a new run (or a node joining one) holds the carriage
    where it is measured, not where the last run left it or at 0.
    """

    def __init__(self, period_ns: int):
        self.period_ns = period_ns
        self.expect = None            # (stamp ns, (p, v, a)): what the last reference used gave
        self.held_position = None     # position of the last reference used (m)

    def expected(self, ns: int) -> tuple | None:
        """(p, v, a) that the reference used for the sample before gave for ``ns``, or None."""
        expect = self.expect
        return expect[1] if expect is not None and expect[0] == ns else None

    def bridge(self, ns: int, kept: dict) -> None:
        """Go on over the lost samples before ``ns`` with their ``kept`` references (stamp: entry).

        A lost sample's kept reference is taken or refused as at a step (:meth:`use`), so the
        reference after one lost sample (whose reference came with the answer to the sample
        before) is checked as well: a spoofed one does not move a carriage at rest. Without
        one the chain ends (the generator sends none for a sample after a lost one, and its
        profile may have started moving meanwhile).
        """
        while self.expect is not None and self.expect[0] < ns:
            at, expected = self.expect
            if at not in kept:
                self.expect = None
                return
            entry = kept[at]
            if entry is not None and not continuity_problem(entry[0][:3], expected):
                following = entry[1]
            elif expected[1] == 0.0 and expected[2] == 0.0:
                following = expected             # its substitute, at rest
            else:
                following = None
            self.expect = (at + self.period_ns, following) if following is not None else None

    def use(self, ns: int, entry, measured: float | None) -> tuple[ReferenceSample, str]:
        """Return the reference to step ``ns`` with and why the kept ``entry`` was refused.

        ``entry``: (reference, next point) kept for ``ns``, or None. It is used if it goes on
        from the one before (checked again here: it may have arrived before that one was
        used), else a substitute: what the one before gave for this sample (jerk 0), or at
        rest at the last position used, or at the ``measured`` carriage position if none was
        used yet (the first sample of a run or of a join always has a valid measurement: the
        supervisor takes no other).
        """
        expected = self.expected(ns)
        problem = ""
        if entry is not None and expected is not None:
            problem = continuity_problem(entry[0][:3], expected)
            if problem:
                entry = None
        if entry is not None:
            ref, following = entry
        else:
            if expected is not None:
                ref = ReferenceSample(*expected, 0.0)
            else:
                held = self.held_position if self.held_position is not None else measured
                ref = ReferenceSample(held, 0.0, 0.0, 0.0)
            at_rest = ref.velocity == 0.0 and ref.acceleration == 0.0
            following = (ref.position, 0.0, 0.0) if at_rest else None
        self.expect = (ns + self.period_ns, following) if following is not None else None
        self.held_position = ref.position
        return ref, problem


class ControllerLoop:
    """Step the controller once per sample whose measurement and reference have both come.

    ``limits`` (each call): the node's ``limits.*`` and ``resync.keep_adapted`` parameters as
    they are now. The counters are the node's controller_state (:meth:`state_values`).
    """

    def __init__(self, controller: Controller, period_ns: int):
        self.controller = controller
        self.period_ns = period_ns
        self.samples = 0
        self.dropped = 0
        self.resets = 0
        self.resyncs = 0
        self.rejected = {"measurements": 0, "references": 0, "stamps": 0}
        self.last_rejection = ""
        self.predicted_samples = 0     # answered with a prediction-only step (bad measurement)
        self.missing_samples = 0       # never received (the plant held the last command)
        self.safe_stop_samples = 0     # answered with the safe output 0 V
        self.supervisor = SampleSupervisor(period_ns)
        self._old_run_until: int | None = None   # the last sample a run before a reset reached
        self.forget()

    def forget(self) -> None:
        """Drop what is pending and the last sample: the next one joins the loop afresh.

        The plant's run id stays: a node (re)activated on a running plant is no reset.
        """
        run = self.supervisor.run
        self.supervisor = SampleSupervisor(self.period_ns)
        self.supervisor.run = run
        self.chain = ReferenceChain(self.period_ns)
        self._old_run_until = None
        self._drop_pending()

    def _drop_pending(self) -> None:
        """Drop the pending messages and the last sample stepped: the loop starts afresh."""
        self._meas: dict = {}     # stamp ns -> (motor velocity, carriage position) or None
        self._refs: dict = {}     # stamp ns -> (ReferenceSample, next point) or None: rejected
        self.last_step_ns: int | None = None
        self._last_command: float | None = None
        self.safe_stop = False
        self._bad_run = 0              # consecutive samples without a valid measurement

    def plant_state(self, run: str) -> None:
        """Take the ``run`` of a plant_state: a new one announces a reset."""
        self.supervisor.plant_state(run)

    def measurement(self, ns: int, names, positions, velocities, limits: dict) -> Outcome:
        """Validate stamp and values first; only then reset, step or answer again."""
        out = Outcome(ns)
        if ns % self.period_ns:
            return self._reject(out, "stamps", f"measurement stamp {ns * 1e-9:.9f} s is not on "
                                f"the sample grid ({self.period_ns} ns)")
        values, problem = measurement_values(names, positions, velocities, limits)
        before = self.supervisor.last
        decision = self.supervisor.decide(ns, values is not None)
        if decision.action == REJECT:
            detail = f" (values: {problem})" if problem else ""
            return self._reject(out, "stamps", f"measurement stamp {ns * 1e-9:.9f} s "
                                f"{decision.reason}{detail}")
        if decision.action == REPEAT:
            # A re-offered sample (the plant's start-up handshake): the same answer again.
            if ns == self.last_step_ns and self._last_command is not None:
                out.command = self._last_command
            elif ns != self.last_step_ns and ns not in self._meas and values is not None:
                self._meas[ns] = values
                self._try_step(out, limits)
            return out
        if decision.action == RESET:
            self._plant_reset(out, limits, before)
        if problem:
            self._reject(out, "measurements", f"measurement at {ns * 1e-9:.6f} s: {problem}; "
                         "prediction-only observer step")
        self._meas[ns] = values
        self._try_step(out, limits)
        return out

    def reference(self, ns: int, names, points, limits: dict) -> Outcome:
        """Keep the reference of a sample still to come; a rejected one replaces nothing.

        ``points``: as :func:`~emps_control.nodes.supervisor.reference_values` takes them. A
        reference for the sample just stepped is a repeat (the generator answering a
        re-offered sample): ignored; one for an earlier sample is stale: rejected. One further
        ahead of the last measurement than the supervisor's window is rejected, so that a
        flood of them cannot push the real ones out.
        """
        out = Outcome(ns)
        last_step = self.last_step_ns
        if last_step is not None and ns <= last_step:
            if ns < last_step:
                self._reject(out, "references", f"reference at {ns * 1e-9:.6f} s: stale "
                             f"(sample {last_step * 1e-9:.6f} s already stepped)")
            return out
        last = self.supervisor.last
        if last is not None and ns - last > self.supervisor.window_ns:
            return self._reject(out, "references", f"reference at {ns * 1e-9:.6f} s: "
                                f"{(ns - last) * 1e-9:.6f} s after the last measurement")
        old_run = self._old_run_until
        if old_run is not None and ns <= old_run and ns - last > 2 * self.period_ns:
            # The generator answers measurement k with k + 1 (this node may be one behind):
            # one for a sample further ahead, up to where the run before the reset had come,
            # is that run's answer, late.
            return self._reject(out, "references", f"reference at {ns * 1e-9:.6f} s: the last "
                                f"run's (it reached {old_run * 1e-9:.6f} s), after the reset")
        parsed, problem = reference_values(names, points, self.period_ns, limits,
                                           self.chain.expected(ns))
        if problem:
            self._substitute(out, ns, problem)
            if ns not in self._refs:
                self._refs[ns] = None         # the substitute is chosen when the sample steps
        else:
            self._refs[ns] = parsed
        self._try_step(out, limits)
        return out

    def state_values(self, output: ControllerOutput, bandwidth_scale: float) -> list[tuple]:
        """(key, value) of controller_state for a step's ``output``."""
        fm = self.controller.friction_model
        return [
            ("x_ed", output.x_ed), ("m_frs", output.m_frs),
            ("ms_pos", float(fm.ms_pos)), ("ms_neg", float(fm.ms_neg)),
            ("position_error", output.position_error), ("u_servo", output.u_servo),
            ("compensation", self.controller.compensation), ("structure", output.structure),
            ("enable", bool(fm.enable)), ("adapt", bool(fm.adapt)),
            ("adaptation_updates", fm.updates),
            ("disturbance_bandwidth_scale", float(bandwidth_scale)),
            ("samples", self.samples), ("dropped", self.dropped),
            ("rejected_measurements", self.rejected["measurements"]),
            ("rejected_references", self.rejected["references"]),
            ("rejected_stamps", self.rejected["stamps"]),
            ("last_rejection", self.last_rejection),
            ("predicted_samples", self.predicted_samples),
            ("missing_samples", self.missing_samples),
            ("safe_stop", self.safe_stop), ("safe_stop_samples", self.safe_stop_samples),
            ("resyncs", self.resyncs), ("resets", self.resets),
        ]

    def _reject(self, out: Outcome, what: str, reason: str) -> Outcome:
        """Count a rejected input; the node warns what was wrong with it."""
        self.rejected[what] += 1
        self.last_rejection = reason
        out.rejected.append(f"rejected {reason} ({self.rejected[what]} {what} so far)")
        return out

    def _substitute(self, out: Outcome, ns: int, problem: str) -> None:
        """Reject the reference of sample ``ns``: it steps with the predicted / held one."""
        self._reject(out, "references", f"reference at {ns * 1e-9:.6f} s: {problem}; "
                     "using the predicted / held reference")

    def _plant_reset(self, out: Outcome, limits: dict, old_last: int) -> None:
        """Start over: a new plant run begins at ``out.ns`` (see :class:`SampleSupervisor`).

        ``old_last``: the last measurement of the run before, whose references to come are
        refused until the new run gets near (:meth:`reference`).
        """
        self.resets += 1
        self._old_run_until = old_last + self.period_ns
        keep = bool(limits["resync.keep_adapted"])
        self.controller.reset(keep_adapted=keep)
        # What is pending belongs to the old run (the new run's references come after its
        # first measurement, or again when the plant re-offers it).
        self._drop_pending()
        self.chain = ReferenceChain(self.period_ns)
        out.notes.append(
            f"new plant run at {out.ns * 1e-9:.6f} s (a reset or restart the plant announced, "
            f"or a confirmed clock jump back): observer and friction filter reset, adapted "
            f"M_S+- {'kept' if keep else 'back to their initial values'}")

    def _drop_overflow(self) -> None:
        while len(self._meas) > MAX_PENDING:
            del self._meas[min(self._meas)]
            self.dropped += 1
        while len(self._refs) > MAX_PENDING:
            del self._refs[max(self._refs)]
            self.dropped += 1

    def _try_step(self, out: Outcome, limits: dict) -> None:
        """Step sample ``out.ns`` if both its messages are here; bridge what was lost."""
        ns = out.ns
        if ns not in self._meas or ns not in self._refs:
            self._drop_overflow()
            return
        values = self._meas.pop(ns)
        entry = self._refs.pop(ns)
        self.chain.bridge(ns, self._refs)
        for pending in (self._meas, self._refs):
            for old in [s for s in pending if s < ns]:
                del pending[old]
                self.dropped += 1
        if self.last_step_ns is not None and ns <= self.last_step_ns:
            self.dropped += 1
            return
        previous, self.last_step_ns = self.last_step_ns, ns
        ref, problem = self.chain.use(ns, entry, None if values is None else values[1])
        if problem:
            self._substitute(out, ns, problem)
        limit = int(limits["limits.max_prediction_samples"])
        keep = bool(limits["resync.keep_adapted"])
        controller = self.controller
        # Samples whose measurement never came: the plant held the last command over them.
        missing = 0 if previous is None else (ns - previous) // self.period_ns - 1
        if missing > 0:
            self.missing_samples += missing
            self._bad_run += missing
            if not self.safe_stop and self._bad_run <= limit:
                for _ in range(missing):
                    controller.hold_step()
        if values is None:
            self._bad_run += 1
            if self._bad_run > limit:
                if not self.safe_stop:
                    self.safe_stop = True
                    out.warnings.append(
                        f"no valid measurement for {self._bad_run} samples (> {limit}): "
                        "commanding 0 V until a valid measurement returns")
                output = None
            else:
                self.predicted_samples += 1
                output = controller.step(None, None, ref)
        else:
            joining = previous is None and (ns != 0 or controller.last is not None)
            if joining or self._bad_run > limit or self.safe_stop:
                # Joining a running plant (or, re-activated, any sample of a run: the core
                # still holds the last run's estimate; only a fresh or reset one starts at
                # sample 0 as offline), a gap too long to bridge, or back from the safe stop:
                # start from the measurement, so the estimate does not jump.
                self.resyncs += 1
                controller.resync(*values, keep_adapted=keep)
                if self.safe_stop:
                    out.notes.append(f"valid measurement again at {ns * 1e-9:.6f} s: "
                                     "observer re-initialised, control resumed")
            self._bad_run = 0
            self.safe_stop = False
            output = controller.step(values[0], values[1], ref)
        if output is None:
            self.safe_stop_samples += 1
            output = SAFE_OUTPUT
        self.samples += 1
        out.command = self._last_command = output.u_servo
        out.output = output
