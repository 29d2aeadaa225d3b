"""``plant_sim`` node: the simulated EMPS drive on the ROS graph, a translation only.

The physics is :mod:`emps_plant_sim.simulator`, when to step and with which command
:class:`~emps_control.nodes.plant_loop.PlantLoop`, the message layouts
:mod:`~emps_control.nodes.plant_messages` (all tested without ROS); this module makes the
endpoints and timers and publishes what the loop decides. For a user: doc/nodes/plant_sim.md.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from emps_control.config import node_schema
from emps_control.nodes import parameters, plant_loop, qos
from emps_control.nodes.acks import unacknowledged
from emps_control.nodes.lifecycle import ManagedNode
from emps_control.nodes.messages import listened, readers_key
from emps_control.nodes.parameters import NodeStartError
from emps_control.nodes.plant_loop import LOCKSTEP, TICK, PlantLoop, step_force_within_drive
from emps_control.nodes.plant_messages import measurement_msg, state_msg, truth_msg
from emps_control.nodes.process import quiet_on_shutdown, run_node
from emps_control.nodes.stall_guard import StallGuard
from emps_control.nodes.stamps import ns_of, stamp_of
from emps_plant_sim.params import PARAMETER_NAMES, PlantParamError, PlantParams
from emps_plant_sim.simulator import PlantSimulator

NODE_NAME = "plant_sim"
SCHEMA = node_schema(NODE_NAME)
STATE_PERIOD = 0.5      # s wall time between plant_state messages
STATE_DEFERRALS = 20    # lockstep: periods a state waits for a reader's acknowledgement at most
AUTOSTART_POLL = 0.05   # s wall time between checks whether the loop is closed


class PlantSimNode(ManagedNode):
    """Publish the plant's samples and step it with the commands that answer them (active)."""

    configure_errors = (PlantParamError, ValueError)
    startup_error = NodeStartError

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.params, settings = self._declare_parameters()
        try:
            self.loop = PlantLoop(self.params, settings)
        except ValueError as exc:
            raise NodeStartError(str(exc)) from None
        self._stall_guard = StallGuard(float(settings["stall_timeout"]))
        self.sim = self._loop_timer = self._autostart_timer = None
        self._state_deferrals = 0
        self._active = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.autoactivate()

    # -- lifecycle --------------------------------------------------------------------------

    def configure(self) -> None:
        """Build the simulator at rest at sample 0; create the topics, services, state timer."""
        self.sim = PlantSimulator(self.params)
        self.loop.reset(time.monotonic_ns())
        # No matched-event callbacks on these writers: see doc/nodes/plant_sim.md, "QoS".
        self._pub_state = self.create_publisher(DiagnosticArray, "plant_state", qos.STATE_QOS)
        self._pub_measurement = self.create_publisher(JointState, "measurement", qos.LOOP_QOS)
        self._pub_truth = self.create_publisher(JointState, "ground_truth", qos.TRACE_QOS)
        self._pub_clock = (self.create_publisher(ClockMsg, "/clock", qos.TRACE_QOS)
                           if self.get_parameter("publish_clock").value else None)
        self._writers = [p for p in (self._pub_measurement, self._pub_truth, self._pub_clock)
                         if p is not None]
        self._sub_command = self.create_subscription(JointState, "command", self._on_command,
                                                     qos.LOOP_READ_QOS)
        self.create_service(Trigger, "~/start", self._on_start, qos_profile=qos.SERVICE_QOS)
        self.create_service(Trigger, "~/reset", self._on_reset, qos_profile=qos.SERVICE_QOS)
        self.create_timer(STATE_PERIOD, self._on_state_timer, clock=self._steady)
        self._publish_state()

    def activate(self) -> None:
        """Step once the loop is matched (autostart) or on ~/start."""
        self._active = True
        autostart = self.get_parameter("autostart").value
        if autostart:
            self._autostart_timer = self.create_timer(AUTOSTART_POLL, self._try_autostart,
                                                      clock=self._steady)
        self._publish_state()
        self.get_logger().info(
            f"ready: {self.loop.mode}, Ts = {self.params.sample_period:g} s, "
            f"{'autostart' if autostart else 'waiting for ~/start'}, "
            f"load force {self.loop.load.force:g} N from t = {self.loop.load.time:g} s")

    def deactivate(self) -> None:
        """Stop stepping and command zero torque; activate goes on from this sample."""
        if self._autostart_timer is not None:
            self.destroy_timer(self._autostart_timer)
        self._autostart_timer = None
        self._active = False
        self.loop.stop()
        self._run_clock()
        self._publish_state()

    def cleanup(self) -> None:
        """Drop the simulator (configure starts at rest again)."""
        self.sim = None

    # -- loop -------------------------------------------------------------------------------

    def _publish_sample(self, reoffer: bool = False) -> bool:
        """Set F_l(t_k), publish sample k (measurement unless lost, /clock, truth): if sent."""
        sim = self.sim
        sim.load_force = self.loop.load(sim.time)
        stamp = stamp_of(sim.samples * self.loop.period_ns)
        sent = self.loop.offer(sim.samples, time.monotonic_ns(), reoffer)
        if sent:
            self._pub_measurement.publish(measurement_msg(stamp, sim.measure()))
        if self._pub_clock is not None and listened(self._pub_clock):
            self._pub_clock.publish(ClockMsg(clock=stamp))
        if listened(self._pub_truth):
            self._pub_truth.publish(truth_msg(stamp, sim.truth()))
        return sent

    def _advance(self) -> None:
        """Step with the held command, publish the next sample (lockstep: the next one sent)."""
        while True:
            self.sim.step(self.loop.u_held)
            if self._publish_sample() or self.loop.mode != LOCKSTEP:
                return

    def _try_autostart(self) -> None:
        if not self._active:          # an event queued before deactivate
            return
        # Matched endpoints (not just the graph): the measurement will be delivered and the
        # command accepted.
        if self.loop.running or (self._sub_command.get_publisher_count() > 0
                                 and self._pub_measurement.get_subscription_count() > 0):
            self._autostart_timer.cancel()
            if not self.loop.running:
                self._start()

    def _start(self) -> str:
        """Start the run at the current sample; return (and log) what started."""
        self.loop.start(self.sim.samples, time.monotonic_ns())
        self._publish_state()        # the run id before the run's first sample
        self._offer_first_sample()
        started = f"started at sample {self.sim.samples} ({self.loop.mode})"
        self.get_logger().info(started)
        return started

    def _offer_first_sample(self) -> None:
        """Offer the run's first sample until it is answered; the clock runs from the answer."""
        self._run_clock()
        self._publish_sample(reoffer=True)

    def _run_clock(self) -> None:
        """Run the timer the loop asks for (:meth:`PlantLoop.clock`) afresh, or none.

        The stall guard watches the realtime sample clock only.
        """
        if self._loop_timer is not None:
            self.destroy_timer(self._loop_timer)
        kind, period = self.loop.clock() or (None, 0.0)
        self._loop_timer = None if kind is None else self.create_timer(
            period, self._on_tick if kind == TICK else self._on_timeout, clock=self._steady)
        if kind == TICK:
            self._stall_guard.passed()
        else:
            self._stall_guard.cancel()

    def _act(self, decision) -> None:
        """Log what the loop says (invalid commands throttled), publish plant_state if asked."""
        log = self.get_logger()
        for warning in decision.warnings:
            if decision.action == plant_loop.INVALID:
                log.warning(warning, throttle_duration_sec=1.0)
            else:
                log.warning(warning)
        if decision.info:
            log.info(decision.info)
        if decision.publish_state:
            self._publish_state()

    @quiet_on_shutdown
    def _on_command(self, msg: JointState) -> None:
        if self.sim is None:          # queued before cleanup or shutdown
            return
        k = self.sim.samples
        decision = self.loop.on_command(ns_of(msg.header.stamp), msg.name, msg.effort, k,
                                        time.monotonic_ns())
        self._act(decision)
        if decision.action != plant_loop.ANSWER:
            return
        if self.loop.mode == LOCKSTEP and k % qos.ACK_PACE == 0:
            self._pace_on_readers()     # may wait: the lockstep timeout counts from after it
        if decision.close:
            self.loop.close_loop(time.monotonic_ns())
            self._run_clock()
        elif self.loop.mode == LOCKSTEP:
            self._loop_timer.reset()
        if decision.step:
            self._advance()

    def _pace_on_readers(self) -> None:
        """Wait until every reliable reader has all we sent (see doc/nodes/plant_sim.md)."""
        for line in unacknowledged(self._writers, self.loop.lockstep_timeout, self.context,
                                   self.sim.samples):
            self.get_logger().warning(line, throttle_duration_sec=5.0)

    @quiet_on_shutdown
    def _on_timeout(self) -> None:
        decision = self.loop.on_timeout(self.sim.samples, time.monotonic_ns())
        self._act(decision)
        if decision.step:
            self._advance()
        elif decision.action == plant_loop.REOFFER:
            self._publish_sample(reoffer=True)

    @quiet_on_shutdown
    def _on_tick(self) -> None:
        decision = self.loop.on_tick(self.sim.samples, time.monotonic_ns())
        self._act(decision)
        if decision.step:
            self._stall_guard.passed()
            self._advance()

    # -- services ---------------------------------------------------------------------------

    def _on_start(self, request: Trigger.Request, response: Trigger.Response):
        refusal = self.loop.start_refusal(self._active, *self._position())
        response.success = not refusal
        if refusal:
            response.message = refusal
            return response
        if self._autostart_timer is not None:
            self._autostart_timer.cancel()
        response.message = self._start()
        return response

    def _position(self) -> tuple[int, float]:
        return (self.sim.samples, self.sim.time) if self.sim is not None else (0, 0.0)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        response.success = self.sim is not None
        if self.sim is None:
            response.message = "unconfigured: `ros2 lifecycle set plant_sim configure` first"
            return response
        response.message = self.loop.reset_text(*self._position())
        self.sim.reset()
        self.loop.reset(time.monotonic_ns())
        self._publish_state()        # the new run id before the run's first sample
        if self.loop.running:
            self._offer_first_sample()
        self.get_logger().info(response.message)
        return response

    # -- state ------------------------------------------------------------------------------

    @quiet_on_shutdown
    def _on_state_timer(self) -> None:
        if self.sim is not None:
            self.loop.measure_rate(self.sim.samples, time.monotonic_ns())
            if not self._defer_state():
                self._publish_state()

    def _defer_state(self) -> bool:
        """Lockstep: whether to skip this period's state (a reader lacks the last one).

        Its writer keeps one state (latched: a late joiner must not get old run ids), so a
        state published meanwhile would overwrite the one a stopped recorder has not got. Not
        a wait: a stopped reader must not hold up the executor (services, the watchdog).
        """
        if self.loop.mode != LOCKSTEP or self._pub_state.wait_for_all_acked(Duration()):
            return False
        if self._state_deferrals < STATE_DEFERRALS:
            self._state_deferrals += 1
            return True
        self.get_logger().warning(f"a reader of plant_state has not acknowledged a state for "
                                  f"{STATE_DEFERRALS * STATE_PERIOD:g} s: publishing, it may "
                                  "lose one")
        return False

    def _publish_state(self) -> None:
        self._state_deferrals = 0
        readers = {readers_key(p.topic_name): p.get_subscription_count() for p in self._writers}
        self._pub_state.publish(state_msg(self.get_fully_qualified_name(), self.loop, self.sim,
                                          readers))

    # -- parameters -------------------------------------------------------------------------

    def _declare_parameters(self) -> tuple[PlantParams, dict]:
        """Declare the drive's parameters, then the node's, whose ranges follow from the drive.

        Return the drive and the node's parameters' values.
        """
        defaults = parameters.node_defaults(SCHEMA, NodeStartError)
        drive = {name: defaults.pop(name) for name in PARAMETER_NAMES}
        parameters.declare_parameters(self, SCHEMA, drive, PlantParamError)
        try:
            params = PlantParams.from_dict({name: self.get_parameter(name).value
                                            for name in PARAMETER_NAMES})
        except PlantParamError as exc:
            raise NodeStartError(str(exc)) from None
        parameters.declare_parameters(self, SCHEMA, defaults, PlantParamError,
                                      step_force_within_drive(params))
        return params, {name: self.get_parameter(name).value for name in defaults}

    def _on_parameters_set(self, changed) -> None:
        """Post-set: the loop takes the run-time parameters the schema (on-set) has accepted."""
        if self.loop.apply({parameter.name: parameter.value for parameter in changed}):
            self._run_clock()


def main(args=None) -> int:
    """Run the plant until Ctrl-C, SIGTERM or shutdown; return the exit code."""
    return run_node(PlantSimNode, NODE_NAME, (NodeStartError, *parameters.PARAMETER_ERRORS), args)


if __name__ == "__main__":
    raise SystemExit(main())
