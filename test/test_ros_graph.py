"""The ROS graph (plant_sim, reference_generator, controller) against the offline closed loop.

Real rclpy and Fast DDS: every node runs in its own process, started from the console scripts
next to this interpreter (``make install``) by :mod:`emps_control.launching`, in the pytest
process's own ``ROS_DOMAIN_ID`` with discovery on localhost (``test/conftest.py``). A test-side
node collects ``command``, ``ground_truth`` and ``controller_state`` (raw, deserialised after
the run so the collector keeps up with the loop) and compares every sample with
``scenario.run`` of the same scenario and compensation: in lockstep they must be bit-identical.
"""

from __future__ import annotations

import math
import pathlib
import signal
import sys
import time
from functools import lru_cache

import numpy as np
import pytest

from emps_control import compensation as comp
from emps_control import launching, scenario
from emps_control.config import config_file
from emps_control.nodes.stamps import ns_of

pytestmark = pytest.mark.ros

BIN = pathlib.Path(sys.executable).parent
EXECUTABLES = ("plant_sim", "reference_generator", "controller")
TS_NS = 1_000_000
READY_TIMEOUT = 60.0      # s, import + design on a loaded machine
RUN_TIMEOUT = 60.0        # s, for a whole lockstep run to arrive
STEP_150 = {"disturbance.step_force": 150.0, "disturbance.step_time": 0.01}


@pytest.fixture(autouse=True)
def _executables():
    missing = [name for name in EXECUTABLES if not (BIN / name).is_file()]
    if missing:
        pytest.fail(f"console scripts {missing} missing next to {sys.executable}: make install")


# -- offline side ----------------------------------------------------------------------------

@lru_cache(maxsize=None)
def offline(name: str, compensation: str, switch: tuple | None = None,
            ideal_sensors: bool = False) -> dict:
    """``scenario.run`` of a scenario, optionally with a compensation switch at sample k."""
    setup = scenario.Setup.load()
    if ideal_sensors:
        setup.plant = setup.plant.replace(**{"tacho.noise_std": 0.0, "tacho.adc_bits": 0})
    controller = setup.build_controller(compensation)
    profile = setup.profile(name)
    source = profile
    if switch is not None:
        source = _SwitchAt(profile, controller, *switch)
    data = scenario.run(setup.plant, controller, source, scenario.load_force_of(name))
    data["metrics"] = scenario.metrics(name, profile, data, setup.plant.encoder_resolution)
    return data


class _SwitchAt:
    """A profile that calls ``set_compensation`` just before the controller step of sample k."""

    def __init__(self, profile, controller, k: int, name: str):
        self.profile, self.controller, self.k, self.name = profile, controller, k, name
        self.duration = profile.duration

    def sample(self, t: float):
        if round(t / self.profile.sample_period) == self.k:
            self.controller.set_compensation(self.name)
        return self.profile.sample(t)


# -- ROS side --------------------------------------------------------------------------------

def _topic(ns: str, name: str) -> str:
    return f"{ns}/{name}"


def _values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


