"""``reference_generator`` node: the carriage reference for exactly the plant's sample k.

Only a translation: which samples go out for a measurement, profile start / end and resets are
:mod:`~emps_control.nodes.reference_schedule` (no rclpy, unit-tested); the node makes messages
and log lines of its answers. For a user (topics, QoS, message layout, parameters, services):
doc/nodes/reference_generator.md.
"""

from __future__ import annotations

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from emps_control.config import load_plant_params, node_schema
from emps_control.nodes.matching import ReaderMatch
from emps_control.nodes.messages import plant_run, status_array
from emps_control.nodes.parameters import (
    PARAMETER_ERRORS,
    NodeStartError,
    declare_parameters,
    node_defaults,
)
from emps_control.nodes.process import quiet_on_shutdown, run_node
from emps_control.nodes.qos import LOOP_QOS, LOOP_READ_QOS, SERVICE_QOS, STATE_QOS
from emps_control.nodes.reference_schedule import (
    RUNNING,
    STARTED,
    ReferenceSchedule,
    Sample,
)
from emps_control.nodes.stamps import ns_of, stamp_of
from emps_control.nodes.supervisor import REJECT, REPEAT, RESET, measurement_problem
from emps_control.reference import (
    ReferenceParamError,
    ReferenceSample,
    build_profile,
)
from emps_plant_sim.checks import whole_nanoseconds
from emps_plant_sim.params import PlantParamError

NODE_NAME = "reference_generator"


SCHEMA = node_schema(NODE_NAME)


