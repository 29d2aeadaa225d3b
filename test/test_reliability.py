"""Fault injection into real node processes and the offline loop (doc/reliability.md).

Bad inputs, bad parameters, lost messages, a vanished controller, resets, saturation.

The controller tests put a test node in the plant's and the reference generator's place: it
publishes the measurement and the reference of sample k, waits for the real controller's
command, and injects bad messages in between, so each fault hits a known sample.
"""

from __future__ import annotations

import math
import os
import pathlib
import re
import signal
import sys
import time

import numpy as np
import pytest

from emps_control import launching, scenario
from emps_control.design_report import observer_poles

IDEAL_SENSORS = {"tacho.noise_std": 0.0, "tacho.adc_bits": 0}

BIN = pathlib.Path(sys.executable).parent
TS_NS = 1_000_000
READY = 60.0
NAN, INF = float("nan"), float("inf")


def _values(msg) -> dict:
    return {kv.key: kv.value for kv in msg.status[0].values}


def _stamp(ns: int):
    from builtin_interfaces.msg import Time
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


# -- offline ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def setup():
    """Return the default setup."""
    return scenario.Setup.load()


def test_lost_measurements_offline_stay_stable(setup):
    """10 % of the measurements lost (seeded): prediction-only steps, stable, small cost.

    A lost sample is bridged by a prediction with the held command and the held friction
    model injection, so the loop loses information, not its model: measured, the IAE rises by
    1-30 % over three seeds. A hold that dropped the injection (the observer then takes the
    model's torque for a disturbance step) doubles it: injected, seed 0, 110 -> 221 um*ms,
    2.6x the 84.8 without losses (seed 1: a 30 um limit cycle).
    """
    profile = setup.profile("reversal")
    res = setup.plant.encoder_resolution
    for compensation in ("injected", "linear"):
        base = scenario.run(setup.plant, setup.build_controller(compensation), profile)
        m0 = scenario.metrics("reversal", profile, base, res)

        for seed in range(3):
            lost = scenario.run(setup.plant, setup.build_controller(compensation), profile,
                                lost=scenario.measurement_drops(0.1, seed))
            m1 = scenario.metrics("reversal", profile, lost, res)
            print(f"{compensation} seed {seed}: peak {m0['peak_error_um']:.2f} -> "
                  f"{m1['peak_error_um']:.2f} um, IAE {m0['iae_um_ms']:.1f} -> "
                  f"{m1['iae_um_ms']:.1f} um*ms with 10 % lost")
            assert np.all(np.isfinite(lost["u_servo"]))
            assert np.max(np.abs(lost["u_servo"])) <= 10.0
            assert m1["peak_error_um"] < 2.0 * m0["peak_error_um"]
            assert m1["iae_um_ms"] < 1.5 * m0["iae_um_ms"]
            # At rest injected does not hunt. Linear creeps by stick-slip after the reversal
            # (5-9 count changes in the last 300 ms for 4 of 6 loss seeds, stopping 2-5 counts
            # off; lossless it does so less often, see test_closed_loop and the README), so
            # only its stability and transient cost are pinned here.
            if compensation == "injected":
                assert m1["residual_count_changes"] <= 2


def test_drop_pattern_is_seeded():
    """The lost-sample pattern is reproducible and has the asked fraction."""
    a, b = scenario.measurement_drops(0.1, 3), scenario.measurement_drops(0.1, 3)
    pattern = [a(k) for k in range(2000)]
    assert pattern == [b(k) for k in range(2000)] and not pattern[0]
    assert 0.07 < np.mean(pattern) < 0.13


def test_saturation_does_not_wind_up_the_disturbance_estimate(setup):
    """A load force beyond the motor's torque saturates the amplifier for 0.1 s.

    The observer is told the saturated signal, so x_ed stays at the true disturbance (it does
    not integrate the unrealisable part of the command) and after the release the error
    returns to the encoder resolution without a runaway. The same scenario with the observer
    told the unclamped command (the controller's clamp removed, the plant still clips at
    +-10 V) winds up, so the scenario tells the two apart.
    """
    import dataclasses

    profile = setup.profile("disturbance")
    i = setup.plant.gear_ratio
    force = 1.6 * setup.plant.amp_gain * setup.plant.saturation / i   # 1.6 x the motor torque

    def load(t):
        return force if 0.05 - 1e-12 <= t < 0.15 - 1e-12 else 0.0

    def run(clamped: bool) -> dict:
        controller = setup.build_controller("linear")
        if not clamped:
            controller.set_design(dataclasses.replace(controller.design,
                                                      saturation=math.inf))
        return scenario.run(setup.plant, controller, profile, load)

    data, windup = run(True), run(False)
    t, u, x_ed = data["time"], data["u_servo"], data["x_ed"]
    true = data["friction_torque"] + data["load_force"] * i
    assert np.max(np.abs(u)) <= 10.0
    block = (t >= 0.05) & (t < 0.15)
    assert np.mean(np.abs(u[block]) >= 10.0 - 1e-9) > 0.8       # it really saturates
    assert np.max(x_ed) <= 1.02 * np.max(true[block])            # no windup beyond the truth
    assert abs(x_ed[block][-1] - true[block][-1]) < 0.05 * np.max(true[block])
    # Once the estimate has followed the load step it stays on the truth while saturated:
    # after three time constants of the observer's slowest mode (e^-3 = 5 % of the step left;
    # the loop-transfer-recovery tuning leaves a ~7 Hz mode between position and disturbance).
    slowest = max(abs(p) for p in observer_poles(setup.build_controller("linear").design, True))
    tau = -setup.plant.sample_period / math.log(slowest)
    settled = (t >= 0.05 + 3 * tau) & (t < 0.15)
    assert np.count_nonzero(settled) >= 10
    tracking = np.max(np.abs(x_ed - true)[settled])
    windup_tracking = np.max(np.abs(windup["x_ed"] - true)[settled])
    after = t >= 0.15
    excursion = np.max(np.abs(data["error"][block]))
    overshoot = max(0.0, -np.min(data["error"][after]) * np.sign(data["error"][block][-1]))
    print(f"saturated block: excursion {excursion * 1e3:.2f} mm, overshoot after release "
          f"{overshoot * 1e3:.2f} mm, x_ed max {np.max(x_ed):.4f} vs true "
          f"{np.max(true[block]):.4f} N m, |x_ed - true| after {3 * tau * 1e3:.0f} ms <= "
          f"{tracking:.4f} N m "
          f"({tracking / np.max(true[block]):.2%}); observer told the unclamped command: "
          f"|x_ed - true| up to {windup_tracking:.3g} N m, final error "
          f"{windup['error'][-1] * 1e3:.2f} mm")
    assert tracking < 0.05 * np.max(true[block])
    assert overshoot < 0.5 * excursion
    assert abs(data["error"][-1]) <= 2 * setup.plant.encoder_resolution
    # The windup case fails that by orders of magnitude: the estimate runs away (it takes
    # the part of the command the amplifier cannot deliver for a disturbance) and the
    # carriage does not come back.
    assert windup_tracking > 10 * np.max(true[block])
    assert abs(windup["error"][-1]) > 1e-3


def test_controller_core_resync_and_hold(setup):
    """Resync starts at the measurement; hold_step predicts with the held input."""
    controller = setup.build_controller("injected")
    controller.resync(1.5, 0.01)
    assert controller.observer.x[3] == pytest.approx(0.01 / setup.model.gear_ratio)
    assert controller.observer.x[2] == 1.5 and controller.observer.disturbance == 0.0
    ref = setup.profile("reversal").sample(0.0)
    first = controller.step(1.5, 0.01, ref)
    held = controller.hold_step()
    assert held.u_servo == first.u_servo and math.isfinite(held.x_ed)


# -- ROS: helpers ----------------------------------------------------------------------------

def _client(node, fqn):
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(node, fqn)
    assert client.wait_for_services(20.0), f"no parameter services of {fqn}"
    return client