class Drive:
    """One drive's three processes and the test node's subscriptions and clients for it."""

    def __init__(self, nodes, node, ns: str = "", compensation: str = "injected",
                 profile: str = "reversal", plant: dict | None = None,
                 controller: dict | None = None, reference: dict | None = None,
                 param_files: bool = False, autostart: bool = False):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_srvs.srv import SetBool, Trigger

        self.ns, self.node = ns, node
        remaps = {"/clock": "clock"} if ns else None

        def args(section: str, params: dict) -> list:
            files = [config_file(section)] if param_files else []
            return launching.ros_args(namespace=ns or None, params=params, remaps=remaps,
                                      param_files=files)

        ref_params = {"profile": profile, "use_sim_time": True, **(reference or {})}
        ctl_params = {"compensation": compensation, "use_sim_time": True, **(controller or {})}
        plant_params = {"autostart": autostart, "lockstep_timeout": 5.0, **(plant or {})}
        # Subscribe first: the nodes' publishers match the test's readers while starting up.
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.raw = {"measurement": [], "command": [], "ground_truth": [],
                    "controller_state": []}
        self._states: list = []
        self._messages: dict = {}     # topic -> (messages without repeats, [raw ones parsed])
        self.types = {"measurement": JointState, "command": JointState,
                      "ground_truth": JointState, "controller_state": DiagnosticArray}
        self.subs = [node.create_subscription(self.types[name], _topic(ns, name),
                                              self._collector(name), deep, raw=True)
                     for name in self.raw]
        self.plant_state = None
        self.profile_state = None
        node.create_subscription(DiagnosticArray, _topic(ns, "plant_state"),
                                 lambda m: setattr(self, "plant_state", _values(m.status[0])),
                                 latched)
        node.create_subscription(DiagnosticArray, _topic(ns, "profile_state"),
                                 lambda m: setattr(self, "profile_state", _values(m.status[0])),
                                 latched)
        self.start_client = node.create_client(Trigger, _topic(ns, "plant_sim/start"))
        self.reset_client = node.create_client(Trigger, _topic(ns, "plant_sim/reset"))
        self.enable_client = node.create_client(SetBool, _topic(ns, "controller/set_enable"))
        self.adapt_client = node.create_client(SetBool, _topic(ns, "controller/set_adapt"))
        self.reset_fm_client = node.create_client(
            Trigger, _topic(ns, "controller/reset_friction_model"))
        self.profile_start_client = node.create_client(
            Trigger, _topic(ns, "reference_generator/start"))
        tag = ns.strip("/").replace("/", "_")
        self.procs = {
            "reference_generator": nodes.start("reference_generator",
                                               args("reference", ref_params),
                                               name=f"reference_generator{tag}"),
            "controller": nodes.start("controller", args("controller", ctl_params),
                                      name=f"controller{tag}"),
            "plant_sim": nodes.start("plant_sim", args("plant", plant_params),
                                     name=f"plant_sim{tag}"),
        }

    def _collector(self, name: str):
        stream = self.raw[name]
        return stream.append

    def count(self, name: str = "command") -> int:
        """Messages received so far on a collected topic."""
        return len(self.raw[name])

    def messages(self, name: str) -> list:
        """Deserialised messages of a collected topic in arrival order, repeats dropped.

        The plant may offer its first sample more than once (start-up handshake) and the
        controller answers each offer: repeats of a stamp arrive back to back. Parsed
        incrementally: ``wait_samples`` asks after every message, and parsing all of them
        each time made the test fall behind the loop for good (60 s timeouts under load).
        """
        from rclpy.serialization import deserialize_message

        out, parsed = self._messages.setdefault(name, ([], [0]))
        raw = self.raw[name]
        while parsed[0] < len(raw):
            msg = deserialize_message(raw[parsed[0]], self.types[name])
            parsed[0] += 1
            if not out or ns_of(out[-1].header.stamp) != ns_of(msg.header.stamp):
                out.append(msg)
        return out

    def states(self) -> list:
        """controller_state key/values so far (parsed once, incrementally)."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.serialization import deserialize_message

        raw = self.raw["controller_state"]
        while len(self._states) < len(raw):
            msg = deserialize_message(raw[len(self._states)], DiagnosticArray)
            self._states.append({**_values(msg.status[0]), "stamp": ns_of(msg.header.stamp)})
        return self._states

    def wait_state(self, spin_until, holds, start: int = 0, more: int = 20) -> list:
        """Return the controller states from the first (index >= start) for which ``holds``.

        Waits for that state and ``more`` after it: the test reads the topic with a lag, so
        arrival counts cannot tell which samples came after a change, the states can.
        """
        first, scanned = None, start

        def ready() -> bool:
            nonlocal first, scanned
            states = self.states()
            while first is None and scanned < len(states):
                if holds(states[scanned]):
                    first = scanned
                scanned += 1
            return first is not None and len(states) >= first + more

        assert spin_until(self.node, ready, RUN_TIMEOUT), \
            f"no such controller_state: last {self.states()[-1:]}\n{self.logs()}"
        return self.states()[first:]

    def logs(self) -> str:
        """All three logs, for failure messages."""
        return "\n".join(f"--- {name}\n{p.log_text()}" for name, p in self.procs.items())

    def wait_ready(self, spin_until) -> None:
        """Wait until the nodes are up and the loop and the test's subscriptions are matched."""
        for name, process in self.procs.items():
            assert process.wait_for_log(r"\]: ready", READY_TIMEOUT), \
                f"{name} did not come up:\n{self.logs()}"
        node, ns = self.node, self.ns

        def connected() -> bool:
            return (node.count_subscribers(_topic(ns, "measurement")) >= 3
                    and node.count_publishers(_topic(ns, "reference")) >= 1
                    and node.count_subscribers(_topic(ns, "reference")) >= 1
                    and node.count_subscribers(_topic(ns, "command")) >= 2
                    and all(sub.get_publisher_count() >= 1 for sub in self.subs)
                    and self.start_client.service_is_ready())

        assert spin_until(node, connected, 30.0), f"graph not connected:\n{self.logs()}"
        # The graph shows endpoints before the other side has matched them: a round trip to
        # each node (its parameter service) shows its discovery of this node has happened.
        for name in self.procs:
            client = _param_client(node, _topic(ns, name))
            future = client.get_parameters(["use_sim_time"])
            assert spin_until(node, future.done, 10.0), f"{name} does not answer"
        spin_until(node, lambda: False, 0.2)

    def call(self, spin_until, client, request, timeout: float = 10.0):
        """Call a service and return its response."""
        future = client.call_async(request)
        assert spin_until(self.node, future.done, timeout), f"no response:\n{self.logs()}"
        return future.result()

    def start(self, spin_until) -> None:
        """Start the plant (lockstep sample 0)."""
        from std_srvs.srv import Trigger

        response = self.call(spin_until, self.start_client, Trigger.Request())
        assert response.success, response.message

    def wait_samples(self, spin_until, n: int, timeout: float = RUN_TIMEOUT) -> float:
        """Spin until n commands and ground truths arrived; return the lockstep rate (1/s)."""
        start = time.monotonic()
        first = None

        def done() -> bool:
            nonlocal first
            if first is None and self.raw["command"]:
                first = time.monotonic()
            # Repeats of the first sample (start-up re-offers) do not count: check the raw
            # counts first (cheap), then the distinct stamps.
            return (all(len(self.raw[name]) >= n for name in self.raw)
                    and all(len(self.messages(name)) >= n for name in self.raw))

        assert spin_until(self.node, done, timeout), (
            f"{ {k: len(v) for k, v in self.raw.items()} } of {n} samples after "
            f"{time.monotonic() - start:.1f} s:\n{self.logs()}")
        elapsed = time.monotonic() - (first or start)
        return (n - 1) / elapsed if elapsed > 0 else math.inf

    def trace(self, n: int | None = None) -> dict:
        """Per-sample arrays of the collected run (first n samples), checked to be contiguous."""
        measurements = self.messages("measurement")
        commands = self.messages("command")
        truths = self.messages("ground_truth")
        states = self.messages("controller_state")
        n = n or min(len(measurements), len(commands), len(truths), len(states))
        for name, msgs in (("measurement", measurements), ("command", commands),
                           ("ground_truth", truths), ("controller_state", states)):
            stamps = [ns_of(m.header.stamp) for m in msgs[:n]]
            assert stamps == [k * TS_NS for k in range(n)], \
                f"{name} stamps are not 0, Ts, 2 Ts, ...: {stamps[:3]}; {self.plant_state}"
        values = [_values(m.status[0]) for m in states[:n]]
        return {
            "time": np.arange(n) * 0.001,
            "measured_position": np.array([m.position[1] for m in measurements[:n]]),
            "u_servo": np.array([m.effort[0] for m in commands[:n]]),
            "position": np.array([m.position[2] for m in truths[:n]]),
            "load_force": np.array([m.effort[2] for m in truths[:n]]),
            "error": np.array([float(v["position_error"]) for v in values]),
            "x_ed": np.array([float(v["x_ed"]) for v in values]),
            "m_frs": np.array([float(v["m_frs"]) for v in values]),
            "states": values,
        }


