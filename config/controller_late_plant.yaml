# Override of config/controller.yaml for a drive whose command may come one sample later than
# design_delay (a slower computer, a late answer latched at the next tick). Load it after
# controller.yaml:
#   ros2 run emps_control controller --ros-args --params-file config/controller.yaml \
#       --params-file config/controller_late_plant.yaml
#   emps_evaluate --params config/controller_late_plant.yaml --plant-delay 0.002
# A tighter coupling-twist weight damps the 70-90 Hz stick-slip limit cycle that one sample
# more of delay sustains with the shipped tuning (README, "Plant delay one sample longer than
# designed"); the price is more tacho noise in u at rest. Margins: emps_design_report --params.
/**/controller:
  ros__parameters:
    lqr:
      twist_tolerance: 0.0015       # rad (controller.yaml: 0.005)
