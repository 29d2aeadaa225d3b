"""``emps_demo``: the paper's scenarios on the ROS graph, recorded to bags, evaluated from them.

Starts the four nodes (``plant_sim``, ``reference_generator``, ``controller``, ``recorder``) as
separate processes, the same console scripts ``ros2 run`` starts, with their ``config/*.yaml``
as ``--params-file`` and the plant in lockstep, in an isolated ROS graph (own
``ROS_DOMAIN_ID``, discovery on localhost). ``launch/emps.launch.py`` starts the same nodes with
the same overrides on a full ROS install.

Each run (scenario x compensation mode) gets fresh node processes and its own bag
``<out>/bags/<scenario>_<mode>``. A run: start the nodes (plant with ``autostart`` false),
wait until every loop topic is matched and the recorder records all topics, call the plant's
``~/start``, wait until the plant has published the sample after the profile's last one, stop
the plant, let the controller answer its last measurement, stop the recorder with its
``~/stop`` service (the bag is finalised) and the other nodes. The metrics come from the bag
(read back with rosbags): the same arrays ``scenario.metrics`` computes the offline metrics
from, so a lockstep run reproduces ``emps_evaluate`` of the same scenario and mode. A bag that
misses a sample of measurement, command, reference, ground_truth or controller_state fails the
run loudly (exit code 1, the missing samples and counts named; nothing is recorded again): the
losses seen so far (issue 12) were tails cut off and gaps in the middle of a run, where the
recorder fell behind the loop or was stopped before it had drained its subscriptions, never
samples missing at the start.

One more run shows adaptation: ``--adapt-cycles`` back-and-forth reversal motions in a row
with ``injected`` compensation, adaptation switched on (and off at the end) through the
controller's ``~/set_adapt`` service; ``M_S+`` / ``M_S-`` from ``controller_state`` in the bag
are printed per cycle and plotted (``adaptation.png``), beside the same cycles run offline in a
row, each started at the sample the ROS run started it at.

Progress goes to stderr, the metrics table to stdout. Exit code 0 on success, 1 when a run
fails, 2 on bad arguments or configuration, 130 on Ctrl-C (all nodes stopped, bags finalised).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import shutil
import signal
import sys
import threading
import time

import numpy as np

from . import compensation, launching
from . import scenario as offline
from .bag_reader import read_series
from .config import config_file, load_config
from .evaluate import format_table
from .reference import StartedProfile
from .scenario import DISTURBANCE_FORCE, DISTURBANCE_TIME, SCENARIOS, Setup, metrics

DEMO_SCENARIOS = ("reversal", "disturbance")
ADAPT_MODE = "injected"
ADAPT_RUN = "adaptation"
NODE_NAMES = ("plant_sim", "reference_generator", "controller", "recorder")
RECORDED_TOPICS = tuple(load_config("recorder", "recorder")["topics"])  # config/recorder.yaml
READY_TIMEOUT = 60.0      # s wall time for the nodes to start and discover each other
# s wall time after discovery, for the publishers' side to match the recorder too (a lost
# discovery message is repaired at the next heartbeat)
MATCH_MARGIN = 2.0
SERVICE_TIMEOUT = 10.0
MIN_RUN_TIMEOUT = 60.0    # s wall time a run may take at least (lockstep is slower than real time)


class DemoError(RuntimeError):
    """A run failed; the message is meant for the user."""


def _log(message: str) -> None:
    print(f"[emps_demo] {message}", file=sys.stderr, flush=True)


def profile_name(scenario: str) -> str:
    """Return the reference generator profile of a scenario (disturbance: standstill)."""
    return "standstill" if scenario == "disturbance" else scenario


def node_overrides(scenario: str, mode: str, output_dir: str | None = None,
                   timing_mode: str = "lockstep") -> dict[str, dict]:
    """Parameter overrides per node for a run (``launch/emps.launch.py`` sets the same)."""
    disturbance = scenario == "disturbance"
    overrides = {
        "plant_sim": {"timing_mode": timing_mode, "autostart": False,
                      "disturbance.step_force": DISTURBANCE_FORCE if disturbance else 0.0,
                      "disturbance.step_time": DISTURBANCE_TIME if disturbance else 0.0},
        # the plant owns time: the others follow its /clock (their log lines in sim time)
        "reference_generator": {"profile": profile_name(scenario), "autostart": True,
                                "use_sim_time": True},
        "controller": {"compensation": mode, "use_sim_time": True},
        "recorder": {},
    }
    if output_dir:
        overrides["recorder"]["output_dir"] = str(output_dir)
    return overrides


PARAM_FILES = {"plant_sim": "plant", "reference_generator": "reference", "controller": "controller",
               "recorder": "recorder"}
# Every drive's nodes follow its own clock: in the root namespace this is the identity.
REMAPS = {"/clock": "clock"}


def node_arguments(node: str, overrides: dict, namespace: str | None = None) -> list[str]:
    """``--ros-args`` of one node: its parameter file, then the run's overrides."""
    files = [config_file(PARAM_FILES[node])] if node in PARAM_FILES else []
    return launching.ros_args(namespace=namespace, remaps=REMAPS, param_files=files,
                              params=overrides)


