"""Load-side friction of the ball screw: what the simulator applies and the report plots."""

from __future__ import annotations

import dataclasses
import math

from .params import PlantParams

# Beyond this multiple of the Stribeck velocity the Stribeck term is below 1e-10 of its
# amplitude, so friction is treated as Coulomb + viscous (constant over a step).
STRIBECK_RANGE = 5.0


@dataclasses.dataclass(frozen=True)
class Friction:
    """Coulomb + viscous friction with separate break-away torques and an optional Stribeck dip.

    Torques are signed on the screw (N m) and oppose the motion: positive while sliding in the
    positive direction. ``breakaway_neg`` is the (negative) torque needed to break away towards
    negative positions, as the paper's ``M_S-``.
    """

    coulomb_pos: float
    coulomb_neg: float
    breakaway_pos: float
    breakaway_neg: float
    viscous: float
    stribeck_velocity: float

    @classmethod
    def from_params(cls, params: PlantParams) -> "Friction":
        """Friction of the plant, friction wheel included when engaged."""
        levels = params.friction_levels()
        return cls(
            coulomb_pos=levels["coulomb_pos"], coulomb_neg=-levels["coulomb_neg"],
            breakaway_pos=levels["breakaway_pos"], breakaway_neg=-levels["breakaway_neg"],
            viscous=levels["viscous"], stribeck_velocity=params.stribeck_velocity)

    def coulomb(self, direction: int) -> float:
        """Signed Coulomb level for a sliding direction (+1 or -1)."""
        return self.coulomb_pos if direction > 0 else self.coulomb_neg

    def breakaway(self, direction: int) -> float:
        """Signed break-away torque for a direction (+1 or -1)."""
        return self.breakaway_pos if direction > 0 else self.breakaway_neg

    def stribeck_active(self, velocity: float) -> bool:
        """Whether the Stribeck term matters at this screw velocity."""
        return (self.stribeck_velocity > 0
                and abs(velocity) < STRIBECK_RANGE * self.stribeck_velocity)

    def static_part(self, direction: int, velocity: float) -> float:
        """Velocity-independent part while sliding (Coulomb plus Stribeck excess), signed."""
        level = self.coulomb(direction)
        if self.stribeck_active(velocity):
            excess = self.breakaway(direction) - level
            level += excess * math.exp(-((velocity / self.stribeck_velocity) ** 2))
        return level

    def sliding(self, velocity: float, direction: int | None = None) -> float:
        """Friction torque while sliding at ``velocity`` (rad/s); direction needed at 0."""
        if direction is None:
            direction = 1 if velocity > 0 else -1
        return self.static_part(direction, velocity) + self.viscous * velocity

    def max_torque(self, max_velocity: float) -> float:
        """Largest |friction| up to a screw speed: break-away or sliding at that speed."""
        return max(abs(self.breakaway_pos), abs(self.breakaway_neg),
                   abs(self.sliding(max_velocity)), abs(self.sliding(-max_velocity)))
