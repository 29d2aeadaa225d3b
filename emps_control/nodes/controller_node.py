"""``controller`` node: the LQG controller with friction compensation on the ROS graph.

Only a translation: the per-sample logic is :mod:`~emps_control.nodes.controller_loop` (no rclpy,
unit-tested), the services' :mod:`~emps_control.nodes.friction_switch`. For a user (topics, QoS,
messages, parameters, services, lifecycle): doc/nodes/controller.md.
"""

from __future__ import annotations

import dataclasses
import functools
import math

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from emps_control import compensation as comp
from emps_control.config import load_plant_params
from emps_control.design import DesignError, DesignSettings, design
from emps_control.friction_model import FrictionModelError, FrictionModelParams
from emps_control.nodes import friction_switch, parameters
from emps_control.nodes.controller_loop import ControllerLoop, Outcome
from emps_control.nodes.lifecycle import ManagedNode
from emps_control.nodes.messages import listened, plant_run, status_array
from emps_control.nodes.parameters import (
    AUTOACTIVATE,
    NodeStartError,
    Spec,
    declare_parameters,
    node_defaults,
)
from emps_control.nodes.process import quiet_on_shutdown, run_node
from emps_control.nodes.qos import LOOP_QOS, LOOP_READ_QOS, SERVICE_QOS, STATE_QOS, reliable_qos
from emps_control.nodes.stamps import ns_of, stamp_of
from emps_control.scenario import Setup
from emps_plant_sim.params import PlantParamError

NODE_NAME = "controller"
CONFIG = "controller"
TRACE_QOS = reliable_qos(1000)   # controller_state: one status per sample, as LOOP_QOS


def _lqr(what: str) -> Spec:
    return Spec(f"LQR (Bryson) tolerance of the {what}", 0.0, 1.0e6)


def _lqe(what: str) -> Spec:
    return Spec(f"LQE noise standard deviation per sample: {what}", 0.0, 1.0e6)


