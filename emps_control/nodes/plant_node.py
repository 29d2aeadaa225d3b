"""``plant_sim`` node: the simulated EMPS drive (:class:`PlantSimulator`) on the ROS graph.

A thin adapter: all physics is in :mod:`emps_plant_sim.simulator`. Parameters are the
``plant_sim`` section of ``config/plant.yaml`` (defaults are read from that file, so the node
starts without ``--params-file``; every physical parameter is read-only) plus the node's own
``timing_mode``, ``lockstep_timeout``, ``autostart``, ``publish_clock`` and
``disturbance.step_force`` / ``disturbance.step_time`` (the load force ``F_l`` becomes
``step_force`` from sim time ``step_time`` on, exactly as ``scenario.load_force_of`` applies
it: the force of time ``t_k`` is set before the measurement of sample k is published and held
over the step that follows).

Timing modes
------------
``lockstep`` (default): publish sample k (time ``k * Ts``), wait for the ``command`` whose
stamp equals that sample's stamp, step once with it, publish sample k + 1. The loop is driven by
the command callback; a steady-clock timer of ``lockstep_timeout`` (s of wall time) is the
watchdog: when it fires the plant steps with the last command held and counts a lockstep miss;
once the missed samples span ``command_timeout`` of sim time (5 samples by default) it commands
0 V (zero motor torque: the controller is gone or stuck) until a command answers the current
sample.
Commands with another stamp are counted late and ignored, a re-sent answer to the sample just
stepped counts as a duplicate. Start-up handshake: until the first command after start or
reset arrives there is nothing to hold, and the first sample may have gone out before the
other side's endpoints had matched (DDS discovery is asynchronous), so the plant offers sample
0 again every 0.1 s (``reoffers``) instead of stepping; the reference generator and the
controller answer a repeated stamp with the same reference / command without stepping twice.
Lockstep reproduces the offline ``scenario.run`` sample by sample.

``realtime``: a steady-clock timer at the sample period steps the plant; at each tick the
newest command that has arrived is latched (the drive's command register), and the simulator
makes it act ``amplifier.command_delay`` after the sample it answers, so a command acts at a
deterministic instant whenever it arrived before the tick. Realtime therefore needs a delay of
at least one sample (the default). A command whose stamp is not the latest sample's is counted
late (it is still latched if newer than the held one), a sample stepped without its own
command counts as a deadline miss. The command watchdog: after ``command_timeout``
(default 5 ms = 5 samples) of wall time without a valid command the plant commands 0 V (zero
motor torque), counts a trip in ``watchdog_trips`` and publishes ``plant_state`` at once;
after a trip only a command that answers a sample at most ``command_timeout`` old is accepted
again (a returning controller must have re-synchronised to the plant's stamps, stale queued
commands are not applied).

Stall guard (realtime): a main loop that has not passed for ``stall_timeout`` (blocked in the
middleware, say) ends the process with every thread's stack in the log and exit code 1 (no
plant, no torque; ``faulthandler``'s C timer, which needs neither the GIL nor the main thread);
``max_tick_gap`` in ``plant_state`` is the longest time between two ticks.

Invalid commands (no joint ``motor``, effort and name of different length, non-finite
``u_servo``, ``|u_servo|`` beyond ``amplifier.saturation``) are rejected, counted in
``invalid_commands`` and warned about (throttled, the warning says what was wrong); the held
command stays. Fault injection: ``fault.drop_measurement_fraction`` (seeded by ``fault.seed``)
does not publish that fraction of the measurements (never sample 0); the plant steps on with
the held command (lockstep does not wait for an answer to a sample it never sent), counted in
``dropped_measurements``; ``scenario.measurement_drops`` gives the same pattern offline.

A lifecycle node (:class:`~emps_control.nodes.lifecycle.ManagedNode`): configure builds the
simulator at rest and the endpoints, activate lets it step, deactivate stops stepping and holds
0 V (zero torque), cleanup destroys the endpoints; ``autoactivate`` (default true) does
configure and activate at start. Active, the plant advances only when started: with
``autostart`` (default true) as soon as a ``command`` publisher and a ``measurement``
subscriber are matched, else on ``~/start``. Started, in both modes, the plant offers sample 0
(every 0.1 s) until a command answers it; only then does its clock run (realtime: the timer
ticks from then on). DDS matching is not symmetric and under load one side has lagged the
other by seconds: a realtime plant that ticked at once ran up to 2.7 s open loop. ``plant_state``
reports the readers each writer has matched (``measurement_readers``, ``ground_truth_readers``,
``clock_readers``; every 0.5 s like the rest of it): a recorder is matched by the plant
itself, not only in the graph, before a run is started for it (``emps_demo`` waits for it).
``~/reset`` puts the plant back to rest at sample 0 (``/clock`` restarts at 0, the counters
too) and announces the new run: ``plant_state`` carries ``run``,
an id new at every start and reset, published before the run's first sample; downstream
nodes take the measurement stamp going back as a reset only with a new ``run``.

Topics (names relative, so ``-r __ns:=/axis1`` runs a second drive; ``/clock`` is absolute and
is remapped per drive with ``-r /clock:=clock``) and QoS:

================  ===================================  ====================================
topic             type                                 QoS
================  ===================================  ====================================
``measurement``   sensor_msgs/JointState (out)         reliable, keep last 1000, volatile
``command``       sensor_msgs/JointState (in)          reliable, keep last 10, volatile
``ground_truth``  sensor_msgs/JointState (out)         reliable, keep last 1000, volatile
``plant_state``   diagnostic_msgs/DiagnosticArray      reliable, keep last 1, transient local
``/clock``        rosgraph_msgs/Clock (out)            reliable, keep last 1000, volatile
================  ===================================  ====================================

Lockstep must lose nothing, hence reliable loop topics; their writers keep 1000 samples (an
observer that lags loses nothing), the loop's readers 10 (a lagging node drops stale samples;
see ``LOOP_QOS`` in ``nodes/qos.py``). In lockstep the plant waits every ``ACK_PACE`` (500)
samples until every reliable reader of its writers has acknowledged all it sent (for at most
``lockstep_timeout``; a reader that does not is warned about): no sample is overwritten before a
slow recorder has it, the loop slows down instead. ``/clock`` is reliable too, so that a
recorder gets every tick; rclpy's ``TimeSource`` subscribes best effort with depth 1, which
matches it and costs the loop nothing. ``ground_truth`` and ``/clock`` are volatile, so a
sample nobody subscribes to could never be received: it is not built or sent
(:func:`~emps_control.nodes.messages.listened`), and an unobserved plant costs the loop nothing
for them. ``plant_state`` is latched so a late
subscriber gets the current state; it is published every 0.5 s of wall time and at start,
reset and the first miss.

``measurement``: name ``[motor, carriage]``, velocity ``[tacho motor velocity rad/s, nan]``,
position ``[nan, encoder carriage position m]``, stamp = sim time of the sample.
``ground_truth``: name ``[motor, screw, carriage]``; position ``[rad, rad, m]``, velocity
``[rad/s, rad/s, m/s]``, effort ``[motor torque N m, friction torque N m, load force N]``.
``command``: name ``[motor]``, effort ``[u_servo V]``, stamp = stamp of the measurement it
answers.
"""

