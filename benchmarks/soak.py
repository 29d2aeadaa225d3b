"""Soak test (not part of ``make test``): the realtime loop for N seconds, RSS of each node.

Starts plant_sim (realtime), reference_generator, controller and recorder in an isolated ROS
graph, samples each process's VmRSS (/proc/<pid>/status) every ``--sample-period`` s and prints
the start/end table, each node's RSS trend (least-squares slope), the recorder's RSS over time
and its growth per recorded message and per MB of bag, with the plant's counters.
``--seconds`` (default 600).
"""

from __future__ import annotations

import argparse
import pathlib
import re
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from emps_control import launching  # noqa: E402

NAMES = ("plant_sim", "reference_generator", "controller", "recorder")
PROGRESS = re.compile(r"recorded (\d+) messages")


def rss_kib(pid: int) -> int:
    """VmRSS of a process in KiB (-1 if gone)."""
    try:
        for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return -1


def recorded_count(log: str) -> int:
    """Return the recorder's last progress count in its log (0 before the first)."""
    counts = PROGRESS.findall(log)
    return int(counts[-1]) if counts else 0


def file_size(path: pathlib.Path) -> int:
    """Return the size of a file in bytes (0 if missing)."""
    try:
        return path.stat().st_size
    except OSError:
        return 0


def slope_kib_per_min(samples: list[tuple[float, int]]) -> float:
    """Return the least-squares slope of (t s, KiB) samples in KiB/min (0 if too few)."""
    times = [t for t, _ in samples]
    if len(set(times)) < 2:
        return 0.0
    return 60.0 * float(np.polyfit(times, [v for _, v in samples], 1)[0])


def main(argv=None) -> int:
    """Run the soak; return 0 if every node survived and stopped cleanly."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--warmup", type=float, default=5.0,
                        help="s after start before the first RSS sample")
    parser.add_argument("--sample-period", type=float, default=5.0,
                        help="s between RSS samples")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID of the graph (default: derived from the pid)")
    args = parser.parse_args(argv)
    work = pathlib.Path(tempfile.mkdtemp(prefix="emps_soak_"))
    params = {
        "plant_sim": {"timing_mode": "realtime"},
        "reference_generator": {"profile": "reversal", "use_sim_time": True},
        "controller": {"compensation": "injected", "use_sim_time": True},
        "recorder": {"output_dir": str(work / "bag"), "use_sim_time": True,
                     "progress_period": 1.0},
    }
    mcap = work / "bag" / "bag_0.mcap"
    with launching.node_group(env=launching.ros_env(args.domain_id),
                              log_dir=work / "logs") as group:
        procs = {name: group.start(name, launching.ros_args(params=params[name]), name=name)
                 for name in ("reference_generator", "controller", "recorder", "plant_sim")}
        for name, proc in procs.items():
            if not proc.wait_for_log(r"ready|recording to", 60.0):
                print(f"{name} did not start:\n{proc.log_text()}")
                return 1
        time.sleep(args.warmup)
        recorder = procs["recorder"]
        # (t, {name: KiB}, recorded messages, bag bytes)
        samples: list[tuple[float, dict[str, int], int, int]] = []

        def sample(t: float) -> None:
            samples.append((t, {name: rss_kib(p.pid) for name, p in procs.items()},
                            recorded_count(recorder.log_text()), file_size(mcap)))

        t0 = time.monotonic()
        sample(0.0)
        while time.monotonic() - t0 < args.seconds:
            time.sleep(max(0.0, min(args.sample_period, args.seconds - (time.monotonic() - t0))))
            dead = [n for n, p in procs.items() if not p.running]
            if dead:
                print(f"died: {dead}\n{group.logs()}")
                return 1
            sample(time.monotonic() - t0)
        codes = group.stop_all()
    start, end = samples[0][1], samples[-1][1]
    print(f"soak: {args.seconds:g} s realtime loop (logs and bag in {work})")
    print(f"{'node':<22}{'VmRSS start KiB':>16}{'VmRSS end KiB':>16}{'growth KiB':>12}"
          f"{'trend KiB/min':>15}")
    for name in NAMES:
        trend = slope_kib_per_min([(t, rss[name]) for t, rss, _, _ in samples])
        print(f"{name:<22}{start[name]:>16}{end[name]:>16}{end[name] - start[name]:>12}"
              f"{trend:>15.1f}")
    step = max(1, (len(samples) - 1) // 12)
    shown = samples[::step]
    if shown[-1] is not samples[-1]:
        shown.append(samples[-1])
    print("recorder over time (t s: VmRSS MiB, messages):",
          ", ".join(f"{t:.0f}: {rss['recorder'] / 1024:.1f}, {n}" for t, rss, n, _ in shown))
    messages = samples[-1][2] - samples[0][2]
    bag_mb = (samples[-1][3] - samples[0][3]) / 1e6
    growth = end["recorder"] - start["recorder"]
    if messages > 0 and bag_mb > 0:
        print(f"recorder: {growth:+d} KiB for {messages} messages recorded, {bag_mb:.1f} MB of "
              f"bag: {growth * 1024 / messages:+.1f} B/message, {growth / bag_mb:+.1f} KiB/MB")
    print(f"exit codes: {codes}")
    log = (work / "logs" / "plant_sim.log").read_text(errors="replace").splitlines()
    print("plant:", next((line for line in reversed(log) if "started" in line), ""))
    return 0 if all(code == 0 for code in codes.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