# -- the demo's own node: services, discovery, progress ------------------------------------


class Driver:
    """An rclpy node in this process that calls the nodes' services and watches the graph."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("emps_demo", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.last_stamp_ns = -1
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.node.create_subscription(JointState, "measurement", self._on_measurement, qos)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        from diagnostic_msgs.msg import DiagnosticArray

        self.profile_state = ""
        self.profile_start_time = None      # s of sim time, of the profile now running
        self.node.create_subscription(DiagnosticArray, "profile_state", self._on_profile_state,
                                      latched)
        self.plant_state: dict[str, str] = {}
        self.node.create_subscription(
            DiagnosticArray, "plant_state",
            lambda msg: setattr(self, "plant_state", _diagnostic_values(msg)), latched)
        self._clients = {}

    def _on_profile_state(self, msg) -> None:
        values = _diagnostic_values(msg)
        self.profile_state = values.get("state", "")
        if "start_time" in values:
            self.profile_start_time = float(values["start_time"])

    def _on_measurement(self, msg) -> None:
        self.last_stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def spin(self, seconds: float = 0.05) -> None:
        """Process callbacks for about ``seconds``."""
        deadline = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.02, deadline - time.monotonic())))
            if time.monotonic() >= deadline:
                return

    def client(self, srv_type, name: str):
        """Return a (cached) service client of ``name``."""
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        return self._clients[name]

    def call(self, srv_type, name: str, request=None, timeout: float = SERVICE_TIMEOUT):
        """Call a service and return its response; raise DemoError on timeout."""
        client = self.client(srv_type, name)
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise DemoError(f"service {name} is not available")
            self.spin(0.05)
        future = client.call_async(request if request is not None else srv_type.Request())
        while not future.done():
            if time.monotonic() > deadline:
                raise DemoError(f"service {name} did not answer within {timeout:g} s")
            self.executor.spin_once(timeout_sec=0.02)
        return future.result()

    def trigger(self, name: str) -> str:
        """Call a std_srvs/Trigger service; raise DemoError if it reports failure."""
        from std_srvs.srv import Trigger

        response = self.call(Trigger, name)
        if not response.success:
            raise DemoError(f"{name}: {response.message}")
        return response.message

    def set_bool(self, name: str, value: bool) -> str:
        """Call a std_srvs/SetBool service; raise DemoError if it reports failure."""
        from std_srvs.srv import SetBool

        response = self.call(SetBool, name, SetBool.Request(data=value))
        if not response.success:
            raise DemoError(f"{name}({value}): {response.message}")
        return response.message

    def unmatched_by_plant(self) -> list[str]:
        """Return the plant's writers that have matched fewer readers than the graph shows here.

        The graph here can be ahead of the plant's own matching (discovery is not symmetric):
        a sample the plant sends before it has matched the recorder never reaches the bag.
        """
        late = []
        for topic in PLANT_WRITERS:
            matched = self.plant_state.get(f"{topic.rsplit('/', 1)[-1]}_readers")
            seen = self.node.count_subscribers(topic)
            if matched is None or int(matched) < seen:
                late.append(f"{topic} (plant: {matched} of {seen} readers)")
        return late

    def node_names(self, topic: str, kind: str) -> set[str]:
        """Names of the nodes publishing (``kind`` 'pub') or subscribing ('sub') to ``topic``."""
        infos = (self.node.get_publishers_info_by_topic(topic) if kind == "pub"
                 else self.node.get_subscriptions_info_by_topic(topic))
        return {info.node_name for info in infos}

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)


# The plant's writers whose matched readers plant_state reports.
PLANT_WRITERS = ("/measurement", "/ground_truth", "/clock")
# Which nodes must be on which end of each topic before the plant may start.
LOOP_MATCHES = (
    ("/measurement", "pub", {"plant_sim"}),
    ("/measurement", "sub", {"controller", "reference_generator", "recorder"}),
    ("/reference", "pub", {"reference_generator"}),
    ("/reference", "sub", {"controller", "recorder"}),
    ("/command", "pub", {"controller"}),
    ("/command", "sub", {"plant_sim", "recorder"}),
)


# -- one run -------------------------------------------------------------------------------


class Run:
    """The four node processes of one run, and how to drive and end it."""

    def __init__(self, group: launching.NodeGroup, driver: Driver, name: str, scenario: str,
                 mode: str, bag_dir: pathlib.Path, extra: dict | None = None):
        self.group, self.driver, self.name = group, driver, name
        self.bag_dir = bag_dir
        self.processes = {}
        driver.plant_state = {}      # the last run's plant is gone; this one's state comes
        overrides = node_overrides(scenario, mode, bag_dir)
        for node, params in (extra or {}).items():
            overrides[node].update(params)
        for node in NODE_NAMES:   # the recorder last: it waits for the others' publishers
            self.processes[node] = group.start(node, node_arguments(node, overrides[node]),
                                               name=f"{name}.{node}")

    def check_alive(self) -> None:
        """Raise DemoError if a node has exited."""
        for node, process in self.processes.items():
            if not process.running:
                raise DemoError(f"node {node} exited with {process.poll()}:\n"
                                f"{process.log_text()[-3000:]}")

    def wait_ready(self, timeout: float = READY_TIMEOUT) -> None:
        """Wait until every loop topic is matched and the recorder records all its topics.

        Matched as the graph shows it, and, for the plant's writers, as the plant reports it
        (``Driver.unmatched_by_plant``).
        """
        deadline = time.monotonic() + timeout
        recorder = self.processes["recorder"]
        while True:
            self.check_alive()
            missing = [f"{kind} {topic}: {', '.join(sorted(need - have))}"
                       for topic, kind, need in LOOP_MATCHES
                       if not need <= (have := self.driver.node_names(topic, kind))]
            recording = "all topics found" in recorder.log_text()
            if not missing and recording:
                missing = self.driver.unmatched_by_plant()
                if not missing:
                    break
            if time.monotonic() > deadline:
                raise DemoError(f"{self.name}: nodes not ready after {timeout:g} s "
                                f"(missing {'; '.join(missing) or 'recorder topics'})\n"
                                f"{self.group.logs()[-4000:]}")
            self.driver.spin(0.1)
        self.driver.spin(MATCH_MARGIN)

    def wait_sample(self, k: int, period_ns: int, timeout: float) -> None:
        """Spin until the plant has published sample ``k`` (so sample k-1 was answered)."""
        deadline = time.monotonic() + timeout
        next_check = 0.0
        while self.driver.last_stamp_ns < k * period_ns:
            if time.monotonic() > deadline:
                raise DemoError(f"{self.name}: sample {k} not reached within {timeout:g} s "
                                f"(at {self.driver.last_stamp_ns / period_ns:.0f})")
            if time.monotonic() > next_check:
                self.check_alive()
                next_check = time.monotonic() + 0.5
            self.driver.executor.spin_once(timeout_sec=0.05)

    def wait_profile(self, state: str, timeout: float) -> None:
        """Spin until the reference generator's ``profile_state`` is ``state``."""
        deadline = time.monotonic() + timeout
        while self.driver.profile_state != state:
            if time.monotonic() > deadline:
                raise DemoError(f"{self.name}: profile not {state} within {timeout:g} s "
                                f"(is {self.driver.profile_state!r})")
            self.check_alive()
            self.driver.executor.spin_once(timeout_sec=0.05)

    def finish(self) -> dict[str, int]:
        """Stop the plant, let the last command through, finalise the bag, stop the others."""
        codes = {"plant_sim": self.processes["plant_sim"].stop()}
        self.driver.spin(0.3)
        recorder = self.processes["recorder"]
        try:
            self.driver.trigger("/recorder/stop")
            code = recorder.wait(10.0)
        except DemoError as exc:
            _log(f"{self.name}: {exc}; stopping the recorder with SIGINT")
            code = None
        codes["recorder"] = recorder.stop() if code is None else code
        # The other two at once (each stop waits for its process).
        stoppers = {node: threading.Thread(
            target=lambda n=node: codes.__setitem__(n, self.processes[n].stop()))
            for node in ("controller", "reference_generator")}
        for thread in stoppers.values():
            thread.start()
        for node, thread in stoppers.items():
            thread.join()
        return codes


