"""Plant parameters of the EMPS drive, validated once so the physics can trust them."""

from __future__ import annotations

import dataclasses
import math

from .checks import ParameterError, is_finite_number

# Parameter name in config/plant.yaml -> dataclass field, for everything the physics uses.
_FIELDS = {
    "sample_period": "sample_period",
    "internal_step": "internal_step",
    "seed": "seed",
    "amplifier.gain": "amp_gain",
    "amplifier.saturation": "saturation",
    "amplifier.current_loop_time_constant": "current_time_constant",
    "amplifier.command_delay": "command_delay",
    "motor.inertia": "motor_inertia",
    "coupling.stiffness": "stiffness",
    "coupling.damping": "damping",
    "screw.inertia": "screw_inertia",
    "screw.lead": "lead",
    "carriage.mass": "carriage_mass",
    "friction.coulomb_pos": "coulomb_pos",
    "friction.coulomb_neg": "coulomb_neg",
    "friction.breakaway_pos": "breakaway_pos",
    "friction.breakaway_neg": "breakaway_neg",
    "friction.viscous": "viscous",
    "friction.stribeck_velocity": "stribeck_velocity",
    "friction_wheel.engaged": "wheel_engaged",
    "friction_wheel.coulomb": "wheel_coulomb",
    "friction_wheel.breakaway": "wheel_breakaway",
    "friction_wheel.viscous": "wheel_viscous",
    "tacho.gain": "tacho_gain",
    "tacho.noise_std": "tacho_noise_std",
    "tacho.offset": "tacho_offset",
    "tacho.adc_bits": "tacho_adc_bits",
    "tacho.adc_range": "tacho_adc_range",
    "encoder.resolution": "encoder_resolution",
}
PARAMETER_NAMES = tuple(_FIELDS)
_POSITIVE = (
    "sample_period", "internal_step", "amplifier.gain", "amplifier.saturation",
    "amplifier.current_loop_time_constant", "motor.inertia", "coupling.stiffness",
    "screw.inertia", "screw.lead", "carriage.mass", "tacho.gain", "tacho.adc_range",
    "encoder.resolution",
)
_NON_NEGATIVE = (
    "coupling.damping", "friction.coulomb_pos", "friction.coulomb_neg", "friction.breakaway_pos",
    "friction.breakaway_neg", "friction.viscous", "friction.stribeck_velocity",
    "friction_wheel.coulomb", "friction_wheel.breakaway", "friction_wheel.viscous",
    "tacho.noise_std", "amplifier.command_delay",
)
MAX_DELAY_SAMPLES = 4   # a command delay beyond this is a broken drive, not a model of one
_INTEGERS = {"seed": (0, 2**31 - 1), "tacho.adc_bits": (0, 32)}


class PlantParamError(ParameterError):
    """A plant parameter breaks a rule; the message names the parameter and the rule."""

    owner = "plant"


@dataclasses.dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the drive (SI units, see config/plant.yaml for their meaning)."""

    sample_period: float
    internal_step: float
    seed: int
    amp_gain: float
    saturation: float
    current_time_constant: float
    command_delay: float
    motor_inertia: float
    stiffness: float
    damping: float
    screw_inertia: float
    lead: float
    carriage_mass: float
    coulomb_pos: float
    coulomb_neg: float
    breakaway_pos: float
    breakaway_neg: float
    viscous: float
    stribeck_velocity: float
    wheel_engaged: bool
    wheel_coulomb: float
    wheel_breakaway: float
    wheel_viscous: float
    tacho_gain: float
    tacho_noise_std: float
    tacho_offset: float
    tacho_adc_bits: int
    tacho_adc_range: float
    encoder_resolution: float

    @classmethod
    def from_dict(cls, flat: dict) -> "PlantParams":
        """Build from a flat ``{'friction.viscous': ...}`` dict and validate every rule."""
        values = {}
        for name, field in _FIELDS.items():
            if name not in flat:
                raise PlantParamError(name, "is missing")
            values[field] = flat[name]
        for name in _FIELDS:
            value = flat[name]
            if name in ("friction_wheel.engaged",):
                if not isinstance(value, bool):
                    raise PlantParamError(name, "must be a bool", value)
                continue
            if name in _INTEGERS:
                low, high = _INTEGERS[name]
                if isinstance(value, bool) or not isinstance(value, int) \
                        or not low <= value <= high:
                    raise PlantParamError(name, f"must be an integer in [{low}, {high}]", value)
                continue
            if not is_finite_number(value):
                raise PlantParamError(name, "must be a finite number", value)
            if name in _POSITIVE and value <= 0:
                raise PlantParamError(name, "must be > 0", value)
            if name in _NON_NEGATIVE and value < 0:
                raise PlantParamError(name, "must be >= 0", value)
            values[_FIELDS[name]] = float(value)
        params = cls(**values)
        params._check_relations(flat)
        return params

    def _check_relations(self, flat: dict) -> None:
        steps = self.sample_period / self.internal_step
        if abs(steps - round(steps)) > 1e-9 * steps or round(steps) < 1:
            raise PlantParamError(
                "internal_step", f"must divide sample_period = {self.sample_period} s into a "
                "whole number of steps", flat["internal_step"])
        delay_steps = self.command_delay / self.internal_step
        if self.command_delay > MAX_DELAY_SAMPLES * self.sample_period * (1 + 1e-9) \
                or abs(delay_steps - round(delay_steps)) > 1e-9 * max(delay_steps, 1.0):
            raise PlantParamError(
                "amplifier.command_delay", f"must be a whole number of internal steps "
                f"({self.internal_step} s) between 0 and {MAX_DELAY_SAMPLES} samples of "
                f"{self.sample_period} s", flat["amplifier.command_delay"])
        for side in ("pos", "neg"):
            if getattr(self, f"breakaway_{side}") < getattr(self, f"coulomb_{side}"):
                raise PlantParamError(
                    f"friction.breakaway_{side}", f"must be >= friction.coulomb_{side} = "
                    f"{getattr(self, f'coulomb_{side}')} N m (static friction below the Coulomb "
                    "level is not physical)", flat[f"friction.breakaway_{side}"])

    def to_dict(self) -> dict:
        """Flat parameter dict, the inverse of :meth:`from_dict`."""
        return {name: getattr(self, field) for name, field in _FIELDS.items()}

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
