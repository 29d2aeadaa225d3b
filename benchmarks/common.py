"""Shared helpers of the benchmarks: progress on stderr, best-of timing, process figures.

The benchmarks start their processes with ``emps_control.launching`` (``node_group``).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
VENV_BIN = ROOT / ".venv" / "bin"

# What a user of a real-time drive does: ``ros2 run --prefix 'chrt -f 20' ...`` (SCHED_FIFO,
# inherited by every thread of the node, DDS's included).
FIFO_PREFIX = ("chrt", "-f", "20")


def start_node(group, executable: str, args, name: str, prefix=()):
    """Start the venv's console script ``executable`` in ``group`` under ``prefix``.

    ``prefix`` as ``ros2 run --prefix`` (e.g. :data:`FIFO_PREFIX`); its output goes to
    ``<log_dir>/<name>.log``.
    """
    command = [*prefix, str(VENV_BIN / executable), *args]
    return group.start(command[0], command[1:], name=name)


def fifo_allowed() -> bool:
    """Whether this user may run processes under SCHED_FIFO (root or CAP_SYS_NICE)."""
    try:
        return subprocess.run([*FIFO_PREFIX, "true"], capture_output=True).returncode == 0
    except OSError:
        return False


def log(*parts) -> None:
    """Progress line on stderr (stdout is kept for the table)."""
    print("[bench]", *parts, file=sys.stderr, flush=True)


def best_of(func, repeats: int):
    """Run ``func()`` ``repeats`` times; return (best wall time in s, last result)."""
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = func()
        best = min(best, time.perf_counter() - start)
    return best, result


def best_of_both(func, repeats: int):
    """Like :func:`best_of`, also timing CPU: (best wall s, best process CPU s, last result).

    Process CPU time counts every thread (OpenBLAS workers too) but not time spent waiting for a
    core, so it is less sensitive to the load of a shared machine than wall time.
    """
    best_wall, best_cpu, result = float("inf"), float("inf"), None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        result = func()
        best_cpu = min(best_cpu, time.process_time() - cpu)
        best_wall = min(best_wall, time.perf_counter() - wall)
    return best_wall, best_cpu, result


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process so far (s), None if it is gone."""
    try:
        text = pathlib.Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def ros_bench_env(domain_id: int | None = None) -> dict:
    """Environment of an isolated local ROS graph for the benchmark's own processes."""
    from emps_control.launching import ros_env

    return ros_env(150 + os.getpid() % 50 if domain_id is None else domain_id)


def peak_rss_mb(pid: int) -> float | None:
    """VmHWM of a process (peak resident set) in MiB, None if it is gone."""
    try:
        text = pathlib.Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return None


def print_json(result: dict) -> int:
    """Print a benchmark's results as JSON on stdout, for a run on its own; return 0."""
    print(json.dumps(result, indent=2, default=str))
    return 0


def add_stress_arguments(parser: argparse.ArgumentParser, kept: str) -> None:
    """Add the stress runs' common options: their ROS domain, where failed cycles' ``kept`` go."""
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID (default: one derived from the pid)")
    parser.add_argument("--out", type=pathlib.Path, default=None,
                        help=f"folder for the {kept} of failed cycles (default: a temp folder)")
