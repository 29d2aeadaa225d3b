"""Controller design from the plant's linear model (A1): LQR, LQE, feedforward gains.

Everything is designed in discrete time at the controller's sample period with python-control
(`c2d`, `dlqr`, `dlqe`). The state feedback ``K_p`` comes from LQR with Bryson-rule weights on
physical quantities; the observer gain from LQE on the plant augmented with an integrator
disturbance model (A2, A3). The observer runs in current-estimator form: the measurement of
sample k corrects the prediction before the control signal of sample k is computed.

``disturbance_bandwidth_scale`` is defined on the observer's error dynamics ``Phi - L C``: the
mode with the largest participation of the disturbance state (its *disturbance mode*, a real
pole ``z_d``) is moved to ``z_d ** scale``, i.e. its equivalent continuous-time pole
``s_d = ln(z_d) / Ts`` is multiplied by the scale, while every other mode keeps its eigenvalue
and eigenvector (eigenstructure assignment, done by hand because `place` does not keep
eigenvectors).
"""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import scipy.linalg

from emps_plant_sim.model import LinearModel, linear_model
from emps_plant_sim.params import PlantParams

_LQR_KEYS = ("position_tolerance", "twist_tolerance", "motor_velocity_tolerance",
             "screw_velocity_tolerance", "torque_tolerance", "control_tolerance")
_LQE_KEYS = ("motor_torque_noise", "load_torque_noise", "disturbance_noise", "tacho_noise",
             "encoder_noise")


class DesignError(ValueError):
    """A controller design parameter is invalid or the design fails."""


@dataclasses.dataclass(frozen=True)
class DesignSettings:
    """Weights of the LQR/LQE design (see config/controller.yaml for meaning and units)."""

    sample_period: float
    disturbance_bandwidth_scale: float
    lqr: dict
    lqe: dict

    @classmethod
    def from_dict(cls, flat: dict) -> "DesignSettings":
        """Read ``sample_period``, ``disturbance_bandwidth_scale``, ``lqr.*``, ``lqe.*``."""
        def positive(name):
            if name not in flat:
                raise DesignError(f"controller parameter '{name}' is missing")
            value = flat[name]
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                raise DesignError(f"controller parameter '{name}' = {value!r}: must be a "
                                  "finite number > 0")
            return float(value)
        return cls(
            sample_period=positive("sample_period"),
            disturbance_bandwidth_scale=positive("disturbance_bandwidth_scale"),
            lqr={k: positive(f"lqr.{k}") for k in _LQR_KEYS},
            lqe={k: positive(f"lqe.{k}") for k in _LQE_KEYS})


@dataclasses.dataclass(frozen=True)
class Design:
    """All matrices and gains the controller needs, for one plant model and sample period."""

    sample_period: float
    model: LinearModel
    K_p: np.ndarray          # (5,) plant-state feedback, u = ... - K_p x_p
    K_r: np.ndarray          # (4,) reference feedforward on [position, velocity, accel, jerk]
    K_d: np.ndarray          # scalar in an array: u = ... - K_d * x_ed
    N_d: np.ndarray          # (5,) steady-state plant state per unit disturbance torque
    Phi: np.ndarray          # (6, 6) augmented discrete plant
    Gamma: np.ndarray        # (6,) control input
    Gamma_E: np.ndarray      # (6,) disturbance / injected friction input
    C: np.ndarray            # (2, 6)
    M_aug: np.ndarray        # (6, 2) current-estimator gain with disturbance model
    M_plain: np.ndarray      # (6, 2) current-estimator gain without it (zero last row)
    disturbance_pole: complex
    amp_gain: float
    saturation: float
    encoder_resolution: float

    def disturbance_bandwidth_hz(self) -> float:
        """Equivalent continuous-time bandwidth of the disturbance mode."""
        return abs(math.log(abs(self.disturbance_pole))) / self.sample_period / (2 * math.pi)


