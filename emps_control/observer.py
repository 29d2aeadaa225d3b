"""Observer of eq. (A4a) for the augmented plant, in discrete current-estimator form."""

from __future__ import annotations

import numpy as np

from .design import DISTURBANCE, STATES, Design


class Observer:
    """Estimates ``x_e = [x_ep, x_ed, u_prev]`` from the commands and the measurements.

    ``u_prev`` is the command of the previous sample, which still acts for the computational
    delay (see :mod:`.design`); it is known, not estimated. ``augmented=False`` is the plain
    observer of figure 6: the disturbance state is held at zero and the gain without
    disturbance model is used. The injected friction model output ``f_d`` enters at the
    disturbance input (``E - L F`` of A4c; ``F`` is zero for the EMPS).
    The measurement update ``x + M (y - C x)`` is applied by ``Controller.step``, fused with the
    state feedback on the corrected estimate into one product (its matrix: :meth:`correction`);
    the time update is :meth:`predict`.
    """

    def __init__(self, design: Design):
        self.augmented = True
        self.x = np.zeros(STATES)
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
            augmented: np.hstack([np.eye(STATES) - gain @ design.C, gain])
            for augmented, gain in ((True, design.M_aug), (False, design.M_plain))}
        self._predict = np.hstack([design.Phi, design.Gamma[:, None], design.Gamma_E[:, None]])

    def correction(self, augmented: bool) -> np.ndarray:
        """``[I - M C | M]``: the corrected estimate from ``[x, y]``, with or without ``x_ed``.

        Without the disturbance model the corrected ``x_ed`` must then be set to zero.
        """
        return self._correct[augmented]

    def reset(self, x=None) -> None:
        """Start from rest (or from a given estimate)."""
        self.x = np.zeros(STATES) if x is None else np.array(x, dtype=float)

    def predict(self, u_pc: float, f_d: float, x: list | None = None) -> None:
        """Time update to the next sample with the control signal the plant saw and ``f_d``.

        ``x`` is the current estimate as a list of floats when the caller has it so (the
        controller's fused step), which saves converting :attr:`x`.
        """
        if x is None:
            x = self.x.tolist()
        self.x = self._predict.dot(np.array([*x, u_pc, f_d]))
        if not self.augmented:
            self.x[DISTURBANCE] = 0.0

    @property
    def disturbance(self) -> float:
        """Estimated disturbance ``x_ed`` (N m on the screw)."""
        return float(self.x[DISTURBANCE])
