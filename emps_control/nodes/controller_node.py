"""``controller`` node: the LQG controller with friction compensation on the ROS graph.

Only a translation: the per-sample logic is :mod:`~emps_control.nodes.controller_loop` (no rclpy,
unit-tested), the services' :mod:`~emps_control.nodes.friction_switch`. For a user (topics, QoS,
messages, parameters, services, lifecycle): doc/nodes/controller.md.
"""

from __future__ import annotations

import functools

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from emps_control.config import load_plant_params, node_schema
from emps_control.controller_schema import ControllerParamError
from emps_control.design import DesignError, DesignParamError, DesignSettings, design
from emps_control.friction_model import FrictionModelParams
from emps_control.nodes import friction_switch, parameters
from emps_control.nodes.controller_loop import ControllerLoop, Outcome
from emps_control.nodes.lifecycle import ManagedNode
from emps_control.nodes.matching import ReaderMatch
from emps_control.nodes.messages import listened, plant_run, status_array_cdr
from emps_control.nodes.parameters import (
    NodeStartError,
    declare_parameters,
    node_defaults,
)
from emps_control.nodes.process import quiet_on_shutdown, run_node
from emps_control.nodes.qos import LOOP_QOS, LOOP_READ_QOS, SERVICE_QOS, STATE_QOS, TRACE_QOS
from emps_control.nodes.stamps import ns_of, stamp_of
from emps_control.scenario import Setup
from emps_plant_sim.params import PlantParamError

NODE_NAME = "controller"
SCHEMA = node_schema(NODE_NAME)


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


class ControllerNode(ManagedNode):
    """Step the controller once per paired measurement and reference (while active)."""

    configure_errors = (PlantParamError, DesignError, ControllerParamError, ValueError, OSError)
    startup_error = NodeStartError

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.model = self._declare_parameters()
        self._flat = {name: self.get_parameter(name).value for name in self._names}
        self.controller = self.friction_model = self.loop = None
        self._active = False
        self._accepted = None     # what the on-set check built for the post-set to apply
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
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
        self._first_answer = ReaderMatch(self, (self._pub_command, self._pub_state))
        self._withheld = None     # sample 0's output while its answer waits for the readers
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

        The initial break-away torques are declared last: their range follows from the design
        model (:func:`breakaway_within_motor_torque`).
        """
        defaults = node_defaults(SCHEMA, NodeStartError)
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
        # A repeat answers without a new output: the one held back with sample 0 goes with it.
        output = outcome.output if outcome.output is not None else self._withheld
        if outcome.ns == 0 and not self._first_answer.ready():
            self._withheld = output     # sample 0 not answered yet: the plant offers it again
            return
        self._withheld = None
        stamp = stamp_of(outcome.ns)
        command = JointState(name=["motor"], effort=[outcome.command])
        command.header.stamp = stamp
        self._pub_command.publish(command)
        if output is not None and listened(self._pub_state):
            values = self.loop.state_values(output, self._flat["disturbance_bandwidth_scale"])
            self._pub_state.publish(status_array_cdr(self.get_fully_qualified_name(),
                                                     self.controller.compensation, values,
                                                     outcome.ns))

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