def _lqr_gain(phi_p, gamma_p, settings: DesignSettings, model: LinearModel) -> np.ndarray:
    """Bryson-rule LQR: each physical quantity weighted by 1 / tolerance^2."""
    w = settings.lqr
    i = model.gear_ratio
    outputs = np.array([
        [0, 0, 0, i, 0],          # carriage position (m)
        [0, 1, 0, -1, 0],         # coupling twist (rad)
        [0, 0, 1, 0, 0],          # motor velocity (rad/s)
        [0, 0, 0, 0, 1],          # screw velocity (rad/s)
        [1, 0, 0, 0, 0],          # motor torque (N m)
    ], dtype=float)
    weights = np.diag([1 / w[k] ** 2 for k in _LQR_KEYS[:5]])
    q = outputs.T @ weights @ outputs
    r = np.array([[1 / w["control_tolerance"] ** 2]])
    k, _, _ = control.dlqr(phi_p, gamma_p, q, r)
    return np.asarray(k).ravel()


def _kalman_gain(phi, g, c, qn, rn) -> np.ndarray:
    """Current-estimator gain M = P C^T (C P C^T + R)^-1 from dlqe's a-priori covariance."""
    _, p, _ = control.dlqe(phi, g, c, qn, rn)
    return p @ c.T @ np.linalg.inv(c @ p @ c.T + rn)


def _participation(f: np.ndarray, state: int):
    """Eigen-decomposition of ``f`` and each mode's participation factor in ``state``."""
    eigvals, right = np.linalg.eig(f)
    left = np.linalg.inv(right)          # rows are left eigenvectors, normalised w^T v = 1
    return eigvals, right, np.abs(left[:, state] * right[state, :])


def _move_mode(phi: np.ndarray, c: np.ndarray, gain: np.ndarray, mode: int, new_pole: float):
    """Predictor gain with one real mode of ``phi - gain c`` moved, the others kept.

    Dual view: ``(phi^T - c^T gain^T) v_i = lambda_i v_i`` with ``m_i = gain^T v_i``. Keeping
    every ``(lambda_i, v_i, m_i)`` but the moved one and choosing the moved eigenvector in the
    null space of ``[phi^T - lambda' I, -c^T]`` nearest the old one gives ``gain^T = M V^-1``.
    """
    n = phi.shape[0]
    eigvals, vecs = np.linalg.eig(phi.T - c.T @ gain.T)
    m = gain.T @ vecs
    old = np.concatenate([vecs[:, mode], m[:, mode]]).real
    basis = scipy.linalg.null_space(np.hstack([phi.T - new_pole * np.eye(n), -c.T]))
    new = basis @ (basis.T @ old)
    vecs = vecs.copy()
    m = m.copy()
    vecs[:, mode], m[:, mode] = new[:n], new[n:]
    gain_t = m @ np.linalg.inv(vecs)
    if np.max(np.abs(gain_t.imag)) > 1e-8 * np.max(np.abs(gain_t.real)):
        raise DesignError("moving the disturbance mode gave a complex observer gain")
    return gain_t.real.T


