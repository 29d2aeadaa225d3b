"""The real ROS 2 command line and launch against a colcon-built install of this package.

The tools (``ros2``, ``launch``, ``launch_testing``) come from ``../shared/ros2_tools``, installed
into this interpreter's environment by its ``install.sh``; where that folder is absent the tests
that need them skip and say so. The package is built once per test session with
``colcon build --packages-select emps_control`` in a temporary workspace (``colcon_workspace``
in conftest.py, shared with test_package_layout.py), and every command runs in the environment
``source install/setup.bash`` gives, with the virtualenv as the underlay (it plays
``/opt/ros/jazzy``) and the session's own ROS graph (``launching.ros_env``). ``ros2`` never
starts its daemon here (``--no-daemon`` where a verb has it; the session stops any daemon of
its domain at the end).
"""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

from emps_control import launching

REPO = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = "emps_control"
BIN = pathlib.Path(sys.executable).parent
TOOLS = REPO.parent / "shared" / "ros2_tools"
ROS2 = BIN / "ros2"
LAUNCH_TEST = BIN / "launch_test"
# What a checkout holds that is not the package's source (copied as `cp -r` would, less these).
NOT_SOURCE = (".venv", ".git", "build", "install", "log", "out", "bags", "__pycache__",
              ".pytest_cache", ".ruff_cache", "*.egg-info")
READY_TIMEOUT = 60.0   # s for a node started by `ros2 run` to log "ready" on a loaded machine


def install_tools() -> None:
    """Install ../shared/ros2_tools into this environment (idempotent), or skip the test."""
    script = TOOLS / "install.sh"
    if not script.is_file():
        pytest.skip(f"{TOOLS} is absent: the tests of the real ros2 CLI and launch need the "
                    "ROS 2 Jazzy tools it holds (see its README.md)")
    result = subprocess.run([str(script), sys.executable], capture_output=True, text=True,
                            stdin=subprocess.DEVNULL, timeout=900)
    assert result.returncode == 0, f"{script} failed:\n{result.stdout}\n{result.stderr}"
    assert ROS2.is_file() and LAUNCH_TEST.is_file(), result.stdout


def build(root: pathlib.Path) -> pathlib.Path:
    """Copy the source to ``root/src`` and ``colcon build`` it there; return the install base."""
    source = root / "src" / PACKAGE
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(*NOT_SOURCE), symlinks=True)
    env = dict(os.environ)
    env["COLCON_HOME"] = str(root / "colcon_home")   # no user defaults or mixins
    env.pop("COLCON_DEFAULTS_FILE", None)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    result = subprocess.run([str(BIN / "colcon"), "build", "--packages-select", PACKAGE],
                            cwd=root, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"
    return root / "install"


def sourced_env(install: pathlib.Path) -> dict[str, str]:
    """Return the environment ``source install/setup.bash`` gives over the venv as underlay."""
    base = launching.ros_env()
    base["AMENT_PREFIX_PATH"] = sys.prefix            # the venv plays /opt/ros/jazzy
    base["PATH"] = os.pathsep.join((str(BIN), base.get("PATH", "")))
    base.pop("PYTHONPATH", None)
    base["ROS_LOG_DIR"] = str(install.parent / "ros_log")
    dump = subprocess.run(["bash", "-c", f"source '{install}/setup.bash' && env -0"],
                          env=base, capture_output=True, check=True, timeout=60)
    return dict(line.split("=", 1) for line in dump.stdout.decode().split("\0") if "=" in line)


class Workspace:
    """A colcon workspace holding the built package, and the real ``ros2`` run against it."""

    def __init__(self, root: pathlib.Path):
        self.root = root
        self.install = root / "install"     # built by build(root)
        self.prefix = self.install / PACKAGE
        self.share = self.prefix / "share" / PACKAGE
        self.config = self.share / "config"
        self.env = sourced_env(self.install)

    def ros2(self, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        """Run ``ros2 ARGS`` to its end in the workspace's environment (stdout and stderr)."""
        return subprocess.run([str(ROS2), *args], env=self.env, cwd=self.root,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              timeout=timeout)

    def ros2_until(self, *args: str, expect: str, timeout: float = 30.0) -> str:
        """Run ``ros2 ARGS`` until its output matches the regex ``expect``; return the output.

        For the first query of a node just started: discovery may not have reached a fresh
        ``ros2`` process yet ("Node not found").
        """
        deadline = time.monotonic() + timeout
        while True:
            result = self.ros2(*args, timeout=timeout)
            output = result.stdout + result.stderr
            if re.search(expect, output):
                return output
            if time.monotonic() > deadline:
                raise AssertionError(f"ros2 {' '.join(args)}: no {expect!r} within {timeout:g} s"
                                     f" (exit {result.returncode}):\n{output}")
            time.sleep(0.5)

    def start(self, *args: str, name: str, group: launching.NodeGroup,
              cwd: pathlib.Path | None = None) -> launching.NodeProcess:
        """Start ``ros2 ARGS`` (``run``, ``launch``, ``topic hz``...) as a process of ``group``."""
        return group.start(ROS2, list(args), name=name, env=self.env, cwd=cwd or self.root)

    def run_node(self, executable: str, *ros_args: str, group: launching.NodeGroup,
                 name: str | None = None, wait: bool = True) -> launching.NodeProcess:
        """``ros2 run emps_control EXECUTABLE ROS_ARGS``; wait for its "ready" log line."""
        process = self.start("run", PACKAGE, executable, *ros_args, name=name or executable,
                             group=group)
        if wait:
            assert process.wait_for_log(r"\bready\b", READY_TIMEOUT), process.log_text()
        return process

    def stop_daemon(self) -> None:
        """Stop a ``ros2`` daemon of this domain, should anything have started one."""
        self.ros2("daemon", "stop", timeout=30)


def interrupt(process: launching.NodeProcess, timeout: float = 20.0) -> int | None:
    """Ctrl-C: SIGINT to the process group, as a terminal does; return the exit code."""
    process.send_signal(signal.SIGINT)
    return process.wait(timeout)
