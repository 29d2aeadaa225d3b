"""Shared pieces of the design and observer tests: a frictionless plant and exact references.

With friction, noise and quantisation taken out, the simulated plant is the design model
itself, so the closed loop of ``PlantSimulator`` and ``Controller`` must show what the design
promises exactly (to round-off), not approximately.
"""

import numpy as np

from emps_control.reference import ReferenceSample

FRICTION_KEYS = ("coulomb_pos", "coulomb_neg", "breakaway_pos", "breakaway_neg", "viscous")
FINE_ENCODER = 1e-15    # m: quantisation far below every error the tests look at


def frictionless(plant, **changes):
    """Return the plant without friction, tacho noise and quantisation (encoder: negligible)."""
    flat = {f"friction.{k}": 0.0 for k in FRICTION_KEYS}
    flat.update({"tacho.noise_std": 0.0, "tacho.adc_bits": 0, "encoder.resolution": FINE_ENCODER})
    flat.update(changes)
    return plant.replace(**flat)


class Polynomial:
    """Reference ``p0 + v t + a t^2/2 + j t^3/6`` in the shape ``scenario.run`` samples.

    The jerk is constant, so the mean jerk over a sample (what the profiles publish) is ``j``.
    """

    def __init__(self, duration, position=0.0, velocity=0.0, acceleration=0.0, jerk=0.0):
        self.duration = duration
        self.coefficients = (position, velocity, acceleration, jerk)

    def sample(self, t: float) -> ReferenceSample:
        """Exact position, velocity, acceleration and jerk at ``t``."""
        p, v, a, j = self.coefficients
        return ReferenceSample(p + v * t + a * t * t / 2 + j * t ** 3 / 6,
                               v + a * t + j * t * t / 2, a + j * t, j)


def tracking_error(data) -> np.ndarray:
    """Return the true position error (reference minus the plant's true position), m."""
    return data["ref_position"] - data["position"]
