"""Start node processes in an isolated ROS graph, for tests, the demo and benchmarks.

There is no ``launch`` / ``ros2 run`` here, so this is the small part of them we need: start the
same console scripts ``ros2 run emps_control <exe>`` would start, each in its own process group
with its output in a log file, stop them like Ctrl-C does (SIGINT, then SIGTERM, then a stack
dump request and SIGKILL), and make sure none outlives its parent (``node_group``, an ``atexit``
hook and, on Linux, a parent-death SIGTERM: a node whose parent was SIGKILLed still shuts down
cleanly).
:func:`ros_env` isolates the graph: a per-process ``ROS_DOMAIN_ID``, discovery on localhost
only, Fast DDS.

Two drives side by side (checked with two namespaced publisher/subscriber process pairs,
rclpy 7.1.6 / Fast DDS, Jazzy): start each drive's processes with
``--ros-args -r __ns:=/axis1 -r /clock:=clock`` (and ``/axis2``). The remap rule matches the
fully qualified ``/clock`` that rclpy's ``TimeSource`` subscribes to (and that ``plant_sim``
publishes), and its relative replacement expands in the node's namespace, so each drive's clock
becomes ``/axisN/clock``: a node with ``use_sim_time:=true`` in ``/axis1`` follows only
``/axis1/clock``, no crosstalk, and relative topics (``measurement``, ...) land in the namespace
without remapping. Use the same arguments for a recorder of that drive. Caveat: node-internal
code that queries the graph with a literal ``/clock`` (``get_publishers_info_by_topic`` does not
remap) must resolve the name first with ``Node.resolve_topic_name``.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import functools
import importlib.metadata
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Iterable, Iterator, Mapping, Sequence

from emps_control.nodes import STACK_DUMP_SIGNAL

DOMAIN_ID_RANGE = (1, 100)
STACK_DUMP_WAIT = 0.5                # s given to write them before SIGKILL
PACKAGE = "emps_control"
PACKAGE_ROOT = pathlib.Path(__file__).resolve().parent.parent

_domain_id: int | None = None
_live: set[NodeProcess] = set()
_live_lock = threading.Lock()


def process_domain_id() -> int:
    """Return this process's ROS domain id, chosen once in ``DOMAIN_ID_RANGE`` from the pid.

    Derived from the pid so that concurrent test runs, demos and benchmarks get different
    domains, and fixed for the process so that all its nodes and children meet in one graph.
    """
    global _domain_id
    if _domain_id is None:
        low, high = DOMAIN_ID_RANGE
        _domain_id = low + os.getpid() % (high - low + 1)
    return _domain_id


def set_process_domain_id(domain_id: int) -> None:
    """Fix the domain id that :func:`ros_env` uses by default (e.g. from a test session)."""
    global _domain_id
    if not 0 <= int(domain_id) <= 232:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..232 for Fast DDS, not {domain_id}")
    _domain_id = int(domain_id)


def fastdds_profile() -> pathlib.Path:
    """Path of the package's Fast DDS profile (``config/fastdds_udp.xml``: UDP only)."""
    from emps_control.config import config_dir

    return config_dir() / "fastdds_udp.xml"


