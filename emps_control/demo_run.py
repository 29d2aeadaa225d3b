"""One run of ``emps_demo``: the four node processes, their parameters, driving and ending them."""

from __future__ import annotations

import pathlib
import sys
import threading
import time

from . import launching
from .config import NODES, config_file
from .demo_driver import DemoError, Driver
from .scenario import DISTURBANCE_FORCE, DISTURBANCE_TIME

NODE_NAMES = ("plant_sim", "reference_generator", "controller", "recorder")
READY_TIMEOUT = 60.0      # s wall time for the nodes to start and discover each other
# s wall time after discovery, for the publishers' side to match the recorder too (a lost
# discovery message is repaired at the next heartbeat)
MATCH_MARGIN = 2.0
NEXT_BAG_WAIT = 10.0     # s: the recorder's drain_timeout (8 s) and a margin


def log(message: str) -> None:
    """Progress on stderr, so stdout stays the metrics table."""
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


# Every drive's nodes follow its own clock: in the root namespace this is the identity.
REMAPS = {"/clock": "clock"}


def node_arguments(node: str, overrides: dict, namespace: str | None = None) -> list[str]:
    """``--ros-args`` of one node: its parameter file, then the run's overrides."""
    files = [config_file(NODES[node])] if node in NODES else []
    return launching.ros_args(namespace=namespace, remaps=REMAPS, param_files=files,
                              params=overrides)


# Which nodes must be on which end of each topic before the plant may start.
LOOP_MATCHES = (
    ("/measurement", "pub", {"plant_sim"}),
    ("/measurement", "sub", {"controller", "reference_generator", "recorder"}),
    ("/reference", "pub", {"reference_generator"}),
    ("/reference", "sub", {"controller", "recorder"}),
    ("/command", "pub", {"controller"}),
    ("/command", "sub", {"plant_sim", "recorder"}),
)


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
        self.exit_on_stop = overrides["recorder"].get("exit_on_stop", True)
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

    def record(self, samples: int, period_ns: int, timeout: float) -> tuple[dict, float, float]:
        """Start the plant once ready, run ``samples`` samples, end the run.

        Returns the exit codes and the monotonic times at which the nodes were ready and the
        loop had reached the last sample.
        """
        self.wait_ready()
        ready = time.monotonic()
        looped = self.loop(samples, period_ns, timeout)
        return self.finish(), ready, looped

    def loop(self, samples: int, period_ns: int, timeout: float) -> float:
        """Start the plant, wait for sample ``samples``; return the monotonic time then."""
        self.driver.trigger("/plant_sim/start")
        self.wait_sample(samples, period_ns, timeout)
        return time.monotonic()

    def finish(self) -> dict[str, int]:
        """Pause the plant, finalise the bag, then stop the processes.

        The plant is deactivated (it steps no more, its process and writers stay) before the
        recorder drains: a plant process that exits takes with it what its writers had not
        delivered yet, and a recorder lagging the lockstep loop (paced only every 500 samples)
        lost the last 75 samples that way once.
        """
        self.driver.deactivate("/plant_sim")
        return self.end()

    def end(self) -> dict[str, int]:
        """Finalise the bag with the recorder's ``~/stop``, then stop the processes."""
        codes: dict[str, int] = {}
        recorder = self.processes["recorder"]
        try:
            self.driver.trigger("/recorder/stop")
            code = recorder.wait(10.0) if self.exit_on_stop else None
        except DemoError as exc:
            log(f"{self.name}: {exc}; stopping the recorder with SIGINT")
            code = None
        codes["recorder"] = recorder.stop() if code is None else code
        # The other three at once (each stop waits for its process).
        stoppers = {node: threading.Thread(
            target=lambda n=node: codes.__setitem__(n, self.processes[n].stop()))
            for node in ("plant_sim", "controller", "reference_generator")}
        for thread in stoppers.values():
            thread.start()
        for node, thread in stoppers.items():
            thread.join()
        return codes


class Graph(Run):
    """The four nodes started once for all runs, each run set up with parameters and services.

    A run after the first: ``plant_sim/reset`` (a new run id on ``plant_state``: controller and
    reference generator start over at its sample 0, as fresh nodes would), the recorder's
    ``output_dir`` set and ``~/next_bag`` (the last run's bag is cut and finalised once drained,
    this run's starts), the scenario (plant's load-force step, reference profile) and the
    compensation set as parameters, ``M_S+-`` back to their initial values
    (``~/reset_friction_model``), the plant activated and started; it ends deactivated. The
    reset comes before the cut, so a bag's ``plant_state`` is its own run's but for the next
    run's first announcement at its end. The first run uses the fresh nodes and the first bag.
    """

    def __init__(self, group: launching.NodeGroup, driver: Driver, first_bag: pathlib.Path):
        super().__init__(group, driver, "graph", "reversal", "none", first_bag,
                         extra={"recorder": {"exit_on_stop": False}})
        self.started = 0

    def begin(self, name: str, scenario: str, mode: str, bag_dir: pathlib.Path,
              reference_autostart: bool = True) -> float:
        """Set up run ``name`` (see the class); return the monotonic time it was ready."""
        self.name, driver = name, self.driver
        if self.started:
            driver.trigger("/plant_sim/reset")
            driver.set_parameters("/recorder", {"output_dir": str(bag_dir)})
            self._next_bag()
        else:
            self.wait_ready()
        overrides = node_overrides(scenario, mode)
        driver.set_parameters("/plant_sim", {key: value for key, value in
                                             overrides["plant_sim"].items()
                                             if key.startswith("disturbance.")})
        driver.set_parameters("/reference_generator", {
            "profile": overrides["reference_generator"]["profile"],
            "autostart": reference_autostart})
        driver.set_parameters("/controller", {"compensation": mode})
        driver.trigger("/controller/reset_friction_model")
        driver.new_run()
        if self.started:
            driver.deactivate("/plant_sim", activate=True)
        self.started += 1
        return time.monotonic()

    def _next_bag(self) -> None:
        """``recorder/next_bag``, once the bag cut before it is finalised.

        The recorder refuses a new bag while the one cut by the last ``next_bag`` still drains
        (``drain_timeout`` at most): a recorder lagging the lockstep loop may not yet have taken
        the last run's samples that close it, when that run was short.
        """
        deadline = time.monotonic() + NEXT_BAG_WAIT
        while True:
            try:
                self.driver.trigger("/recorder/next_bag")
                return
            except DemoError as exc:
                if "still draining" not in str(exc) or time.monotonic() > deadline:
                    raise
            self.driver.spin(0.1)

    def pause(self, period_ns: int, timeout: float = 2.0) -> None:
        """End a run: the plant steps no more (its writers stay, the recorder drains them).

        The controller's answer to the plant's last sample is on its way then; it is waited for
        (seen here), so that the plant counts it as a late command of this run, not of the next
        one after its reset.
        """
        self.driver.deactivate("/plant_sim")
        deadline = time.monotonic() + timeout
        driver = self.driver
        while time.monotonic() < deadline:
            state = driver.plant_state
            if state.get("running") == "false" and "samples" in state \
                    and driver.last_command_ns >= int(state["samples"]) * period_ns:
                return
            driver.spin(0.01)
        log(f"{self.name}: the plant's last sample had no answer within {timeout:g} s")