# -- from the bag to the arrays of scenario.run ------------------------------------------------


def _diagnostic_values(msg) -> dict[str, str]:
    values = {}
    for status in msg.status:
        for kv in status.values:
            values[kv.key] = kv.value
    return values


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _count(values: dict, key: str) -> int:
    """Integer KeyValue ``key`` of a diagnostic status, -1 when missing."""
    value = _float(values.get(key))
    return int(value) if math.isfinite(value) else -1


def _fill(values: np.ndarray) -> np.ndarray:
    """Forward-fill NaNs (then back-fill the start), for signals not stamped every sample."""
    out = values.copy()
    valid = np.flatnonzero(np.isfinite(out))
    if valid.size == 0:
        return out
    index = np.maximum.accumulate(np.where(np.isfinite(out), np.arange(out.size), -1))
    index[index < 0] = valid[0]
    return out[index]


def _measurement(msg) -> dict:
    names = list(msg.name)
    return {"measured_position": msg.position[names.index("carriage")],
            "motor_velocity": msg.velocity[names.index("motor")]}


def _command(msg) -> dict:
    return {"u_servo": msg.effort[list(msg.name).index("motor") if msg.name else 0]}


def _reference(msg) -> dict | None:
    if not msg.points:
        return None
    return {"ref_position": msg.points[0].positions[0],
            "ref_velocity": msg.points[0].velocities[0]}