def _assert_same(ros: dict, off: dict, n: int, label: str) -> None:
    for key in ("measured_position", "u_servo", "position", "error", "x_ed", "m_frs",
                "load_force"):
        got, want = ros[key][:n], off[key][:n]
        if not np.array_equal(got, want):
            bad = int(np.flatnonzero(got != want)[0])
            pytest.fail(f"{label}: {key} differs first at sample {bad}: ROS {got[bad]!r}, "
                        f"offline {want[bad]!r} (max |diff| {np.max(np.abs(got - want)):.3g})")


def _param_client(node, fqn: str):
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, fqn)
    assert client.wait_for_services(10.0), f"no parameter services of {fqn}"
    return client


def _set(spin_until, node, client, name: str, value):
    """Set one parameter through the parameter service; return its SetParametersResult."""
    from rclpy.parameter import Parameter

    future = client.set_parameters([Parameter(name, value=value)])
    assert spin_until(node, future.done, 10.0), f"set {name} timed out"
    return future.result().results[0]


def _get(spin_until, node, client, name: str):
    from rclpy.parameter import parameter_value_to_python

    future = client.get_parameters([name])
    assert spin_until(node, future.done, 10.0), f"get {name} timed out"
    return parameter_value_to_python(future.result().values[0])


# -- tests -----------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("name, compensation, plant, param_files, executor", [
    ("reversal", "injected", {}, True, "events"),
    ("disturbance", "linear", STEP_150, False, "single_threaded"),
], ids=["reversal-injected", "disturbance-linear-single-threaded"])
def test_lockstep_equals_offline(nodes, ros_node, spin_until, name, compensation, plant,
                                 param_files, executor):
    """Every sample of the lockstep ROS loop equals scenario.run, bit for bit; metrics agree.

    Whichever executor the nodes spin on.
    """
    off = offline(name, compensation)
    n = len(off["time"])
    profile = "standstill" if name == "disturbance" else name
    spin = {"executor": executor}
    drive = Drive(nodes, ros_node, compensation=compensation, profile=profile,
                  plant={**plant, **spin}, controller=spin, reference=spin,
                  param_files=param_files)
    drive.wait_ready(spin_until)
    drive.start(spin_until)
    rate = drive.wait_samples(spin_until, n)
    print(f"lockstep {name}/{compensation}: {n} samples at {rate:.0f} samples/s")
    ros = drive.trace(n)
    _assert_same(ros, off, n, f"{name}/{compensation}")
    setup = scenario.Setup.load()
    got = scenario.metrics(name, setup.profile(name), ros, setup.plant.encoder_resolution)
    for key, want in off["metrics"].items():
        if want is None:        # e.g. a settle time the run never reached
            assert got[key] is None, (key, got[key], want)
        else:
            assert abs(got[key] - want) <= 0.01 * abs(want) + 1e-9, (key, got[key], want)
    assert spin_until(ros_node, lambda: drive.plant_state is not None
                      and int(drive.plant_state["samples"]) >= n, 5.0)
    assert drive.plant_state["lockstep_misses"] == "0", drive.plant_state
    assert drive.plant_state["late_commands"] == "0", drive.plant_state


