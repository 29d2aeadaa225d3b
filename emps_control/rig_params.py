"""The EMPS benchmark rig's parameters (``config/rig.yaml``) and their mapping onto our plant.

Mapping of the rigid rig onto the two-mass plant
------------------------------------------------
``screw.lead = 2 pi`` m, so ``i = 1`` m/rad: screw and motor angles are metres, torques are
newtons, ``N m s/rad`` is ``N s/m`` and the load-side parameters go in unconverted
(``friction.viscous = Fv``, ``friction.coulomb_* = Fc``, ``amplifier.gain = gtau`` N/V,
``encoder.resolution`` = the data's 0.05 um). The mass ``M`` is split: a share
``motor_mass_fraction`` (1 %) on the motor side, the rest on the load side (a token
``screw.inertia`` of 1e-9 and the carriage), coupled by a spring of stiffness ``w^2 mu``
(``mu`` the reduced mass) that puts the coupling mode at ``coupling_resonance_hz`` = 5 kHz, ten
times the 500 Hz Nyquist frequency, with damping ratio 0.7. Below a few hundred hertz this is
the rigid body ``M q'' = F - friction - offset`` to within ``(f / 5 kHz)^2``; the simulator
discretises exactly (matrix exponential), so the stiff mode costs no accuracy: moving the
resonance anywhere from 2 to 20 kHz, putting 0.1 % or half of M on the motor, or taking 1, 10
or 50 internal steps changes the replay's force error by less than 0.001 points. The current
loop gets a 1e-5 s time constant (it must be > 0), so the force follows the drive voltage at
once. The rig gives no stiction data: break-away = Coulomb, no
Stribeck curve. The benchmark's ``offset`` enters exactly like a constant resisting load force,
``F_l = offset`` (``u_pd = M_fr + F_l i`` opposes positive motion, ARCHITECTURE.md): the
offset of -3.16 N pushes towards positive positions. There is no tacho on the rig: the tacho
of the mapped plant is ideal and unused.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from emps_plant_sim.checks import ParameterError
from emps_plant_sim.params import PlantParams
from emps_plant_sim.simulator import PlantSimulator

from .config import load_config, load_params, node_schema

NODE = "rig"
"""Node name of ``config/rig.yaml``."""

_SCREW_INERTIA = 1e-9  # kg (i = 1): token load-side inertia, the carriage carries the rest

_BREAKAWAY_KEYS = ("friction_model.ms_pos_init", "friction_model.ms_neg_init")
SCHEMA = node_schema(NODE)
_MODEL_GROUPS = ("rig.", "drive.", "controller.", "simulator.")
_MODEL_NAMES = tuple(name for name in SCHEMA.rules if name.startswith(_MODEL_GROUPS))
"""The parameters of :class:`RigParams`: its fields, named by the last part (``rig.mass``)."""


class RigParamError(ParameterError):
    """A rig parameter breaks a rule; the message names the parameter and the rule."""

    owner = "rig"


_TYPES = {"double": float, "int": int}
_Fields = dataclasses.make_dataclass(
    "_Fields", [(name.rsplit(".", 1)[1], _TYPES[SCHEMA.rules[name].type])
                for name in _MODEL_NAMES], frozen=True)


@dataclasses.dataclass(frozen=True)
class RigParams(_Fields):
    """Rigid rig on the load side (kg, N, N s/m, V, s, m) and its simulator mapping.

    The fields are the schema's ``rig.*``, ``drive.*``, ``controller.*`` and ``simulator.*``
    parameters, each named by the last part of its name (``mass``, ``gain``, ``kp``).
    """

    @classmethod
    def from_dict(cls, flat: dict) -> "RigParams":
        """Build from the flat ``rig`` parameters (``rig.mass`` ...): the schema, the relation."""
        values = SCHEMA.validate(flat, RigParamError, _MODEL_NAMES)
        rig = cls(**{name.rsplit(".", 1)[1]: value for name, value in values.items()})
        rig.resonance_above_nyquist()
        return rig

    def resonance_above_nyquist(self) -> None:
        """Relation check: the coupling mode lies well above Nyquist, so the mapping is rigid."""
        if self.coupling_resonance_hz <= 2.0 / self.sample_period:
            raise RigParamError("simulator.coupling_resonance_hz", "must lie well above the "
                                f"Nyquist frequency (> 2 / drive.sample_period = "
                                f"{2.0 / self.sample_period:g} Hz) to be rigid",
                                self.coupling_resonance_hz)

    def friction(self, velocity):
        """Friction plus offset of the rig's model at ``velocity`` (N, arrays allowed)."""
        v = np.asarray(velocity, dtype=float)
        coulomb = np.where(v > 0, self.coulomb_pos, np.where(v < 0, -self.coulomb_neg, 0.0))
        return self.viscous * v + coulomb + self.offset


