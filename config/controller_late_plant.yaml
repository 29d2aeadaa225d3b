# Override of config/controller.yaml for a drive whose command may come one sample later than
# design_delay (a slower computer, a late answer latched at the next tick). Load it after
# controller.yaml:
#   ros2 run emps_control controller --ros-args --params-file config/controller.yaml \
#       --params-file config/controller_late_plant.yaml
#   emps_evaluate --params config/controller_late_plant.yaml --plant-delay 0.002
# With the shipped tuning the loop with the screw stuck is unstable one sample later (|z| 1.034
# at 88 Hz, emps_design_report's "sticking +1"), and Coulomb friction then sustains a 70-90 Hz
# stick-slip cycle at rest. A tighter twist weight damps the motor swinging on the coupling, a
# larger load-torque noise damps it further and takes tacho noise out of u at rest, a tighter
# position weight keeps linear from creeping (README, "Plant delay one sample longer than
# designed"): 0.985 at 88 Hz. Not the default: after saturation and after a move linear and
# injected can stick or creep a few counts where the shipped tuning rests (same README section).
/**/controller:
  ros__parameters:
    lqr:
      position_tolerance: 1.2e-5    # m (controller.yaml: 2.0e-5)
      twist_tolerance: 0.0035       # rad (controller.yaml: 0.005)
    lqe:
      load_torque_noise: 1.0e-2     # N m (controller.yaml: 2.0e-3)