@pytest.mark.slow
def test_plant_reset_reruns_the_same_loop(nodes, ros_node, spin_until):
    """~/reset: the plant, the reference (autostart) and the controller start over at t = 0."""
    from std_srvs.srv import Trigger

    off = offline("reversal", "injected")
    drive = Drive(nodes, ros_node)
    drive.wait_ready(spin_until)
    drive.start(spin_until)
    drive.wait_samples(spin_until, 200)
    seen = len(drive.states())
    response = drive.call(spin_until, drive.reset_client, Trigger.Request())
    assert response.success and "sample 0" in response.message, response.message
    rerun = drive.wait_state(spin_until, lambda s: s["stamp"] == 0, max(seen, 1), more=300)
    assert [s["stamp"] for s in rerun[:300]] == [k * TS_NS for k in range(300)]
    u = np.array([float(s["u_servo"]) for s in rerun[:300]])
    assert np.array_equal(u, off["u_servo"][:300])
    assert int(rerun[0]["samples"]) > 200      # the same controller process went on


@pytest.mark.slow
def test_reference_starts_at_the_next_sample(nodes, ros_node, spin_until):
    """Without autostart the reference holds; ~/start runs the profile from the next sample.

    The drive rests exactly until then (ideal sensors, zero command), so the run from that
    sample on is the offline run shifted by it, bit for bit.
    """
    from std_srvs.srv import Trigger

    off = offline("reversal", "injected", ideal_sensors=True)
    drive = Drive(nodes, ros_node, reference={"autostart": False},
                  plant={"tacho.noise_std": 0.0, "tacho.adc_bits": 0})
    drive.wait_ready(spin_until)
    drive.start(spin_until)
    drive.wait_samples(spin_until, 100)
    assert drive.profile_state["state"] == "idle", drive.profile_state
    response = drive.call(spin_until, drive.profile_start_client, Trigger.Request())
    assert response.success and "next sample" in response.message, response.message
    assert spin_until(ros_node, lambda: drive.profile_state["state"] == "running", 10.0)
    k0 = round(float(drive.profile_state["start_time"]) / 0.001)
    assert k0 >= 100
    response = drive.call(spin_until, drive.profile_start_client, Trigger.Request())
    assert not response.success and "running" in response.message, response.message
    shifted = drive.wait_state(spin_until, lambda s: s["stamp"] == k0 * TS_NS, more=400)
    u = np.array([float(s["u_servo"]) for s in shifted[:400]])
    assert np.array_equal(u, off["u_servo"][:400])
    assert all(float(s["u_servo"]) == 0.0 for s in drive.states()[:k0])


