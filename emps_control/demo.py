"""``emps_demo``: the paper's scenarios on the ROS graph, recorded to bags, evaluated from them.

Starts the four nodes (``plant_sim``, ``reference_generator``, ``controller``, ``recorder``) as
separate processes, the same console scripts ``ros2 run`` starts, with their ``config/*.yaml``
as ``--params-file`` and the plant in lockstep, in an isolated ROS graph (own
``ROS_DOMAIN_ID``, discovery on localhost). ``launch/emps.launch.py`` starts the same nodes with
the same overrides on a full ROS install.

The nodes are started once (``demo_run.Graph``); each run (scenario x compensation mode) is
set up as a ROS user would: ``plant_sim/reset`` (a new run id: controller and reference
generator start over at sample 0), the recorder's ``output_dir`` and ``~/next_bag`` (one bag
``<out>/bags/<scenario>_<mode>`` per run), the load-force step, the reference ``profile`` and
the ``compensation`` as parameter sets, ``controller/reset_friction_model``, the plant activated
and ``~/start``-ed; the run ends when the plant has published the sample after the profile's
last one, by deactivating the plant. The first run waits until every loop topic is matched and
the recorder records all topics. After the last run the recorder's ``~/stop`` finalises the last
bag and the processes end. The metrics come from the bags (read back with rosbags): the same
arrays ``scenario.metrics`` computes the offline metrics from, so a lockstep run reproduces
``emps_evaluate`` of the same scenario and mode. A bag that misses a sample of measurement,
command, reference, ground_truth or controller_state fails the run loudly (exit code 1, the
missing samples and counts named; nothing is recorded again): the losses seen so far (issue
12) were tails cut off and gaps in the middle of a run, where the recorder fell behind the loop
or was stopped before it had drained its subscriptions, never samples missing at the start.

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
import pathlib
import shutil
import signal
import sys
import time

from . import compensation, launching
from . import scenario as offline
from .demo_driver import DemoError, Driver
from .demo_plots import write_adaptation_plot
from .demo_run import Graph, log
from .demo_trace import bag_trace, controller_state_series, count_value
from .evaluate import format_table
from .reference import StartedProfile
from .scenario import SCENARIOS, Setup, metrics

DEMO_SCENARIOS = ("reversal", "disturbance")
ADAPT_MODE = "injected"
ADAPT_RUN = "adaptation"
MIN_RUN_TIMEOUT = 60.0    # s wall time a run may take at least (lockstep is slower than real time)


class Demo:
    """Runs, bags, metrics, plots of one ``emps_demo`` invocation, on one graph."""

    def __init__(self, args, setup: Setup, driver: Driver, env: dict):
        self.args, self.setup, self.driver, self.env = args, setup, driver, env
        self.out = pathlib.Path(args.out)
        self.period = float(setup.controller["sample_period"])
        self.period_ns = round(self.period * 1e9)
        self.scale = float(setup.controller["disturbance_bandwidth_scale"])
        self.runs: list[dict] = []
        self.traces: dict = {}
        self.graph: Graph | None = None
        self.recorded: dict[str, dict] = {}     # run name -> wall times
        self.codes: dict[str, int] = {}         # node exit codes, at the end of the graph

    def _bag_dir(self, name: str) -> pathlib.Path:
        path = self.out / "bags" / name
        if path.exists():
            shutil.rmtree(path)   # the recorder refuses an existing bag directory
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def _timeout(self, duration: float) -> float:
        return max(MIN_RUN_TIMEOUT, 60.0 * duration)

    def _begin(self, group, name: str, scenario: str, mode: str, **kwargs) -> float:
        """Set the graph up for run ``name`` (started with the first run); its start time."""
        bag_dir = self._bag_dir(name)
        started = time.monotonic()
        if self.graph is None:
            self.graph = Graph(group, self.driver, bag_dir)
        ready = self.graph.begin(name, scenario, mode, bag_dir, **kwargs)
        self.recorded[name] = {"start": round(ready - started, 3)}
        return ready

    def record(self, group, scenario: str, mode: str, label: str) -> None:
        """Run one scenario in one mode on the graph into its own bag."""
        name = f"{scenario}_{mode}"
        profile = self.setup.profile(scenario)
        samples = int(round(profile.duration / self.period)) + 1
        ready = self._begin(group, name, scenario, mode)
        looped = self.graph.loop(samples, self.period_ns, self._timeout(profile.duration))
        self.graph.pause(self.period_ns)
        times = self.recorded[name]
        times.update(loop=round(looped - ready, 3), total=round(time.monotonic() - ready, 3)
                     + times["start"])
        log(f"{label} {scenario} {mode}: {samples} samples in {times['loop']:.1f} s "
            f"(set up in {times['start']:.1f} s)")

    def _record(self, name: str, scenario: str, mode: str, samples: int, duration: float):
        """Read run ``name``'s bag back; return ``(data, info, codes, times)``."""
        data, info = bag_trace(self.out / "bags" / name, samples, self.period)
        return data, info, self.codes, self.recorded[name]

    def scenario_run(self, scenario: str, mode: str, label: str) -> dict:
        """Return the JSON entry of a recorded run, from its bag.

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
                            f"{info['counts']}); node logs in {self.out / 'logs'}")
        bad = {node: code for node, code in codes.items() if code != 0}
        if bad:
            log(f"{name}: nodes exited with {bad} (logs in {self.out / 'logs'})")
        result = {
            "scenario": scenario, "mode": mode, "disturbance_bandwidth_scale": self.scale,
            "sample_period_s": self.period, "adapt_cycles": 0,
            "ms_pos_nm": float(data["ms_pos"][-1]), "ms_neg_nm": float(data["ms_neg"][-1]),
            "metrics": metrics(scenario, profile, data, self.setup.plant.encoder_resolution),
            "samples": samples, "bag": str(bag_dir), "message_counts": info["counts"],
            "lockstep_misses": count_value(info["plant_state"], "lockstep_misses"),
            "late_commands": count_value(info["plant_state"], "late_commands"),
            "node_exit_codes": codes,
            "wall_time_s": times,
        }
        self.traces[(scenario, mode, self.scale)] = (profile, data)
        misses = result["lockstep_misses"]
        log(f"{label} {scenario} {mode}: peak {result['metrics']['peak_error_um']:.2f} um, "
            f"lockstep misses {misses}, bag {bag_dir}")
        if misses:
            log(f"warning: {name} had {misses} lockstep miss(es): not sample-exact")
        return result

    def adaptation_record(self, group, cycles: int) -> list[dict]:
        """``cycles`` reversal motions in a row, adaptation on via ``~/set_adapt``."""
        name = f"{ADAPT_RUN}_{ADAPT_MODE}"
        profile = self.setup.profile("reversal")
        ready = self._begin(group, name, "reversal", ADAPT_MODE, reference_autostart=False)
        graph, per_cycle = self.graph, []
        message = self.driver.set_bool("/controller/set_adapt", True)
        log(f"{name}: set_adapt true: {message}")
        self.driver.trigger("/plant_sim/start")
        timeout = self._timeout(profile.duration)
        for cycle in range(1, cycles + 1):
            self.driver.trigger("/reference_generator/start")
            graph.wait_profile("running", timeout)
            start = self.driver.profile_start_time
            graph.wait_profile("done", timeout)
            end = self.driver.last_stamp_ns * 1e-9
            per_cycle.append({"cycle": cycle, "start_time_s": start, "end_time_s": end})
            log(f"{name}: cycle {cycle}/{cycles} done at t = {end:.3f} s")
        message = self.driver.set_bool("/controller/set_adapt", False)
        log(f"{name}: set_adapt false: {message}")
        # A few samples with adaptation off, so the bag shows the switch.
        k = self.driver.last_stamp_ns // self.period_ns
        graph.wait_sample(k + 50, self.period_ns, timeout)
        graph.pause(self.period_ns)
        self.recorded[name]["total"] = round(time.monotonic() - ready, 3)
        return per_cycle

    def adaptation_run(self, per_cycle: list[dict]) -> dict:
        """Return the adaptation entry from its bag, beside the same cycles run offline."""
        name = f"{ADAPT_RUN}_{ADAPT_MODE}"
        profile = self.setup.profile("reversal")
        bag_dir = self.out / "bags" / name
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
        result = {"mode": ADAPT_MODE, "cycles": len(per_cycle), "bag": str(bag_dir),
                  "initial_ms_pos_nm": initial[0], "initial_ms_neg_nm": initial[1],
                  "per_cycle": per_cycle,
                  "offline_ms_pos_nm": learner.friction_model.ms_pos,
                  "offline_ms_neg_nm": learner.friction_model.ms_neg,
                  "adapt_switched_off": bool(series["adapt"].size and series["adapt"][-1] == 0.0
                                             and series["adapt"].max() == 1.0),
                  "lockstep_misses": count_value(bag_trace(bag_dir, 1, self.period)[1]
                                                 ["plant_state"], "lockstep_misses"),
                  "wall_time_s": self.recorded[name]["total"]}
        if result["lockstep_misses"]:
            log(f"warning: {name} had {result['lockstep_misses']} lockstep miss(es): "
                "not sample-exact, the offline comparison does not hold")
        self.adaptation_series = series
        return result

    def record_all(self, combos: list, cycles: int) -> list[dict] | None:
        """Every run on one graph; the bags finalised and the nodes stopped at the end."""
        per_cycle = None
        with launching.node_group(env=self.env, log_dir=self.out / "logs") as group:
            for index, (scenario, mode) in enumerate(combos, 1):
                self.record(group, scenario, mode, f"[{index}/{len(combos)}]")
            if cycles:
                per_cycle = self.adaptation_record(group, cycles)
            if self.graph is not None:
                self.codes = self.graph.end()
        return per_cycle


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
        log(f"ROS_DOMAIN_ID {domain}, output {args.out}; {len(scenarios) * len(modes)} run(s)"
             f"{' + adaptation' if args.adapt_cycles else ''}")
        driver = Driver(domain)
        demo = Demo(args, setup, driver, env)
        combos = [(sc, m) for sc in scenarios for m in modes]
        per_cycle = demo.record_all(combos, args.adapt_cycles)
        for index, (scenario, mode) in enumerate(combos, 1):
            demo.runs.append(demo.scenario_run(scenario, mode, f"[{index}/{len(combos)}]"))
        adaptation = demo.adaptation_run(per_cycle) if per_cycle else None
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
                written.append(write_adaptation_plot(demo.adaptation_series, adaptation,
                                                     demo.out / "plots"))
            for path in written:
                log(f"wrote {path}")
        if args.json:
            document = {"plant": plant, "runs": demo.runs, "source": "ros",
                        "ros_domain_id": domain}
            if adaptation:
                document["adaptation"] = adaptation
            pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            with open(args.json, "w", encoding="utf-8") as handle:
                json.dump(document, handle, indent=2)
            log(f"wrote {args.json}")
        log(f"done in {time.monotonic() - started:.1f} s")
        return 0
    except KeyboardInterrupt:
        log("interrupted: nodes stopped, bags finalised")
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
