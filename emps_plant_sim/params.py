"""Plant parameters of the EMPS drive, validated once so the physics can trust them."""

from __future__ import annotations

import dataclasses
import math

from .checks import ParameterError
from .parameter_schema import SCHEMA_DIR, load_schema

MAX_DELAY_SAMPLES = 4   # a command delay beyond this is a broken drive, not a model of one
SCHEMA = load_schema(SCHEMA_DIR, "plant_sim")
"""The plant_sim node's parameter schema: the physics' rules and the node's."""


def _parameter(name: str):
    """Return a field read from the schema's parameter ``name`` (its type and rules)."""
    return dataclasses.field(metadata={"parameter": name})


class PlantParamError(ParameterError):
    """A plant parameter breaks a rule; the message names the parameter and the rule."""

    owner = "plant"


@dataclasses.dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the drive (SI units; meaning and rules: the plant_sim schema)."""

    sample_period: float = _parameter("sample_period")
    internal_step: float = _parameter("internal_step")
    seed: int = _parameter("seed")
    amp_gain: float = _parameter("amplifier.gain")
    saturation: float = _parameter("amplifier.saturation")
    current_time_constant: float = _parameter("amplifier.current_loop_time_constant")
    command_delay: float = _parameter("amplifier.command_delay")
    motor_inertia: float = _parameter("motor.inertia")
    stiffness: float = _parameter("coupling.stiffness")
    damping: float = _parameter("coupling.damping")
    screw_inertia: float = _parameter("screw.inertia")
    lead: float = _parameter("screw.lead")
    carriage_mass: float = _parameter("carriage.mass")
    coulomb_pos: float = _parameter("friction.coulomb_pos")
    coulomb_neg: float = _parameter("friction.coulomb_neg")
    breakaway_pos: float = _parameter("friction.breakaway_pos")
    breakaway_neg: float = _parameter("friction.breakaway_neg")
    viscous: float = _parameter("friction.viscous")
    stribeck_velocity: float = _parameter("friction.stribeck_velocity")
    wheel_engaged: bool = _parameter("friction_wheel.engaged")
    wheel_coulomb: float = _parameter("friction_wheel.coulomb")
    wheel_breakaway: float = _parameter("friction_wheel.breakaway")
    wheel_viscous: float = _parameter("friction_wheel.viscous")
    tacho_gain: float = _parameter("tacho.gain")
    tacho_noise_std: float = _parameter("tacho.noise_std")
    tacho_offset: float = _parameter("tacho.offset")
    tacho_adc_bits: int = _parameter("tacho.adc_bits")
    tacho_adc_range: float = _parameter("tacho.adc_range")
    encoder_resolution: float = _parameter("encoder.resolution")

    @classmethod
    def from_dict(cls, flat: dict) -> "PlantParams":
        """Build from a flat ``{'friction.viscous': ...}`` dict: schema rules, then relations."""
        values = SCHEMA.validate(flat, PlantParamError, PARAMETER_NAMES)
        params = cls(**{field.name: values[field.metadata["parameter"]]
                        for field in dataclasses.fields(cls)})
        params.internal_step_divides_sample_period()
        params.command_delay_in_whole_steps()
        params.breakaway_at_least_coulomb()
        return params

    def internal_step_divides_sample_period(self) -> None:
        """Relation check: a sample is a whole number (>= 1) of internal steps."""
        steps = self.sample_period / self.internal_step
        if abs(steps - round(steps)) > 1e-9 * steps or round(steps) < 1:
            raise PlantParamError(
                "internal_step", f"must divide sample_period = {self.sample_period} s into a "
                "whole number of steps", self.internal_step)

    def command_delay_in_whole_steps(self) -> None:
        """Relation check: the command delay is whole internal steps, at most a few samples."""
        delay_steps = self.command_delay / self.internal_step
        if self.command_delay > MAX_DELAY_SAMPLES * self.sample_period * (1 + 1e-9) \
                or abs(delay_steps - round(delay_steps)) > 1e-9 * max(delay_steps, 1.0):
            raise PlantParamError(
                "amplifier.command_delay", f"must be a whole number of internal steps "
                f"({self.internal_step} s) between 0 and {MAX_DELAY_SAMPLES} samples of "
                f"{self.sample_period} s", self.command_delay)

    def breakaway_at_least_coulomb(self) -> None:
        """Relation check: static friction below the Coulomb level is not physical."""
        for side in ("pos", "neg"):
            if getattr(self, f"breakaway_{side}") < getattr(self, f"coulomb_{side}"):
                raise PlantParamError(
                    f"friction.breakaway_{side}", f"must be >= friction.coulomb_{side} = "
                    f"{getattr(self, f'coulomb_{side}')} N m (static friction below the Coulomb "
                    "level is not physical)", getattr(self, f"breakaway_{side}"))

    def to_dict(self) -> dict:
        """Flat parameter dict, the inverse of :meth:`from_dict`."""
        return {field.metadata["parameter"]: getattr(self, field.name)
                for field in dataclasses.fields(self)}

    def replace(self, **changes) -> "PlantParams":
        """Copy with flat-named changes (``{'coupling.stiffness': 4.0}``), validated again."""
        flat = self.to_dict()
        unknown = set(changes) - set(flat)
        if unknown:
            raise PlantParamError(sorted(unknown)[0], "is not a plant parameter")
        flat.update(changes)
        return PlantParams.from_dict(flat)

    # Derived quantities -------------------------------------------------------------------
    @property
    def internal_steps(self) -> int:
        """Internal steps per sample period."""
        return int(round(self.sample_period / self.internal_step))

    @property
    def delay_steps(self) -> int:
        """Internal steps from a sample instant until the command computed for it acts."""
        return int(round(self.command_delay / self.internal_step))

    @property
    def tacho_adc_lsb(self) -> float:
        """Voltage of one step of the tacho's converter (V; 0 = no quantisation)."""
        return 2.0 * self.tacho_adc_range / 2**self.tacho_adc_bits if self.tacho_adc_bits else 0.0

    @property
    def gear_ratio(self) -> float:
        """Ball-screw ratio ``i`` = lead / 2 pi in m/rad."""
        return self.lead / (2.0 * math.pi)

    @property
    def load_inertia(self) -> float:
        """Screw inertia plus the carriage mass reflected through the screw (kg m^2)."""
        return self.screw_inertia + self.carriage_mass * self.gear_ratio**2

    @property
    def max_motor_torque(self) -> float:
        """Motor torque at full amplifier range (N m)."""
        return self.amp_gain * self.saturation

    @property
    def max_load_force(self) -> float:
        """Load force on the carriage that the full motor torque just holds (N): torque / i."""
        return self.max_motor_torque / self.gear_ratio

    @property
    def max_acceleration(self) -> float:
        """Carriage acceleration the drive reaches (m/s^2).

        Full motor torque less the larger break-away torque, over the whole inertia at the
        motor, times i: the most a reference may ask of it.
        """
        levels = self.friction_levels()
        friction = max(levels["breakaway_pos"], levels["breakaway_neg"])
        inertia = self.motor_inertia + self.load_inertia
        return (self.max_motor_torque - friction) / inertia * self.gear_ratio

    def friction_levels(self) -> dict:
        """Effective friction levels with the friction wheel applied (N m, N m s/rad)."""
        wheel = self.wheel_engaged
        return {
            "coulomb_pos": self.coulomb_pos + (self.wheel_coulomb if wheel else 0.0),
            "coulomb_neg": self.coulomb_neg + (self.wheel_coulomb if wheel else 0.0),
            "breakaway_pos": self.breakaway_pos + (self.wheel_breakaway if wheel else 0.0),
            "breakaway_neg": self.breakaway_neg + (self.wheel_breakaway if wheel else 0.0),
            "viscous": self.viscous + (self.wheel_viscous if wheel else 0.0),
        }


PARAMETER_NAMES = tuple(field.metadata["parameter"] for field in dataclasses.fields(PlantParams))
"""The plant_sim parameters the physics reads (the others are the node's)."""
