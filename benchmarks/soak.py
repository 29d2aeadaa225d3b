"""Soak test (not part of ``make test``): the realtime loop for N seconds, RSS of each node.

Starts plant_sim (realtime), reference_generator, controller and recorder in an isolated ROS
graph, samples each process's VmRSS (/proc/<pid>/status) at the start and at the end and
prints them with the plant's counters. ``--seconds`` (default 600).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from emps_control import launching  # noqa: E402

NAMES = ("plant_sim", "reference_generator", "controller", "recorder")


def rss_kib(pid: int) -> int:
    """VmRSS of a process in KiB (-1 if gone)."""
    try:
        for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return -1


def main(argv=None) -> int:
    """Run the soak; return 0 if every node survived and stopped cleanly."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--warmup", type=float, default=5.0,
                        help="s after start before the first RSS sample")
    args = parser.parse_args(argv)
    work = pathlib.Path(tempfile.mkdtemp(prefix="emps_soak_"))
    params = {
        "plant_sim": {"timing_mode": "realtime"},
        "reference_generator": {"profile": "reversal", "use_sim_time": True},
        "controller": {"compensation": "injected", "use_sim_time": True},
        "recorder": {"output_dir": str(work / "bag"), "use_sim_time": True},
    }
    with launching.node_group(log_dir=work / "logs") as group:
        procs = {name: group.start(name, launching.ros_args(params=params[name]), name=name)
                 for name in ("reference_generator", "controller", "recorder", "plant_sim")}
        for name, proc in procs.items():
            if not proc.wait_for_log(r"ready|recording to", 60.0):
                print(f"{name} did not start:\n{proc.log_text()}")
                return 1
        time.sleep(args.warmup)
        start = {name: rss_kib(p.pid) for name, p in procs.items()}
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.seconds:
            time.sleep(min(5.0, args.seconds))
            dead = [n for n, p in procs.items() if not p.running]
            if dead:
                print(f"died: {dead}\n{group.logs()}")
                return 1
        end = {name: rss_kib(p.pid) for name, p in procs.items()}
        codes = group.stop_all()
    print(f"soak: {args.seconds:g} s realtime loop (logs and bag in {work})")
    print(f"{'node':<22}{'VmRSS start KiB':>16}{'VmRSS end KiB':>16}{'growth KiB':>12}")
    for name in NAMES:
        print(f"{name:<22}{start[name]:>16}{end[name]:>16}{end[name] - start[name]:>12}")
    print(f"exit codes: {codes}")
    log = (work / "logs" / "plant_sim.log").read_text(errors="replace").splitlines()
    print("plant:", next((line for line in reversed(log) if "started" in line), ""))
    return 0 if all(code == 0 for code in codes.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