PARAMETERS = {
    "sample_period": Spec("Controller sample period; must equal the plant's (s)", 1e-6, 1.0),
    "design_delay": Spec("Computational delay the design models: the command computed at a "
                         "sample acts this much later, at most one sample (s)", 0.0, 1.0),
    "compensation": Spec("Friction compensation strategy; switches bumplessly at the next "
                         "sample (-)", read_only=False,
                         constraints="one of: " + ", ".join(comp.NAMES)),
    "disturbance_bandwidth_scale": Spec(
        "Multiplies the observer's disturbance-mode continuous-time pole; a change redesigns "
        "the observer and keeps its state (-)", 0.01, 20.0, read_only=False),
    "design_model_file": Spec("Plant parameter file of the design model; empty = "
                              "config/plant.yaml (path)"),
    "lqr.position_tolerance": _lqr("carriage position error (m)"),
    "lqr.twist_tolerance": _lqr("coupling twist (rad)"),
    "lqr.motor_velocity_tolerance": _lqr("motor velocity (rad/s)"),
    "lqr.screw_velocity_tolerance": _lqr("screw velocity (rad/s)"),
    "lqr.torque_tolerance": _lqr("motor torque (N m)"),
    "lqr.control_tolerance": _lqr("servo voltage (V)"),
    "lqe.motor_torque_noise": _lqe("current-loop torque ripple (N m)"),
    "lqe.load_torque_noise": _lqe("unmodelled load torque (N m)"),
    "lqe.disturbance_noise": _lqe("rate of change of the friction disturbance (N m/s)"),
    "lqe.tacho_noise": _lqe("tacho ripple and noise (rad/s)"),
    "lqe.encoder_noise": _lqe("encoder quantisation (m)"),
    "friction_model.ms_pos_init": Spec("Initial break-away torque M_S+, >= 0, at most the "
                                       "design model's motor torque; applies at the next "
                                       "~/reset_friction_model (N m)", 0.0, 10.0,
                                       read_only=False),
    "friction_model.ms_neg_init": Spec("Initial break-away torque M_S-, <= 0, at least minus "
                                       "the design model's motor torque; applies at the next "
                                       "~/reset_friction_model (N m)", -10.0, 0.0,
                                       read_only=False),
    "friction_model.deadband_counts": Spec("|position error| of at most this many encoder "
                                           "counts gives M_frs = 0 at standstill (counts)",
                                           0, 1000, read_only=False),
    "friction_model.adaptation_window": Spec("|reference velocity| below which adaptation may "
                                             "run (m/s)", 0.0, 10.0, read_only=False),
    "friction_model.adaptation_time_constant": Spec("Lag filter that averages x_ed during "
                                                    "deceleration (s)", 0.0, 100.0),
    "friction_model.enable": Spec("Friction model input enable; false zeroes M_frs (bool)",
                                  read_only=False),
    "friction_model.adapt": Spec("Friction model input adapt: adapt M_S+- (bool)",
                                 read_only=False),
    "limits.travel": Spec("A reference position beyond +- this is rejected (m)", 1e-3, 100.0,
                          read_only=False),
    "limits.measured_position": Spec("A measured carriage position beyond +- this is rejected "
                                     "(m)", 1e-3, 100.0, read_only=False),
    "limits.max_motor_velocity": Spec("A measured motor velocity beyond +- this is rejected "
                                      "(rad/s)", 1.0, 1.0e5, read_only=False),
    "limits.max_velocity": Spec("A reference velocity beyond +- this is rejected (m/s)",
                                1e-3, 100.0, read_only=False),
    "limits.max_acceleration": Spec("A reference acceleration beyond +- this is rejected "
                                    "(m/s^2)", 1e-3, 1.0e4, read_only=False),
    "limits.max_jerk": Spec("A reference whose jerk (a1 - a0) / Ts is beyond +- this is "
                            "rejected (m/s^3)", 1e-3, 1.0e7, read_only=False),
    "limits.max_prediction_samples": Spec(
        "Consecutive samples without a valid measurement that are bridged by prediction-only "
        "observer steps; after that the command is 0 V until a valid measurement returns "
        "(samples)", 0, 100000, read_only=False),
    "autoactivate": AUTOACTIVATE,
    "resync.keep_adapted": Spec("Keep the adapted M_S+- when the plant resets or restarts "
                                "(bool)", read_only=False),
}
BREAKAWAY = ("friction_model.ms_pos_init", "friction_model.ms_neg_init")
# The node's own parameters (input checks, resync), not the controller design's.
NODE_PARAMETERS = tuple(name for name in PARAMETERS if name.startswith(("limits.", "resync.")))