@pytest.mark.slow
def test_parameters_at_runtime(nodes, ros_node, spin_until):
    """A compensation switch applies from the next sample; bad values are refused, with reason."""
    drive = Drive(nodes, ros_node, compensation="injected")
    drive.wait_ready(spin_until)
    controller = _param_client(ros_node, "/controller")
    names = ["compensation", "lqr.position_tolerance", "disturbance_bandwidth_scale"]
    future = controller.describe_parameters(names)
    assert spin_until(ros_node, future.done, 10.0)
    described = dict(zip(names, future.result().descriptors))
    assert all(name in described["compensation"].additional_constraints for name in comp.NAMES)
    assert described["lqr.position_tolerance"].read_only
    assert "(m)" in described["lqr.position_tolerance"].description
    scale = described["disturbance_bandwidth_scale"]
    assert not scale.read_only and scale.floating_point_range
    drive.start(spin_until)
    drive.wait_samples(spin_until, 100)
    result = _set(spin_until, ros_node, controller, "compensation", "linear")
    assert result.successful, result.reason
    drive.wait_state(spin_until, lambda s: s["compensation"] == "linear", more=100)
    # The other topics up to the same sample: the trace is as long as the shortest of them.
    drive.wait_samples(spin_until, len(drive.states()))
    states = drive.trace()["states"]
    chosen = [s["compensation"] for s in states]
    k = chosen.index("linear")
    assert chosen[:k] == ["injected"] * k and set(chosen[k:]) == {"linear"}
    assert {s["structure"] for s in states[:k]} == {"injected"}
    assert {s["structure"] for s in states[k:]} == {"linear"}
    # The same switch offline, just before the controller step of sample k: bit-identical.
    off = offline("reversal", "injected", (k, "linear"))
    ros = drive.trace()
    _assert_same(ros, off, min(len(ros["u_servo"]), len(off["u_servo"])), "switch")

    result = _set(spin_until, ros_node, controller, "compensation", "bogus")
    assert not result.successful
    assert "bogus" in result.reason and all(name in result.reason for name in comp.NAMES), \
        result.reason
    for bad in (math.nan, -1.0, 0.0):
        result = _set(spin_until, ros_node, controller, "disturbance_bandwidth_scale", bad)
        assert not result.successful, bad
        assert result.reason, bad
    result = _set(spin_until, ros_node, controller, "friction_model.ms_pos_init", -0.1)
    assert not result.successful and result.reason
    result = _set(spin_until, ros_node, controller, "lqr.position_tolerance", 1e-5)
    assert not result.successful and "read-only" in result.reason
    assert _get(spin_until, ros_node, controller, "compensation") == "linear"
    assert _get(spin_until, ros_node, controller, "disturbance_bandwidth_scale") == 1.0

    # A redesign at run time keeps the loop running and shows in controller_state.
    seen = len(drive.states())
    result = _set(spin_until, ros_node, controller, "disturbance_bandwidth_scale", 0.5)
    assert result.successful, result.reason
    after = drive.wait_state(spin_until, lambda s: s["disturbance_bandwidth_scale"] == "0.5",
                             seen, more=50)
    assert {s["disturbance_bandwidth_scale"] for s in after} == {"0.5"}
    assert [int(s["samples"]) for s in after] == list(range(int(after[0]["samples"]),
                                                           int(after[0]["samples"]) + len(after)))

    reference = _param_client(ros_node, "/reference_generator")
    result = _set(spin_until, ros_node, reference, "distance", 0.001)
    assert not result.successful and "too short" in result.reason, result.reason
    result = _set(spin_until, ros_node, reference, "profile", "zigzag")
    assert not result.successful and "unknown profile" in result.reason, result.reason
    plant = _param_client(ros_node, "/plant_sim")
    result = _set(spin_until, ros_node, plant, "coupling.stiffness", 4.0)
    assert not result.successful and "read-only" in result.reason
    result = _set(spin_until, ros_node, plant, "disturbance.step_time", -1.0)
    assert not result.successful and result.reason
    result = _set(spin_until, ros_node, plant, "disturbance.step_force", 20.0)
    assert result.successful, result.reason
    assert spin_until(ros_node, lambda: drive.plant_state is not None
                      and drive.plant_state["lockstep_misses"] == "0", 5.0)
    result = _set(spin_until, ros_node, plant, "command_timeout", 0.02)   # reaches the loop
    assert result.successful, result.reason
    assert spin_until(ros_node, lambda: drive.plant_state["command_timeout"] == "0.02", 5.0), \
        drive.plant_state


