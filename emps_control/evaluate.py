"""``emps_evaluate``: the paper's comparisons as numbers and figures, offline.

Runs the closed loop of plant, reference and controller for each scenario, compensation mode
and disturbance bandwidth scale, prints a metrics table and optionally writes JSON and plots.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from . import compensation
from .cli import write_outputs
from .controller_schema import ControllerParamError
from .metrics import METRIC_KEYS
from .reference import ReferenceParamError
from .scenario import SCENARIOS, Setup, load_force_of, metrics, run


def adapt(setup: Setup, controller, cycles: int, sample_period=None) -> None:
    """Run ``cycles`` back-and-forth motions with adaptation on (a learning phase)."""
    if cycles <= 0:
        return
    fm = controller.friction_model
    adapt_before = fm.adapt
    fm.adapt = True
    profile = setup.profile("reversal", sample_period)
    for _ in range(cycles):
        run(setup.plant, controller, profile)
        controller.reset(keep_adapted=True)
    fm.adapt = adapt_before


def _mean_and_spread(per_seed: list[dict]) -> tuple[dict, dict, dict]:
    """Mean and standard deviation of each metric over the noise seeds, and the seeds without.

    A settle time some seeds never reach is averaged over the seeds that reach it; how many
    did not is counted (None when none does).
    """
    mean, spread, missing = {}, {}, {}
    for key in per_seed[0]:
        values = [m[key] for m in per_seed if m[key] is not None]
        missing[key] = len(per_seed) - len(values)
        if values:
            mean[key], spread[key] = float(np.mean(values)), float(np.std(values))
        else:
            mean[key] = spread[key] = None
    return mean, spread, missing


def evaluate(setup: Setup, scenarios, modes, scales, adapt_cycles=0, sample_period=None,
             progress=None, seeds=(0,)):
    """Run every combination for each noise seed of the plant's sensors.

    Returns ``(runs, traces)``: each run holds the metrics' mean and spread over the seeds
    (and each seed's); the traces, keyed like the runs, are the first seed's.
    """
    runs, traces, learned = [], {}, {}
    combos = [(sc, m, s) for s in scales for sc in scenarios for m in modes]
    for index, (scenario, mode, scale) in enumerate(combos, 1):
        started = time.perf_counter()
        if scale not in learned:
            # The learning phase runs the paper's figure-13 structure (injected), once per scale.
            learner = setup.build_controller("injected", scale, sample_period)
            adapt(setup, learner, adapt_cycles, sample_period)
            learned[scale] = (learner.friction_model.ms_pos, learner.friction_model.ms_neg)
        profile = setup.profile(scenario, sample_period)
        per_seed = []
        for seed in seeds:
            controller = setup.build_controller(mode, scale, sample_period)
            fm = controller.friction_model
            fm.ms_pos, fm.ms_neg = learned[scale]
            data = run(setup.plant.replace(seed=seed), controller, profile,
                       load_force_of(scenario))
            per_seed.append(metrics(scenario, profile, data, setup.plant.encoder_resolution))
            traces.setdefault((scenario, mode, scale), (profile, data))
        mean, spread, missing = _mean_and_spread(per_seed)
        result = {"scenario": scenario, "mode": mode, "disturbance_bandwidth_scale": scale,
                  "sample_period_s": controller.design.sample_period,
                  "adapt_cycles": adapt_cycles,
                  "ms_pos_nm": fm.ms_pos, "ms_neg_nm": fm.ms_neg, "seeds": list(seeds),
                  "metrics": mean, "metrics_spread": spread, "seeds_without": missing,
                  "metrics_by_seed": per_seed}
        runs.append(result)
        if progress:
            progress(f"[{index}/{len(combos)}] {scenario} {mode} scale {scale}: "
                     f"peak {mean['peak_error_um']:.2f} um over {len(seeds)} seed(s) "
                     f"({time.perf_counter() - started:.2f} s)")
    return runs, traces


def format_table(runs) -> str:
    """Metrics as a fixed-width table, one column per metric key.

    Each cell is the mean over the seeds, with +- their spread where there are several.
    """
    widths = [max(len(c), 24) + 2 for c in METRIC_KEYS]
    head = f"{'scenario':<15}{'mode':<12}{'scale':>6}" + "".join(
        f"{c:>{w}}" for c, w in zip(METRIC_KEYS, widths))
    lines = [head, "-" * len(head)]
    for r in runs:
        cells = []
        for c, w in zip(METRIC_KEYS, widths):
            # A single run (e.g. the demo's, from its bags) has no spread over seeds.
            v = r["metrics"][c]
            spread = r["metrics_spread"][c] if len(r.get("seeds", ())) > 1 else None
            missing = r.get("seeds_without", {}).get(c, 0)
            text = ("never" if v is None else f"{v:.2f}" if spread is None
                    else f"{v:.2f}+-{spread:.2f}")
            if missing and v is not None:
                text += f" ({missing} never)"
            cells.append(f"{text:>{w}}")
        lines.append(f"{r['scenario']:<15}{r['mode']:<12}{r['disturbance_bandwidth_scale']:>6.2f}"
                     + "".join(cells))
    return "\n".join(lines)


def _choices(values, allowed, what):
    if not values or "all" in values:
        return list(allowed)
    bad = [v for v in values if v not in allowed]
    if bad:
        raise SystemExit(f"emps_evaluate: unknown {what} {', '.join(bad)}; "
                         f"choose from {', '.join(allowed)} or all")
    return list(dict.fromkeys(values))


def main(argv=None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="emps_evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", action="append", help=f"{', '.join(SCENARIOS)} or all")
    parser.add_argument("--mode", action="append",
                        help=f"{', '.join(compensation.NAMES)} or all")
    parser.add_argument("--disturbance-bandwidth-scale", action="append", type=float,
                        dest="scales", help="scale of the disturbance mode (repeatable)")
    parser.add_argument("--params", action="append", default=[],
                        help="ROS 2 parameter file overriding config/ (repeatable)")
    parser.add_argument("--plant-params", action="append", default=[],
                        help="parameter file changing the simulated plant only, not the "
                             "controller's design model (robustness; repeatable)")
    parser.add_argument("--adapt-cycles", type=int, default=0,
                        help="back-and-forth motions with adaptation before each run")
    parser.add_argument("--sample-period", type=float, help="controller sample period (s)")
    parser.add_argument("--seeds", type=int, default=5,
                        help="noise seeds of the plant's tacho per run (default 5; metrics "
                             "are their mean and spread)")
    parser.add_argument("--plant-delay", type=float,
                        help="the simulated plant's command delay (s), apart from the design's "
                             "design_delay (a mismatch study)")
    parser.add_argument("--ideal-sensors", action="store_true",
                        help="simulate the plant without tacho noise and quantisation")
    parser.add_argument("--json", help="write the results as JSON to this file")
    parser.add_argument("--plots", help="write the paper's figures as PNGs to this folder")
    args = parser.parse_args(argv)
    scenarios = _choices(args.scenario, SCENARIOS, "scenario")
    modes = _choices(args.mode, compensation.NAMES, "mode")
    if args.adapt_cycles < 0:
        parser.error("--adapt-cycles must be >= 0")
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    try:
        setup = Setup.load(args.params, args.plant_params)
        changes = {}
        if args.plant_delay is not None:
            changes["amplifier.command_delay"] = args.plant_delay
        if args.ideal_sensors:
            changes.update({"tacho.noise_std": 0.0, "tacho.adc_bits": 0})
        if changes:
            setup.plant = setup.plant.replace(**changes)
        seeds = range(setup.plant.seed, setup.plant.seed + (1 if args.ideal_sensors
                                                             else args.seeds))
        scales = args.scales or [float(setup.controller["disturbance_bandwidth_scale"])]
        if any(not s > 0 for s in scales):
            parser.error("--disturbance-bandwidth-scale must be > 0")
        from emps_plant_sim.report import plant_figures
        peak_velocity = float(setup.reference["peak_velocity"])
        plant = plant_figures(setup.plant, peak_velocity)
        runs, traces = evaluate(setup, scenarios, modes, scales, args.adapt_cycles,
                                args.sample_period,
                                lambda msg: print(msg, file=sys.stderr, flush=True), seeds)
    except (ValueError, OSError, ReferenceParamError, ControllerParamError) as err:
        print(f"emps_evaluate: {err}", file=sys.stderr)
        return 2
    print(format_table(runs))

    def plots():
        from .plots import write_evaluation_plots
        return write_evaluation_plots(traces, args.plots)
    return write_outputs("emps_evaluate", args.json, {"plant": plant, "runs": runs},
                         args.plots and plots)


if __name__ == "__main__":
    sys.exit(main())
