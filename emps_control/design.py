"""Controller design from the plant's linear model (A1): LQR, LQE, feedforward gains.

Everything is designed in discrete time at the controller's sample period with python-control
(`c2d`, `dlqr`, `dlqe`). The state feedback comes from LQR with Bryson-rule weights on
physical quantities; the observer gain from LQE on the plant augmented with an integrator
disturbance model (A2, A3). The observer runs in current-estimator form: the measurement of
sample k corrects the prediction before the control signal of sample k is computed.

Computational delay (``design_delay``, 0 ... one sample): the command computed at sample k
acts from ``t_k + delay`` on, so over a sample the previous command acts first and the new
one after (the standard computational-delay model of digital control). The plant is augmented
with the previous command as a state, ``x+ = Phi x + Gamma_prev u_prev + Gamma_now u``, LQR
weighs and feeds back that state too, and the observer predicts with both commands. The
Kalman gain is that of the augmented plant as well: the previous command is known exactly
(no noise, no correction), so its row of the gain is zero and the others are the gain of the
plant without it, which is how it is computed.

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

from .controller_schema import SCHEMA, ControllerParamError

_LQR_KEYS = ("position_tolerance", "twist_tolerance", "motor_velocity_tolerance",
             "screw_velocity_tolerance", "torque_tolerance", "control_tolerance")
_LQE_KEYS = ("motor_torque_noise", "load_torque_noise", "disturbance_noise", "tacho_noise",
             "encoder_noise")
_NAMES = ("sample_period", "design_delay", "disturbance_bandwidth_scale",
          *(f"lqr.{k}" for k in _LQR_KEYS), *(f"lqe.{k}" for k in _LQE_KEYS))
# Observer state: the plant's five states, the disturbance x_d and the previous command.
STATES = 7
DISTURBANCE, PREVIOUS_COMMAND = 5, 6
FEEDBACK_STATES = [0, 1, 2, 3, 4, PREVIOUS_COMMAND]   # what the LQR weighs and feeds back


class DesignError(ValueError):
    """A controller design parameter is invalid or the design fails."""


class DesignParamError(ControllerParamError, DesignError):
    """A design parameter breaks a rule of the controller schema (or a relation)."""


@dataclasses.dataclass(frozen=True)
class DesignSettings:
    """Weights of the LQR/LQE design (meaning, units and rules: the controller schema)."""

    sample_period: float
    design_delay: float
    disturbance_bandwidth_scale: float
    lqr: dict
    lqe: dict

    @classmethod
    def from_dict(cls, flat: dict) -> "DesignSettings":
        """Read sample_period, design_delay, disturbance_bandwidth_scale, lqr.*, lqe.*."""
        values = SCHEMA.validate(flat, DesignParamError, _NAMES)
        settings = cls(
            sample_period=values["sample_period"],
            design_delay=values["design_delay"],
            disturbance_bandwidth_scale=values["disturbance_bandwidth_scale"],
            lqr={k: values[f"lqr.{k}"] for k in _LQR_KEYS},
            lqe={k: values[f"lqe.{k}"] for k in _LQE_KEYS})
        settings.design_delay_within_sample()
        return settings

    def design_delay_within_sample(self) -> None:
        """Relation check: the modelled delay is at most one sample."""
        if self.design_delay > self.sample_period * (1 + 1e-9):
            raise DesignParamError("design_delay", f"must not exceed sample_period = "
                                   f"{self.sample_period} s", self.design_delay)


@dataclasses.dataclass(frozen=True)
class Design:
    """All matrices and gains the controller needs, for one plant model and sample period.

    Observer state ``[x_p (5), x_d, u_prev]`` (see ``STATES``); ``u = K_r y_r - K_p x_p -
    K_u u_prev`` plus the compensation's disturbance feedforward ``-K_d x_ed``.
    """

    sample_period: float
    design_delay: float
    model: LinearModel
    K_p: np.ndarray          # (5,) plant-state feedback
    K_u: float               # feedback of the previous command (the delay state)
    K_r: np.ndarray          # (4,) reference feedforward on [position, velocity, accel, jerk]
    K_d: float               # disturbance feedforward, u = ... - K_d * x_ed
    N_d: np.ndarray          # (5,) steady-state plant state per unit disturbance torque
    Phi: np.ndarray          # (7, 7) augmented discrete plant, previous command included
    Gamma: np.ndarray        # (7,) the command of this sample
    Gamma_E: np.ndarray      # (7,) disturbance / injected friction input
    C: np.ndarray            # (2, 7)
    M_aug: np.ndarray        # (7, 2) current-estimator gain with disturbance model
    M_plain: np.ndarray      # (7, 2) current-estimator gain without it (zero x_d row)
    disturbance_pole: complex
    amp_gain: float
    saturation: float
    encoder_resolution: float

    def disturbance_bandwidth_hz(self) -> float:
        """Equivalent continuous-time bandwidth of the disturbance mode."""
        return abs(math.log(abs(self.disturbance_pole))) / self.sample_period / (2 * math.pi)

    @property
    def feedback(self) -> np.ndarray:
        """``(7,)`` gains on the observer state, disturbance aside: ``u = -feedback @ x``."""
        return np.concatenate([self.K_p, [0.0, self.K_u]])


def delayed_zoh(a: np.ndarray, b: np.ndarray, sample_period: float, delay: float):
    """``(Phi, Gamma_prev, Gamma_now)`` of a zero-order hold whose input changes ``delay`` late.

    Over one sample the previous input acts for ``delay``, then the new one: the sample is
    split at the delay and each part discretised exactly (python-control's ``c2d``).
    """
    n = a.shape[0]

    def zoh(duration):
        if duration <= 0.0:
            return np.eye(n), np.zeros(b.shape)
        disc = control.c2d(control.ss(a, b, np.eye(n), np.zeros((n, b.shape[1]))), duration)
        return np.asarray(disc.A), np.asarray(disc.B)

    phi_first, gamma_first = zoh(delay)
    phi_rest, gamma_rest = zoh(sample_period - delay)
    return phi_rest @ phi_first, phi_rest @ gamma_first, gamma_rest


def _lqr_gain(phi, gamma, settings: DesignSettings, model: LinearModel) -> np.ndarray:
    """Bryson-rule LQR on ``[x_p, u_prev]``: each physical quantity weighted by 1 / tol^2.

    The previous command has no weight of its own; the command is weighted every sample.
    """
    w = settings.lqr
    i = model.gear_ratio
    outputs = np.array([
        [0, 0, 0, i, 0, 0],          # carriage position (m)
        [0, 1, 0, -1, 0, 0],         # coupling twist (rad)
        [0, 0, 1, 0, 0, 0],          # motor velocity (rad/s)
        [0, 0, 0, 0, 1, 0],          # screw velocity (rad/s)
        [1, 0, 0, 0, 0, 0],          # motor torque (N m)
    ], dtype=float)
    weights = np.diag([1 / w[k] ** 2 for k in _LQR_KEYS[:5]])
    q = outputs.T @ weights @ outputs
    r = np.array([[1 / w["control_tolerance"] ** 2]])
    k, _, _ = control.dlqr(phi, gamma[:, None], q, r)
    return np.asarray(k).ravel()


def kalman_gain(phi, g, c, qn, rn) -> np.ndarray:
    """Current-estimator gain M = P C^T (C P C^T + R)^-1 from dlqe's a-priori covariance."""
    _, p, _ = control.dlqe(phi, g, c, qn, rn)
    return p @ c.T @ np.linalg.inv(c @ p @ c.T + rn)


def participation(f: np.ndarray, state: int):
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
    ts, delay = settings.sample_period, settings.design_delay
    n = 5
    a = np.zeros((n + 1, n + 1))
    a[:n, :n] = model.A_p
    a[:n, n:] = model.B_pd                      # C_d = 1: x_d is the disturbance torque
    b_u = np.vstack([model.B_pc, [[0]]])
    b_d = np.vstack([model.B_pd, [[0]]])
    c6 = np.hstack([model.C_pm, model.D_pmd])
    phi6, gamma_prev, gamma_now = delayed_zoh(a, b_u, ts, delay)
    gamma_e = np.asarray(control.c2d(control.ss(a, b_d, c6, np.zeros((2, 1))), ts).B)[:, 0]
    # The augmented plant [x_p, x_d, u_prev].
    phi = np.zeros((STATES, STATES))
    phi[:n + 1, :n + 1] = phi6
    phi[:n + 1, PREVIOUS_COMMAND] = gamma_prev[:, 0]
    gamma = np.concatenate([gamma_now[:, 0], [1.0]])
    c = np.hstack([c6, np.zeros((2, 1))])

    rows = FEEDBACK_STATES
    k_lqr = _lqr_gain(phi[np.ix_(rows, rows)], gamma[rows], settings, model)
    k_p, k_u = k_lqr[:n], float(k_lqr[n])

    # Steady state under a constant unit disturbance torque with zero position error; the
    # previous command then equals the command.
    pos_row = np.array([[0, 0, 0, model.gear_ratio, 0]])
    lhs = np.block([[model.A_p, model.B_pc], [pos_row, np.zeros((1, 1))]])
    ss = np.linalg.solve(lhs, np.concatenate([-model.B_pd.ravel(), [0.0]]))
    n_d, u_d = ss[:n], ss[n]
    k_d = -(u_d * (1.0 + k_u) + k_p @ n_d)

    # Reference state and feedforward from [position, velocity, acceleration, mean jerk].
    jm, jl, i = params.motor_inertia, params.load_inertia, model.gear_ratio
    c_stiff, t_i, amp = params.stiffness, params.current_time_constant, params.amp_gain
    # The motor leads the screw by the twist J_l a / (i c) that accelerates the load, less
    # the part the coupling's damping d carries (d J_l jerk / (i c^2)).
    d_c = params.damping
    n_r = np.array([
        [0, 0, (jm + jl) / i, 0],
        [1 / i, 0, jl / (c_stiff * i), -d_c * jl / (c_stiff ** 2 * i)],
        [0, 1 / i, 0, jl / (c_stiff * i)],
        [1 / i, 0, 0, 0],
        [0, 1 / i, 0, 0],
    ])
    # Feedforward voltage: inertia torque plus current-loop lead, with the acceleration taken
    # at the middle of the span the command acts over ([t + delay, t + delay + Ts]); the
    # previous command's reference is the same one sample earlier.
    inertia_volts = (jm + jl) / (i * amp)
    lead = t_i + delay + ts / 2
    u_r = np.array([0, 0, 1, lead]) * inertia_volts
    u_prev_r = np.array([0, 0, 1, lead - ts]) * inertia_volts
    k_r = k_p @ n_r + k_u * u_prev_r + u_r

    # Observers (LQE). Zero-order-held noise enters at the motor torque (through the current
    # loop, N m), at the screw (load torque, N m) and as the rate of the disturbance integrator
    # (N m/s); measurement noise on the tacho velocity (rad/s) and encoder position (m). The
    # motor torque noise is where the command enters: raising it is loop transfer recovery at
    # the plant input (the paper's LQG/LTR), which brings the loop's margins towards the LQR
    # loop's. The previous command is known: no noise, zero gain (see the module docstring).
    w = settings.lqe
    g_cont = np.zeros((n + 1, 3))
    g_cont[0, 0] = 1 / params.current_time_constant
    g_cont[4, 1] = -1 / params.load_inertia
    g_cont[n, 2] = 1.0
    g = np.asarray(control.c2d(control.ss(a, g_cont, c6, np.zeros((2, 3))), ts).B)
    qn = np.diag([w["motor_torque_noise"] ** 2, w["load_torque_noise"] ** 2,
                  w["disturbance_noise"] ** 2])
    rn = np.diag([w["tacho_noise"] ** 2, w["encoder_noise"] ** 2])
    m_aug = np.zeros((STATES, 2))
    m_aug[:n + 1] = kalman_gain(phi6, g, c6, qn, rn)
    m_plain = np.zeros((STATES, 2))
    m_plain[:n] = kalman_gain(phi6[:n, :n], g[:n, :2], c6[:, :n], qn[:2, :2], rn)

    l_pred = phi6 @ m_aug[:n + 1]
    poles, _, part = participation(phi6 - l_pred @ c6, n)
    mode = int(np.argmax(part))
    z_d = poles[mode]
    if abs(z_d.imag) > 1e-12 or z_d.real <= 0:
        raise DesignError(f"disturbance mode of the observer is not a positive real pole: {z_d}")
    scale = settings.disturbance_bandwidth_scale
    if scale != 1.0:
        # Sort order of np.linalg.eig on phi^T - c^T L^T matches phi - L c only up to
        # permutation: find the mode there by its eigenvalue.
        dual_poles = np.linalg.eigvals(phi6.T - c6.T @ l_pred.T)
        dual_mode = int(np.argmin(np.abs(dual_poles - z_d)))
        l_pred = _move_mode(phi6, c6, l_pred, dual_mode, float(z_d.real) ** scale)
        m_aug[:n + 1] = np.linalg.solve(phi6, l_pred)
        poles = np.linalg.eigvals(phi6 - l_pred @ c6)
        z_d = poles[int(np.argmin(np.abs(poles - float(z_d.real) ** scale)))]

    return Design(
        sample_period=ts, design_delay=delay, model=model, K_p=k_p, K_u=k_u, K_r=k_r,
        K_d=float(k_d), N_d=n_d, Phi=phi, Gamma=gamma, Gamma_E=np.append(gamma_e, 0.0), C=c,
        M_aug=m_aug, M_plain=m_plain, disturbance_pole=complex(z_d),
        amp_gain=params.amp_gain, saturation=params.saturation,
        encoder_resolution=params.encoder_resolution)