@pytest.mark.slow
def test_friction_model_services(nodes, ros_node, spin_until):
    """set_adapt adapts M_S+-, reset_friction_model restores them, set_enable false zeroes M_frs."""
    from std_srvs.srv import SetBool, Trigger

    setup = scenario.Setup.load()
    ms_pos = setup.controller["friction_model.ms_pos_init"]
    ms_neg = setup.controller["friction_model.ms_neg_init"]
    n = len(offline("reversal", "injected")["time"])
    drive = Drive(nodes, ros_node, compensation="injected")
    drive.wait_ready(spin_until)
    controller = _param_client(ros_node, "/controller")
    drive.start(spin_until)
    drive.wait_samples(spin_until, 20)

    response = drive.call(spin_until, drive.adapt_client, SetBool.Request(data=True))
    assert response.success and response.message == "adapt: false -> true", response.message
    assert _get(spin_until, ros_node, controller, "friction_model.adapt") is True
    drive.wait_samples(spin_until, n + 10)
    last = drive.trace()["states"][-1]
    assert last["adapt"] == "true" and int(last["adaptation_updates"]) >= 2, last
    assert (float(last["ms_pos"]), float(last["ms_neg"])) != (ms_pos, ms_neg), last

    def initial(s: dict) -> bool:
        return (float(s["ms_pos"]), float(s["ms_neg"])) == (ms_pos, ms_neg)

    seen = len(drive.states())
    response = drive.call(spin_until, drive.reset_fm_client, Trigger.Request())
    assert response.success and "M_S+" in response.message, response.message
    assert all(initial(s) for s in drive.wait_state(spin_until, initial, seen))

    # At standstill the model's output follows the error sign; with enable off it is zero.
    seen = len(drive.states())
    response = drive.call(spin_until, drive.enable_client, SetBool.Request(data=False))
    assert response.success and response.message == "enable: true -> false", response.message
    states = drive.wait_state(spin_until, lambda s: s["enable"] == "false", seen)
    assert all(s["enable"] == "false" and float(s["m_frs"]) == 0.0 for s in states), states
    response = drive.call(spin_until, drive.enable_client, SetBool.Request(data=False))
    assert response.success and response.message == "enable: false -> false"
    assert _get(spin_until, ros_node, controller, "friction_model.enable") is False


