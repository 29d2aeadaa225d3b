"""``make bench``: run the offline and ROS benchmarks, print a table, write results.json.

Options: ``--skip-offline``, ``--skip-ros``, ``--quick`` (short ROS windows), ``--out PATH``
(default ``benchmarks/results.json``). Progress goes to stderr, the table to stdout.
"""

from __future__ import annotations

import argparse
import json
import operator
import os
import platform
import re
import sys
import time
import traceback

import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import ROOT, log  # noqa: E402

REALTIME_MESSAGES_PER_S = 6 * 1000   # measurement, ground_truth, /clock, reference, command,
                                     # controller_state at 1 kHz
# The figures, their goals and formats: benchmarks/goals.yaml (data, in the table's order).
GOALS = yaml.safe_load((ROOT / "benchmarks" / "goals.yaml").read_text(encoding="utf-8"))
_COMPARISONS = {">=": operator.ge, "<=": operator.le, "<": operator.lt, ">": operator.gt,
                "": operator.eq}


def goal_check(goal: str):
    """Return ``check(value) -> bool`` for a goal like ``>= 0.8`` or ``< 1 ms``; None for ``-``."""
    match = re.match(r"\s*(>=|<=|<|>|)\s*(-?\d[\d_.]*)", goal)
    if goal.startswith("-") or match is None:
        return None
    compare, bound = _COMPARISONS[match.group(1)], float(match.group(2))
    return lambda value: compare(value, bound)


def _get(tree, *keys):
    for key in keys:
        if not isinstance(tree, dict) or tree.get(key) is None:
            return None
        tree = tree[key]
    return tree


def summarise(offline: dict | None, ros: dict | None, notes: dict) -> dict:
    """Return the headline figures (results.json top level) from the detailed results."""
    out = {key: None for key in GOALS}
    out["peak_rss_mb"] = None
    if offline:
        for key in ("offline_steps_per_s", "evaluation_wall_s", "speedup_vs_python_control",
                    "speedup_vs_python_control_cpu"):
            out[key] = offline.get(key)
        out["offline_steps_per_s_single_thread_blas"] = _get(offline, "blas_threads", "1",
                                                             "steps_per_s")
        out["evaluation_wall_s_single_thread_blas"] = _get(offline, "blas_threads", "1",
                                                           "evaluation_wall_s")
    if ros:
        for suffix in ("", "_single_threaded", "_fifo", "_recorded", "_fifo_recorded"):
            ping = _get(ros, f"pingpong{suffix}", "roundtrips_per_s")
            lock = _get(ros, f"lockstep{suffix}", "samples_per_s")
            if not suffix.endswith("_recorded"):   # recorded: realtime phases only
                out[f"pingpong{suffix}_roundtrips_per_s"] = ping
                out[f"lockstep{suffix}_samples_per_s"] = lock
                out[f"lockstep{suffix}_cpu_us_per_sample"] = _get(ros, f"lockstep{suffix}",
                                                                  "cpu_us_per_sample")
            if ping and lock and suffix != "_fifo":
                ratio = "lockstep_to_pingpong_ratio" if not suffix else \
                    "lockstep_single_threaded_to_pingpong_single_threaded_ratio"
                out[ratio] = lock / ping
            rt = ros.get(f"realtime{suffix}") or {}
            prefix = f"realtime{suffix}"
            out[f"{prefix}_latency_p50_ms"] = rt.get("latency_ms_p50")
            out[f"{prefix}_latency_p99_ms"] = rt.get("latency_ms_p99")
            out[f"{prefix}_latency_max_ms"] = rt.get("latency_ms_max")
            samples, misses, late = (rt.get(k) for k in ("samples", "deadline_misses",
                                                         "late_commands"))
            if samples and misses is not None and late is not None:
                on_time = max(0.0, samples - misses)
                received = on_time + late
                out[f"{prefix}_late_fraction"] = late / received if received else 1.0
                out[f"{prefix}_deadline_miss_fraction"] = misses / samples
                out[f"{prefix}_samples_per_s"] = rt.get("samples_per_s")
        lock_rec = _get(ros, "lockstep_recorded", "samples_per_s")
        out["lockstep_recorded_samples_per_s"] = lock_rec
        if lock_rec and out.get("lockstep_samples_per_s"):
            out["lockstep_recorded_to_lockstep_ratio"] = lock_rec / out["lockstep_samples_per_s"]
        out["lockstep_recorded_lost_samples"] = _get(ros, "lockstep_recorded", "recording",
                                                     "lost")
        for suffix in ("", "_fifo"):
            plain, recorded = (out.get(f"realtime{suffix}{s}_deadline_miss_fraction")
                               for s in ("", "_recorded"))
            if plain is not None and recorded is not None:
                out[f"recording{suffix}_deadline_miss_cost_pp"] = (recorded - plain) * 100.0
            out[f"realtime{suffix}_recorded_lost_samples"] = _get(
                ros, f"realtime{suffix}_recorded", "recording", "lost")
        throughput = ros.get("recorder_throughput") or {}
        out["recorder_messages_per_s"] = throughput.get("messages_per_s")
        out["recorder_capacity_per_cpu_s"] = throughput.get("capacity_per_cpu_s")
        # The realtime loop's message rate: six per-sample topics at 1 kHz (plant_state's 2/s
        # aside), the nominal rate rather than a measured one a loaded run falls short of.
        for key, figure in (("recorder_to_realtime_message_rate", "recorder_messages_per_s"),
                            ("recorder_capacity_to_realtime_message_rate",
                             "recorder_capacity_per_cpu_s")):
            if out.get(figure):
                out[key] = out[figure] / REALTIME_MESSAGES_PER_S
        # Against the best ping-pong of the run, whichever scheduling gave it: the ceiling.
        pings = [v for v in (out.get("pingpong_roundtrips_per_s"),
                             out.get("pingpong_fifo_roundtrips_per_s")) if v]
        if pings and out.get("lockstep_fifo_samples_per_s"):
            out["lockstep_fifo_to_best_pingpong_ratio"] = \
                out["lockstep_fifo_samples_per_s"] / max(pings)
        rss = {}
        for phase in ("lockstep", "realtime"):
            for name, value in (_get(ros, phase, "peak_rss_mb") or {}).items():
                if value is not None:
                    rss[name] = max(rss.get(name, 0.0), value)
        out["peak_rss_mb"] = rss or None
        for phase in ("lockstep", "lockstep_single_threaded", "lockstep_fifo", "realtime",
                      "realtime_single_threaded", "realtime_fifo", "realtime_recorded",
                      "realtime_fifo_recorded", "lockstep_recorded", "recorder_throughput"):
            if _get(ros, phase, "error"):
                notes[phase] = ros[phase]["error"]
    out["notes"] = notes
    return out


