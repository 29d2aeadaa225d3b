"""Simulator of the electromechanical positioning system (EMPS), importable without ROS."""