def _set(spin_until, node, client, name, value):
    from rclpy.parameter import Parameter
    future = client.set_parameters([Parameter(name, value=value)])
    assert spin_until(node, future.done, 10.0)
    return future.result().results[0]


def _get(spin_until, node, client, name):
    from rclpy.parameter import parameter_value_to_python
    future = client.get_parameters([name])
    assert spin_until(node, future.done, 10.0)
    return parameter_value_to_python(future.result().values[0])


def _call(spin_until, node, client, request):
    assert client.wait_for_service(20.0), client.srv_name
    future = client.call_async(request)
    assert spin_until(node, future.done, 10.0)
    return future.result()


class FakeLoop:
    """The test node as plant and reference generator of a real controller process."""

    def __init__(self, node, spin_until):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        self.node, self.spin = node, spin_until
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_meas = node.create_publisher(JointState, "measurement", qos)
        self.pub_ref = node.create_publisher(JointTrajectory, "reference", qos)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_plant_state = node.create_publisher(DiagnosticArray, "plant_state", latched)
        self.commands: dict[int, float] = {}
        self.state: dict = {}
        node.create_subscription(JointState, "command", self._on_command, qos)
        node.create_subscription(DiagnosticArray, "controller_state",
                                 lambda m: self.state.update(_values(m)), qos)

    def _on_command(self, msg):
        self.commands[_ns(msg.header.stamp)] = msg.effort[0]

    def announce_run(self, run: str) -> None:
        """Publish a plant_state with ``run``, as the plant does at start and ``~/reset``."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        self.pub_plant_state.publish(DiagnosticArray(status=[DiagnosticStatus(
            name="plant_sim", values=[KeyValue(key="run", value=run)])]))

    def wait_connected(self):
        """Wait until the controller subscribes."""
        ok = self.spin(self.node, lambda: self.pub_meas.get_subscription_count() >= 1
                       and self.pub_ref.get_subscription_count() >= 1, 30.0)
        assert ok, "controller not connected"
        self.spin(self.node, lambda: False, 0.5)

    def reference(self, k, position=0.0, velocity=0.0, acceleration=0.0, names=("carriage",)):
        """Publish the reference of sample k."""
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
        points = [JointTrajectoryPoint(positions=[position], velocities=[velocity],
                                       accelerations=[acceleration],
                                       time_from_start=Duration(nanosec=n))
                  for n in (0, TS_NS)]
        msg = JointTrajectory(joint_names=list(names), points=points)
        msg.header.stamp = _stamp(k * TS_NS)
        self.pub_ref.publish(msg)

    def measurement(self, ns, velocity=0.0, position=0.0, names=("motor", "carriage"),
                    lengths=(2, 2)):
        """Publish a measurement (lengths: of position, velocity)."""
        from sensor_msgs.msg import JointState
        pos = [NAN, position][:lengths[0]] + [0.0] * max(0, lengths[0] - 2)
        vel = [velocity, NAN][:lengths[1]] + [0.0] * max(0, lengths[1] - 2)
        msg = JointState(name=list(names), position=pos, velocity=vel)
        msg.header.stamp = _stamp(ns)
        self.pub_meas.publish(msg)

    def sample(self, k, answered=True, measurement_first=False, **meas):
        """Publish reference and measurement of sample k; return its command or None."""
        ns = k * TS_NS
        if measurement_first:       # as the real generator: its answer comes after
            self.measurement(ns, **meas)
            self.spin(self.node, lambda: False, 0.05)
            self.reference(k)
        else:
            self.reference(k)
            self.measurement(ns, **meas)
        got = self.spin(self.node, lambda: ns in self.commands, 5.0 if answered else 0.5)
        if answered:
            assert got, f"no command for sample {k}; state {self.state}"
        return self.commands.get(ns)

    def wait_state(self, key, value, timeout=5.0):
        """Wait until controller_state shows key == value."""
        assert self.spin(self.node, lambda: self.state.get(key) == str(value), timeout), \
            (key, value, self.state)


# -- ROS: bad input to the controller ----------------------------------------------------------

@pytest.mark.ros
def test_controller_decisions_reach_the_graph(nodes, ros_node, spin_until):
    """Rejections, the safe output and a plant-announced reset, through a real controller.

    Only the wiring: every bad-input and timing rule is unit-tested without ROS in
    test_controller_loop.py; here each kind of decision is seen once on the topics and the log.
    """
    controller = nodes.start("controller", launching.ros_args(params={
        "compensation": "injected", "limits.max_prediction_samples": 2}), name="controller")
    assert controller.wait_for_log(r"\]: ready", READY), controller.log_text()
    loop = FakeLoop(ros_node, spin_until)
    loop.wait_connected()
    loop.announce_run("first")
    spin_until(ros_node, lambda: False, 0.3)
    for k in range(3):
        assert loop.sample(k) == 0.0        # at rest, exactly zero
    assert math.isfinite(loop.sample(3, velocity=NAN))         # a prediction-only step
    loop.wait_state("rejected_measurements", 1)
    loop.reference(4, position=0.9)                            # beyond limits.travel
    spin_until(ros_node, lambda: False, 0.1)
    loop.measurement(4 * TS_NS)
    assert spin_until(ros_node, lambda: 4 * TS_NS in loop.commands, 5.0)
    loop.wait_state("rejected_references", 1)
    assert "position 0.9 m beyond" in loop.state["last_rejection"], loop.state
    loop.measurement(2 * TS_NS)                                # stale: not answered
    commands = [loop.sample(k, velocity=NAN) for k in (5, 6, 7)]
    assert commands[-1] == 0.0, commands
    loop.wait_state("safe_stop", "true")
    loop.wait_state("rejected_stamps", 1)
    assert math.isfinite(loop.sample(8))
    loop.wait_state("safe_stop", "false")
    log = controller.log_text()
    assert "rejected measurement" in log and "commanding 0 V" in log, log
    loop.announce_run("second")                                # the plant's ~/reset
    spin_until(ros_node, lambda: False, 0.3)
    loop.commands.pop(0)
    assert math.isfinite(loop.sample(0, measurement_first=True))
    loop.wait_state("resets", 1)
    assert "new plant run" in controller.log_text()
    assert controller.running, controller.log_text()


@pytest.mark.ros
def test_stale_empty_spoofed_and_replayed_messages_never_move_a_drive_at_rest(nodes, ros_node,
                                                                               spin_until):
    """Issue #12.4 with the three node processes: carriage at rest at 20 mm, lockstep.

    Injected on ``measurement`` and ``reference`` while the loop runs: stamp 0 with a valid
    carriage at 0 (a spoofed reset), empty messages, stale stamps, a replay of a measurement
    of the motion, a far-future stamp; references at stamp 0 and for the coming samples at
    0 mm, with points 1 ns apart and with a jerk beyond the limit. No reset, no profile
    restart, no stall, the carriage within one encoder count.
    """
    from builtin_interfaces.msg import Duration
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    truth: list = []
    measured: list = []
    state = {"controller": {}, "profile": {}, "plant": {}}
    ros_node.create_subscription(JointState, "ground_truth", truth.append, deep, raw=True)
    ros_node.create_subscription(JointState, "measurement", measured.append, deep, raw=True)
    for topic, key in (("controller_state", "controller"), ("profile_state", "profile"),
                       ("plant_state", "plant")):
        ros_node.create_subscription(
            DiagnosticArray, topic,
            lambda m, key=key: state[key].update(_values(m)),
            latched if key != "controller" else deep)
    pub_meas = ros_node.create_publisher(JointState, "measurement", deep)
    pub_ref = ros_node.create_publisher(JointTrajectory, "reference", deep)
    procs = [
        nodes.start("controller", launching.ros_args(params={"compensation": "injected"}),
                    name="controller"),
        nodes.start("reference_generator", launching.ros_args(params={
            "profile": "unidirectional", "distance": 0.02, "dwell_after": 0.1}),
            name="reference_generator"),
        nodes.start("plant_sim", launching.ros_args(params={"lockstep_timeout": 5.0}),
                    name="plant_sim"),
    ]
    for proc in procs:
        assert proc.wait_for_log(r"\]: ready", READY), nodes.logs()

    def last_truth():
        m = deserialize_message(truth[-1], JointState)
        return _ns(m.header.stamp) // TS_NS, m.position[2]

    assert spin_until(ros_node, lambda: state["profile"].get("state") == "done"
                      and len(truth) > 0, 60.0), (state, nodes.logs())
    k_done = round(float(state["profile"]["end_time"]) / 1e-3)   # by stamp: the test lags
    assert spin_until(ros_node, lambda: last_truth()[0] > k_done + 300, 30.0), nodes.logs()
    k0, x0 = last_truth()
    assert abs(x0 - 0.02) < 5e-6, x0                        # at rest at 20 mm
    assert spin_until(ros_node, lambda: "resets" in state["controller"]
                      and "rejected_stamps" in state["profile"]
                      and "lockstep_misses" in state["plant"], 10.0), state
    before = dict(state["controller"]), dict(state["profile"]), dict(state["plant"])
    assert before[0]["resets"] == "0" and before[1]["state"] == "done", before
    replay = measured[len(measured) // 4]                   # a sample of the motion
    n_truth = len(truth)

    def meas(ns, position=0.0, empty=False):
        msg = JointState() if empty else JointState(
            name=["motor", "carriage"], position=[NAN, position], velocity=[0.0, NAN])
        msg.header.stamp = _stamp(ns)
        pub_meas.publish(msg)

    def ref(ns, position=0.0, dt_ns=TS_NS, a1=0.0, empty=False):
        points = [] if empty else [
            JointTrajectoryPoint(positions=[position], velocities=[0.0], accelerations=[a],
                                 time_from_start=Duration(nanosec=t))
            for t, a in ((0, 0.0), (dt_ns, a1))]
        msg = JointTrajectory(joint_names=[] if empty else ["carriage"], points=points)
        msg.header.stamp = _stamp(ns)
        pub_ref.publish(msg)

    # One message at a time: a burst of more than the loop readers' depth (10) would push
    # the real samples out of the controller's queue (see the README, "Reliability").
    for _ in range(5):
        k = last_truth()[0]          # (lags the loop by what the test has not read yet)
        for inject in (
                lambda: meas(0),                                # a spoofed reset: at 0 mm
                lambda: meas(0, empty=True),                    # `ros2 topic pub ... "{}"`
                lambda: meas((k - 50) * TS_NS, position=0.019),  # stale
                lambda: pub_meas.publish(replay),               # replayed
                lambda: meas((k + 5000) * TS_NS),               # far future
                lambda: ref(0),                                 # stale, at 0 mm
                lambda: ref((k + 100) * TS_NS, empty=True),
                lambda: ref((k + 40) * TS_NS),                  # spoofed: a coming sample at 0 mm
                lambda: ref((k + 80) * TS_NS),
                lambda: ref((k + 150) * TS_NS, position=0.02, dt_ns=1),    # 1 ns apart
                lambda: ref((k + 160) * TS_NS, position=0.02, a1=2.0)):    # 2000 m/s^3
            inject()
            spin_until(ros_node, lambda: False, 0.01)
    k_end = last_truth()[0]
    assert spin_until(ros_node, lambda: last_truth()[0] > k_end + 300, 30.0), nodes.logs()
    after = dict(state["controller"]), dict(state["profile"]), dict(state["plant"])
    positions = np.array([deserialize_message(d, JointState).position[2]
                          for d in truth[n_truth:]])
    print(f"\nat rest at {x0 * 1e3:.6f} mm from sample {k0}; {len(positions)} samples after: "
          f"position {positions.min() * 1e3:.6f} .. {positions.max() * 1e3:.6f} mm; "
          f"controller rejected stamps {after[0]['rejected_stamps']}, references "
          f"{after[0]['rejected_references']}; generator rejected stamps "
          f"{after[1]['rejected_stamps']}; last: {after[0]['last_rejection']}")
    assert np.max(np.abs(positions - x0)) <= 1.25e-6
    assert after[0]["resets"] == "0", after[0]
    assert after[1]["state"] == "done" and after[1]["start_time"] == before[1]["start_time"]
    assert after[2]["lockstep_misses"] == before[2]["lockstep_misses"], after[2]   # no stall
    assert int(after[0]["rejected_stamps"]) >= 5 * 5 - 5     # (the replay may be a repeat)
    assert int(after[0]["rejected_references"]) >= 5 * 4     # stamp 0, empty, 1 ns, jerk
    assert int(after[1]["rejected_stamps"]) >= 5 * 3
    assert all(proc.running for proc in procs), nodes.logs()


@pytest.mark.ros
def test_services_answer_300_requests_in_flight(nodes, ros_node, spin_until):
    """Issue #12.6: 300 concurrent calls, 150 from one client and 150 from five, all answered.

    rclpy's default service QoS keeps 10 requests: the 11th of a burst was dropped without a
    word. Answered means a response each, success or a refusal that says why.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_srvs.srv import SetBool, Trigger

    controller = nodes.start("controller", [], name="controller")
    plant = nodes.start("plant_sim", launching.ros_args(params={"autostart": False}),
                        name="plant_sim")
    for proc in (controller, plant):
        assert proc.wait_for_log(r"\]: ready", READY), nodes.logs()
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    one = ros_node.create_client(SetBool, "controller/set_enable", qos_profile=deep)
    five = [ros_node.create_client(Trigger, "plant_sim/start", qos_profile=deep)
            for _ in range(5)]
    for client in (one, *five):
        assert client.wait_for_service(20.0), client.srv_name
    spin_until(ros_node, lambda: False, 0.5)      # the server has matched every client
    futures = [one.call_async(SetBool.Request(data=True)) for _ in range(150)]
    futures += [client.call_async(Trigger.Request()) for _ in range(30) for client in five]
    spin_until(ros_node, lambda: all(f.done() for f in futures), 30.0)
    answered = [f.result() for f in futures if f.done()]
    print(f"\n{len(answered)} of {len(futures)} answered")
    assert len(answered) == len(futures)
    assert all(r.success and r.message == "enable: true -> true" for r in answered[:150])
    starts = answered[150:]
    assert sum(r.success for r in starts) == 1          # one starts it, 149 are refused ...
    assert all("already running" in r.message for r in starts if not r.success)   # ... visibly


