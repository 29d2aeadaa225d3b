"""launch_testing test of ``launch/emps.launch.py``, run by ``launch_test`` (test/test_launch.py).

The installed launch file is included as ``ros2 launch emps_control emps.launch.py`` would run
it, with the launch arguments in ``EMPS_LAUNCH_ARGS`` (``namespace:=axis2 record:=true
output_dir:=...``), which the tests read too. While it runs: every node is up and the loop
runs (the measurement's stamp advances on the sample grid). After launch_testing has shut the
launch down (SIGINT to every process, as Ctrl-C does): every process exited with code 0 and,
with ``record:=true``, the bag is complete (rosbags reads it; each loop topic holds every
sample from 0 on).
"""

import os
import pathlib
import time
import unittest

import launch_testing
import launch_testing.actions
import launch_testing.asserts
import launch_testing.markers
import pytest
import rclpy
from ament_index_python.packages import get_package_share_directory
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from sensor_msgs.msg import JointState

from launch import LaunchDescription

PACKAGE = "emps_control"
LOOP_SAMPLES = 300              # the loop must get this far (0.3 s of sim time)
TIMEOUT = 90.0                  # s of wall time for start-up and those samples
SAMPLE_NS = 1_000_000


def _arguments() -> dict:
    """Return the launch arguments of this run: ``EMPS_LAUNCH_ARGS``, ``name:=value ...``."""
    return dict(arg.split(":=", 1) for arg in os.environ.get("EMPS_LAUNCH_ARGS", "").split()
                if ":=" in arg)


@pytest.mark.launch_test
@launch_testing.markers.keep_alive
def generate_test_description():
    """Include the installed emps.launch.py; the tests start at once."""
    path = pathlib.Path(get_package_share_directory(PACKAGE)) / "launch" / "emps.launch.py"
    include = IncludeLaunchDescription(PythonLaunchDescriptionSource(str(path)),
                                       launch_arguments=_arguments().items())
    return LaunchDescription([include, launch_testing.actions.ReadyToTest()])


class TestLoopRuns(unittest.TestCase):
    """While the launch runs."""

    def test_nodes_up_and_loop_runs(self, proc_output):
        """The nodes log "ready"; the measurement stamps advance on the sample grid to 0.3 s."""
        for node in ("plant_sim", "reference_generator", "controller"):
            proc_output.assertWaitFor(f"{node}]: ready", timeout=TIMEOUT)   # [ns.node]
        if _arguments().get("record") == "true":
            # the plant waits for the recorder, then the launch file starts it
            proc_output.assertWaitFor("waiting for ~/start", timeout=TIMEOUT)
            proc_output.assertWaitFor("success=True", timeout=TIMEOUT, stream="stdout")
        namespace = _arguments().get("namespace", "")
        rclpy.init()
        try:
            node = rclpy.create_node("emps_launch_test")
            stamps = []
            node.create_subscription(
                JointState, f"/{namespace}/measurement".replace("//", "/"),
                lambda msg: stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec),
                1000)
            deadline = time.monotonic() + TIMEOUT
            while (not stamps or stamps[-1] < LOOP_SAMPLES * SAMPLE_NS) \
                    and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.1)
            node.destroy_node()
        finally:
            rclpy.shutdown()
        self.assertTrue(stamps, "no measurement received")
        self.assertGreaterEqual(stamps[-1], LOOP_SAMPLES * SAMPLE_NS)
        self.assertEqual({s % SAMPLE_NS for s in stamps}, {0}, "stamps off the sample grid")
        # (a sample may come twice: in lockstep the plant sends it again while it waits)
        back = [(i, a, b) for i, (a, b) in enumerate(zip(stamps, stamps[1:])) if b < a]
        self.assertFalse(back, f"stamps go back (of {len(stamps)}): {back[:5]}")


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    """After launch_testing has interrupted every process."""

    def test_exit_codes(self, proc_info):
        """Every node ended with exit code 0."""
        launch_testing.asserts.assertExitCodes(proc_info)

    def test_bag_complete(self):
        """With record:=true, every loop topic holds each sample from 0 to its last."""
        arguments = _arguments()
        if arguments.get("record") != "true":
            self.skipTest("record:=true not given")
        from emps_control.bag_reader import read_bag, read_metadata

        path = arguments["output_dir"]
        self.assertTrue(read_metadata(path)["message_count"])
        namespace = arguments.get("namespace", "").strip("/")
        topics = [f"/{namespace}/{t}" if namespace else f"/{t}" for t in
                  ("measurement", "command", "reference", "ground_truth", "controller_state")]
        bag = read_bag(path, topics)
        self.assertEqual(sorted(bag), sorted(topics))
        for topic, messages in bag.items():
            ks = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) // SAMPLE_NS
                  for _, m in messages]
            # every sample from 0 to the last (a re-offered start-up sample may come twice)
            self.assertGreaterEqual(len(ks), LOOP_SAMPLES, topic)
            self.assertEqual(sorted(set(ks)), list(range(max(ks) + 1)), f"{topic}: samples missing")