def _ground_truth(msg) -> dict:
    return {"position": msg.position[list(msg.name).index("carriage")],
            "friction_torque": msg.effort[1], "load_force": msg.effort[2]}


def _controller_state(msg) -> dict:
    values = _diagnostic_values(msg)
    fields = {key: _float(values.get(key)) for key in ("x_ed", "m_frs", "ms_pos", "ms_neg")}
    fields["adapt"] = 1.0 if str(values.get("adapt", "")).lower() in ("true", "1") else 0.0
    return fields


def _plant_state(msg) -> dict:
    return {"values": _diagnostic_values(msg)}


FIELDS = {"measurement": _measurement, "command": _command, "reference": _reference,
          "ground_truth": _ground_truth, "controller_state": _controller_state,
          "plant_state": _plant_state}
"""The fields of the recorded topics the demo computes with; other topics are only counted."""


def _last_per_sample(series, period_ns: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices 0..n-1 the series' stamps fall on exactly, and which message (the last)."""
    k, rest = np.divmod(series.stamp_ns, period_ns)
    rows = np.flatnonzero((rest == 0) & (k >= 0) & (k < n))
    # the last message of each sample wins (a re-offered sample repeats the same message)
    _, first_from_end = np.unique(k[rows][::-1], return_index=True)
    rows = rows[::-1][first_from_end]
    return k[rows], rows


def bag_trace(path, samples: int, period: float) -> tuple[dict, dict]:
    """Per-sample arrays (keys as ``scenario.run``) of samples 0..n-1 from a run's bag.

    Every message is placed by its header stamp (sample index = stamp / period). Returns
    ``(data, info)``; info holds the message counts and the plant's last ``plant_state``.
    """
    period_ns = round(period * 1e9)
    extractors = {f"/{t.lstrip('/')}": FIELDS.get(t.lstrip("/"), lambda msg: {})
                  for t in RECORDED_TOPICS}
    bag = read_series(path, extractors, required=False)
    n = samples
    keys = ("ref_position", "ref_velocity", "position", "measured_position", "motor_velocity",
            "u_servo", "x_ed", "m_frs", "friction_torque", "ms_pos", "ms_neg", "load_force")
    data = {key: np.full(n, math.nan) for key in keys}
    data["time"] = np.arange(n) * period
    for topic in FIELDS:
        series = bag.get(f"/{topic}")
        if topic == "plant_state" or series is None or not len(series):
            continue
        k, rows = _last_per_sample(series, period_ns, n)
        for field, values in series.fields.items():
            if field in data:
                data[field][k] = values[rows]
    missing = {topic: np.flatnonzero(~np.isfinite(data[key]))[:5].tolist()
               for topic, key in (("measurement", "measured_position"), ("command", "u_servo"),
                                  ("reference", "ref_position"), ("ground_truth", "position"),
                                  ("controller_state", "x_ed"))}
    for key in ("x_ed", "m_frs", "ms_pos", "ms_neg"):
        data[key] = _fill(data[key])
    data["error"] = data["ref_position"] - data["measured_position"]
    plant_state = bag.get("/plant_state")
    info = {"counts": {topic.lstrip("/"): series.count for topic, series in bag.items()},
            "plant_state": plant_state["values"][-1] if plant_state and len(plant_state) else {},
            "missing": {topic: ks for topic, ks in missing.items() if ks},
            "complete": not any(missing.values())}
    return data, info


def controller_state_series(path) -> dict[str, np.ndarray]:
    """``time`` (stamp, s), ``ms_pos``, ``ms_neg``, ``adapt`` of every controller_state."""
    series = read_series(path, {"controller_state": _controller_state},
                         required=False).get("controller_state")
    if series is None or not len(series):
        return {key: np.zeros(0) for key in ("time", "ms_pos", "ms_neg", "adapt")}
    return {"time": series.stamp_ns * 1e-9, "ms_pos": series["ms_pos"],
            "ms_neg": series["ms_neg"], "adapt": series["adapt"]}


# -- the demo ----------------------------------------------------------------------------------


class Demo:
    """Runs, bags, metrics, plots of one ``emps_demo`` invocation."""

    def __init__(self, args, setup: Setup, driver: Driver, env: dict):
        self.args, self.setup, self.driver, self.env = args, setup, driver, env
        self.out = pathlib.Path(args.out)
        self.period = float(setup.controller["sample_period"])
        self.period_ns = round(self.period * 1e9)
        self.scale = float(setup.controller["disturbance_bandwidth_scale"])
        self.runs: list[dict] = []
        self.traces: dict = {}

    def _bag_dir(self, name: str) -> pathlib.Path:
        path = self.out / "bags" / name
        if path.exists():
            shutil.rmtree(path)   # the recorder refuses an existing bag directory
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def _timeout(self, duration: float) -> float:
        return max(MIN_RUN_TIMEOUT, 60.0 * duration)

    def _record(self, name: str, scenario: str, mode: str, samples: int, duration: float):
        """Run the nodes once for ``samples`` samples; return ``(data, info, codes, times)``."""
        bag_dir = self._bag_dir(name)
        started = time.monotonic()
        with launching.node_group(env=self.env, log_dir=self.out / "logs" / name) as group:
            run = Run(group, self.driver, name, scenario, mode, bag_dir)
            run.wait_ready()
            ready = time.monotonic()
            self.driver.trigger("/plant_sim/start")
            run.wait_sample(samples, self.period_ns, self._timeout(duration))
            looped = time.monotonic()
            codes = run.finish()
        data, info = bag_trace(bag_dir, samples, self.period)
        times = {"start": round(ready - started, 3), "loop": round(looped - ready, 3),
                 "total": round(time.monotonic() - started, 3)}
        return data, info, codes, times

    def scenario_run(self, scenario: str, mode: str, label: str) -> dict:
        """One scenario in one mode on fresh nodes; returns the run's JSON entry.

        A bag that misses a sample is an error (DemoError naming the samples), not recorded
        again: the metrics would not be the run's.
        """
        name = f"{scenario}_{mode}"
        profile = self.setup.profile(scenario)
        samples = int(round(profile.duration / self.period)) + 1
        bag_dir = self.out / "bags" / name
        data, info, codes, times = self._record(name, scenario, mode, samples, profile.duration)
        if not info["complete"]:
            raise DemoError(f"{name}: the bag {bag_dir} misses samples of 0..{samples - 1} "
                            f"(first missing per topic: {info['missing']}; message counts "
                            f"{info['counts']}); node logs in {self.out / 'logs' / name}")
        bad = {node: code for node, code in codes.items() if code != 0}
        if bad:
            _log(f"{name}: nodes exited with {bad} (logs in {self.out / 'logs' / name})")
        result = {
            "scenario": scenario, "mode": mode, "disturbance_bandwidth_scale": self.scale,
            "sample_period_s": self.period, "adapt_cycles": 0,
            "ms_pos_nm": float(data["ms_pos"][-1]), "ms_neg_nm": float(data["ms_neg"][-1]),
            "metrics": metrics(scenario, profile, data, self.setup.plant.encoder_resolution),
            "samples": samples, "bag": str(bag_dir), "message_counts": info["counts"],
            "lockstep_misses": _count(info["plant_state"], "lockstep_misses"),
            "late_commands": _count(info["plant_state"], "late_commands"),
            "node_exit_codes": codes,
            "wall_time_s": times,
        }
        self.traces[(scenario, mode, self.scale)] = (profile, data)
        misses = result["lockstep_misses"]
        _log(f"{label} {scenario} {mode}: peak {result['metrics']['peak_error_um']:.2f} um, "
             f"{samples} samples in {result['wall_time_s']['loop']:.1f} s "
             f"(start {result['wall_time_s']['start']:.1f} s), lockstep misses {misses}, "
             f"bag {bag_dir}")
        if misses:
            _log(f"warning: {name} had {misses} lockstep miss(es): not sample-exact")
        return result

    def adaptation_run(self, cycles: int) -> dict:
        """``cycles`` reversal motions in a row, adaptation on via ``~/set_adapt``."""
        name = f"{ADAPT_RUN}_{ADAPT_MODE}"
        profile = self.setup.profile("reversal")
        bag_dir = self._bag_dir(name)
        started = time.monotonic()
        per_cycle = []
        with launching.node_group(env=self.env, log_dir=self.out / "logs" / name) as group:
            run = Run(group, self.driver, name, "reversal", ADAPT_MODE, bag_dir,
                      extra={"reference_generator": {"autostart": False}})
            run.wait_ready()
            message = self.driver.set_bool("/controller/set_adapt", True)
            _log(f"{name}: set_adapt true: {message}")
            self.driver.trigger("/plant_sim/start")
            timeout = self._timeout(profile.duration)
            for cycle in range(1, cycles + 1):
                self.driver.trigger("/reference_generator/start")
                run.wait_profile("running", timeout)
                start = self.driver.profile_start_time
                run.wait_profile("done", timeout)
                end = self.driver.last_stamp_ns * 1e-9
                per_cycle.append({"cycle": cycle, "start_time_s": start, "end_time_s": end})
                _log(f"{name}: cycle {cycle}/{cycles} done at t = {end:.3f} s")
            message = self.driver.set_bool("/controller/set_adapt", False)
            _log(f"{name}: set_adapt false: {message}")
            # A few samples with adaptation off, so the bag shows the switch.
            k = self.driver.last_stamp_ns // self.period_ns
            run.wait_sample(k + 50, self.period_ns, timeout)
            run.finish()
        series = controller_state_series(bag_dir)
        for entry in per_cycle:
            before = series["time"] <= entry["end_time_s"] + 1e-9
            entry["ms_pos_nm"] = float(series["ms_pos"][before][-1]) if before.any() else None
            entry["ms_neg_nm"] = float(series["ms_neg"][before][-1]) if before.any() else None
        initial = (float(series["ms_pos"][0]), float(series["ms_neg"][0])) if series["time"].size \
            else (None, None)
        # The same learning offline: the cycles in a row on one plant, each started at the
        # sample the reference generator started it at in the ROS run (the rest between them
        # depends on the service calls' timing and changes where the carriage sticks).
        learner = self.setup.build_controller(ADAPT_MODE)
        learner.friction_model.adapt = True
        starts = [entry["start_time_s"] for entry in per_cycle]
        offline.run(self.setup.plant, learner, StartedProfile(profile, starts),
                     duration=per_cycle[-1]["end_time_s"])
        result = {"mode": ADAPT_MODE, "cycles": cycles, "bag": str(bag_dir),
                  "initial_ms_pos_nm": initial[0], "initial_ms_neg_nm": initial[1],
                  "per_cycle": per_cycle,
                  "offline_ms_pos_nm": learner.friction_model.ms_pos,
                  "offline_ms_neg_nm": learner.friction_model.ms_neg,
                  "adapt_switched_off": bool(series["adapt"].size and series["adapt"][-1] == 0.0
                                             and series["adapt"].max() == 1.0),
                  "wall_time_s": round(time.monotonic() - started, 3)}
        self.adaptation_series = series
        return result

    def write_adaptation_plot(self, result: dict) -> str:
        """Plot M_S+ / M_S- of the adaptation run as ``plots/adaptation.png``."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        series = self.adaptation_series
        plots = self.out / "plots"
        plots.mkdir(parents=True, exist_ok=True)
        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        on = series["time"][series["adapt"] == 1.0]
        for ax, key, label in ((axes[0], "ms_pos", "M_S+"), (axes[1], "ms_neg", "M_S-")):
            ax.plot(series["time"], series[key] * 1e3, label=f"{label} (controller_state)")
            ax.axhline(result[f"offline_{key}_nm"] * 1e3, color="0.4", linestyle="--",
                       linewidth=0.8, label=f"offline after {result['cycles']} cycles")
            for entry in result["per_cycle"]:
                ax.axvline(entry["end_time_s"], color="0.7", linestyle=":", linewidth=0.8)
            if on.size:
                ax.axvspan(on[0], on[-1], color="0.92", label="adapt on (~/set_adapt)")
            ax.set_ylabel(f"{label} (mN m)")
            ax.legend(loc="best", fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[1].set_xlabel("sim time (s); dotted: end of each reversal cycle")
        axes[0].set_title(f"adaptation of the break-away torques ({ADAPT_MODE}, "
                          f"{result['cycles']} reversal cycles, from the bag)")
        path = plots / "adaptation.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return str(path)


def _choices(parser, values, allowed, what):
    if not values or "all" in values:
        return None
    bad = [v for v in values if v not in allowed]
    if bad:
        parser.error(f"unknown {what} {', '.join(bad)}; choose from {', '.join(allowed)} or all")
    return list(dict.fromkeys(values))


def _on_sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="emps_demo", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", action="append",
                        help=f"{', '.join(SCENARIOS)} or all (default: "
                             f"{', '.join(DEMO_SCENARIOS)}; repeatable)")
    parser.add_argument("--mode", action="append",
                        help=f"{', '.join(compensation.NAMES)} or all (default: all; "
                             "repeatable)")
    parser.add_argument("--out", default="out/demo",
                        help="output folder: bags/, plots/, logs/ (default out/demo)")
    parser.add_argument("--json", help="write the results (emps_evaluate schema) to this file")
    parser.add_argument("--adapt-cycles", type=int, default=3,
                        help="reversal cycles of the adaptation run (0: no adaptation run)")
    parser.add_argument("--no-plots", action="store_true", help="do not write plots")
    parser.add_argument("--domain-id", type=int,
                        help="ROS_DOMAIN_ID of the demo's graph (default: from the pid)")
    args = parser.parse_args(argv)
    scenarios = _choices(parser, args.scenario, SCENARIOS, "scenario") or list(DEMO_SCENARIOS)
    modes = _choices(parser, args.mode, compensation.NAMES, "mode") or list(compensation.NAMES)
    if args.adapt_cycles < 0:
        parser.error("--adapt-cycles must be >= 0")
    try:
        if args.domain_id is not None:
            launching.set_process_domain_id(args.domain_id)
        setup = Setup.load()
        from emps_plant_sim.report import plant_figures
        plant = plant_figures(setup.plant, float(setup.reference["peak_velocity"]))
    except (ValueError, OSError) as err:
        print(f"emps_demo: {err}", file=sys.stderr)
        return 2
    previous_sigterm = signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, signal.default_int_handler)   # also when started ignoring it
    env = launching.ros_env()
    domain = int(env["ROS_DOMAIN_ID"])
    started = time.monotonic()
    driver = None
    try:
        _log(f"ROS_DOMAIN_ID {domain}, output {args.out}; {len(scenarios) * len(modes)} run(s)"
             f"{' + adaptation' if args.adapt_cycles else ''}")
        driver = Driver(domain)
        demo = Demo(args, setup, driver, env)
        combos = [(sc, m) for sc in scenarios for m in modes]
        for index, (scenario, mode) in enumerate(combos, 1):
            demo.runs.append(demo.scenario_run(scenario, mode, f"[{index}/{len(combos)}]"))
        adaptation = demo.adaptation_run(args.adapt_cycles) if args.adapt_cycles else None
        print(format_table(demo.runs))
        written = []
        if adaptation:
            print(f"\nadaptation ({ADAPT_MODE}, via ~/set_adapt): M_S+ / M_S- in mN m, "
                  f"initial {adaptation['initial_ms_pos_nm'] * 1e3:.3f} / "
                  f"{adaptation['initial_ms_neg_nm'] * 1e3:.3f}")
            for entry in adaptation["per_cycle"]:
                print(f"  after cycle {entry['cycle']}: {entry['ms_pos_nm'] * 1e3:.3f} / "
                      f"{entry['ms_neg_nm'] * 1e3:.3f}")
            print(f"  offline (the same {adaptation['cycles']} cycles in a row): "
                  f"{adaptation['offline_ms_pos_nm'] * 1e3:.3f} / "
                  f"{adaptation['offline_ms_neg_nm'] * 1e3:.3f}")
        if not args.no_plots:
            from .plots import write_evaluation_plots
            written = write_evaluation_plots(demo.traces, str(demo.out / "plots"))
            if adaptation:
                written.append(demo.write_adaptation_plot(adaptation))
            for path in written:
                _log(f"wrote {path}")
        if args.json:
            document = {"plant": plant, "runs": demo.runs, "source": "ros",
                        "ros_domain_id": domain}
            if adaptation:
                document["adaptation"] = adaptation
            pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            with open(args.json, "w", encoding="utf-8") as handle:
                json.dump(document, handle, indent=2)
            _log(f"wrote {args.json}")
        _log(f"done in {time.monotonic() - started:.1f} s")
        return 0
    except KeyboardInterrupt:
        _log("interrupted: nodes stopped, bags finalised")
        return 130
    except DemoError as err:
        print(f"emps_demo: {err}", file=sys.stderr)
        return 1
    finally:
        if driver is not None:
            driver.close()
        signal.signal(signal.SIGTERM, previous_sigterm)


if __name__ == "__main__":
    sys.exit(main())