from __future__ import annotations

import faulthandler
import math
import time
import uuid

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from emps_control.config import node_schema
from emps_control.nodes.lifecycle import ManagedNode
from emps_control.nodes.messages import kv as _kv
from emps_control.nodes.messages import listened, readers_key
from emps_control.nodes.parameters import (
    PARAMETER_ERRORS,
    NodeStartError,
    declare_parameters,
    node_defaults,
)
from emps_control.nodes.process import quiet_on_shutdown, run_node
from emps_control.nodes.qos import (
    ACK_PACE,
    LOOP_QOS,
    LOOP_READ_QOS,
    SERVICE_QOS,
    STATE_QOS,
    reliable_qos,
)
from emps_control.nodes.stamps import ns_of, stamp_of
from emps_plant_sim.params import PARAMETER_NAMES, PlantParamError, PlantParams
from emps_plant_sim.simulator import PlantSimulator

NODE_NAME = "plant_sim"
CONFIG = "plant"
SCHEMA = node_schema(NODE_NAME)
TRACE_QOS = reliable_qos(1000)   # ground_truth
CLOCK_QOS = reliable_qos(1000)   # /clock: reliable, so a recorder can get every tick
STATE_PERIOD = 0.5      # s wall time between plant_state messages
AUTOSTART_POLL = 0.05   # s wall time between checks whether the loop is closed
REOFFER_PERIOD = 0.1    # s wall time between offers of the first sample until it is answered
ACK_SLICE = 0.05        # s wall time of one wait for the readers' acknowledgements
STEP_TIME_TOLERANCE = 1e-12  # s, as scenario.load_force_of: the step lands on its sample
LATENCY_BIN = 1e-5      # s, resolution of the command latency histogram in plant_state ...
LATENCY_BINS = 1000     # ... up to 10 ms; longer latencies share the last bin
LOAD_FORCE_FACTOR = 4.0  # |step_force| <= this x (max motor torque / i): "a few times over"
SENT_KEPT = 256         # samples whose publication time is kept for the latency of late commands
NAN = float("nan")