@pytest.mark.slow
def test_two_namespaced_drives(nodes, ros_node, spin_until):
    """/axis1 (injected) and /axis2 (linear) run side by side, each equal to its offline run."""
    n = len(offline("reversal", "injected")["time"])
    drives = {
        "/axis1": Drive(nodes, ros_node, ns="/axis1", compensation="injected"),
        "/axis2": Drive(nodes, ros_node, ns="/axis2", compensation="linear"),
    }
    for drive in drives.values():
        drive.wait_ready(spin_until)
    for drive in drives.values():
        drive.start(spin_until)
    for drive in drives.values():
        drive.wait_samples(spin_until, n)
    # Each drive has its own clock (-r /clock:=clock), nothing publishes the global one.
    assert ros_node.count_publishers("/clock") == 0
    for ns, drive in drives.items():
        assert ros_node.count_publishers(f"{ns}/clock") == 1
        publishers = ros_node.get_publishers_info_by_topic(f"{ns}/command")
        assert [(p.node_namespace, p.node_name) for p in publishers] == [(ns, "controller")]
        compensation = "injected" if ns == "/axis1" else "linear"
        _assert_same(drive.trace(n), offline("reversal", compensation), n, ns)
        assert spin_until(ros_node, lambda d=drive: d.plant_state is not None
                          and int(d.plant_state["samples"]) >= n, 5.0)
        assert drive.plant_state["late_commands"] == "0", (ns, drive.plant_state)
        assert drive.plant_state["lockstep_misses"] == "0", (ns, drive.plant_state)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_nodes_exit_cleanly(nodes, ros_node, spin_until, sig):
    """A running loop's nodes exit with code 0 within a second of SIGINT / SIGTERM."""
    drive = Drive(nodes, ros_node, autostart=True)
    drive.wait_ready(spin_until)
    assert drive.procs["plant_sim"].wait_for_log("started at sample", 20.0), drive.logs()
    drive.wait_samples(spin_until, 50)
    sent = time.monotonic()
    for process in drive.procs.values():
        process.send_signal(sig)
    for name, process in drive.procs.items():
        code = process.wait(timeout=5.0)
        elapsed = time.monotonic() - sent
        assert code == 0, f"{name} exited with {code}:\n{process.log_text()}"
        assert elapsed < 1.0, f"{name} took {elapsed:.2f} s to exit"