def _known(path, params: dict, known: set) -> dict:
    """Return ``params`` of the file ``path`` if every key is a ``known`` rig parameter."""
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"{path}: unknown rig parameter(s): {', '.join(unknown)}")
    return params


def load_rig_config(params_files=()) -> dict:
    """Flat ``config/rig.yaml`` parameters, updated by identified parameter files.

    A file may hold a ``rig`` section with the keys of ``config/rig.yaml``, or be what
    ``emps_identify --write-params FILE --units load`` writes: ``rig.*`` keys under
    ``plant_sim`` and the break-away levels ``friction_model.ms_*_init`` under ``controller``
    (these become the LQG friction model's initial levels).
    """
    flat = load_config("rig", NODE)
    known = set(flat) | {f"lqg.{k}" for k in _BREAKAWAY_KEYS}
    for path in params_files or ():
        found = dict(_known(path, load_params(path, NODE), known))
        identified = _known(path, {k: v for k, v in load_params(path, "plant_sim").items()
                                   if k.startswith("rig.")}, known)
        found.update(identified)
        if identified:
            controller = load_params(path, "controller")
            found.update({f"lqg.{k}": controller[k] for k in _BREAKAWAY_KEYS if k in controller})
        if not found:
            raise ValueError(f"{path}: no rig parameters (a 'rig' section, or rig.* under "
                             "plant_sim as written by emps_identify --units load)")
        flat.update(found)
    observer = [name for name in SCHEMA.rules if name not in _MODEL_NAMES]
    flat.update(SCHEMA.validate(flat, RigParamError, observer))
    return flat


def plant_params(rig: RigParams) -> PlantParams:
    """Map the rigid rig onto parameters of our two-mass plant (see the module docstring)."""
    jm = rig.motor_mass_fraction * rig.mass
    jl = rig.mass - jm
    mu = jm * jl / rig.mass
    w = 2.0 * math.pi * rig.coupling_resonance_hz
    return PlantParams.from_dict({
        "sample_period": rig.sample_period,
        "internal_step": rig.sample_period / rig.internal_steps,
        "seed": 0,
        "amplifier.gain": rig.gain,
        "amplifier.saturation": rig.saturation,
        "amplifier.current_loop_time_constant": rig.current_loop_time_constant,
        "amplifier.command_delay": 0.0,     # the rig's controller delays its output itself
        "motor.inertia": jm,
        "coupling.stiffness": w * w * mu,
        "coupling.damping": 2.0 * rig.coupling_damping_ratio * w * mu,
        "screw.inertia": _SCREW_INERTIA,
        "screw.lead": 2.0 * math.pi,
        "carriage.mass": jl - _SCREW_INERTIA,
        "friction.coulomb_pos": rig.coulomb_pos,
        "friction.coulomb_neg": rig.coulomb_neg,
        "friction.breakaway_pos": rig.coulomb_pos,
        "friction.breakaway_neg": rig.coulomb_neg,
        "friction.viscous": rig.viscous,
        "friction.stribeck_velocity": 0.0,
        "friction_wheel.engaged": False,
        "friction_wheel.coulomb": 0.0,
        "friction_wheel.breakaway": 0.0,
        "friction_wheel.viscous": 0.0,
        "tacho.gain": 1.0,
        "tacho.noise_std": 0.0,
        "tacho.offset": 0.0,
        "tacho.adc_bits": 0,
        "tacho.adc_range": 10.0,
        "encoder.resolution": rig.encoder_resolution,
    })


def rig_simulator(rig: RigParams, position: float, velocity: float,
                  force: float = 0.0) -> PlantSimulator:
    """Build a simulator of the rig at ``position`` (m), moving at ``velocity`` (m/s).

    The plant starts sliding in the direction of a non-zero velocity (sticking at zero), with
    the motor force state at ``force`` (N) and the offset as the load force.
    """
    sim = PlantSimulator(plant_params(rig))
    sim.load_force = rig.offset
    sim.set_state([force, position, velocity, position, velocity], int(np.sign(velocity)))
    return sim
