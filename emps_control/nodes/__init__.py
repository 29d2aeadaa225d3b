"""ROS 2 nodes: thin adapters over the emps_control core.

This file imports nothing of ROS, so a launcher can read what a node process promises it
without loading rclpy.
"""

import signal

# A node process writes its threads' Python stacks to stderr on this signal (process.run_node);
# emps_control.launching sends it to a node that ignored SIGINT and SIGTERM, before SIGKILL.
STACK_DUMP_SIGNAL = signal.SIGUSR1
