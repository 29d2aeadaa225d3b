"""Shared helpers of the benchmarks: progress on stderr, best-of timing, process handling."""

from __future__ import annotations

import contextlib
import os
import pathlib
import signal
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
VENV_BIN = ROOT / ".venv" / "bin"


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


class Proc:
    """A child process in its own process group with its output in a log file."""

    def __init__(self, cmd, env, log_path: pathlib.Path, name: str):
        self.name = name
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.popen = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=self._log,
                                      stderr=subprocess.STDOUT, start_new_session=True)

    @property
    def pid(self) -> int:
        """Process id (= process group id)."""
        return self.popen.pid

    def alive(self) -> bool:
        """Whether it still runs."""
        return self.popen.poll() is None

    def peak_rss_mb(self) -> float | None:
        """VmHWM of the process (peak resident set) in MiB, None if it is gone."""
        try:
            text = pathlib.Path(f"/proc/{self.pid}/status").read_text()
        except OSError:
            return None
        for line in text.splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
        return None

    def log_text(self) -> str:
        """Return what it printed so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL to the process group; return the exit code."""
        code = self.popen.poll()
        for sig in (signal.SIGINT, signal.SIGTERM):
            if code is not None:
                break
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)
            try:
                code = self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                code = None
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, signal.SIGKILL)   # the process or leftovers of its group
        if code is None:
            code = self.popen.wait()
        self._log.close()
        return code


@contextlib.contextmanager
def processes():
    """Yield a list to append :class:`Proc` objects to; all are stopped when the block ends."""
    procs: list[Proc] = []
    try:
        yield procs
    finally:
        for proc in reversed(procs):
            with contextlib.suppress(Exception):
                proc.stop()
