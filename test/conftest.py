"""Shared test setup: an isolated ROS graph per pytest process, rclpy contexts, node processes.

Every pytest process (also each xdist worker) gets its own ``ROS_DOMAIN_ID`` derived from its
pid and discovery on localhost only, so concurrent runs on one machine do not see each other;
the node processes started through :mod:`emps_control.launching` inherit the same domain.
"""

from __future__ import annotations

import os
import pathlib
import time

import pytest

from emps_control import launching

SESSION_DOMAIN_RANGE = (1, 200)
_ISOLATION_VARS = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                   "ROS_LOCALHOST_ONLY")


def session_domain_id() -> int:
    """Return the domain id of this pytest process: from the pid, in 1..200 (never 0)."""
    low, high = SESSION_DOMAIN_RANGE
    return low + os.getpid() % (high - low + 1)


def shared_benchmark_dir() -> pathlib.Path:
    """Return the project's shared copy of the EMPS benchmark (with its CSV), beside the repo."""
    return pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "emps_benchmark"


def pytest_configure(config):
    """Register the markers, so ``-m 'not ros'`` / ``-m 'not slow'`` select fast unit tests."""
    config.addinivalue_line("markers", "ros: starts ROS nodes or node processes (middleware)")
    config.addinivalue_line("markers", "slow: takes more than a few seconds")


def pytest_collection_modifyitems(config, items):
    """Give tests that run node processes one rerun (pytest-rerunfailures).

    They depend on DDS discovery and process start-up timing, which on a loaded 2-core CI
    machine occasionally exceeds a wait; a real failure still fails both attempts, and the
    rerun is reported in the summary ("R"), so flakes stay visible.
    """
    for item in items:
        if item.get_closest_marker("ros") and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=1, reruns_delay=2))


_reruns: list[tuple[str, str]] = []   # (test id, why its first attempt failed)


def pytest_runtest_logreport(report):
    """Keep why a rerun test failed the first time, for the summary (see below)."""
    if report.outcome == "rerun":
        crash = getattr(report.longrepr, "reprcrash", None)
        _reruns.append((report.nodeid, crash.message if crash else str(report.longrepr)))


def pytest_terminal_summary(terminalreporter):
    """Say why each rerun test failed its first attempt: a flake must not pass unexplained."""
    if _reruns:
        terminalreporter.section("why tests were rerun")
        for nodeid, message in _reruns:
            terminalreporter.write_line(f"{nodeid}: {message[:1500]}")


@pytest.fixture(scope="session", autouse=True)
def ros_domain_id():
    """Isolate the session's ROS graph in ``os.environ``; yield the domain id, restore at end."""
    saved = {name: os.environ.get(name) for name in _ISOLATION_VARS}
    domain = session_domain_id()
    launching.set_process_domain_id(domain)
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    yield domain
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


@pytest.fixture
def rclpy_context(ros_domain_id):
    """Yield an initialised rclpy context of its own (no signal handlers); shut down after."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def ros_node(rclpy_context, request):
    """Yield a helper node in ``rclpy_context`` (named after the test); destroyed after."""
    from rclpy.node import Node

    name = "test_" + "".join(c if c.isalnum() else "_" for c in request.node.name)[:50]
    node = Node(name, context=rclpy_context)
    try:
        yield node
    finally:
        node.destroy_node()


@pytest.fixture
def spin_until(rclpy_context):
    """Return ``spin_until(node, predicate, timeout=10.0) -> bool``: spin until it holds.

    On the EventsExecutor, as the nodes: a test node that records a fast lockstep loop must
    keep up with it.
    """
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor(context=rclpy_context)

    def spin(node, predicate, timeout: float = 10.0) -> bool:
        if node not in executor.get_nodes():
            executor.add_node(node)
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            executor.spin_once(timeout_sec=0.05)
        return True

    try:
        yield spin
    finally:
        for node in executor.get_nodes():
            executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)


@pytest.fixture
def nodes(tmp_path, ros_domain_id):
    """Yield a :class:`~emps_control.launching.NodeGroup` (logs in ``tmp_path``); all stopped after.

    The processes' logs are printed at teardown, so a failing test shows them.
    """
    with launching.node_group(env=launching.ros_env(ros_domain_id),
                              log_dir=tmp_path / "logs") as group:
        try:
            yield group
        finally:
            group.stop_all()
            print(group.logs())


@pytest.fixture(scope="session")
def colcon_workspace(tmp_path_factory):
    """Return the root of a workspace where colcon built the package, once per session."""
    import ros2_cli

    root = tmp_path_factory.mktemp("ros2_ws")
    ros2_cli.build(root)
    return root


@pytest.fixture(scope="session")
def ros2_workspace(colcon_workspace, ros_domain_id):
    """Yield the session's colcon build, driven by the real ``ros2`` (or skip without it)."""
    import ros2_cli

    ros2_cli.install_tools()
    workspace = ros2_cli.Workspace(colcon_workspace)
    try:
        yield workspace
    finally:
        workspace.stop_daemon()
