"""Observer of eq. (A4a) for the augmented plant, in discrete current-estimator form."""

from __future__ import annotations

import numpy as np

from .design import Design


class Observer:
    """Estimates ``x_e = [x_ep, x_ed]`` from the applied control signal and the measurements.

    ``augmented=False`` is the plain observer of figure 6: the disturbance state is held at zero
    and the gain without disturbance model is used. The injected friction model output ``f_d``
    enters at the disturbance input (``E - L F`` of A4c; ``F`` is zero for the EMPS).
    """

    def __init__(self, design: Design):
        self.design = design
        self.augmented = True
        self.x = np.zeros(6)

    def reset(self, x=None) -> None:
        """Start from rest (or from a given estimate)."""
        self.x = np.zeros(6) if x is None else np.array(x, dtype=float)

    def correct(self, y: np.ndarray) -> None:
        """Measurement update with ``y = [motor velocity, carriage position]``."""
        d = self.design
        gain = d.M_aug if self.augmented else d.M_plain
        self.x = self.x + gain @ (y - d.C @ self.x)
        if not self.augmented:
            self.x[5] = 0.0

    def predict(self, u_pc: float, f_d: float) -> None:
        """Time update to the next sample with the control signal the plant saw and ``f_d``."""
        d = self.design
        self.x = d.Phi @ self.x + d.Gamma * u_pc + d.Gamma_E * f_d
        if not self.augmented:
            self.x[5] = 0.0

    @property
    def plant_state(self) -> np.ndarray:
        """Estimated plant state ``x_ep``."""
        return self.x[:5]

    @property
    def disturbance(self) -> float:
        """Estimated disturbance ``x_ed`` (N m on the screw)."""
        return float(self.x[5])
