r"""One EMPS drive on a full ROS 2 install: ``ros2 launch emps_control emps.launch.py``.

Starts what ``emps_demo`` starts for one run (``emps_control.demo_run.node_overrides``), with the
same parameter files and overrides: ``plant_sim`` (lockstep by default), ``reference_generator``,
``controller`` and, with ``record:=true``, the ``recorder``. Examples::

    ros2 launch emps_control emps.launch.py compensation:=feedforward profile:=reversal
    ros2 launch emps_control emps.launch.py profile:=standstill step_force:=150.0 \\
        step_time:=0.01 record:=true output_dir:=bags/disturbance_injected
    ros2 launch emps_control emps.launch.py namespace:=axis2

``autostart`` (default true) lets the plant step as soon as the loop is closed; with
``record:=true`` it steps once the recorder records every topic (its log line "all topics
found", then ``MATCH_MARGIN`` for the publishers' side to match too), started by ``ros2 service
call <namespace>/plant_sim/start``, so the bag holds every sample from 0 on, as ``emps_demo``
does. ``autostart:=false``: call that service yourself. Every node remaps ``/clock`` to
``clock``: in the root namespace that is ``/clock`` itself, in ``namespace:=axisN`` each drive
gets its own ``/axisN/clock`` (see ``emps_control/launching.py``). The plant owns time:
``reference_generator`` and ``controller`` run with ``use_sim_time`` (as ``emps_demo`` and the
README start them), so their log lines carry sim time; the loop itself goes by the stamps.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import (
    DeclareLaunchArgument,
    ExecuteProcess,
    OpaqueFunction,
    RegisterEventHandler,
    TimerAction,
)
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessIO
from launch.launch_description import LaunchDescription
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

PACKAGE = "emps_control"
MATCH_MARGIN = 2.0   # s after "all topics found" before the plant starts (emps_demo's margin)
ARGUMENTS = (
    ("namespace", "", "namespace of the drive's nodes and topics ('' = root)"),
    ("compensation", "injected", "controller: none | linear | injected | feedforward | switched"),
    ("profile", "reversal", "reference_generator: unidirectional | reversal | standstill"),
    ("timing_mode", "lockstep", "plant_sim: lockstep | realtime"),
    ("autostart", "true", "plant_sim: step once the loop is closed (false: wait for ~/start)"),
    ("step_force", "0.0", "plant_sim disturbance.step_force: load force step (N); the "
                          "disturbance scenario uses 150.0"),
    ("step_time", "0.0", "plant_sim disturbance.step_time: sim time of the step (s); the "
                         "disturbance scenario uses 0.01"),
    ("record", "false", "also start the recorder"),
    ("output_dir", "", "recorder: bag directory to create ('' = bags/<date-time>)"),
)


def _start_plant(context):
    """``ros2 service call <namespace>/plant_sim/start std_srvs/srv/Trigger``."""
    namespace = context.launch_configurations["namespace"].strip("/")
    service = f"/{namespace}/plant_sim/start" if namespace else "/plant_sim/start"
    return [ExecuteProcess(cmd=["ros2", "service", "call", service, "std_srvs/srv/Trigger"],
                           name="start_plant", output="screen")]


def _when_recording(event):
    """Start the plant once the recorder has found every topic."""
    if b"all topics found" in event.text:
        return [TimerAction(period=MATCH_MARGIN, actions=[OpaqueFunction(function=_start_plant)])]
    return None


def generate_launch_description():
    """Declare the arguments and the four nodes."""
    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    arg = LaunchConfiguration
    namespace = arg("namespace")
    remappings = [("/clock", "clock")]

    def node(executable, params_file, overrides, **kwargs):
        parameters = ([os.path.join(config, params_file)] if params_file else []) + [overrides]
        return Node(package=PACKAGE, executable=executable, name=executable,
                    namespace=namespace, parameters=parameters, remappings=remappings,
                    output="screen", emulate_tty=True, **kwargs)

    record, autostart = arg("record"), arg("autostart")
    recorder = node("recorder", "recorder.yaml", {
        "output_dir": ParameterValue(arg("output_dir"), value_type=str),
    }, condition=IfCondition(record))
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=description)
          for name, default, description in ARGUMENTS),
        node("plant_sim", "plant.yaml", {
            "timing_mode": ParameterValue(arg("timing_mode"), value_type=str),
            # recording: the plant waits for the recorder (below)
            "autostart": ParameterValue(PythonExpression(
                ["'", autostart, "' == 'true' and '", record, "' != 'true'"]), value_type=bool),
            # typed: "150" on the command line must still be a double parameter
            "disturbance.step_force": ParameterValue(arg("step_force"), value_type=float),
            "disturbance.step_time": ParameterValue(arg("step_time"), value_type=float),
        }),
        node("reference_generator", "reference.yaml", {
            "profile": ParameterValue(arg("profile"), value_type=str),
            "autostart": True,
            "use_sim_time": True,
        }),
        node("controller", "controller.yaml", {
            "compensation": ParameterValue(arg("compensation"), value_type=str),
            "use_sim_time": True,
        }),
        recorder,
        RegisterEventHandler(OnProcessIO(target_action=recorder, on_stderr=_when_recording),
                             condition=IfCondition(PythonExpression(
                                 ["'", autostart, "' == 'true' and '", record, "' == 'true'"]))),
    ])