def _point(sample: ReferenceSample, offset: float, after_ns: int) -> JointTrajectoryPoint:
    position = sample.position + offset if offset != 0.0 else sample.position
    return JointTrajectoryPoint(
        positions=[position], velocities=[sample.velocity], accelerations=[sample.acceleration],
        time_from_start=Duration(sec=after_ns // 1_000_000_000, nanosec=after_ns % 1_000_000_000))


def acceleration_within_drive(drive) -> dict:
    """Return the range of ``peak_acceleration``: what the drive reaches (a relation check).

    :attr:`PlantParams.max_acceleration`: full motor torque less the larger break-away
    torque, over the inertia at the motor.
    """
    return {"peak_acceleration": (0.0, drive.max_acceleration)}


class ReferenceNode(Node):
    """Publish the reference of each sample one sample ahead of the plant's measurements."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
        self._flat = {name: self.get_parameter(name).value for name in self._names}
        self.sample_period = float(self._flat["sample_period"])
        try:
            profile = build_profile(None, self._flat)
            self.period_ns = whole_nanoseconds(self.sample_period)
        except ValueError as exc:       # a ReferenceParamError too
            raise NodeStartError(str(exc)) from None
        self.schedule = ReferenceSchedule(profile, self.period_ns,
                                          bool(self.get_parameter("autostart").value))
        self._off_grid_warned = False
        self._last_msgs: list[JointTrajectory] = []

        self._pub_reference = self.create_publisher(JointTrajectory, "reference", LOOP_QOS)
        self._pub_state = self.create_publisher(DiagnosticArray, "profile_state", STATE_QOS)
        self._first_answer = ReaderMatch(self, (self._pub_reference,))
        self.create_subscription(JointState, "measurement", self._on_measurement, LOOP_READ_QOS)
        self.create_subscription(DiagnosticArray, "plant_state", self._on_plant_state, STATE_QOS)
        self.create_service(Trigger, "~/start", self._on_start,
                            qos_profile=SERVICE_QOS)
        self._accepted = None     # what the on-set check built for the post-set to apply
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._publish_state(None)
        self.get_logger().info(
            f"ready: {profile!r}, "
            f"{'autostart' if self.schedule.autostart else 'waiting for ~/start'}")

    # -- parameters -------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        """Declare the parameters; ``peak_acceleration`` up to what the drive can reach."""
        defaults = node_defaults(SCHEMA, NodeStartError)
        self._names = [name for name in defaults if name != "autostart"]
        try:
            drive = load_plant_params()
        except (PlantParamError, ValueError, OSError) as exc:
            raise NodeStartError(f"the drive's parameters: {exc}") from None
        declare_parameters(self, SCHEMA, defaults, ReferenceParamError,
                           acceleration_within_drive(drive))

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """On-set: the changed profile must build (the schema has checked each value)."""
        flat = dict(self._flat)
        autostart = self.schedule.autostart
        for parameter in parameters:
            if parameter.name == "autostart":
                autostart = bool(parameter.value)
            elif parameter.name in flat:        # not use_sim_time etc.
                flat[parameter.name] = parameter.value
        try:
            profile = build_profile(None, flat)
        except ReferenceParamError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._accepted = (flat, autostart, profile)
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, parameters) -> None:
        """Post-set: apply the accepted profile (now if at rest, else at the next start)."""
        flat, autostart, profile = self._accepted
        self._accepted = None
        self.schedule.autostart = autostart
        if flat != self._flat:
            self._flat = flat
            if self.schedule.set_profile(profile):
                self._publish_state(None)
            else:
                self.get_logger().info(f"new profile {profile!r} applies at the next start")

    # -- loop -------------------------------------------------------------------------------

    @quiet_on_shutdown
    def _on_plant_state(self, msg: DiagnosticArray) -> None:
        self.schedule.supervisor.plant_state(plant_run(msg))

    @quiet_on_shutdown
    def _on_measurement(self, msg: JointState) -> None:
        """Answer a measurement as the schedule decides (an off-grid stamp: its sample, warned)."""
        ns = ns_of(msg.header.stamp)
        k, on_grid = self.schedule.sample_of(ns)
        if not on_grid and not self._off_grid_warned:
            self._off_grid_warned = True
            self.get_logger().warning(f"measurement stamp {ns} ns is not a multiple of the "
                                      f"sample period {self.period_ns} ns; using sample {k}")
        schedule = self.schedule
        before = schedule.last_k
        answer = schedule.answer(k, not measurement_problem(msg.name, msg.position,
                                                            msg.velocity))
        if answer.action == REJECT:
            self.get_logger().warning(f"measurement stamp {ns * 1e-9:.9f} s "
                                      f"{answer.reason}: not answered "
                                      f"({schedule.rejected_stamps} so far)",
                                      throttle_duration_sec=1.0)
            self._publish_state(schedule.last_k)
            return
        if answer.action == REPEAT:
            self._send(k)   # a re-offered sample (the start-up handshake): the same again
            return
        if answer.action == RESET:
            self.get_logger().info(f"new plant run at sample {k} (was {before}): "
                                   "reference back to rest at its start")
            self._publish_state(k)
        self._last_msgs = [self._reference(sample) for sample in answer.samples]
        self._send(k)
        for event, at in answer.events:
            profile, t = schedule.profile, at * self.sample_period
            if event == STARTED:
                self.get_logger().info(f"profile '{profile.name}' started at t = {t:.6f} s "
                                       f"(duration {profile.duration:.6g} s)")
            else:
                self.get_logger().info(f"profile '{profile.name}' ended at t = {t:.6f} s; "
                                       f"holding {schedule.hold:.9g} m")
            self._publish_state(at)

    def _send(self, k: int) -> None:
        """Publish the answer to sample k; sample 0 only once every reader is matched."""
        if k == 0 and not self._first_answer.ready():
            return          # the plant offers sample 0 again
        for out in self._last_msgs:
            self._pub_reference.publish(out)

    def _reference(self, sample: Sample) -> JointTrajectory:
        """Return the reference message of one scheduled sample."""
        out = JointTrajectory(joint_names=["carriage"],
                              points=[_point(sample.now, sample.offset, 0),
                                      _point(sample.following, sample.offset, self.period_ns)])
        out.header.stamp = stamp_of(sample.k * self.period_ns)
        return out

    # -- services and state -----------------------------------------------------------------

    def _on_start(self, request: Trigger.Request, response: Trigger.Response):
        schedule = self.schedule
        if schedule.state == RUNNING:
            response.success = False
            response.message = (f"profile '{schedule.profile.name}' is running since t = "
                                f"{schedule.k_start * self.sample_period:.6f} s")
            return response
        profile = schedule.request_start()
        response.success = True
        response.message = (f"profile '{profile.name}' ({profile.duration:.6g} s) starts at the "
                            "next sample")
        return response

    def _publish_state(self, k: int | None) -> None:
        schedule = self.schedule
        self._pub_state.publish(status_array(
            self.get_fully_qualified_name(), f"{schedule.state}: {schedule.profile.name}",
            schedule.state_values(), None if k is None else stamp_of(k * self.period_ns)))


def main(args=None) -> int:
    """Run the reference generator until Ctrl-C, SIGTERM or shutdown; return the exit code."""
    return run_node(ReferenceNode, NODE_NAME, (NodeStartError, *PARAMETER_ERRORS), args)


if __name__ == "__main__":
    raise SystemExit(main())
