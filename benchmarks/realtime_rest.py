"""Hunting at rest of realtime ROS runs, from their bags (issue #11: "a realtime ROS run at rest").

Not part of ``make test``: a realtime loop of Python processes depends on the machine's load,
so this measures and reports; it judges nothing. For each scenario and mode it runs the four
nodes as ``emps_demo`` does (the recorder's bag read back with rosbags), but with the plant in
``realtime``, and prints the hunting metric over the last 300 ms (encoder count changes, AC RMS
of u_servo) next to the offline run of the same scenario and mode (the baseline, in this
process), with the run's late commands, deadline misses and watchdog trips and the load average.
A command the plant never received is forward-filled in u (the plant held the one before).

    .venv/bin/python benchmarks/realtime_rest.py [--mode linear ...] [--scenario reversal ...]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from emps_control import launching  # noqa: E402
from emps_control.demo_driver import Driver  # noqa: E402
from emps_control.demo_run import Run  # noqa: E402
from emps_control.demo_trace import bag_trace, fill  # noqa: E402
from emps_control.evaluate import evaluate  # noqa: E402
from emps_control.scenario import Setup, metrics  # noqa: E402

MODES = ("linear", "injected", "feedforward", "switched")
SCENARIOS = ("reversal", "disturbance")   # both end at rest; disturbance under a 150 N load
KEYS = ("residual_count_changes", "residual_u_ac_rms_v", "residual_um")


def overrides(setup: Setup, period: float) -> dict:
    """Per-node parameters of a realtime run at ``period`` (delays scaled with the sample)."""
    scale = period / float(setup.controller["sample_period"])
    plant = setup.plant
    return {
        "plant_sim": {"timing_mode": "realtime", "sample_period": period,
                      "internal_step": plant.internal_step * scale,
                      "amplifier.command_delay": plant.command_delay * scale},
        "controller": {"sample_period": period,
                       "design_delay": float(setup.controller["design_delay"]) * scale},
        "reference_generator": {"sample_period": period},
    }


def realtime_run(driver, env, out: pathlib.Path, setup: Setup, scenario: str, mode: str,
                 period: float):
    """Record one realtime run; return (metrics, plant counters, what the bag lacks, n)."""
    profile = setup.profile(scenario, period)
    samples = int(round(profile.duration / period)) + 1
    name = f"{scenario}_{mode}"
    bag_dir = out / "bags" / name
    with launching.node_group(env=env, log_dir=out / "logs" / name) as group:
        run = Run(group, driver, name, scenario, mode, bag_dir, extra=overrides(setup, period))
        run.record(samples, round(period * 1e9), 60.0)
    data, info = bag_trace(bag_dir, samples, period)
    if info["missing"]:
        print(f"{name}: the bag misses samples (first per topic: {info['missing']}; "
              f"counts {info['counts']})", flush=True)
    # What the bag lacks: commands the controller never sent (it answers the newest sample
    # when it lags; the plant held the one before), references the generator skipped (the
    # profile's own, as it starts at sample 0 after the handshake), measurements lost.
    gaps = {key: int(np.count_nonzero(~np.isfinite(data[key])))
            for key in ("u_servo", "ref_position", "measured_position")}
    planned = profile.sample_array(data["time"])
    lost = ~np.isfinite(data["ref_position"])
    data["ref_position"][lost] = planned["position"][lost]
    data["ref_velocity"][lost] = planned["velocity"][lost]
    for key in ("u_servo", "measured_position", "position", "motor_velocity"):
        data[key] = fill(data[key])
    data["error"] = data["ref_position"] - data["measured_position"]
    values = metrics(scenario, profile, data, setup.plant.encoder_resolution)
    return values, info["plant_state"], gaps, samples


def main(argv=None) -> int:
    """Run every scenario and mode asked for, realtime and offline; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", action="append", choices=MODES)
    parser.add_argument("--scenario", action="append", choices=SCENARIOS)
    parser.add_argument("--sample-period", type=float,
                        help="s (default: config/controller.yaml's); the plant's and the "
                             "design's delay stay one sample")
    args = parser.parse_args(argv)
    modes, scenarios = args.mode or list(MODES), args.scenario or list(SCENARIOS)
    setup = Setup.load()
    period = args.sample_period or float(setup.controller["sample_period"])
    env = launching.ros_env()
    driver = Driver(int(env["ROS_DOMAIN_ID"]))
    rows = []
    try:
        with tempfile.TemporaryDirectory(prefix="emps_rt_rest_") as tmp:
            for scenario in scenarios:
                for mode in modes:
                    load = os.getloadavg()[0]
                    started = time.monotonic()
                    rt, state, gaps, samples = realtime_run(
                        driver, env, pathlib.Path(tmp), setup, scenario, mode, period)
                    scale = float(setup.controller["disturbance_bandwidth_scale"])
                    base = evaluate(setup, [scenario], [mode], [scale], sample_period=period,
                                    seeds=(setup.plant.seed,))[0][0]["metrics"]
                    rows.append((scenario, mode, rt, base, state, gaps, samples, load))
                    print(f"[{len(rows)}/{len(scenarios) * len(modes)}] {scenario} {mode}: "
                          f"count changes {rt['residual_count_changes']} (offline "
                          f"{base['residual_count_changes']}), {time.monotonic() - started:.1f} s",
                          flush=True)
    finally:
        driver.close()
    print(f"\nsample period {period * 1e3:g} ms")
    print("scenario     mode         count changes    u AC RMS (V)     residual (um)    "
          "late  deadline  trips  not in the bag of n: u / ref / meas  load")
    print("                          realtime/off.    realtime/off.    realtime/off.")
    for scenario, mode, rt, base, state, gaps, samples, load in rows:
        cells = "  ".join(f"{rt[k]:>6.3g} / {base[k]:<6.3g}" for k in KEYS)
        print(f"{scenario:12} {mode:12} {cells}  {state.get('late_commands', '?'):>5} "
              f"{state.get('deadline_misses', '?'):>8}  {state.get('watchdog_trips', '?'):>5}  "
              f"{gaps['u_servo']:>4} / {gaps['ref_position']:>4} / {gaps['measured_position']:>4}"
              f" of {samples}     {load:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
