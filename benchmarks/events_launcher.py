"""Run one of the project's node classes on rclpy's EventsExecutor (benchmark-local prototype).

``events_launcher.py plant_sim|reference_generator|controller [--ros-args ...]`` builds the
same node class the console script builds, but spins it with
``rclpy.experimental.EventsExecutor`` (``spin_once`` in a loop: ``EventsExecutor.spin()``
delivered no subscription callbacks in the ping-pong test) instead of ``rclpy.spin``'s
``SingleThreadedExecutor``. Used by ros_bench.py to measure what that change would gain.
"""

from __future__ import annotations

import importlib
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor

NODE_CLASSES = {
    "plant_sim": ("emps_plant_sim.node", "PlantSimNode"),
    "reference_generator": ("emps_control.nodes.reference_node", "ReferenceNode"),
    "controller": ("emps_control.nodes.controller_node", "ControllerNode"),
}


def main(argv=None) -> int:
    """Spin the named node until SIGINT / shutdown."""
    argv = sys.argv[1:] if argv is None else argv
    module, cls = NODE_CLASSES[argv[0]]
    rclpy.init(args=[sys.argv[0], *argv[1:]])
    executor = EventsExecutor()
    node = None
    try:
        node = getattr(importlib.import_module(module), cls)()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
