"""ROS 2 nodes: thin adapters over the emps_control core."""
