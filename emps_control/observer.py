"""Observer of eq. (A4a) for the augmented plant, in discrete current-estimator form."""

from __future__ import annotations

import numpy as np

from .design import Design


class Observer:
    """Estimates ``x_e = [x_ep, x_ed]`` from the applied control signal and the measurements.

    ``augmented=False`` is the plain observer of figure 6: the disturbance state is held at zero
    and the gain without disturbance model is used. The injected friction model output ``f_d``
    enters at the disturbance input (``E - L F`` of A4c; ``F`` is zero for the EMPS).
    Each update is one fused matrix product (the hot path of every closed-loop sample).
    """

    def __init__(self, design: Design):
        self.augmented = True
        self.x = np.zeros(6)
        self.design = design

    @property
    def design(self) -> Design:
        """The design whose matrices the observer uses; setting it keeps the estimate."""
        return self._design

    @design.setter
    def design(self, design: Design) -> None:
        self._design = design
        # Correction x + M (y - C x) = [I - M C | M] @ [x, y]; prediction
        # Phi x + Gamma u + Gamma_E f_d = [Phi | Gamma | Gamma_E] @ [x, u, f_d].
        self._correct = {
            augmented: np.hstack([np.eye(6) - gain @ design.C, gain])
            for augmented, gain in ((True, design.M_aug), (False, design.M_plain))}
        self._predict = np.hstack([design.Phi, design.Gamma[:, None], design.Gamma_E[:, None]])
        self._operand = np.zeros(8)   # [x, y] or [x, u, f_d], reused to avoid allocations

    def reset(self, x=None) -> None:
        """Start from rest (or from a given estimate)."""
        self.x = np.zeros(6) if x is None else np.array(x, dtype=float)

    def correct(self, motor_velocity: float, carriage_position: float) -> None:
        """Measurement update with the tacho motor velocity and the encoder position."""
        z = self._operand
        z[:6] = self.x
        z[6] = motor_velocity
        z[7] = carriage_position
        self.x = self._correct[self.augmented] @ z
        if not self.augmented:
            self.x[5] = 0.0

    def predict(self, u_pc: float, f_d: float) -> None:
        """Time update to the next sample with the control signal the plant saw and ``f_d``."""
        z = self._operand
        z[:6] = self.x
        z[6] = u_pc
        z[7] = f_d
        self.x = self._predict @ z
        if not self.augmented:
            self.x[5] = 0.0

    @property
    def disturbance(self) -> float:
        """Estimated disturbance ``x_ed`` (N m on the screw)."""
        return float(self.x[5])