def step_force_within_drive(params: PlantParams) -> dict:
    """Return the range of ``disturbance.step_force``: the drive's (a relation check).

    Up to LOAD_FORCE_FACTOR times what the full motor torque holds: the saturation tests need
    more than the motor can hold, a million newtons only throw the carriage off the screw.
    """
    force = LOAD_FORCE_FACTOR * params.max_load_force
    return {"disturbance.step_force": (-force, force)}


class LatencyHistogram:
    """Command latencies since start or reset, in ``LATENCY_BIN`` bins (``LATENCY_BINS`` of them).

    Latency: from the publication of a measurement to the arrival here of the command that
    answers it (monotonic wall time). Cumulative like the other counters of ``plant_state``,
    so a tool takes the difference of two messages (a lost message loses nothing) and gets
    exact-to-the-bin percentiles of any interval; latencies beyond the last bin's lower edge
    (10 ms) share it.
    """

    def __init__(self):
        self.bins: dict[int, int] = {}
        self.count = 0
        self.max = 0.0

    def add(self, latency: float) -> None:
        """Count one command's latency (s)."""
        b = min(int(latency / LATENCY_BIN), LATENCY_BINS - 1)
        self.bins[b] = self.bins.get(b, 0) + 1
        self.count += 1
        if latency > self.max:
            self.max = latency

    def quantile(self, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` (s; the maximum in the last bin)."""
        if not self.count:
            return NAN
        seen = 0
        for b in sorted(self.bins):
            seen += self.bins[b]
            if seen >= q * self.count:
                return (b + 1) * LATENCY_BIN if b < LATENCY_BINS - 1 else self.max
        return self.max

    def text(self) -> str:
        """``bin:count`` pairs, space separated (bin = latency // LATENCY_BIN)."""
        return " ".join(f"{b}:{c}" for b, c in sorted(self.bins.items()))

    @classmethod
    def parse(cls, text: str, maximum: float = 0.0) -> LatencyHistogram:
        """Return the histogram of a :meth:`text` and its maximum (s), as in ``plant_state``."""
        histogram = cls()
        for pair in text.split():
            b, c = pair.split(":")
            histogram.bins[int(b)] = int(c)
        histogram.count = sum(histogram.bins.values())
        histogram.max = maximum
        return histogram

    def since(self, earlier: LatencyHistogram) -> LatencyHistogram:
        """Return the latencies counted after ``earlier``, an older state of this histogram."""
        window = LatencyHistogram()
        window.bins = {b: c - earlier.bins.get(b, 0) for b, c in self.bins.items()
                       if c > earlier.bins.get(b, 0)}
        window.count = sum(window.bins.values())
        window.max = self.max
        return window


class PlantSimNode(ManagedNode):
    """Publish the plant's samples and step it with the commands that answer them (active)."""

    configure_errors = (PlantParamError, ValueError)
    startup_error = NodeStartError

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.params = self._declare_parameters()
        get = self.get_parameter
        self.timing_mode = get("timing_mode").value
        if self.timing_mode == "realtime" \
                and self.params.command_delay < self.params.sample_period * (1 - 1e-9):
            # A command is applied at the tick after the sample it answers: with less delay
            # the simulation would apply it before it could have arrived.
            raise NodeStartError(
                f"timing_mode realtime needs amplifier.command_delay >= sample_period "
                f"({self.params.sample_period:g} s), got {self.params.command_delay:g} s")
        self.period_ns = round(self.params.sample_period * 1e9)
        if abs(self.period_ns * 1e-9 - self.params.sample_period) > 1e-15:
            raise NodeStartError(f"sample_period {self.params.sample_period!r} s is not a "
                                 "whole number of nanoseconds (stamps would drift)")
        self.step_force = float(get("disturbance.step_force").value)
        self.step_time = float(get("disturbance.step_time").value)
        self.command_timeout = float(get("command_timeout").value)
        self.drop_fraction = float(get("fault.drop_measurement_fraction").value)
        self.fault_seed = int(get("fault.seed").value)
        self.stall_timeout = float(get("stall_timeout").value)
        self._stall_armed = -math.inf
        self.sim = None
        self.running = False
        self._active = False
        self._watchdog = None
        self._ticker = None
        self._autostart_timer = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.autoactivate()

    # -- lifecycle --------------------------------------------------------------------------

    def configure(self) -> None:
        """Build the simulator at rest at sample 0; create the topics, services, state timer."""
        self.sim = PlantSimulator(self.params)
        self.running = False
        self._reset_counters()
        get = self.get_parameter
        # No matched-event callbacks on these writers: with them, a demo bag once stopped
        # getting ground_truth and /clock at sample 199 of 501 while measurement went on, which
        # in this code only a matched count of 0 explains (only those two are sent when
        # listened to); rmw_fastrtps has had matched-event bugs (ros2/rmw_fastrtps#681).
        self._pub_state = self.create_publisher(DiagnosticArray, "plant_state", STATE_QOS)
        self._pub_measurement = self.create_publisher(JointState, "measurement", LOOP_QOS)
        self._pub_truth = self.create_publisher(JointState, "ground_truth", TRACE_QOS)
        self._pub_clock = (self.create_publisher(ClockMsg, "/clock", CLOCK_QOS)
                           if get("publish_clock").value else None)
        self._sub_command = self.create_subscription(JointState, "command", self._on_command,
                                                     LOOP_READ_QOS)
        self.create_service(Trigger, "~/start", self._on_start,
                            qos_profile=SERVICE_QOS)
        self.create_service(Trigger, "~/reset", self._on_reset,
                            qos_profile=SERVICE_QOS)
        self.create_timer(STATE_PERIOD, self._on_state_timer, clock=self._steady)
        self._publish_state()

    def activate(self) -> None:
        """Step once the loop is matched (autostart) or on ~/start."""
        self._active = True
        get = self.get_parameter
        if get("autostart").value:
            self._autostart_timer = self.create_timer(AUTOSTART_POLL, self._try_autostart,
                                                      clock=self._steady)
        self._publish_state()
        self.get_logger().info(
            f"ready: {self.timing_mode}, Ts = {self.params.sample_period:g} s, "
            f"{'autostart' if get('autostart').value else 'waiting for ~/start'}, "
            f"load force {self.step_force:g} N from t = {self.step_time:g} s")

    def deactivate(self) -> None:
        """Stop stepping and command zero torque; activate goes on from this sample."""
        for timer in (self._ticker, self._watchdog, self._autostart_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._ticker = self._watchdog = self._autostart_timer = None
        faulthandler.cancel_dump_traceback_later()
        self._stall_armed = -math.inf
        self._active = self.running = False
        self._closed = self._armed = False
        self.u_held = 0.0
        self.watchdog = "inactive, u_servo = 0 V"
        self._publish_state()

    def cleanup(self) -> None:
        """Drop the simulator (configure starts at rest again)."""
        self.sim = None

    # -- parameters -------------------------------------------------------------------------

    def _declare_parameters(self) -> PlantParams:
        """Declare the drive's parameters, then the node's, whose ranges follow from the drive."""
        defaults = node_defaults(CONFIG, SCHEMA, NodeStartError)
        declare_parameters(self, SCHEMA, {name: defaults[name] for name in PARAMETER_NAMES},
                           PlantParamError)
        try:
            params = PlantParams.from_dict({name: self.get_parameter(name).value
                                            for name in PARAMETER_NAMES})
        except PlantParamError as exc:
            raise NodeStartError(str(exc)) from None
        declare_parameters(self, SCHEMA, {name: value for name, value in defaults.items()
                                          if name not in PARAMETER_NAMES}, PlantParamError,
                           step_force_within_drive(params))
        return params

    def _on_parameters_set(self, parameters) -> None:
        """Post-set: apply the run-time parameters the schema (on-set) has accepted."""
        for parameter in parameters:
            if parameter.name == "disturbance.step_force":
                self.step_force = float(parameter.value)
            elif parameter.name == "disturbance.step_time":
                self.step_time = float(parameter.value)
            elif parameter.name == "lockstep_timeout" and self._watchdog is not None:
                self._arm_watchdog(self._watchdog_period(float(parameter.value)))
            elif parameter.name == "command_timeout":
                self.command_timeout = float(parameter.value)
            elif parameter.name == "fault.drop_measurement_fraction":
                self.drop_fraction = float(parameter.value)

    # -- loop -------------------------------------------------------------------------------

    def load_force(self, t: float) -> float:
        """Load force F_l(t) of the disturbance step (N), as ``scenario.load_force_of``."""
        return self.step_force if t >= self.step_time - STEP_TIME_TOLERANCE else 0.0

    def _reset_counters(self) -> None:
        self.run_id = uuid.uuid4().hex     # announced in plant_state: a new run begins
        self._sent: dict[int, int] = {}    # sample stamp ns -> monotonic ns of its measurement
        self.latency = LatencyHistogram()
        self.lockstep_misses = 0
        self.deadline_misses = 0
        self.late_commands = 0
        self.invalid_commands = 0
        self.duplicate_commands = 0
        self.reoffers = 0
        self.dropped_measurements = 0
        self.watchdog_trips = 0
        self.watchdog_trip_delay = 0.0   # s wall time from the last valid command to the trip
        self._tripped = False    # commanding 0 V until a command answers the current sample
        self._armed = False      # a command was accepted since start / reset
        self._last_command_wall = time.monotonic()
        self._drop_rng = np.random.default_rng(self.fault_seed)
        self._closed = False    # lockstep: the loop has answered a sample since start / reset
        self.watchdog = "idle"
        self.u_held = 0.0
        self._missed_in_row = 0
        self.u_stamp_ns = -1
        self._answered = False
        self._rate_mark = (time.monotonic(), 0)
        self.rate = 0.0
        self._last_tick = None     # realtime: monotonic time of the last tick
        self.max_tick_gap = 0.0    # s, longest time between two ticks: a stalled main loop

    @property
    def stamp_ns(self) -> int:
        """Stamp of the current (last published) sample in ns."""
        return self.sim.samples * self.period_ns

    def _lose_sample(self) -> bool:
        """Whether the fault mode loses the measurement of the current sample (k >= 1).

        One draw per sample k >= 1, in order, as ``scenario.measurement_drops``.
        """
        if self.sim.samples == 0:
            return False
        return bool(self._drop_rng.random() < self.drop_fraction)

    def _publish_sample(self, reoffer: bool = False) -> bool:
        """Set F_l(t_k) and publish sample k: measurement (the loop waits for it), /clock, truth.

        Returns False if the fault mode lost the measurement (/clock and truth still go out).
        """
        sim = self.sim
        sim.load_force = self.load_force(sim.time)
        stamp = stamp_of(self.stamp_ns)
        self._answered = False
        lost = not reoffer and self._lose_sample()
        if lost:
            self.dropped_measurements += 1
        else:
            meas = sim.measure()
            msg = JointState(name=["motor", "carriage"],
                             position=[NAN, meas.carriage_position],
                             velocity=[meas.motor_velocity, NAN])
            msg.header.stamp = stamp
            sent = self._sent
            sent[self.stamp_ns] = time.monotonic_ns()
            if len(sent) > SENT_KEPT:
                del sent[next(iter(sent))]
            self._pub_measurement.publish(msg)
        if self._pub_clock is not None and listened(self._pub_clock):
            self._pub_clock.publish(ClockMsg(clock=stamp))
        if listened(self._pub_truth):
            t = sim.truth()
            truth = JointState(
                name=["motor", "screw", "carriage"],
                position=[t.motor_angle, t.screw_angle, t.carriage_position],
                velocity=[t.motor_velocity, t.screw_velocity, t.carriage_velocity],
                effort=[t.motor_torque, t.friction_torque, t.load_force])
            truth.header.stamp = stamp
            self._pub_truth.publish(truth)
        return not lost

    def _advance(self) -> None:
        """Step one sample with the held command and publish the next sample.

        In lockstep a lost measurement is not waited for: the plant steps on with the held
        command until a sample's measurement goes out.
        """
        while True:
            self.sim.step(self.u_held)
            if self._publish_sample() or self.timing_mode != "lockstep":
                return

    def _try_autostart(self) -> None:
        if not self._active:          # an event queued before deactivate
            return
        if self.running:
            self._autostart_timer.cancel()
            return
        # Matched endpoints (not just the graph): the measurement will be delivered and the
        # command accepted.
        if self._sub_command.get_publisher_count() > 0 \
                and self._pub_measurement.get_subscription_count() > 0:
            self._autostart_timer.cancel()
            self._start()

    def _start(self) -> None:
        self.running = True
        self.watchdog = "ok"
        self._publish_state()        # the run id before the run's first sample
        self._offer_first_sample()
        self.get_logger().info(f"started at sample {self.sim.samples} ({self.timing_mode})")

    def _offer_first_sample(self) -> None:
        """Start-up handshake, both modes: offer the run's first sample until it is answered.

        DDS discovery is not symmetric: under load one side of a match (a reader learning of
        a writer, or the writer of the reader) came up to 2.7 s after the other (measured).
        The sample clock therefore runs only from the first answer, in realtime too; until
        then nothing is held but 0 V. See :meth:`_close_loop`.
        """
        if self._ticker is not None:
            self.destroy_timer(self._ticker)
            self._ticker = None
        faulthandler.cancel_dump_traceback_later()
        self._stall_armed = -math.inf
        self._rate_mark = (time.monotonic(), self.sim.samples)
        self._publish_sample(reoffer=True)
        self._arm_watchdog(self._watchdog_period())

    def _close_loop(self) -> None:
        """Run the clock from the first answer: lockstep per command, realtime on its timer."""
        self._closed = True
        self._last_command_wall = time.monotonic()
        if self.timing_mode == "lockstep":
            self._arm_watchdog(self._watchdog_period())
            return
        self.destroy_timer(self._watchdog)
        self._watchdog = None
        self._ticker = self.create_timer(self.params.sample_period, self._on_tick,
                                         clock=self._steady)
        self._guard_stall()

    def _guard_stall(self) -> None:
        """(Re-)arm the stall guard of a realtime plant: see ``stall_timeout``.

        ``faulthandler``'s timer runs in a C thread that needs neither the GIL nor the main
        thread, so it fires also when the main loop is blocked in the middleware with the
        GIL held (issue #12: in rcl_publish, ignoring SIGTERM): it writes every thread's
        stack to the log and ends the process with exit code 1: no plant, no torque, loud.
        Re-armed every quarter of the timeout (starting its thread costs ~0.1 ms).
        """
        timeout = self.stall_timeout
        if timeout <= 0:
            return
        now = time.monotonic()
        if now - self._stall_armed >= timeout / 4:
            faulthandler.dump_traceback_later(timeout, exit=True)
            self._stall_armed = now

    def _watchdog_period(self, timeout: float | None = None) -> float:
        """Lockstep timeout, or the shorter re-offer period while the loop is not closed."""
        if timeout is None:
            timeout = float(self.get_parameter("lockstep_timeout").value)
        return timeout if self._closed else min(REOFFER_PERIOD, timeout)

    def _arm_watchdog(self, timeout: float) -> None:
        if self._watchdog is not None:
            self.destroy_timer(self._watchdog)
        self._watchdog = self.create_timer(timeout, self._on_timeout, clock=self._steady)

    def _command_problem(self, msg: JointState) -> tuple[float | None, str]:
        """(u_servo, '') of a command message, or (None, what is wrong with it)."""
        names = list(msg.name)
        index = 0
        if names:
            if "motor" not in names:
                return None, f"no joint 'motor' in name {names}"
            index = names.index("motor")
            if len(msg.effort) != len(names):
                return None, f"{len(msg.effort)} effort value(s) for {len(names)} name(s)"
        if index >= len(msg.effort):
            return None, "no effort value"
        u = msg.effort[index]
        if not math.isfinite(u):
            return None, f"u_servo = {u!r} is not finite"
        limit = self.params.saturation
        if abs(u) > limit * (1.0 + 1e-9):
            return None, f"u_servo = {u!r} V is outside the amplifier range +-{limit:g} V"
        return float(u), ""

    def _command_value(self, msg: JointState) -> float | None:
        """u_servo of a command message, or None (counted invalid, warned) if it is bad."""
        u, problem = self._command_problem(msg)
        if u is not None:
            return u
        self.invalid_commands += 1
        self.get_logger().warning(
            f"invalid command rejected (stamp {ns_of(msg.header.stamp) * 1e-9:.6f} s): "
            f"{problem}; {self.invalid_commands} so far", throttle_duration_sec=1.0)
        return None

    def _trip(self, reason: str) -> None:
        """Watchdog: command 0 V (zero motor torque) until a command answers the sample."""
        self.u_held = 0.0
        self.watchdog = f"timeout, u_servo = 0 V ({reason})"
        if not self._tripped:
            self._tripped = True
            self.watchdog_trips += 1
            self.watchdog_trip_delay = time.monotonic() - self._last_command_wall
            self.get_logger().warning(
                f"command watchdog at sample {self.sim.samples}: {reason}; motor torque "
                f"commanded to zero until a command answers the current sample")
            self._publish_state()

    def _accepted(self, u: float, ns: int) -> None:
        self.u_held, self.u_stamp_ns = u, ns
        self._missed_in_row = 0
        self._last_command_wall = time.monotonic()
        self._armed = True
        if self._tripped:
            self._tripped = False
            self.get_logger().info(f"command for the current sample {self.sim.samples} again: "
                                   "control resumed")
        self.watchdog = "ok"

    @quiet_on_shutdown
    def _on_command(self, msg: JointState) -> None:
        if self.sim is None:          # queued before cleanup or shutdown
            return
        ns = ns_of(msg.header.stamp)
        u = self._command_value(msg)
        if u is None:
            return
        if ns == self.u_stamp_ns:
            self.duplicate_commands += 1     # an answer re-sent for a re-offered sample
            return
        sent = self._sent.pop(ns, None)
        if sent is not None:
            self.latency.add((time.monotonic_ns() - sent) * 1e-9)
        if not self.running or ns != self.stamp_ns or self._answered:
            self.late_commands += 1
            if self.late_commands == 1 or self.late_commands % 1000 == 0:
                self.get_logger().warning(
                    f"late command for t = {ns * 1e-9:.6f} s at sample {self.sim.samples} "
                    f"(t = {self.sim.time:.6f} s); {self.late_commands} so far")
            # Realtime holds the latest command: a late one still replaces an older one
            # (after a watchdog trip only if it answers a sample at most command_timeout old:
            # a stale queued command does not resume control).
            fresh = self.stamp_ns - ns <= self.command_timeout * 1e9
            if self.running and self.timing_mode == "realtime" and ns > self.u_stamp_ns \
                    and (fresh or not self._tripped):
                self._accepted(u, ns)
            return
        self._accepted(u, ns)
        self._answered = True
        if self.timing_mode == "lockstep":
            self._pace_on_readers()     # may wait: the lockstep timeout counts from after it
            self.watchdog = "ok"
        if not self._closed:
            self._close_loop()
        elif self.timing_mode == "lockstep":
            self._watchdog.reset()
        if self.timing_mode == "lockstep":
            self._advance()

    def _pace_on_readers(self) -> None:
        """Lockstep, every ACK_PACE samples: wait until every reliable reader has all we sent.

        The writers keep the last 1000 samples, so waiting every 500 means none is overwritten
        before a slow reader (the recorder) has it. A reader that does not acknowledge within
        ``lockstep_timeout`` (e.g. killed: it stays matched until its lease ends) is warned
        about and not waited for any longer this time.
        """
        if self.sim.samples % ACK_PACE:
            return
        timeout = float(self.get_parameter("lockstep_timeout").value)
        for publisher in (self._pub_measurement, self._pub_truth, self._pub_clock):
            if publisher is not None and not self._wait_for_all_acked(publisher, timeout):
                self.get_logger().warning(
                    f"a reader of {publisher.topic_name} has not acknowledged sample "
                    f"{self.sim.samples} within {timeout:g} s: it may lose samples",
                    throttle_duration_sec=5.0)

    def _wait_for_all_acked(self, publisher, timeout: float) -> bool:
        """``publisher.wait_for_all_acked`` in slices, so that a shutdown cuts the wait short.

        One wait of ``lockstep_timeout`` kept the main thread in C for up to 5 s after a
        SIGTERM (the other nodes, stopping at the same time, no longer acknowledge).
        """
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if publisher.wait_for_all_acked(Duration(seconds=max(0.0, min(ACK_SLICE, left)))):
                return True
            if left <= ACK_SLICE or not self.context.ok():
                return False

    @quiet_on_shutdown
    def _on_timeout(self) -> None:
        if not self.running:
            return
        if not self._closed:
            # Start-up handshake: until the first answer nothing is held yet, and the sample
            # may have gone out before the controller's endpoints were matched: offer it again.
            self.reoffers += 1
            if self.reoffers == 1 or self.reoffers % 50 == 0:
                self.get_logger().info(f"no answer to sample {self.sim.samples} yet; "
                                       f"offering it again ({self.reoffers})")
            self._publish_sample(reoffer=True)
            return
        if self.timing_mode != "lockstep":    # queued before the loop closed
            return
        self.lockstep_misses += 1
        self._missed_in_row += 1
        # A miss holds the last command; once the missed samples span command_timeout of sim
        # time the watchdog commands 0 V (the controller is gone or stuck).
        if self._missed_in_row * self.sim.params.sample_period >= self.command_timeout - 1e-12:
            self._trip(f"no command for {self._missed_in_row} sample(s), each within "
                       f"{self.get_parameter('lockstep_timeout').value:g} s")
        else:
            self.watchdog = "holding the last command"
        if self.lockstep_misses == 1 or self.lockstep_misses % 100 == 0:
            self.get_logger().warning(
                f"no command for sample {self.sim.samples} (t = {self.sim.time:.6f} s) within "
                f"{self.get_parameter('lockstep_timeout').value:g} s: u = {self.u_held:g} V; "
                f"{self.lockstep_misses} miss(es)")
            self._publish_state()
        self._advance()

    @quiet_on_shutdown
    def _on_tick(self) -> None:
        if not self.running:          # queued before deactivate
            return
        now = time.monotonic()
        if self._last_tick is not None:
            self.max_tick_gap = max(self.max_tick_gap, now - self._last_tick)
        self._last_tick = now
        if not self._answered:
            self.deadline_misses += 1
            if not self._tripped:
                self.watchdog = "holding the last command"
        if self._armed and not self._tripped \
                and time.monotonic() - self._last_command_wall > self.command_timeout:
            self._trip(f"no valid command for more than {self.command_timeout:g} s")
        self._guard_stall()
        self._advance()

    # -- services ---------------------------------------------------------------------------

    def _on_start(self, request: Trigger.Request, response: Trigger.Response):
        if not self._active:
            response.success = False
            response.message = "not active: `ros2 lifecycle set plant_sim activate` first"
            return response
        if self.running:
            response.success = False
            response.message = (f"already running ({self.timing_mode}) at sample "
                                f"{self.sim.samples}, t = {self.sim.time:.6f} s")
            return response
        if self._autostart_timer is not None:
            self._autostart_timer.cancel()
        self._start()
        response.success = True
        response.message = f"started at sample {self.sim.samples} ({self.timing_mode})"
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        if self.sim is None:
            response.success = False
            response.message = "unconfigured: `ros2 lifecycle set plant_sim configure` first"
            return response
        before = (f"sample {self.sim.samples}, t = {self.sim.time:.6f} s, "
                  f"{self.lockstep_misses} lockstep miss(es), {self.deadline_misses} deadline "
                  f"miss(es), {self.late_commands} late command(s)")
        self.sim.reset()
        self._reset_counters()
        if self.running:
            self.watchdog = "ok"
        self._publish_state()        # the new run id before the run's first sample
        if self.running:
            self._offer_first_sample()
        response.success = True
        response.message = (f"reset to rest at sample 0, t = 0 (clock restarted); was {before}"
                            f"{'; running' if self.running else '; waiting for ~/start'}")
        self.get_logger().info(response.message)
        return response

    # -- state ------------------------------------------------------------------------------

    @quiet_on_shutdown
    def _on_state_timer(self) -> None:
        if self.sim is None:
            return
        now, samples = time.monotonic(), self.sim.samples
        mark_time, mark_samples = self._rate_mark
        if self.running and now > mark_time and samples >= mark_samples:
            self.rate = (samples - mark_samples) / (now - mark_time)
        self._rate_mark = (now, samples)
        self._publish_state()

    def _publish_state(self) -> None:
        samples = self.sim.samples
        misses = self.lockstep_misses + self.deadline_misses
        level = DiagnosticStatus.OK if self.watchdog in ("ok", "idle") else DiagnosticStatus.WARN
        status = DiagnosticStatus(
            level=level, name=self.get_fully_qualified_name(), hardware_id="emps_plant_sim",
            message=(f"{'running' if self.running else 'idle'}, {self.timing_mode}, "
                     f"{misses} miss(es), {self.late_commands} late"),
            values=[
                _kv("running", self.running),
                _kv("run", self.run_id),
                _kv("timing_mode", self.timing_mode),
                _kv("samples", samples),
                _kv("time", self.sim.time),
                _kv("lockstep_misses", self.lockstep_misses),
                _kv("deadline_misses", self.deadline_misses),
                _kv("late_commands", self.late_commands),
                _kv("invalid_commands", self.invalid_commands),
                _kv("duplicate_commands", self.duplicate_commands),
                _kv("reoffers", self.reoffers),
                _kv("dropped_measurements", self.dropped_measurements),
                _kv("watchdog_trips", self.watchdog_trips),
                _kv("watchdog_tripped", self._tripped),
                _kv("watchdog_trip_delay", self.watchdog_trip_delay),
                _kv("command_timeout", self.command_timeout),
                _kv("watchdog", self.watchdog),
                _kv("u_held", self.u_held),
                _kv("load_force", self.sim.load_force),
                _kv("sample_rate_hz", self.rate),
                _kv("max_tick_gap", self.max_tick_gap),
                _kv("latency_commands", self.latency.count),
                _kv("latency_p50", self.latency.quantile(0.5)),
                _kv("latency_p99", self.latency.quantile(0.99)),
                _kv("latency_max", self.latency.max),
                _kv("latency_histogram_10us", self.latency.text()),
                *(_kv(readers_key(publisher.topic_name),
                      publisher.get_subscription_count())
                  for publisher in (self._pub_measurement, self._pub_truth, self._pub_clock)
                  if publisher is not None),
            ])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = stamp_of(self.stamp_ns)
        self._pub_state.publish(msg)


def main(args=None) -> int:
    """Run the plant until Ctrl-C, SIGTERM or shutdown; return the exit code."""
    return run_node(PlantSimNode, NODE_NAME, (NodeStartError, *PARAMETER_ERRORS), args)


if __name__ == "__main__":
    raise SystemExit(main())