def test_bad_startup_parameters_exit_with_reason(nodes):
    """A node refuses to start on a bad parameter: exit code 1 and the reason in its log."""
    cases = {
        "plant_sim": ({"timing_mode": "sometimes"}, "timing_mode"),
        "controller": ({"compensation": "bogus"}, "'compensation' = 'bogus': must be one of"),
        "reference_generator": ({"distance": 0.001}, "too short"),
        "recorder": ({"executor": "multi"}, "executor = 'multi'"),
    }
    procs = {name: nodes.start(name, launching.ros_args(params=params))
             for name, (params, _) in cases.items()}
    for name, process in procs.items():
        assert process.wait(READY_TIMEOUT) == 1, process.log_text()
        assert cases[name][1] in process.log_text(), process.log_text()


def test_realtime_plant_refuses_a_command_delay_below_one_sample(nodes):
    """Realtime latches a command at the tick after its sample: less delay would be acausal."""
    process = nodes.start("plant_sim", launching.ros_args(params={
        "timing_mode": "realtime", "amplifier.command_delay": 0.0005}))
    assert process.wait(READY_TIMEOUT) == 1, process.log_text()
    assert "needs amplifier.command_delay >= sample_period" in process.log_text()


def test_realtime_clock_runs_from_the_first_answer(nodes, ros_node, spin_until):
    """Started without a controller, a realtime plant offers sample 0 and does not tick."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger

    states = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    ros_node.create_subscription(DiagnosticArray, "plant_state",
                                 lambda m: states.append(_values(m.status[0])), latched)
    plant = nodes.start("plant_sim", launching.ros_args(params={
        "timing_mode": "realtime", "autostart": False}))
    assert plant.wait_for_log(r"\]: ready", READY_TIMEOUT), plant.log_text()
    client = ros_node.create_client(Trigger, "plant_sim/start")
    assert spin_until(ros_node, client.service_is_ready, 10.0)
    future = client.call_async(Trigger.Request())
    assert spin_until(ros_node, future.done, 10.0) and future.result().success
    spin_until(ros_node, lambda: False, 1.0)
    assert spin_until(ros_node, lambda: states and int(states[-1]["reoffers"]) >= 5, 5.0), states
    assert states[-1]["running"] == "true"
    assert states[-1]["samples"] == "0" and states[-1]["deadline_misses"] == "0", states[-1]
    # plant_state counts the readers the plant itself has matched (its writers, not the graph).
    from sensor_msgs.msg import JointState
    assert states[-1]["measurement_readers"] == "0", states[-1]
    ros_node.create_subscription(JointState, "measurement", lambda m: None,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    assert spin_until(ros_node, lambda: states[-1]["measurement_readers"] == "1", 5.0), \
        states[-1]


@pytest.mark.slow
def test_realtime_mode_runs_at_the_sample_rate(nodes, ros_node, spin_until):
    """In realtime the plant steps on its own timer and reports the commands' timeliness."""
    drive = Drive(nodes, ros_node, plant={"timing_mode": "realtime"})
    drive.wait_ready(spin_until)
    drive.start(spin_until)
    spin_until(ros_node, lambda: False, 1.0)
    assert spin_until(ros_node, lambda: drive.plant_state is not None
                      and int(drive.plant_state["samples"]) > 300, 5.0), drive.plant_state
    state = drive.plant_state
    assert state["timing_mode"] == "realtime"
    assert {"deadline_misses", "late_commands", "watchdog"} <= set(state)
    samples, answered = int(state["samples"]), drive.count()
    # Python nodes on a busy machine may not keep up with 1 kHz: report, do not judge.
    print(f"realtime: {samples} samples in ~1 s, {answered} commands received, "
          f"{state['deadline_misses']} deadline misses, {state['late_commands']} late")
    if not answered:
        print("no command in the window; controller log:",
              drive.procs["controller"].log_text()[-3000:])
    assert answered > 0