@pytest.mark.ros
def test_managed_nodes_step_and_command_only_while_active(nodes, ros_node, spin_until):
    """Issue #13.4: plant_sim and controller as lifecycle nodes, driven by service calls.

    Unconfigured: no loop topics. Configured (inactive): the topics, but no step, no command.
    The plant active, the controller not: the plant offers sample 0 and nobody answers.
    Both active: the loop runs. Plant deactivated in the motion: no more steps, 0 V held;
    activated again, the loop goes on. Controller deactivated: no more commands, the plant's
    watchdog zeroes the torque. Cleanup, then
    configure and activate again: a new run from sample 0. Shutdown ends the state machine.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    commands: list = []
    measurements: list = []
    plant: dict = {}
    ros_node.create_subscription(JointState, "command",
                                 lambda m: commands.append(_ns(m.header.stamp)), deep)
    ros_node.create_subscription(JointState, "measurement",
                                 lambda m: measurements.append(_ns(m.header.stamp)), deep)
    ros_node.create_subscription(DiagnosticArray, "plant_state",
                                 lambda m: plant.update(_values(m)), latched)
    procs = {
        "plant_sim": nodes.start("plant_sim", launching.ros_args(params={
            "autoactivate": False, "lockstep_timeout": 0.05}), name="plant_sim"),
        "controller": nodes.start("controller", launching.ros_args(params={
            "autoactivate": False}), name="controller"),
        "reference_generator": nodes.start("reference_generator", [],
                                           name="reference_generator"),
    }
    for name in ("plant_sim", "controller"):
        assert procs[name].wait_for_log("unconfigured: waiting", READY), nodes.logs()
    change = {name: ros_node.create_client(ChangeState, f"/{name}/change_state")
              for name in ("plant_sim", "controller")}
    get = {name: ros_node.create_client(GetState, f"/{name}/get_state") for name in change}

    def state(name: str) -> str:
        return _call(spin_until, ros_node, get[name], GetState.Request()).current_state.label

    def transition(name: str, transition_id: int) -> None:
        request = ChangeState.Request(transition=Transition(id=transition_id))
        assert _call(spin_until, ros_node, change[name], request).success, nodes.logs()

    # A service is "ready" once this side has matched it; the server may not have matched
    # this client's reply endpoints yet (discovery is not symmetric) and a request then goes
    # unanswered. get_state changes nothing: ask until each node has answered once.
    for client in get.values():
        assert client.wait_for_service(20.0), client.srv_name
        for _ in range(6):
            if spin_until(ros_node, client.call_async(GetState.Request()).done, 5.0):
                break
        else:
            raise AssertionError(f"{client.srv_name} never answered:\n{nodes.logs()}")
    assert state("plant_sim") == state("controller") == "unconfigured"
    assert ros_node.count_publishers("measurement") == 0
    assert ros_node.count_publishers("command") == 0
    for name in change:
        transition(name, Transition.TRANSITION_CONFIGURE)
    assert state("plant_sim") == state("controller") == "inactive"
    assert spin_until(ros_node, lambda: ros_node.count_publishers("measurement") == 1
                      and ros_node.count_publishers("command") == 1, 10.0)
    spin_until(ros_node, lambda: False, 0.5)
    assert not measurements and not commands
    # The plant active, the controller inactive: sample 0 offered, never answered.
    transition("plant_sim", Transition.TRANSITION_ACTIVATE)
    assert spin_until(ros_node, lambda: len(measurements) >= 3, 10.0), nodes.logs()
    spin_until(ros_node, lambda: False, 0.5)
    assert set(measurements) == {0} and not commands
    # Both active: the loop runs.
    transition("controller", Transition.TRANSITION_ACTIVATE)
    assert state("controller") == "active"
    assert spin_until(ros_node, lambda: len(commands) > 500, 30.0), nodes.logs()
    # Plant deactivated in the motion: no step, 0 V; activated again: the loop goes on.
    # (The test reads with a lag: what came after a transition is told by the stamps.)
    assert spin_until(ros_node, lambda: float(plant.get("u_held", 0.0)) != 0.0, 10.0), plant
    transition("plant_sim", Transition.TRANSITION_DEACTIVATE)
    assert state("plant_sim") == "inactive"
    assert spin_until(ros_node, lambda: plant.get("running") == "false"
                      and plant["watchdog"].startswith("inactive"), 5.0), plant
    assert float(plant["u_held"]) == 0.0, plant
    k_stop = int(plant["samples"])
    spin_until(ros_node, lambda: False, 1.0)
    assert max(measurements) == k_stop * TS_NS, (max(measurements), k_stop)
    assert int(plant["samples"]) == k_stop
    transition("plant_sim", Transition.TRANSITION_ACTIVATE)
    assert spin_until(ros_node, lambda: max(commands) > (k_stop + 300) * TS_NS, 30.0), \
        nodes.logs()
    # Controller deactivated: no command from then on; the watchdog zeroes the torque.
    transition("controller", Transition.TRANSITION_DEACTIVATE)
    assert spin_until(ros_node, lambda: plant.get("watchdog_tripped") == "true"
                      and float(plant["u_held"]) == 0.0, 10.0), plant
    k_trip = int(plant["samples"])
    spin_until(ros_node, lambda: False, 1.0)
    assert max(commands) < (k_trip - 4) * TS_NS, (max(commands), k_trip)   # 5 missed
    transition("plant_sim", Transition.TRANSITION_DEACTIVATE)
    # Cleanup: the endpoints go; configure and activate again: a new run from sample 0.
    transition("plant_sim", Transition.TRANSITION_CLEANUP)
    assert state("plant_sim") == "unconfigured"
    assert spin_until(ros_node, lambda: ros_node.count_publishers("measurement") == 0, 10.0)
    run = plant["run"]
    measurements.clear()
    commands.clear()
    for name in ("plant_sim", "controller"):
        transition(name, Transition.TRANSITION_CONFIGURE if name == "plant_sim"
                   else Transition.TRANSITION_ACTIVATE)
    transition("plant_sim", Transition.TRANSITION_ACTIVATE)
    assert spin_until(ros_node, lambda: len(commands) > 300, 30.0), nodes.logs()
    assert measurements[0] == 0 and plant["run"] != run
    for name in change:
        transition(name, Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert state(name) == "finalized"
    assert all(p.running for p in procs.values()), nodes.logs()


@pytest.mark.ros
@pytest.mark.slow
def test_managed_nodes_with_the_real_ros2_lifecycle_cli(nodes, ros_node, spin_until):
    """``ros2 lifecycle nodes/get/set`` (ros2cli jazzy) drive plant_sim and the controller."""
    import subprocess

    import ros2_cli

    # Installs ../shared/ros2_tools into the venv when the test runs (on a fresh clone it is
    # not there yet at collection), or skips with the reason where that folder is absent.
    ros2_cli.install_tools()

    from sensor_msgs.msg import JointState

    commands: list = []
    ros_node.create_subscription(JointState, "command",
                                 lambda m: commands.append(_ns(m.header.stamp)), 5000)
    plant = _plant_state(ros_node)
    for name, params in (("plant_sim", {"lockstep_timeout": 0.05}), ("controller", {})):
        proc = nodes.start(name, launching.ros_args(params={"autoactivate": False, **params}),
                           name=name)
        assert proc.wait_for_log("unconfigured: waiting", READY), proc.log_text()
    nodes.start("reference_generator", [], name="reference_generator")
    env = {**launching.ros_env(), "AMENT_PREFIX_PATH": str(BIN.parent)}

    def ros2(*args: str) -> str:
        """Run ``ros2 lifecycle ARGS``; again while its fresh participant misses the node."""
        for _ in range(5):
            done = subprocess.run([str(BIN / "ros2"), "lifecycle", *args, "--no-daemon",
                                   "--spin-time", "5"], env=env, capture_output=True,
                                  text=True, timeout=60)
            if "Node not found" not in done.stderr:
                break
        assert done.returncode == 0, (args, done.stdout, done.stderr)
        return done.stdout

    listed = []
    for _ in range(5):      # a fresh CLI participant discovers the graph within its spin time
        listed = ros2("nodes").split()
        if len(listed) == 2:
            break
    assert listed == ["/controller", "/plant_sim"]
    assert ros2("get", "/plant_sim").startswith("unconfigured [1]")
    for name in ("/plant_sim", "/controller"):
        for transition in ("configure", "activate"):
            assert "Transitioning successful" in ros2("set", name, transition)
        assert ros2("get", name).startswith("active [3]")
    assert spin_until(ros_node, lambda: len(commands) > 300, 30.0), nodes.logs()
    assert "Transitioning successful" in ros2("set", "/controller", "deactivate")
    assert ros2("get", "/controller").startswith("inactive [2]")
    # Nothing commanded after: the plant misses 5 samples, trips and waits (test reads lag).
    assert spin_until(ros_node, lambda: plant.get("watchdog_tripped") == "true", 20.0), plant
    k_trip = int(plant["samples"])
    spin_until(ros_node, lambda: False, 1.0)
    assert max(commands) < (k_trip - 4) * TS_NS, (max(commands), k_trip)

# -- ROS: the plant ---------------------------------------------------------------------------

def _plant_state(ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    state: dict = {}
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    ros_node.create_subscription(DiagnosticArray, "plant_state",
                                 lambda m: state.update(_values(m)), latched)
    return state


@pytest.mark.ros
def test_plant_counts_invalid_commands_and_keeps_the_held_one(nodes, ros_node, spin_until):
    """Realtime: commands reach the validation (test_plant_loop.py has every case) and count.

    The watchdog's wiring is tested with real controllers (lockstep:
    test_managed_nodes_step_and_command_only_while_active; realtime, with the re-sync:
    test_killed_controller_trips_the_watchdog_and_a_new_one_resyncs); its rules, holding a
    missed command and the re-sync window in test_plant_loop.py.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    plant = nodes.start("plant_sim", launching.ros_args(params={"timing_mode": "realtime"}),
                        name="plant_sim")
    assert plant.wait_for_log(r"\]: ready", READY), plant.log_text()
    state = _plant_state(ros_node)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = ros_node.create_publisher(JointState, "command", qos)
    latest = {"ns": 0, "torque": None}

    def on_meas(msg):
        latest["ns"] = _ns(msg.header.stamp)
        cmd = JointState(name=["motor"], effort=[2.0])
        cmd.header.stamp = msg.header.stamp
        pub.publish(cmd)

    ros_node.create_subscription(JointState, "measurement", on_meas, qos)
    ros_node.create_subscription(JointState, "ground_truth",
                                 lambda m: latest.update(torque=m.effort[0]), qos)
    assert spin_until(ros_node, lambda: state.get("running") == "true"
                      and float(state.get("u_held", 0)) == 2.0, 20.0), state
    for bad in ([NAN], [INF], [50.0]):
        cmd = JointState(name=["motor"], effort=bad)
        cmd.header.stamp = _stamp(latest["ns"])
        pub.publish(cmd)
    for name, effort in ((["screw"], [1.0]), (["motor", "x"], [1.0])):
        pub.publish(JointState(name=name, effort=effort))
    assert spin_until(ros_node, lambda: state.get("invalid_commands") == "5", 5.0), state
    # (0 V if the test node itself was more than command_timeout late meanwhile)
    assert float(state["u_held"]) in (2.0, 0.0) and plant.running
    assert latest["torque"] > 0.0