def table(summary: dict) -> str:
    """Fixed-width table: figure, value, goal, pass/fail."""
    rows = [("figure", "value", "goal", "result")]
    for key, spec in GOALS.items():
        goal, check, fmt = spec["goal"], goal_check(spec["goal"]), spec["format"]
        value = summary.get(key)
        if value is None:
            rows.append((key, "n/a", goal, "n/a"))
            continue
        verdict = "-" if check is None else ("PASS" if check(value) else "FAIL")
        rows.append((key, fmt.format(value), goal, verdict))
    for name, value in (summary.get("peak_rss_mb") or {}).items():
        rows.append((f"peak_rss_mb[{name}]", f"{value:.1f} MiB", "-", "-"))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for key, note in (summary.get("notes") or {}).items():
        lines.append(f"note [{key}]: {note}")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run everything and write the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-offline", action="store_true")
    parser.add_argument("--skip-ros", action="store_true")
    parser.add_argument("--quick", action="store_true", help="short ROS windows (5/5/10 s)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results.json"))
    args = parser.parse_args(argv)
    started = time.time()
    notes: dict = {}
    details: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                 "loadavg_start": os.getloadavg(),
                                 "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")}}
    offline = ros = None
    if not args.skip_offline:
        try:
            import offline as offline_bench

            offline = offline_bench.run_offline()
        except Exception:  # noqa: BLE001 - report, go on with the ROS part
            notes["offline"] = traceback.format_exc(limit=3)
            log("offline part failed:\n" + notes["offline"])
    if not args.skip_ros:
        try:
            import ros_bench

            durations = (5.0, 5.0, 10.0) if args.quick else (10.0, 10.0, 30.0)
            ros = ros_bench.run_ros(*durations)
        except Exception:  # noqa: BLE001
            notes["ros"] = traceback.format_exc(limit=3)
            log("ROS part failed:\n" + notes["ros"])
    details["machine"]["loadavg_end"] = os.getloadavg()
    summary = summarise(offline, ros, notes)
    summary["details"] = {"offline": offline, "ros": ros, **details,
                          "wall_s": time.time() - started}
    with open(args.out, "w", encoding="utf-8") as handle:
        json.dump(summary, handle, indent=2, default=str)
    print(table(summary))
    log(f"wrote {args.out} ({time.time() - started:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