def ros_env(domain_id: int | None = None, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Return ``os.environ`` (or ``base``) plus the settings for an isolated, local ROS graph.

    ``ROS_DOMAIN_ID`` is ``domain_id`` or :func:`process_domain_id`; discovery is limited to
    localhost (``ROS_LOCALHOST_ONLY``, deprecated in Jazzy, is removed so it cannot conflict);
    the RMW is Fast DDS with the package's UDP-only profile (:func:`fastdds_profile`) unless
    ``FASTRTPS_DEFAULT_PROFILES_FILE`` is set already; Python output is unbuffered so logs are
    complete when a node is killed.
    """
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(process_domain_id() if domain_id is None else int(domain_id))
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    # UDP over loopback, no shared memory: a killed peer cannot freeze a writer (the file says
    # why); a profile file of the caller's own stays. For the LOCALHOST range rmw_fastrtps
    # replaces a profile's transports by its own (shared memory and UDP), so with ours the
    # range is SYSTEM_DEFAULT and the profile keeps discovery and data on 127.0.0.1.
    profile = str(fastdds_profile())
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", profile)
    ours = env["FASTRTPS_DEFAULT_PROFILES_FILE"] == profile
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT" if ours else "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def _param_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_param_value(v) for v in value) + "]"
    return str(value)


def ros_args(
    *,
    namespace: str | None = None,
    name: str | None = None,
    params: Mapping[str, object] | None = None,
    remaps: Mapping[str, str] | None = None,
    param_files: Iterable[str | os.PathLike] = (),
    log_level: str | None = None,
) -> list[str]:
    """Build ``--ros-args ...`` for a node: namespace, name, remaps, parameter files, parameters.

    Values are written in the ``-p name:=value`` YAML syntax (lists as ``[a,b]``).
    """
    args = ["--ros-args"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    if name:
        args += ["-r", f"__node:={name}"]
    for source, target in (remaps or {}).items():
        args += ["-r", f"{source}:={target}"]
    for path in param_files:
        args += ["--params-file", str(path)]
    for key, value in (params or {}).items():
        args += ["-p", f"{key}:={_param_value(value)}"]
    if log_level:
        args += ["--log-level", log_level]
    return args


def _setup_py_entry_points() -> dict[str, str]:
    setup_py = PACKAGE_ROOT / "setup.py"
    try:
        text = setup_py.read_text(encoding="utf-8")
    except OSError:
        return {}
    pattern = r"['\"]\s*([\w.-]+)\s*=\s*([\w.]+\s*:\s*\w+)\s*['\"]"
    return {name: target.replace(" ", "") for name, target in re.findall(pattern, text)}


def _entry_point(executable: str) -> str | None:
    for entry in importlib.metadata.entry_points(group="console_scripts", name=executable):
        return entry.value
    return _setup_py_entry_points().get(executable)


def node_command(executable: str | os.PathLike, args: Sequence[str] = ()) -> list[str]:
    """Return the command line that runs ``executable`` with ``args``.

    A path is run as is; a bare name is the console script next to ``sys.executable`` or in
    ``<prefix>/lib/emps_control`` (what ``ros2 run`` would start); failing that, its entry
    point (package metadata, ``setup.py``) through this interpreter; a dotted
    name is run with ``python -m``.
    """
    executable = str(executable)
    if os.sep in executable:
        return [executable, *args]
    for script in (pathlib.Path(sys.executable).parent / executable,
                   pathlib.Path(sys.prefix) / "lib" / PACKAGE / executable):
        if script.is_file() and os.access(script, os.X_OK):
            return [str(script), *args]
    target = _entry_point(executable)
    if target:
        module, _, func = target.partition(":")
        code = f"import sys; from {module} import {func}; sys.exit({func}())"
        return [sys.executable, "-c", code, *args]
    if "." in executable:
        return [sys.executable, "-m", executable, *args]
    found = shutil.which(executable)
    if found:
        return [found, *args]
    raise FileNotFoundError(f"no executable or entry point named {executable!r}")


def _load_libc():
    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None


_LIBC = _load_libc() if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1


def _child_setup(die_with_parent: bool) -> None:
    """In the forked child, before exec: default SIGINT/SIGTERM handling, parent-death signal.

    A shell's background job ignores SIGINT and children inherit that, which would make the
    Ctrl-C-like stop a no-op. The parent-death signal is SIGTERM, so that a node whose parent
    was killed still shuts down cleanly (a recorder finalises its bag) instead of living on.
    Only libc calls: this runs between fork and exec.
    """
    _LIBC.signal(int(signal.SIGINT), 0)  # SIG_DFL
    _LIBC.signal(int(signal.SIGTERM), 0)
    if die_with_parent:
        _LIBC.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


class NodeProcess:
    """One node process in its own process group, with stdout and stderr in one log file."""

    def __init__(
        self,
        executable: str | os.PathLike,
        args: Sequence[str] = (),
        *,
        env: Mapping[str, str] | None = None,
        name: str | None = None,
        log_dir: str | os.PathLike | None = None,
        cwd: str | os.PathLike | None = None,
    ):
        self.executable = str(executable)
        self.args = [str(a) for a in args]
        self.name = name or pathlib.Path(self.executable).name
        self.env = dict(ros_env() if env is None else env)
        self.cwd = cwd
        self.log_dir = pathlib.Path(log_dir or tempfile.mkdtemp(prefix="emps_nodes_"))
        self.log_path = self._free_log_path()
        self.command = node_command(self.executable, self.args)
        self._popen: subprocess.Popen | None = None
        self._stopped = False

    def _free_log_path(self) -> pathlib.Path:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / f"{self.name}.log"
        index = 1
        while path.exists():
            path = self.log_dir / f"{self.name}-{index}.log"
            index += 1
        return path

    def start(self) -> NodeProcess:
        """Start the process (once); returns self."""
        if self._popen is not None:
            raise RuntimeError(f"{self.name} was started already")
        env = dict(self.env)
        if self.command[0] == sys.executable:
            env["PYTHONPATH"] = os.pathsep.join(
                p for p in (str(PACKAGE_ROOT), env.get("PYTHONPATH", "")) if p)
        with open(self.log_path, "wb") as log:
            self._popen = subprocess.Popen(
                self.command,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                cwd=self.cwd,
                start_new_session=True,
                preexec_fn=self._preexec(),
            )
        with _live_lock:
            _live.add(self)
        return self

    @staticmethod
    def _preexec():
        if _LIBC is None:
            return None
        # The parent-death signal follows the forking *thread*: tie only to the main thread.
        die = threading.current_thread() is threading.main_thread()
        return functools.partial(_child_setup, die)

    @property
    def pid(self) -> int | None:
        """Process id (also the process group id), None before start."""
        return self._popen.pid if self._popen else None

    @property
    def returncode(self) -> int | None:
        """Exit code once it has exited (negative: killed by that signal), else None."""
        return self.poll()

    @property
    def running(self) -> bool:
        """Whether it was started and has not exited."""
        return self._popen is not None and self._popen.poll() is None

    def poll(self) -> int | None:
        """Return the exit code if it has exited, else None."""
        if self._popen is None:
            return None
        code = self._popen.poll()
        if code is not None:
            self._forget()
        return code

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for it to exit; return the exit code, or None on timeout."""
        if self._popen is None:
            raise RuntimeError(f"{self.name} was not started")
        try:
            code = self._popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        self._forget()
        return code

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` to its whole process group, as a terminal's Ctrl-C does."""
        if self._popen is None or self._stopped:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self._popen.pid, sig)

    def stop(self, timeout: float = 5.0) -> int:
        """Stop it (SIGINT, then SIGTERM, ``timeout`` s each, then SIGKILL); return the exit code.

        Before SIGKILL it sends ``STACK_DUMP_SIGNAL``, so the node logs where it hung.

        Whatever is left in its process group afterwards is killed too.
        """
        if self._popen is None:
            raise RuntimeError(f"{self.name} was not started")
        if self._stopped:
            return self._popen.returncode
        code = self._popen.poll()
        for sig in (signal.SIGINT, signal.SIGTERM):
            if code is not None:
                break
            self.send_signal(sig)
            code = self.wait(timeout)
        if code is None:
            self._dump_stacks()
            self.send_signal(signal.SIGKILL)
            code = self._popen.wait()
        self.send_signal(signal.SIGKILL)  # leftovers of the group, if any
        self._stopped = True  # no more group signals: the id may be reused later
        self._forget()
        return code

    def _dump_stacks(self) -> None:
        """Ask a node that ignored SIGINT and SIGTERM to log where it is stuck.

        Its threads' Python stacks (see ``nodes.process.run_node``), so that the log says why
        it was killed.
        """
        with contextlib.suppress(ProcessLookupError, PermissionError, subprocess.TimeoutExpired):
            os.kill(self._popen.pid, STACK_DUMP_SIGNAL)
            self._popen.wait(STACK_DUMP_WAIT)

    def kill(self) -> int:
        """SIGKILL the process group at once (crash tests); return the exit code."""
        if self._popen is None:
            raise RuntimeError(f"{self.name} was not started")
        if self._stopped:
            return self._popen.returncode
        self.send_signal(signal.SIGKILL)
        code = self._popen.wait()
        self._stopped = True
        self._forget()
        return code

    def log_text(self) -> str:
        """Everything it has printed so far."""
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return ""

    def wait_for_log(self, pattern: str, timeout: float = 10.0) -> re.Match | None:
        """Wait until its log matches the regex ``pattern``; None on timeout or exit."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            match = regex.search(self.log_text())
            if match or time.monotonic() > deadline:
                return match
            if not self.running:
                return regex.search(self.log_text())
            time.sleep(0.05)

    def _forget(self) -> None:
        with _live_lock:
            _live.discard(self)

    def __enter__(self) -> NodeProcess:
        """Start on entering a ``with`` block (if not started yet)."""
        if self._popen is None:
            self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Stop on leaving the block, also on exceptions."""
        if self._popen is not None:
            self.stop()

    def __repr__(self) -> str:
        """Name, pid and state, for test failure messages."""
        state = "running" if self.running else f"exited {self.poll()}"
        return f"<NodeProcess {self.name} pid={self.pid} {state} log={self.log_path}>"


class NodeGroup:
    """Processes started together that are stopped together, last started first."""

    def __init__(
        self,
        env: Mapping[str, str] | None = None,
        log_dir: str | os.PathLike | None = None,
        stop_timeout: float = 5.0,
    ):
        self.env = dict(ros_env() if env is None else env)
        self.log_dir = pathlib.Path(log_dir or tempfile.mkdtemp(prefix="emps_nodes_"))
        self.stop_timeout = stop_timeout
        self.processes: list[NodeProcess] = []

    def start(
        self,
        executable: str | os.PathLike,
        args: Sequence[str] = (),
        *,
        name: str | None = None,
        env: Mapping[str, str] | None = None,
        cwd: str | os.PathLike | None = None,
    ) -> NodeProcess:
        """Start a process in this group (the group's env unless ``env`` is given)."""
        process = NodeProcess(executable, args, env=self.env if env is None else env, name=name,
                              log_dir=self.log_dir, cwd=cwd)
        self.processes.append(process)
        return process.start()

    def stop_all(self, timeout: float | None = None) -> dict[str, int]:
        """Stop every process still running; return ``{name: exit code}`` of all started."""
        timeout = self.stop_timeout if timeout is None else timeout
        codes: dict[str, int] = {}
        for process in reversed(self.processes):
            if process.pid is None:
                continue
            try:
                codes[process.name] = process.stop(timeout)
            except BaseException:
                process.send_signal(signal.SIGKILL)
                raise
        return codes

    def logs(self) -> str:
        """All logs, each under a header line, for test failure reports."""
        return "\n".join(f"----- {p.name} ({p.log_path}) -----\n{p.log_text()}"
                         for p in self.processes)


@contextlib.contextmanager
def node_group(
    env: Mapping[str, str] | None = None,
    log_dir: str | os.PathLike | None = None,
    stop_timeout: float = 5.0,
) -> Iterator[NodeGroup]:
    """Yield a :class:`NodeGroup` whose processes are all dead when the block is left.

    Also on exceptions and KeyboardInterrupt: a second interrupt while stopping escalates to
    SIGKILL for the rest.
    """
    group = NodeGroup(env=env, log_dir=log_dir, stop_timeout=stop_timeout)
    try:
        yield group
    finally:
        try:
            group.stop_all()
        except BaseException:
            for process in group.processes:
                process.send_signal(signal.SIGKILL)
            raise


@atexit.register
def _kill_leftovers() -> None:
    with _live_lock:
        leftovers = list(_live)
    for process in leftovers:
        with contextlib.suppress(Exception):
            process.stop(timeout=1.0)