class ControllerNode(ManagedNode):
    """Step the controller once per paired measurement and reference (while active)."""

    configure_errors = (PlantParamError, DesignError, FrictionModelError, ValueError, OSError)
    startup_error = NodeStartError

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.model = self._declare_parameters()
        self._flat = {name: self.get_parameter(name).value for name in self._names}
        self.controller = self.friction_model = self.loop = None
        self._active = False
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.autoactivate()

    def configure(self) -> None:
        """Design the controller from the parameters; create the topics and services."""
        self.controller = Setup(plant=self.model, model=self.model, controller=self._flat,
                                reference={}).build_controller()
        self.friction_model = self.controller.friction_model
        period_ns = round(self.controller.design.sample_period * 1e9)
        self.loop = ControllerLoop(self.controller, period_ns)
        self._pub_command = self.create_publisher(JointState, "command", LOOP_QOS)
        self._pub_state = self.create_publisher(DiagnosticArray, "controller_state", TRACE_QOS)
        self.create_subscription(JointState, "measurement", self._on_measurement, LOOP_READ_QOS)
        self.create_subscription(JointTrajectory, "reference", self._on_reference, LOOP_READ_QOS)
        self.create_subscription(DiagnosticArray, "plant_state", self._on_plant_state, STATE_QOS)
        for name in ("enable", "adapt"):
            self.create_service(SetBool, f"~/set_{name}", functools.partial(self._on_switch, name),
                                qos_profile=SERVICE_QOS)
        self.create_service(Trigger, "~/reset_friction_model", self._on_reset_friction_model,
                            qos_profile=SERVICE_QOS)

    def activate(self) -> None:
        """Command from now on; the first sample is joined as a running plant (resync)."""
        self.loop.forget()
        self._active = True
        d = self.controller.design
        self.get_logger().info(
            f"ready: compensation {self.controller.compensation}, Ts = {d.sample_period:g} s, "
            f"disturbance mode {d.disturbance_bandwidth_hz():.3g} Hz, design model "
            f"{self._flat.get('design_model_file') or 'config/plant.yaml'}")

    def deactivate(self) -> None:
        """Command nothing: the plant's watchdog commands zero torque."""
        self._active = False
        self.loop.forget()

    def cleanup(self) -> None:
        """Drop the design (configure builds it again from the parameters)."""
        self.controller = self.friction_model = self.loop = None

    # -- parameters -------------------------------------------------------------------------

    def _declare_parameters(self):
        """Declare the parameters and return the design model.

        The initial break-away torques are declared last: their range is the design model's
        full motor torque (a static friction the motor cannot overcome is no friction model).
        """
        defaults = node_defaults(CONFIG, NODE_NAME, PARAMETERS, NodeStartError)
        self._names = [name for name in defaults
                       if name not in NODE_PARAMETERS and name != "autoactivate"]
        fallback = Spec(f"see config/{CONFIG}.yaml")
        declare_parameters(self, {k: v for k, v in defaults.items() if k not in BREAKAWAY},
                           PARAMETERS, fallback)
        model_file = self.get_parameter("design_model_file").value or None
        try:
            model = load_plant_params([model_file] if model_file else [])
        except (PlantParamError, ValueError, OSError) as exc:
            raise NodeStartError(str(exc)) from None
        torque = model.max_motor_torque
        specs = {"friction_model.ms_pos_init": dataclasses.replace(
                     PARAMETERS["friction_model.ms_pos_init"], high=torque),
                 "friction_model.ms_neg_init": dataclasses.replace(
                     PARAMETERS["friction_model.ms_neg_init"], low=-torque)}
        declare_parameters(self, {k: defaults[k] for k in BREAKAWAY}, specs, fallback)
        self._limits = {name: self.get_parameter(name).value for name in NODE_PARAMETERS}
        return model

    def _check_limit(self, name: str, value) -> str:
        """Why ``value`` is bad for the node parameter ``name`` ('' if fine)."""
        default = self._limits[name]     # of the type it was declared with
        if isinstance(default, bool):
            return "" if isinstance(value, bool) else f"{name} = {value!r}: must be a bool"
        if isinstance(value, bool) or not isinstance(value, type(default)):
            return f"{name} = {value!r}: must be {type(default).__name__}"
        if not math.isfinite(value):
            return f"{name} = {value!r}: must be finite"
        spec = PARAMETERS[name]
        if not spec.low <= value <= spec.high:
            return f"{name} = {value!r}: must be in [{spec.low:g}, {spec.high:g}]"
        return ""

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """Validate all changes with the core, then apply them together (or none)."""
        limits = dict(self._limits)
        for p in parameters:
            if p.name in limits:
                reason = self._check_limit(p.name, p.value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
                limits[p.name] = p.value
        ours = [p for p in parameters if p.name in self._flat]    # not use_sim_time etc.
        flat = dict(self._flat)
        flat.update({p.name: p.value for p in ours})
        changed = {p.name for p in ours}
        new_design = new_fm = None
        try:
            if "compensation" in changed:
                comp.create(flat["compensation"])
            if "disturbance_bandwidth_scale" in changed:
                if not math.isfinite(flat["disturbance_bandwidth_scale"]):
                    raise DesignError("disturbance_bandwidth_scale must be finite")
                new_design = design(self.model, DesignSettings.from_dict(flat))
            if any(name.startswith("friction_model.") for name in changed):
                new_fm = FrictionModelParams.from_dict(flat)
        except (ValueError, ArithmeticError, DesignError, FrictionModelError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        except Exception as exc:  # a numerical failure of the redesign must not kill the node
            return SetParametersResult(successful=False, reason=f"{type(exc).__name__}: {exc}")
        self._flat = flat
        self._limits = limits
        if self.controller is None:      # unconfigured: configure designs with these values
            return SetParametersResult(successful=True)
        fm = self.friction_model
        if "compensation" in changed:
            self.controller.set_compensation(flat["compensation"])
        if new_design is not None:
            self.controller.set_design(new_design)
            self.get_logger().info(
                f"observer redesigned: disturbance_bandwidth_scale "
                f"{flat['disturbance_bandwidth_scale']:g}, disturbance mode "
                f"{new_design.disturbance_bandwidth_hz():.3g} Hz")
        if new_fm is not None:
            fm.params = new_fm
            fm.enable, fm.adapt = new_fm.enable, new_fm.adapt
        return SetParametersResult(successful=True)

    @quiet_on_shutdown
    def _on_measurement(self, msg: JointState) -> None:
        if self._active:
            self._act(self.loop.measurement(ns_of(msg.header.stamp), msg.name, msg.position,
                                            msg.velocity, self._limits))

    @quiet_on_shutdown
    def _on_reference(self, msg: JointTrajectory) -> None:
        if self._active:
            points = [(p.positions, p.velocities, p.accelerations, ns_of(p.time_from_start))
                      for p in msg.points[:2]]
            self._act(self.loop.reference(ns_of(msg.header.stamp), msg.joint_names, points,
                                          self._limits))

    @quiet_on_shutdown
    def _on_plant_state(self, msg: DiagnosticArray) -> None:
        self.loop.plant_state(plant_run(msg))

    def _act(self, outcome: Outcome) -> None:
        """Warn and log what the loop decided, then command and publish the state."""
        logger = self.get_logger()
        for line in outcome.rejected:
            logger.warning(line, throttle_duration_sec=1.0)
        for line in outcome.warnings:
            logger.warning(line, throttle_duration_sec=1.0)
        for line in outcome.notes:
            logger.info(line)
        if outcome.command is None:
            return
        stamp = stamp_of(outcome.ns)
        command = JointState(name=["motor"], effort=[outcome.command])
        command.header.stamp = stamp
        self._pub_command.publish(command)
        if outcome.output is not None and listened(self._pub_state):
            values = self.loop.state_values(outcome.output,
                                            self._flat["disturbance_bandwidth_scale"])
            self._pub_state.publish(status_array(self.get_fully_qualified_name(),
                                                 self.controller.compensation, values, stamp))

    def _answer(self, response, result: tuple[bool, str]):
        response.success, response.message = result
        if response.success:
            self.get_logger().info(response.message)
        else:       # (rclpy: one severity per call site)
            self.get_logger().warning(response.message)
        return response

    def _on_switch(self, name: str, request: SetBool.Request, response: SetBool.Response):
        def set_parameter(value: bool) -> str:
            result = self.set_parameters(
                [Parameter(f"friction_model.{name}", Parameter.Type.BOOL, value)])[0]
            return "" if result.successful else result.reason
        return self._answer(response, friction_switch.switch(self.friction_model, name,
                                                             request.data, set_parameter))

    def _on_reset_friction_model(self, request: Trigger.Request, response: Trigger.Response):
        return self._answer(response, friction_switch.reset_breakaway(self.friction_model))


def main(args=None) -> int:
    """Run the controller until Ctrl-C, SIGTERM or shutdown; return the exit code."""
    return run_node(ControllerNode, NODE_NAME, (NodeStartError, *parameters.PARAMETER_ERRORS),
                    args)


if __name__ == "__main__":
    raise SystemExit(main())
