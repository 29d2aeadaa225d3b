"""The plant's messages built from the simulator's and the loop's values (doc/nodes/plant_sim.md).

One place for the layouts of ``measurement``, ``ground_truth`` and ``plant_state``, so that the
node only says when to publish them.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from emps_control.nodes.messages import status_array
from emps_control.nodes.stamps import stamp_of

NAN = float("nan")


def measurement_msg(stamp, meas) -> JointState:
    """Return a sample's tacho motor velocity (rad/s) and encoder carriage position (m)."""
    return JointState(header=Header(stamp=stamp), name=["motor", "carriage"],
                      position=[NAN, meas.carriage_position], velocity=[meas.motor_velocity, NAN])


def truth_msg(stamp, t) -> JointState:
    """Return the true state: angles, velocities, motor / friction torque, load force."""
    return JointState(header=Header(stamp=stamp), name=["motor", "screw", "carriage"],
                      position=[t.motor_angle, t.screw_angle, t.carriage_position],
                      velocity=[t.motor_velocity, t.screw_velocity, t.carriage_velocity],
                      effort=[t.motor_torque, t.friction_torque, t.load_force])


def state_msg(name: str, loop, sim, readers: dict) -> DiagnosticArray:
    """``plant_state`` at the current sample: one status, OK or WARN (:meth:`PlantLoop.summary`).

    Its key-values (exact floats) are the loop's, the simulator's position and load force and
    ``readers``, the readers each writer has matched.
    """
    values = {**loop.values(), "samples": sim.samples, "time": sim.time,
              "load_force": sim.load_force, **readers}
    ok, message = loop.summary()
    return status_array(name, message, values.items(), stamp_of(sim.samples * loop.period_ns),
                        ok, hardware_id="emps_plant_sim")
