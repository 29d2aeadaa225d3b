"""Linear plant model of appendix eq. (A1), the controller's design model.

State ``x_p = [M_m, phi_m, omega_m, phi_l, omega_l]`` (motor torque, motor angle and velocity,
screw angle and velocity); control input ``u_pc = u_servo`` (V); disturbance input
``u_pd = M_fr + F_l * i`` (N m on the screw, opposing positive motion); measurements
``y_pm = [omega_m from the tacho (rad/s), carriage position from the encoder (m)]``.
Friction, viscous part included, is taken out of the model as the disturbance input.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .params import PlantParams


@dataclasses.dataclass(frozen=True)
class LinearModel:
    """Continuous-time matrices of eq. (A1)."""

    A_p: np.ndarray
    B_pc: np.ndarray
    B_pd: np.ndarray
    C_pm: np.ndarray
    D_pmc: np.ndarray
    D_pmd: np.ndarray
    gear_ratio: float
    amp_gain: float

    def resonance_hz(self) -> float:
        """Natural frequency of the compliant mode (the lightly damped complex pole pair)."""
        eig = np.linalg.eigvals(self.A_p)
        oscillatory = eig[np.abs(eig.imag) > 1e-6]
        return float(np.max(np.abs(oscillatory)) / (2 * np.pi))


def mechanics_matrices(params: PlantParams, viscous: float = 0.0, load_locked: bool = False):
    """State matrix and input matrix for inputs ``[u_servo, u_pd]`` of the mechanics.

    ``viscous`` adds linear load-side damping (the simulator keeps viscous friction in the
    exact linear part); ``load_locked`` zeroes the screw rows, the sticking mode.
    """
    jm, jl = params.motor_inertia, params.load_inertia
    c, d, t_i = params.stiffness, params.damping, params.current_time_constant
    a = np.array([
        [-1 / t_i, 0, 0, 0, 0],
        [0, 0, 1, 0, 0],
        [1 / jm, -c / jm, -d / jm, c / jm, d / jm],
        [0, 0, 0, 0, 1],
        [0, c / jl, d / jl, -c / jl, -(d + viscous) / jl],
    ], dtype=float)
    b = np.array([
        [params.amp_gain / t_i, 0],
        [0, 0],
        [0, 0],
        [0, 0],
        [0, -1 / jl],
    ], dtype=float)
    if load_locked:
        a[3:, :] = 0.0
        b[3:, :] = 0.0
    return a, b


def linear_model(params: PlantParams) -> LinearModel:
    """Eq. (A1) for the given plant parameters."""
    a, b = mechanics_matrices(params)
    c_pm = np.zeros((2, 5))
    c_pm[0, 2] = 1.0
    c_pm[1, 3] = params.gear_ratio
    return LinearModel(
        A_p=a, B_pc=b[:, :1].copy(), B_pd=b[:, 1:].copy(), C_pm=c_pm,
        D_pmc=np.zeros((2, 1)), D_pmd=np.zeros((2, 1)),
        gear_ratio=params.gear_ratio, amp_gain=params.amp_gain)