def design(params: PlantParams, settings: DesignSettings) -> Design:
    """Design the LQG controller for the plant model ``params`` (nominal design model)."""
    model = linear_model(params)
    ts = settings.sample_period
    n = 5
    a = np.zeros((n + 1, n + 1))
    a[:n, :n] = model.A_p
    a[:n, n:] = model.B_pd                      # C_d = 1: x_d is the disturbance torque
    b = np.hstack([np.vstack([model.B_pc, [[0]]]), np.vstack([model.B_pd, [[0]]])])
    c = np.hstack([model.C_pm, model.D_pmd])
    disc = control.c2d(control.ss(a, b, c, np.zeros((2, 2))), ts, method="zoh")
    phi, gam = np.asarray(disc.A), np.asarray(disc.B)
    phi_p, gamma_p = phi[:n, :n], gam[:n, :1]

    k_p = _lqr_gain(phi_p, gamma_p, settings, model)

    # Steady state under a constant unit disturbance torque with zero position error.
    pos_row = np.array([[0, 0, 0, model.gear_ratio, 0]])
    lhs = np.block([[model.A_p, model.B_pc], [pos_row, np.zeros((1, 1))]])
    ss = np.linalg.solve(lhs, np.concatenate([-model.B_pd.ravel(), [0.0]]))
    n_d, u_d = ss[:n], ss[n]
    k_d = -(u_d + k_p @ n_d)

    # Reference state and feedforward from [position, velocity, acceleration, mean jerk].
    jm, jl, i = params.motor_inertia, params.load_inertia, model.gear_ratio
    c_stiff, t_i, amp = params.stiffness, params.current_time_constant, params.amp_gain
    n_r = np.array([
        [0, 0, (jm + jl) / i, 0],
        [1 / i, 0, jl / (c_stiff * i), 0],
        [0, 1 / i, 0, jl / (c_stiff * i)],
        [1 / i, 0, 0, 0],
        [0, 1 / i, 0, 0],
    ])
    # Feedforward voltage: inertia torque plus current-loop lead; the acceleration is taken at
    # the middle of the held sample (jerk * Ts/2) because the command is zero-order held.
    u_r = np.array([0, 0, 1, t_i + ts / 2]) * (jm + jl) / (i * amp)
    k_r = k_p @ n_r + u_r

    # Observers (LQE). Zero-order-held noise enters at the motor torque (through the current
    # loop, N m), at the screw (load torque, N m) and as the rate of the disturbance integrator
    # (N m/s); measurement noise on the tacho velocity (rad/s) and encoder position (m).
    w = settings.lqe
    g_cont = np.zeros((n + 1, 3))
    g_cont[0, 0] = 1 / params.current_time_constant
    g_cont[4, 1] = -1 / params.load_inertia
    g_cont[n, 2] = 1.0
    g = np.asarray(control.c2d(control.ss(a, g_cont, c, np.zeros((2, 3))), ts).B)
    qn = np.diag([w["motor_torque_noise"] ** 2, w["load_torque_noise"] ** 2,
                  w["disturbance_noise"] ** 2])
    rn = np.diag([w["tacho_noise"] ** 2, w["encoder_noise"] ** 2])
    m_aug = _kalman_gain(phi, g, c, qn, rn)
    m_plain = np.zeros((n + 1, 2))
    m_plain[:n] = _kalman_gain(phi_p, g[:n, :2], c[:, :n], qn[:2, :2], rn)

    l_pred = phi @ m_aug
    poles, _, part = _participation(phi - l_pred @ c, n)
    mode = int(np.argmax(part))
    z_d = poles[mode]
    if abs(z_d.imag) > 1e-12 or z_d.real <= 0:
        raise DesignError(f"disturbance mode of the observer is not a positive real pole: {z_d}")
    scale = settings.disturbance_bandwidth_scale
    if scale != 1.0:
        # Sort order of np.linalg.eig on phi^T - c^T L^T matches phi - L c only up to
        # permutation: find the mode there by its eigenvalue.
        dual_poles = np.linalg.eigvals(phi.T - c.T @ l_pred.T)
        dual_mode = int(np.argmin(np.abs(dual_poles - z_d)))
        l_pred = _move_mode(phi, c, l_pred, dual_mode, float(z_d.real) ** scale)
        m_aug = np.linalg.solve(phi, l_pred)
        poles = np.linalg.eigvals(phi - l_pred @ c)
        z_d = poles[int(np.argmin(np.abs(poles - float(z_d.real) ** scale)))]

    return Design(
        sample_period=ts, model=model, K_p=k_p, K_r=k_r, K_d=np.array(k_d),
        N_d=n_d, Phi=phi, Gamma=gam[:, 0].copy(), Gamma_E=gam[:, 1].copy(), C=c, M_aug=m_aug,
        M_plain=m_plain, disturbance_pole=complex(z_d),
        amp_gain=params.amp_gain, saturation=params.saturation,
        encoder_resolution=params.encoder_resolution)
