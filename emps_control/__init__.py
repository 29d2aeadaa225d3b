"""Controller core, reference profiles, evaluation and ROS nodes of the EMPS drive."""
