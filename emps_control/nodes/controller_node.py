"""``controller`` node: the LQG controller with friction compensation on the ROS graph.

A thin adapter over :class:`emps_control.controller.Controller`, built exactly as
``scenario.Setup.build_controller`` builds it (design model from ``design_model_file`` or
``config/plant.yaml``). For every sample it pairs the ``measurement`` and the ``reference`` with
the same stamp (whichever arrives second triggers the step; the reference generator publishes
one sample ahead, so normally the measurement does), calls ``Controller.step`` with the
tacho motor velocity, the encoder carriage position and the reference of exactly that stamp
(jerk rebuilt as ``(a1 - a0) / Ts`` from the two reference points, as
:attr:`ReferenceSample.jerk` is defined), and publishes ``command`` (name ``[motor]``, effort
``[u_servo V]``, the measurement's stamp) and ``controller_state``. A measurement whose values
are NaN or missing gives a prediction-only step (``Controller.step(None, None, ref)``).
Samples are processed in stamp order; a pair older than the last step is dropped (counted);
a repeated measurement of the sample just stepped (the plant re-offering its first sample) is
answered with the same command again, without stepping twice. Validate, then act
(:mod:`~emps_control.nodes.supervisor`): a measurement stamp that goes back is a new plant run
only when the plant announced one (a new ``run`` in ``plant_state``, after ``~/reset`` or a
restart) or after 3 valid measurements in a row confirm it; then the observer and the friction
model's filter are reset (adapted ``M_S+-`` kept) and what is pending of the old run dropped,
so the next run starts like a fresh offline run. Any other stamp going back is rejected and
changes nothing. A reference must have two points one sample period apart, a jerk within
``limits.max_jerk`` and a first point equal to what its predecessor announced; a rejected
one never replaces a valid one of the same sample.

Topics and QoS: ``measurement``, ``reference`` (in, keep last 10) and ``command`` (out, keep
last 1000) reliable, volatile (lockstep must lose nothing); ``controller_state``
(diagnostic_msgs/DiagnosticArray, one status per sample while it has a subscriber; KeyValues
x_ed, m_frs, ms_pos, ms_neg, position_error, u_servo, compensation = the chosen strategy,
structure = the basic strategy active this sample, enable, adapt, ...; floats as ``repr``)
reliable, keep last 1000, volatile.

Parameters (``controller`` section of ``config/controller.yaml``, defaults read from it):
``compensation`` switches bumplessly from the next sample (``Controller.set_compensation``);
``disturbance_bandwidth_scale`` redesigns the observer and swaps the design in keeping the
observer state (``Controller.set_design``; the ~30 ms redesign blocks one sample);
``friction_model.*`` update the friction model (``ms_*_init`` apply at the next
``~/reset_friction_model``; ``enable`` / ``adapt`` are the model's inputs, also set by the
services); ``sample_period``, ``design_delay``, ``design_model_file``, ``lqr.*``, ``lqe.*`` and
``friction_model.adaptation_time_constant`` are read-only. Bad values are rejected with the
core's reason and the value stays as it was.

Input checks and the safe output (README, "Reliability"): invalid measurements, references
and stamps are rejected, counted in ``controller_state`` and warned about (throttled); a sample
without a valid measurement is a prediction-only step (a missing one: ``Controller.hold_step``
with the held command), more than ``limits.max_prediction_samples`` in a row give 0 V until a
valid measurement returns, which re-initialises the observer from it (``Controller.resync``),
as does joining a running plant. ``limits.*`` and ``resync.keep_adapted`` are node parameters.

A lifecycle node (:class:`~emps_control.nodes.lifecycle.ManagedNode`): configure designs the
controller and creates the endpoints, only an active controller steps and commands (it joins
the loop afresh at activation, resync from the first measurement), deactivate makes it command
nothing (the plant's watchdog then commands 0 V); ``autoactivate`` (default true) configures
and activates at start.

Services: ``~/set_enable`` and ``~/set_adapt`` (std_srvs/SetBool, the message says what changed,
e.g. ``adapt: false -> true``; ``set_adapt true`` while enable is false is refused),
``~/reset_friction_model`` (std_srvs/Trigger: ``M_S+-`` back to
their initial values, adaptation filter cleared).
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from emps_control.config import load_plant_params, node_schema
from emps_control.controller import ControllerOutput
from emps_control.design import DesignError, DesignParamError, DesignSettings, design
from emps_control.friction_model import ControllerParamError, FrictionModelParams
from emps_control.nodes.lifecycle import ManagedNode
from emps_control.nodes.messages import kv as _kv
from emps_control.nodes.messages import listened, plant_run
from emps_control.nodes.parameters import (
    PARAMETER_ERRORS,
    NodeStartError,
    declare_parameters,
    node_defaults,
)
from emps_control.nodes.process import quiet_on_shutdown, run_node
from emps_control.nodes.qos import LOOP_QOS, LOOP_READ_QOS, SERVICE_QOS, STATE_QOS, reliable_qos
from emps_control.nodes.stamps import ns_of
from emps_control.nodes.supervisor import (
    FUTURE_WINDOW,
    REJECT,
    REPEAT,
    RESET,
    SampleSupervisor,
    continuity_problem,
    measurement_problem,
    reference_problem,
)
from emps_control.reference import ReferenceSample
from emps_control.scenario import Setup
from emps_plant_sim.params import PlantParamError

NODE_NAME = "controller"
CONFIG = "controller"
SCHEMA = node_schema(NODE_NAME)
TRACE_QOS = reliable_qos(1000)   # controller_state: one status per sample, as LOOP_QOS
SAFE_OUTPUT = ControllerOutput(0.0, 0.0, 0.0, 0.0, 0.0, "safe_stop")
# Unpaired measurements / references kept: the oldest measurements are dropped, the references
# furthest ahead (the next samples' are the ones the loop waits for; a flood of spoofed
# future ones must not push them out).
MAX_PENDING = 100

BREAKAWAY = ("friction_model.ms_pos_init", "friction_model.ms_neg_init")
# The node's own parameters (input checks, resync), not the controller design's.
NODE_PARAMETERS = tuple(name for name in SCHEMA.rules if name.startswith(("limits.", "resync.")))


def breakaway_within_motor_torque(model) -> dict:
    """Return the ranges of the initial break-away torques: the design model's (relation check).

    A static friction the motor cannot overcome is no friction model.
    """
    torque = model.max_motor_torque
    return {"friction_model.ms_pos_init": (0.0, torque),
            "friction_model.ms_neg_init": (-torque, 0.0)}


def _bool(value: bool) -> str:
    return "true" if value else "false"


class ControllerNode(ManagedNode):
    """Step the controller once per paired measurement and reference (while active)."""

    configure_errors = (PlantParamError, DesignError, ControllerParamError, ValueError, OSError)
    startup_error = NodeStartError

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.model = self._declare_parameters()
        self._flat = {name: self.get_parameter(name).value for name in self._names}
        self.controller = None
        self.friction_model = None
        self._active = False
        self._accepted = None     # what the on-set check built for the post-set to apply
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.autoactivate()

    # -- lifecycle --------------------------------------------------------------------------

    def configure(self) -> None:
        """Design the controller from the parameters; create the topics and services."""
        self._setup = Setup(plant=self.model, model=self.model, controller=self._flat,
                            reference={})
        self.controller = self._setup.build_controller()
        self.friction_model = self.controller.friction_model
        self.samples = 0
        self.dropped = 0
        self.resets = 0
        self.resyncs = 0
        self.rejected = {"measurements": 0, "references": 0, "stamps": 0}
        self.last_rejection = ""
        self.predicted_samples = 0     # answered with a prediction-only step (bad measurement)
        self.missing_samples = 0       # never received (the plant held the last command)
        self.safe_stop_samples = 0     # answered with the safe output 0 V
        self.period_ns = round(self.controller.design.sample_period * 1e9)
        self._supervisor = SampleSupervisor(self.period_ns)
        self._forget_loop()

        self._pub_command = self.create_publisher(JointState, "command", LOOP_QOS)
        self._pub_state = self.create_publisher(DiagnosticArray, "controller_state", TRACE_QOS)
        self.create_subscription(JointState, "measurement", self._on_measurement, LOOP_READ_QOS)
        self.create_subscription(JointTrajectory, "reference", self._on_reference, LOOP_READ_QOS)
        self.create_subscription(DiagnosticArray, "plant_state", self._on_plant_state, STATE_QOS)
        self.create_service(SetBool, "~/set_enable", self._on_set_enable,
                            qos_profile=SERVICE_QOS)
        self.create_service(SetBool, "~/set_adapt", self._on_set_adapt,
                            qos_profile=SERVICE_QOS)
        self.create_service(Trigger, "~/reset_friction_model", self._on_reset_friction_model,
                            qos_profile=SERVICE_QOS)

    def activate(self) -> None:
        """Command from now on; the first sample is joined as a running plant (resync)."""
        self._forget_loop()
        self._active = True
        d = self.controller.design
        self.get_logger().info(
            f"ready: compensation {self.controller.compensation}, Ts = {d.sample_period:g} s, "
            f"disturbance mode {d.disturbance_bandwidth_hz():.3g} Hz, design model "
            f"{self._flat.get('design_model_file') or 'config/plant.yaml'}")

    def deactivate(self) -> None:
        """Command nothing: the plant's watchdog commands zero torque."""
        self._active = False
        self._forget_loop()

    def cleanup(self) -> None:
        """Drop the design (configure builds it again from the parameters)."""
        self.controller = self.friction_model = None

    def _forget_loop(self) -> None:
        """Drop what is pending and the last sample: the next one joins the loop afresh."""
        run = getattr(self, "_supervisor", None) and self._supervisor.run
        self._supervisor = SampleSupervisor(self.period_ns)
        self._supervisor.run = run
        self._meas: dict = {}     # stamp ns -> ((motor velocity, carriage position), stamp)
        self._refs: dict = {}     # stamp ns -> (ReferenceSample, next point) or None: rejected
        self._expect = None       # (stamp ns, (p, v, a)): what the last reference used gave
        self._held_position = 0.0    # position of the last reference used (m)
        self._last_step_ns: int | None = None
        self._last_command: JointState | None = None
        self.safe_stop = False
        self._bad_run = 0              # consecutive samples without a valid measurement

    # -- parameters -------------------------------------------------------------------------

    def _declare_parameters(self):
        """Declare the parameters and return the design model.

        The initial break-away torques are declared last: their range follows from the design
        model (:func:`breakaway_within_motor_torque`).
        """
        defaults = node_defaults(CONFIG, SCHEMA, NodeStartError)
        self._names = [name for name in defaults
                       if name not in NODE_PARAMETERS and name != "autoactivate"]
        declare_parameters(self, SCHEMA, {k: v for k, v in defaults.items()
                                          if k not in BREAKAWAY}, DesignParamError)
        model_file = self.get_parameter("design_model_file").value or None
        try:
            model = load_plant_params([model_file] if model_file else [])
        except (PlantParamError, ValueError, OSError) as exc:
            raise NodeStartError(str(exc)) from None
        declare_parameters(self, SCHEMA, {k: defaults[k] for k in BREAKAWAY}, DesignParamError,
                           breakaway_within_motor_torque(model))
        self._limits = {name: self.get_parameter(name).value for name in NODE_PARAMETERS}
        return model

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """On-set: check the relations of all changes together (the schema has checked each)."""
        ours = [p for p in parameters if p.name in self._flat]    # not use_sim_time etc.
        flat = dict(self._flat)
        flat.update({p.name: p.value for p in ours})
        changed = {p.name for p in ours}
        new_design = new_fm = None
        try:
            if "disturbance_bandwidth_scale" in changed:
                new_design = design(self.model, DesignSettings.from_dict(flat))
            if any(name.startswith("friction_model.") for name in changed):
                new_fm = FrictionModelParams.from_dict(flat)
        except (ValueError, ArithmeticError, DesignError, ControllerParamError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        except Exception as exc:  # a numerical failure of the redesign must not kill the node
            return SetParametersResult(successful=False, reason=f"{type(exc).__name__}: {exc}")
        limits = dict(self._limits)
        limits.update({p.name: p.value for p in parameters if p.name in limits})
        self._accepted = (flat, limits, changed, new_design, new_fm)
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, parameters) -> None:
        """Post-set: apply what the on-set check accepted, all together."""
        flat, limits, changed, new_design, new_fm = self._accepted
        self._accepted = None
        self._flat = flat
        self._limits = limits
        if self.controller is None:      # unconfigured: configure designs with these values
            return
        if "compensation" in changed:
            self.controller.set_compensation(flat["compensation"])
        if new_design is not None:
            self.controller.set_design(new_design)
            self.get_logger().info(
                f"observer redesigned: disturbance_bandwidth_scale "
                f"{flat['disturbance_bandwidth_scale']:g}, disturbance mode "
                f"{new_design.disturbance_bandwidth_hz():.3g} Hz")
        if new_fm is not None:
            fm = self.friction_model
            fm.params = new_fm
            fm.enable, fm.adapt = new_fm.enable, new_fm.adapt

    # -- loop -------------------------------------------------------------------------------

    @quiet_on_shutdown
    def _on_measurement(self, msg: JointState) -> None:
        """Validate stamp and values first; only then reset, step or answer again."""
        if not self._active:
            return
        ns = ns_of(msg.header.stamp)
        if ns % self.period_ns:
            self._reject("stamps", f"measurement stamp {ns * 1e-9:.9f} s is not on the sample "
                         f"grid ({self.period_ns} ns)")
            return
        values, problem = self._measurement_values(msg)
        decision = self._supervisor.decide(ns, values is not None)
        if decision.action == REJECT:
            detail = f" (values: {problem})" if problem else ""
            self._reject("stamps", f"measurement stamp {ns * 1e-9:.9f} s {decision.reason}"
                         f"{detail}")
            return
        if decision.action == REPEAT:
            # A re-offered sample (the plant's start-up handshake): the same answer again.
            if ns == self._last_step_ns and self._last_command is not None:
                self._pub_command.publish(self._last_command)
            elif ns != self._last_step_ns and ns not in self._meas and values is not None:
                self._meas[ns] = (values, msg.header.stamp)
                self._try_step(ns)
            return
        if decision.action == RESET:
            self._plant_reset(ns)
        if problem:
            self._reject("measurements", f"measurement at {ns * 1e-9:.6f} s: {problem}; "
                         "prediction-only observer step")
        self._meas[ns] = (values, msg.header.stamp)
        self._try_step(ns)

    @quiet_on_shutdown
    def _on_plant_state(self, msg: DiagnosticArray) -> None:
        self._supervisor.plant_state(plant_run(msg))

    def _measurement_values(self, msg: JointState) -> tuple[tuple | None, str]:
        """((motor velocity, carriage position), '') or (None, what is wrong)."""
        problem = measurement_problem(msg.name, msg.position, msg.velocity)
        if problem:
            return None, problem
        names = list(msg.name)
        velocity = msg.velocity[names.index("motor")]
        position = msg.position[names.index("carriage")]
        limits = self._limits
        if abs(position) > limits["limits.measured_position"]:
            return None, (f"carriage position {position!r} m beyond "
                          f"+-{limits['limits.measured_position']:g} m")
        if abs(velocity) > limits["limits.max_motor_velocity"]:
            return None, (f"motor velocity {velocity!r} rad/s beyond "
                          f"+-{limits['limits.max_motor_velocity']:g} rad/s")
        return (float(velocity), float(position)), ""

    def _reject(self, what: str, reason: str) -> None:
        """Count a rejected input and warn (throttled) what was wrong with it."""
        self.rejected[what] += 1
        self.last_rejection = reason
        self.get_logger().warning(f"rejected {reason} ({self.rejected[what]} {what} so far)",
                                  throttle_duration_sec=1.0)

    @quiet_on_shutdown
    def _on_reference(self, msg: JointTrajectory) -> None:
        """Keep the reference of a sample still to come; a rejected one replaces nothing.

        A reference for the sample just stepped is a repeat (the generator answering a
        re-offered sample): ignored; one for an earlier sample is stale: rejected. One more
        than ``FUTURE_WINDOW`` ahead of the last measurement is rejected, so that a flood of
        them cannot push the real ones out.
        """
        if not self._active:
            return
        ns = ns_of(msg.header.stamp)
        if self._last_step_ns is not None and ns <= self._last_step_ns:
            if ns < self._last_step_ns:
                self._reject("references", f"reference at {ns * 1e-9:.6f} s: stale (sample "
                             f"{self._last_step_ns * 1e-9:.6f} s already stepped)")
            return
        last = self._supervisor.last
        if last is not None and ns - last > FUTURE_WINDOW * 1e9:
            self._reject("references", f"reference at {ns * 1e-9:.6f} s: "
                         f"{(ns - last) * 1e-9:.6f} s after the last measurement")
            return
        parsed = self._parse_reference(msg, self._expected(ns))
        if parsed is not None:
            self._refs[ns] = parsed
        elif ns not in self._refs:
            self._refs[ns] = None         # the substitute is chosen when the sample steps
        self._try_step(ns)

    def _expected(self, ns: int) -> tuple | None:
        """(p, v, a) that the reference used for the sample before gave for ``ns``, or None."""
        expect = self._expect
        return expect[1] if expect is not None and expect[0] == ns else None

    def _reference_for(self, ns: int, entry) -> ReferenceSample:
        """Return the reference to step ``ns`` with; remember what it gives for the next one.

        The kept reference if it goes on from the one before (checked again here: it may
        have arrived before that one was used), else a substitute: what the one before gave
        for this sample (jerk 0), or the last position at rest. Only a substitute at rest
        gives the next sample something to be checked against: a spoofed reference never
        moves a carriage at rest, a restarted generator's is refused until a plant reset.
        """
        expected = self._expected(ns)
        if entry is not None and expected is not None:
            problem = continuity_problem(entry[0][:3], expected)
            if problem:
                self._reject("references", f"reference at {ns * 1e-9:.6f} s: {problem}; "
                             "using the predicted / held reference")
                entry = None
        if entry is not None:
            ref, following = entry
        else:
            if expected is not None:
                ref = ReferenceSample(*expected, 0.0)
            else:
                ref = ReferenceSample(self._held_position, 0.0, 0.0, 0.0)
            at_rest = ref.velocity == 0.0 and ref.acceleration == 0.0
            following = (ref.position, 0.0, 0.0) if at_rest else None
        self._expect = (ns + self.period_ns, following) if following is not None else None
        self._held_position = ref.position
        return ref

    def _parse_reference(self, msg: JointTrajectory, expected) -> tuple | None:
        """Return (reference of the stamp, next point), or None (counted) if it is bad.

        See :func:`~emps_control.nodes.supervisor.reference_problem`; the jerk is rebuilt as
        (a1 - a0) / Ts.
        """
        ns = ns_of(msg.header.stamp)
        problem = reference_problem(msg, self.period_ns, self._limits, expected)
        if problem:
            self._reject("references", f"reference at {ns * 1e-9:.6f} s: {problem}; using "
                         "the predicted / held reference")
            return None
        index = list(msg.joint_names).index("carriage")
        p0, p1 = msg.points[0], msg.points[1]
        a0, a1 = p0.accelerations[index], p1.accelerations[index]
        ref = ReferenceSample(float(p0.positions[index]), float(p0.velocities[index]),
                              float(a0), float((a1 - a0) / (self.period_ns * 1e-9)))
        return ref, (float(p1.positions[index]), float(p1.velocities[index]), float(a1))

    def _plant_reset(self, ns: int) -> None:
        """Start over: a new plant run begins at ``ns`` (see :class:`SampleSupervisor`)."""
        self.resets += 1
        keep = bool(self._limits["resync.keep_adapted"])
        self.controller.reset(keep_adapted=keep)
        # What is pending belongs to the old run (the new run's references come after its
        # first measurement, or again when the plant re-offers it).
        self._meas.clear()
        self._refs.clear()
        self._expect = None
        self._last_step_ns = None
        self._last_command = None
        self._bad_run = 0
        self.safe_stop = False
        self.get_logger().info(
            f"new plant run at {ns * 1e-9:.6f} s (a reset or restart the plant announced, or a "
            f"confirmed clock jump back): observer and friction filter reset, adapted M_S+- "
            f"{'kept' if keep else 'back to their initial values'}")

    def _try_step(self, ns: int) -> None:
        if ns not in self._meas or ns not in self._refs:
            while len(self._meas) > MAX_PENDING:
                del self._meas[min(self._meas)]
                self.dropped += 1
            while len(self._refs) > MAX_PENDING:
                del self._refs[max(self._refs)]
                self.dropped += 1
            return
        values, stamp = self._meas.pop(ns)
        entry = self._refs.pop(ns)
        for pending in (self._meas, self._refs):
            for old in [s for s in pending if s < ns]:
                del pending[old]
                self.dropped += 1
        if self._last_step_ns is not None and ns <= self._last_step_ns:
            self.dropped += 1
            return
        previous, self._last_step_ns = self._last_step_ns, ns
        ref = self._reference_for(ns, entry)
        limit = int(self._limits["limits.max_prediction_samples"])
        keep = bool(self._limits["resync.keep_adapted"])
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
                self._enter_safe_stop()
                out = None
            else:
                self.predicted_samples += 1
                out = controller.step(None, None, ref)
        else:
            if previous is None and ns != 0 or self._bad_run > limit or self.safe_stop:
                # Joining a running plant, a gap too long to bridge, or back from the safe
                # stop: start from the measurement, so the estimate does not jump.
                self.resyncs += 1
                controller.resync(*values, keep_adapted=keep)
                if self.safe_stop:
                    self.get_logger().info(f"valid measurement again at {ns * 1e-9:.6f} s: "
                                           "observer re-initialised, control resumed")
            self._bad_run = 0
            self.safe_stop = False
            out = controller.step(values[0], values[1], ref)
        if out is None:
            self.safe_stop_samples += 1
            out = SAFE_OUTPUT
            u = 0.0
        else:
            u = out.u_servo
        self.samples += 1
        command = JointState(name=["motor"], effort=[u])
        command.header.stamp = stamp
        self._pub_command.publish(command)
        self._last_command = command
        self._publish_state(stamp, out)

    def _enter_safe_stop(self) -> None:
        if not self.safe_stop:
            self.safe_stop = True
            self.get_logger().warning(
                f"no valid measurement for {self._bad_run} samples (> "
                f"{self._limits['limits.max_prediction_samples']}): commanding 0 V until a "
                "valid measurement returns", throttle_duration_sec=1.0)

    def _publish_state(self, stamp, out) -> None:
        if not listened(self._pub_state):
            return
        fm = self.friction_model
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK, name=self.get_fully_qualified_name(),
            hardware_id="emps_control", message=self.controller.compensation,
            values=[
                _kv("x_ed", out.x_ed),
                _kv("m_frs", out.m_frs),
                _kv("ms_pos", float(fm.ms_pos)),
                _kv("ms_neg", float(fm.ms_neg)),
                _kv("position_error", out.position_error),
                _kv("u_servo", out.u_servo),
                _kv("compensation", self.controller.compensation),
                _kv("structure", out.structure),
                _kv("enable", bool(fm.enable)),
                _kv("adapt", bool(fm.adapt)),
                _kv("adaptation_updates", fm.updates),
                _kv("disturbance_bandwidth_scale",
                    float(self._flat["disturbance_bandwidth_scale"])),
                _kv("samples", self.samples),
                _kv("dropped", self.dropped),
                _kv("rejected_measurements", self.rejected["measurements"]),
                _kv("rejected_references", self.rejected["references"]),
                _kv("rejected_stamps", self.rejected["stamps"]),
                _kv("last_rejection", self.last_rejection),
                _kv("predicted_samples", self.predicted_samples),
                _kv("missing_samples", self.missing_samples),
                _kv("safe_stop", self.safe_stop),
                _kv("safe_stop_samples", self.safe_stop_samples),
                _kv("resyncs", self.resyncs),
                _kv("resets", self.resets),
            ])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = stamp
        self._pub_state.publish(msg)

    # -- services ---------------------------------------------------------------------------

    def _unconfigured(self, response):
        """Refuse a service call that arrives after cleanup or shutdown."""
        response.success = False
        response.message = "unconfigured: `ros2 lifecycle set controller configure` first"
        return response

    def _set_flag(self, name: str, value: bool, response):
        if self.friction_model is None:
            return self._unconfigured(response)
        key = f"friction_model.{name}"
        before = bool(getattr(self.friction_model, name))
        if name == "adapt" and value and not self.friction_model.enable:
            response.success = False
            response.message = ("adapt unchanged (false): the friction model is disabled "
                                "(enable false), there is nothing to adapt; set_enable first")
            self.get_logger().warning(response.message)
            return response
        result = self.set_parameters([Parameter(key, Parameter.Type.BOOL, bool(value))])[0]
        after = bool(getattr(self.friction_model, name))
        response.success = result.successful
        response.message = (f"{name}: {_bool(before)} -> {_bool(after)}" if result.successful
                            else f"{name} unchanged ({_bool(before)}): {result.reason}")
        self.get_logger().info(response.message)
        return response

    def _on_set_enable(self, request: SetBool.Request, response: SetBool.Response):
        return self._set_flag("enable", request.data, response)

    def _on_set_adapt(self, request: SetBool.Request, response: SetBool.Response):
        return self._set_flag("adapt", request.data, response)

    def _on_reset_friction_model(self, request: Trigger.Request, response: Trigger.Response):
        fm = self.friction_model
        if fm is None:
            return self._unconfigured(response)
        before = (fm.ms_pos, fm.ms_neg)
        fm.reset(keep_adapted=False)
        response.success = True
        response.message = (f"M_S+ {before[0]!r} -> {fm.ms_pos!r} N m, M_S- {before[1]!r} -> "
                            f"{fm.ms_neg!r} N m, adaptation filter cleared")
        self.get_logger().info(response.message)
        return response


def main(args=None) -> int:
    """Run the controller until Ctrl-C, SIGTERM or shutdown; return the exit code."""
    return run_node(ControllerNode, NODE_NAME, (NodeStartError, *PARAMETER_ERRORS), args)


if __name__ == "__main__":
    raise SystemExit(main())