@pytest.mark.ros
@pytest.mark.slow
def test_killed_controller_trips_the_watchdog_and_a_new_one_resyncs(nodes, ros_node,
                                                                    spin_until):
    """Issue #5 with the real controller: SIGKILL it, the watchdog trips, a new one takes over.

    Realtime plant (the watchdog runs on wall time; default ``command_timeout``), reference
    generator and controller as processes. The drive rests at the hold position (profile not
    started), where the controller's command is exactly 0 V however late it comes: with the
    commands a sample or more late (realtime on a loaded 2-core machine) the loop cannot hold
    a moving or noisy carriage steadily, so at rest is where a jump at the hand-over would
    show, in the commands, the motor torque and the carriage position.

    On a busy machine the plant may trip now and then while the controller lives (a command
    more than ``command_timeout`` late); the crash must hit the plant in control, so the kill
    is checked against the plant's log and repeated with a fresh controller if it was not.
    """
    import re

    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    raw: dict[str, list] = {"command": [], "ground_truth": [], "controller_state": []}
    subs = [ros_node.create_subscription(JointState, name, raw[name].append, deep, raw=True)
            for name in ("command", "ground_truth")]
    history: list = []       # every plant_state: (sample index, values)
    ros_node.create_subscription(
        DiagnosticArray, "plant_state",
        lambda m: history.append((_ns(m.header.stamp) // TS_NS, _values(m))), latched)
    start = ros_node.create_client(Trigger, "plant_sim/start")
    # Ideal sensors: the drive at rest is then exactly quiet (no tacho noise in the command).
    plant = nodes.start("plant_sim", launching.ros_args(params={
        "timing_mode": "realtime", "autostart": False, **IDEAL_SENSORS}), name="plant_sim")
    generator = nodes.start("reference_generator", launching.ros_args(
        params={"autostart": False}), name="reference_generator")

    def new_controller(name: str):
        return nodes.start("controller", launching.ros_args(
            params={"compensation": "injected"}), name=name)

    controller = new_controller("controller")
    for proc in (plant, generator, controller):
        assert proc.wait_for_log(r"\]: ready", READY), nodes.logs()

    def connected() -> bool:
        return (ros_node.count_subscribers("measurement") >= 2
                and ros_node.count_subscribers("reference") >= 1
                and ros_node.count_subscribers("command") >= 2
                and all(sub.get_publisher_count() >= 1 for sub in subs)
                and start.service_is_ready())

    assert spin_until(ros_node, connected, 30.0), nodes.logs()
    for name in ("plant_sim", "reference_generator", "controller"):   # each has seen us
        future = AsyncParameterClient(ros_node, name).get_parameters(["use_sim_time"])
        assert spin_until(ros_node, future.done, 10.0), name
    assert _call(spin_until, ros_node, start, Trigger.Request()).success

    def truth() -> dict:
        """Sample index -> (motor torque N m, carriage position m), of what arrived."""
        out = {}
        for data in raw["ground_truth"]:
            m = deserialize_message(data, JointState)
            out[_ns(m.header.stamp) // TS_NS] = (m.effort[0], m.position[2])
        return out

    def commands() -> dict:
        """Sample index -> u_servo of the commands that arrived."""
        return {_ns(m.header.stamp) // TS_NS: m.effort[0]
                for m in (deserialize_message(d, JointState) for d in raw["command"])}

    watchdog_log = re.compile(r"\[(\d+\.\d+)\] \[plant_sim\]: (?:command watchdog at sample "
                              r"(\d+)|command for the current sample (\d+) again)")

    def events() -> list:
        """(system time s, 'trip' | 'resume', sample) of the plant's watchdog log lines."""
        return [(float(t), "trip" if trip else "resume", int(trip or resume))
                for t, trip, resume in watchdog_log.findall(plant.log_text())]

    def in_control() -> bool:
        """Return whether the plant's watchdog is not tripped (by its log)."""
        log = events()
        return not log or log[-1][1] == "resume"

    def trip(count: int) -> tuple | None:
        """(sample, values) of the plant_state that reported trip number ``count``."""
        return next(((k, v) for k, v in history if int(v["watchdog_trips"]) == count), None)

    # 1. The loop runs: samples grow, the controller's commands arrive, the watchdog is ok;
    # 2. the controller crashes (nothing sent on the way out) while the plant is in control.
    for attempt in range(3):
        arrived = len(raw["command"])
        assert spin_until(ros_node, lambda: len(raw["command"]) >= arrived + 300
                          and len(history) >= 2 and int(history[-1][1]["samples"])
                          > int(history[-2][1]["samples"]) > 0 and in_control(), 30.0), \
            (history[-1:], nodes.logs())
        state = history[-1][1]
        killed = time.time()
        assert controller.kill() == -signal.SIGKILL
        # The plant reports a trip at once; its log is complete once a plant_state 300
        # samples later has come.
        assert spin_until(ros_node, lambda: history[-1][1]["watchdog_tripped"] == "true",
                          5.0), history[-1]
        k_seen = history[-1][0]
        assert spin_until(ros_node, lambda: history[-1][0] > k_seen + 300, 5.0), history[-1]
        before = [e for e in events() if e[0] < killed]
        if not before or before[-1][1] == "resume":
            break
        print(f"attempt {attempt}: the plant was tripped (sample {before[-1][2]}) when the "
              "controller was killed; again with a new controller")
        controller = new_controller(f"controller_{attempt}")
        assert controller.wait_for_log(r"\]: ready", READY), controller.log_text()
    else:
        pytest.fail(f"the plant was never in control when a controller was killed:\n"
                    f"{nodes.logs()}")
    assert state["running"] == "true" and state["timing_mode"] == "realtime", state
    timeout = float(state["command_timeout"])
    trips = sum(1 for e in before if e[1] == "trip")
    assert trip(trips + 1) is not None, history[-1]
    k_crash, crash = trip(trips + 1)
    delay = float(crash["watchdog_trip_delay"])
    assert crash["watchdog_tripped"] == "true" and float(crash["u_held"]) == 0.0, crash
    # It stays tripped (commands still queued may resume it for a moment).
    state = history[-1][1]
    assert state["watchdog_tripped"] == "true" and float(state["u_held"]) == 0.0, state
    k_trip, _ = trip(int(state["watchdog_trips"]))
    old = commands()
    assert max(old) <= k_crash, (max(old), k_crash)    # a dead controller answers nothing
    u_old = np.array([old[k] for k in sorted(old)])
    normal_u, normal_du = np.max(np.abs(u_old)), np.max(np.abs(np.diff(u_old)))
    late = [f"{k}: {float(v['watchdog_trip_delay']) * 1e3:.2f}"
            for k, v in (trip(c) for c in range(trips + 2, int(state["watchdog_trips"]) + 1))]
    print(f"\nnormal operation: {len(old)} commands received, {trips} trip(s) while alive, "
          f"{state['late_commands']} late (latency p50 "
          f"{float(state.get('latency_p50', 'nan')) * 1e3:.1f} ms); max |u| {normal_u:.3g} V, "
          f"max |du| {normal_du:.3g} V\ncrash trip at sample {k_crash} (last command "
          f"received answered {max(old)}): watchdog_trip_delay {delay * 1e3:.2f} ms, "
          f"command_timeout {timeout * 1e3:g} ms; trips after it (sample: ms) {late}")
    # It cannot trip before command_timeout. It checks once per sample, so it trips within
    # Ts after that if its timer is on time. Allow the tick 4 ms late: the plant may wait
    # for the callback it is in (0.3-0.9 ms of CPU each) and, on two cores shared with the
    # other node processes and the test, for two or so other tasks' scheduler slices (1.5 ms
    # each on 2 CPUs). A plant stalled longer than that fails here (see the report).
    assert timeout < delay < timeout + 0.001 + 0.004, (delay, timeout)

    # 3. A new controller process joins the running plant and resumes control.
    ros_node.create_subscription(DiagnosticArray, "controller_state",
                                 raw["controller_state"].append, deep, raw=True)
    new = new_controller("controller_new")
    assert new.wait_for_log(r"\]: ready", READY), new.log_text()

    def resumed() -> int | None:
        later = [k for _, kind, k in events() if kind == "resume" and k > k_trip]
        return later[0] if later else None

    assert spin_until(ros_node, lambda: resumed() is not None, 30.0), nodes.logs()
    k_resume = resumed()
    assert spin_until(ros_node, lambda: any(k > k_resume and v["watchdog_tripped"] == "false"
                                            for k, v in history), 10.0), history[-1]
    assert spin_until(ros_node, lambda: len(raw["command"]) >= len(old) + 300
                      and len(raw["ground_truth"]) > k_resume + 300, 20.0), nodes.logs()
    fresh = {k: u for k, u in commands().items() if k > k_crash}
    u_new = np.array([0.0] + [fresh[k] for k in sorted(fresh)][:300])  # 0 V while tripped
    states = [_values(deserialize_message(d, DiagnosticArray))
              for d in raw["controller_state"]]
    assert states, new.log_text()
    gt = truth()
    window = [k for k in range(k_crash - 200, k_resume + 300) if k in gt]
    tau = np.array([gt[k][0] for k in window])
    x = np.array([gt[k][1] for k in window])
    print(f"new controller: plant resumed at sample {k_resume} ({k_resume - k_trip} after the "
          f"last trip), first command received answered {min(fresh)}; first controller_state "
          f"received: samples {states[0]['samples']}, resyncs {states[0]['resyncs']}; first "
          f"{len(u_new) - 1} commands: max |u| {np.max(np.abs(u_new)):.3g} V, max |du| "
          f"{np.max(np.abs(np.diff(u_new))):.3g} V; {len(window)} of the "
          f"{k_resume + 500 - k_crash} samples {k_crash - 200}..{k_resume + 299}: max |motor "
          f"torque| {np.max(np.abs(tau)):.3g} N m, carriage position spread "
          f"{np.ptp(x) * 1e6:.3f} um")
    # It started from the measurement: joining a running plant (stamp not 0) is a resync.
    assert int(states[0]["resyncs"]) >= 1 and states[0]["resets"] == "0", states[0]
    assert all(s["safe_stop"] == "false" for s in states), states[-1]
    # No jump: its commands stay within what the controller commanded in normal operation
    # (1 uV of numerical slack) ...
    assert np.max(np.abs(u_new)) <= normal_u + 1e-6
    assert np.max(np.abs(np.diff(u_new))) <= normal_du + 1e-6
    # ... and so does what the plant applied: zero torque through the crash, the trip and
    # the hand-over (the current loop's lag keeps any applied command visible for samples),
    # and the carriage stays within one encoder count.
    for k in (*range(k_crash, k_crash + 6), *range(k_resume, k_resume + 20)):
        assert k in gt, f"ground_truth of sample {k} did not arrive"
    assert np.max(np.abs(tau)) < 1e-9, tau
    assert np.ptp(x) <= 1.25e-6
    assert plant.running and new.running, nodes.logs()


@pytest.mark.ros
def test_lost_measurements_through_ros_equal_the_offline_run(nodes, ros_node, spin_until):
    """fault.drop_measurement_fraction 0.1 in lockstep: the loop goes on, equal to offline."""
    from test_ros_graph import Drive

    setup = scenario.Setup.load()
    profile = setup.profile("reversal")
    off = scenario.run(setup.plant, setup.build_controller("injected"), profile,
                       lost=scenario.measurement_drops(0.1, 7))
    n = len(off["time"])
    drive = Drive(nodes, ros_node, compensation="injected",
                  plant={"fault.drop_measurement_fraction": 0.1, "fault.seed": 7})
    drive.wait_ready(spin_until)
    drive.start(spin_until)
    lost = scenario.measurement_drops(0.1, 7)
    answered = sum(1 for k in range(n) if not lost(k))
    drive.wait_samples(spin_until, answered)
    spin_until(ros_node, lambda: len(drive.raw["ground_truth"]) >= n, 30.0)
    truths = drive.messages("ground_truth")[:n]
    position = np.array([m.position[2] for m in truths])
    assert np.array_equal(position, off["position"][:len(position)])
    states = drive.states()
    last = states[-1]
    k_last = round(last["stamp"] / TS_NS)
    assert int(last["missing_samples"]) == sum(1 for k in range(k_last + 1) if lost(k)), last
    assert spin_until(ros_node, lambda: drive.plant_state is not None
                      and int(drive.plant_state["dropped_measurements"]) >= n - answered, 5.0)
    assert drive.plant_state["lockstep_misses"] == "0", drive.plant_state
    err = np.array([float(s["position_error"]) for s in states])
    assert np.all(np.isfinite(err)) and np.max(np.abs(err)) < 1e-4


# -- ROS: parameters, services, shutdown -------------------------------------------------------

def test_plausible_limits_follow_from_the_plant():
    """Issue #12.7: the load force the motor holds and the acceleration the drive reaches.

    The defaults against config/reference.yaml's sizing (1.23 m/s^2, from rounded figures),
    and both move with the drive's parameters.
    """
    from emps_control.config import load_plant_params

    p = load_plant_params()
    assert p.max_load_force == pytest.approx(0.1575 / (0.004 / (2 * math.pi)))   # 247 N
    assert p.max_acceleration == pytest.approx(1.23, abs=0.02)
    assert p.replace(**{"amplifier.gain": 2 * p.amp_gain}).max_load_force \
        == pytest.approx(2 * p.max_load_force)
    heavier = p.replace(**{"carriage.mass": 50.0})
    assert heavier.max_acceleration < 0.8 * p.max_acceleration     # m i^2 adds 2e-5 kg m^2
    wheel = p.replace(**{"friction_wheel.engaged": True})      # more break-away torque
    assert wheel.max_acceleration < p.max_acceleration


@pytest.mark.ros
def test_parameter_ranges_are_derived_from_the_plant(nodes, ros_node, spin_until):
    """Issue #12.7 through ROS: declared ranges from the drive, absurd values refused.

    ``disturbance.step_force`` within 4x the load force the motor holds, ``peak_acceleration``
    within what the drive reaches, the initial break-away torques within the motor's torque;
    at start-up too (the node does not start, and says why).
    """
    from rcl_interfaces.srv import DescribeParameters

    from emps_control.config import load_plant_params

    plant = load_plant_params()
    force, accel, torque = (4 * plant.max_load_force, plant.max_acceleration,
                            plant.max_motor_torque)
    procs = {name: nodes.start(name, launching.ros_args(params=params), name=name)
             for name, params in (("controller", {}), ("reference_generator", {}),
                                  ("plant_sim", {"autostart": False}))}
    for proc in procs.values():
        assert proc.wait_for_log(r"\]: ready", READY), proc.log_text()
    cases = {   # parameter: (range it must declare, refused, accepted)
        "plant_sim": {"disturbance.step_force": ((-force, force), (1e6, -1.01 * force),
                                                 (0.99 * force, -1.6 * plant.max_load_force))},
        "reference_generator": {"peak_acceleration": ((0.0, accel), (1000.0, 1.01 * accel),
                                                      (0.99 * accel,))},
        "controller": {"friction_model.ms_pos_init": ((0.0, torque), (10.0, 1.01 * torque),
                                                      (0.99 * torque,)),
                       "friction_model.ms_neg_init": ((-torque, 0.0), (-10.0,),
                                                      (-0.99 * torque,))},
    }
    for name, parameters in cases.items():
        client = _client(ros_node, f"/{name}")
        describe = ros_node.create_client(DescribeParameters, f"/{name}/describe_parameters")
        response = _call(spin_until, ros_node, describe,
                         DescribeParameters.Request(names=list(parameters)))
        for descriptor, (parameter, (declared, refused, accepted)) in zip(
                response.descriptors, parameters.items()):
            span = descriptor.floating_point_range[0]
            assert (span.from_value, span.to_value) == pytest.approx(declared), parameter
            for value in refused:
                result = _set(spin_until, ros_node, client, parameter, value)
                assert not result.successful and result.reason, (parameter, value)
            for value in accepted:
                assert _set(spin_until, ros_node, client, parameter, value).successful, \
                    (parameter, value)
    # At start-up: a clear error, exit code 1.
    for name, params in (("plant_sim", {"disturbance.step_force": 1e6}),
                         ("reference_generator", {"peak_acceleration": 1000.0}),
                         ("controller", {"friction_model.ms_pos_init": 10.0})):
        proc = nodes.start(name, launching.ros_args(params=params), name=f"{name}_absurd")
        assert proc.wait(60.0) == 1, proc.log_text()
        assert "cannot start" in proc.log_text(), proc.log_text()

@pytest.mark.ros
def test_bad_parameters_and_senseless_service_calls_are_refused(nodes, ros_node, spin_until):
    """Out-of-range and wrong-type values are refused with a reason, the old value stays."""
    from std_srvs.srv import SetBool, Trigger

    procs = {name: nodes.start(name, launching.ros_args(params=params), name=name)
             for name, params in (("controller", {}), ("reference_generator", {}),
                                  ("plant_sim", {"autostart": False}))}
    for name, proc in procs.items():
        assert proc.wait_for_log(r"\]: ready", READY), proc.log_text()
    cases = {
        "controller": [("limits.travel", -1.0), ("limits.travel", "far"),
                       ("limits.max_prediction_samples", 2.5),
                       ("disturbance_bandwidth_scale", math.inf),
                       ("compensation", 3), ("friction_model.enable", "yes")],
        "reference_generator": [("distance", -0.1), ("peak_velocity", "fast"),
                                ("autostart", 1)],
        "plant_sim": [("lockstep_timeout", 0.0), ("command_timeout", -1.0),
                      ("fault.drop_measurement_fraction", 1.5),
                      ("fault.drop_measurement_fraction", 1.0),   # would never return
                      ("disturbance.step_force", "big"), ("lockstep_timeout", math.nan)],
    }
    for name, changes in cases.items():
        client = _client(ros_node, f"/{name}")
        for parameter, value in changes:
            before = _get(spin_until, ros_node, client, parameter)
            result = _set(spin_until, ros_node, client, parameter, value)
            assert not result.successful and result.reason, (name, parameter, value)
            after = _get(spin_until, ros_node, client, parameter)
            assert after == before or (isinstance(before, float) and math.isnan(before)), \
                (name, parameter, value, before, after)
        assert procs[name].running, procs[name].log_text()
    controller = _client(ros_node, "/controller")
    assert _set(spin_until, ros_node, controller, "limits.travel", 0.4).successful
    # Service calls in a state where they make no sense: success false with a message.
    enable = ros_node.create_client(SetBool, "/controller/set_enable")
    adapt = ros_node.create_client(SetBool, "/controller/set_adapt")
    assert _call(spin_until, ros_node, enable, SetBool.Request(data=False)).success
    response = _call(spin_until, ros_node, adapt, SetBool.Request(data=True))
    assert not response.success and "disabled" in response.message, response.message
    assert _get(spin_until, ros_node, controller, "friction_model.adapt") is False
    start = ros_node.create_client(Trigger, "/plant_sim/start")
    assert _call(spin_until, ros_node, start, Trigger.Request()).success
    response = _call(spin_until, ros_node, start, Trigger.Request())
    assert not response.success and "already running" in response.message


@pytest.mark.ros
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_every_executable_exits_cleanly_within_a_second(nodes, tmp_path, sig):
    """Each executable, idle, exits with code 0 within 1 s of the signal, leaving nothing."""
    for name in ("plant_sim", "reference_generator", "controller", "recorder"):
        params = {"output_dir": str(tmp_path / f"bag_{name}")} if name == "recorder" else {}
        proc = nodes.start(name, launching.ros_args(params=params), name=name)
        assert proc.wait_for_log(r"\]: ready|recording to", READY), proc.log_text()
        threads = len(os.listdir(f"/proc/{proc.pid}/task"))
        sent = time.monotonic()
        proc.send_signal(sig)
        code = proc.wait(timeout=5.0)
        elapsed = time.monotonic() - sent
        assert code == 0, f"{name}: exit code {code}\n{proc.log_text()}"
        assert elapsed < 1.0, f"{name} took {elapsed:.2f} s"
        with pytest.raises(ProcessLookupError):
            os.killpg(proc.pid, 0)              # nothing left in its process group
        print(f"{name}: {threads} threads, exited {elapsed * 1e3:.0f} ms after {sig.name}")


STUCK_NODE = """
import signal, sys, time
from rclpy.node import Node
from emps_control.nodes.process import run_node

def stuck_in_spin(node):
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # as if the spin loop never returned
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    node.get_logger().info("ready")
    while True:
        time.sleep(0.01)

sys.exit(run_node(lambda: Node("stuck"), "stuck", (), spin=stuck_in_spin))
"""


GC_NODE = """
import gc, sys
from emps_control.nodes.controller_node import ControllerNode
from emps_control.nodes.process import run_node

def report(node):
    print(f"frozen {gc.get_freeze_count()} tracked {len(gc.get_objects())}", flush=True)
    return 0

sys.exit(run_node(ControllerNode, "controller", (), spin=report))
"""


@pytest.mark.ros
def test_a_started_node_keeps_its_start_up_heap_out_of_the_garbage_collector(nodes):
    """What start-up built is frozen: a full collection no longer walks it (30-40 ms each)."""
    proc = nodes.start(sys.executable, ["-c", GC_NODE], name="gc_node")
    assert proc.wait(READY) == 0, proc.log_text()
    match = re.search(r"frozen (\d+) tracked (\d+)", proc.log_text())
    assert match, proc.log_text()
    frozen, tracked = int(match[1]), int(match[2])
    assert frozen > 50_000 and tracked < frozen / 10, (frozen, tracked)


@pytest.mark.ros
def test_a_node_that_does_not_stop_logs_its_stacks_before_sigkill(nodes):
    """``NodeProcess.stop`` asks a node that ignored SIGINT and SIGTERM where it is stuck.

    Every node registers a stack dump on ``launching.STACK_DUMP_SIGNAL``; the launcher sends it
    before SIGKILL, so the log of a node killed at shutdown says which call it was stuck in.
    """
    proc = nodes.start(sys.executable, ["-c", STUCK_NODE], name="stuck")
    assert proc.wait_for_log(r"\]: ready", READY), proc.log_text()
    started = time.monotonic()
    code = proc.stop(timeout=0.5)
    elapsed = time.monotonic() - started
    log = proc.log_text()
    assert code == -signal.SIGKILL, log
    assert 1.0 <= elapsed < 1.0 + launching.STACK_DUMP_WAIT + 1.0, elapsed
    assert "most recent call first" in log and "in stuck_in_spin" in log, log


@pytest.mark.ros
def test_nodes_use_no_shared_memory_transport(nodes, ros_node, spin_until):
    """Issue #12.5: with ``launching.ros_env`` no node maps a Fast DDS shared-memory segment.

    A peer killed while it held its shared-memory port's mutex froze every writer to it; the
    package's profile (config/fastdds_udp.xml) leaves UDP on 127.0.0.1 only. Fast DDS's
    default (here: the profile removed) maps the segments, so the check tells the two apart.
    """
    import pathlib

    def segments(proc) -> list:
        maps = pathlib.Path(f"/proc/{proc.pid}/maps").read_text().splitlines()
        return sorted({line.split()[-1] for line in maps if "/dev/shm/fastrtps" in line})

    plant = nodes.start("plant_sim", [], name="plant_sim")
    controller = nodes.start("controller", [], name="controller")
    generator = nodes.start("reference_generator", [], name="reference_generator")
    for proc in (plant, controller, generator):
        assert proc.wait_for_log(r"\]: ready", READY), proc.log_text()
    assert plant.wait_for_log("started at", 30.0), nodes.logs()      # the loop runs over UDP
    assert [segments(p) for p in (plant, controller, generator)] == [[], [], []]
    env = dict(nodes.env)
    env.pop("FASTRTPS_DEFAULT_PROFILES_FILE")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    with launching.node_group(env=env, log_dir=pathlib.Path(plant.log_path).parent / "shm") \
            as group:
        default = group.start("plant_sim", [], name="plant_shm")
        assert default.wait_for_log(r"\]: ready", READY), default.log_text()
        assert segments(default), "Fast DDS's default maps shared memory: the check is void"

STALLING_PLANT = """
import sys, time
from sensor_msgs.msg import JointState
from emps_control.nodes.parameters import NodeStartError
from emps_control.nodes.process import run_node
from emps_control.nodes.qos import LOOP_QOS, LOOP_READ_QOS
from emps_control.nodes.plant_node import PlantSimNode

class Stalling(PlantSimNode):
    def __init__(self):
        super().__init__()
        # Its own controller (0 V for every sample): the realtime clock runs from an answer.
        answer = self.create_publisher(JointState, "command", LOOP_QOS)
        self.create_subscription(JointState, "measurement", lambda m: answer.publish(
            JointState(header=m.header, name=["motor"], effort=[0.0])), LOOP_READ_QOS)
        self.create_timer(1.0, self.stall)

    def stall(self):
        self.get_logger().info("stalling")
        time.sleep(10.0)      # as a publish blocked in the middleware

sys.exit(run_node(Stalling, "plant_sim", (NodeStartError,)))
"""


@pytest.mark.ros
def test_a_stalled_realtime_plant_ends_with_its_stacks(nodes):
    """Issue #12.5: a main loop stalled for ``stall_timeout`` ends the plant, loudly.

    The stall stands for a publish blocked in the middleware with the GIL held; the guard is
    faulthandler's C timer, so it fires although no Python code of the process runs.
    """
    proc = nodes.start(sys.executable, ["-c", STALLING_PLANT, *launching.ros_args(params={
        "timing_mode": "realtime", "stall_timeout": 0.2})], name="plant_sim")
    assert proc.wait_for_log(r"\]: stalling", READY), proc.log_text()
    stalled = time.monotonic()
    code = proc.wait(5.0)
    elapsed = time.monotonic() - stalled
    log = proc.log_text()
    print(f"stalled plant ended {elapsed * 1e3:.0f} ms after the stall was seen in its log")
    assert code == 1, log
    assert elapsed < 0.2 + 1.0, elapsed       # the guard, not the end of the 10 s stall
    assert "Timeout (0:00:00.2" in log and "in stall" in log, log

@pytest.mark.ros
def test_a_node_that_crashes_logs_its_stacks(nodes):
    """A fatal signal (here SIGABRT, as a C++ ``abort()`` in the middleware) logs the stacks."""
    proc = nodes.start(sys.executable, ["-c", STUCK_NODE], name="crashing")
    assert proc.wait_for_log(r"\]: ready", READY), proc.log_text()
    os.kill(proc.pid, signal.SIGABRT)
    assert proc.wait(10.0) == -signal.SIGABRT
    log = proc.log_text()
    assert "Fatal Python error: Aborted" in log and "in stuck_in_spin" in log, log


@pytest.mark.ros
def test_a_stopped_node_leaves_the_graph_at_once(nodes, ros_node, spin_until):
    """Its node and endpoints are gone from a peer's graph right after it exits.

    Each node process keeps its DDS participant to the end (``nodes.process._keep_participant``):
    only a hidden node, with no endpoints but discovery's, stays until its lease ends.
    """
    namespace = "/leaving"      # apart from the other tests' (and killed nodes') leftovers
    proc = nodes.start("controller", launching.ros_args(namespace=namespace), name="controller")
    assert proc.wait_for_log(r"\]: ready", READY), proc.log_text()

    def graph():
        names = {name for name, ns in ros_node.get_node_names_and_namespaces() if ns == namespace}
        subscribers = {info.node_name for info in
                       ros_node.get_subscriptions_info_by_topic(f"{namespace}/measurement")}
        return names, subscribers

    assert spin_until(ros_node, lambda: graph() == ({"controller", "_controller_exit"},
                                                    {"controller"}), 20)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(5.0) == 0, proc.log_text()
    gone = time.monotonic()
    assert spin_until(ros_node, lambda: "controller" not in graph()[0] and not graph()[1], 2.0)
    print(f"controller left the graph {time.monotonic() - gone:.3f} s after its exit")


SIGINT_IN_START_UP = """
import os, signal, sys, time
from rclpy.node import Node
from emps_control.nodes.process import run_node

class SlowToStart(Node):
    def __init__(self):
        super().__init__("slow_to_start")
        os.kill(os.getpid(), signal.SIGINT)       # Ctrl-C while the node is being built
        time.sleep(0.3)
        print("start-up went on", flush=True)

sys.exit(run_node(SlowToStart, "slow_to_start", ()))
"""


@pytest.mark.ros
def test_ctrl_c_during_start_up_ends_the_node_cleanly(nodes):
    """After rclpy.init a SIGINT shuts the context down and the node ends with 0, no traceback.

    No KeyboardInterrupt is raised wherever start-up is at that moment: it used to land in
    run_node's own error handling (after an rclpy call failed on the shut-down context) and end
    the node with a traceback and -SIGINT (seen in a stress run).
    """
    proc = nodes.start(sys.executable, ["-c", SIGINT_IN_START_UP], name="slow_to_start")
    assert proc.wait(30.0) == 0, proc.log_text()
    log = proc.log_text()
    assert "start-up went on" in log and "Traceback" not in log, log
