"""Check 2: a rigid disturbance observer on the measured signals against friction models."""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np

from . import identify
from .design import kalman_gain, participation
from .rig_data import RigData, filtered_motion, reference_derivatives, relative_error
from .rig_params import RigParams


@dataclasses.dataclass(frozen=True)
class RigidObserver:
    """Discrete rigid-body observer ``x = [q, q', x_d]`` in current-estimator form.

    ``M q'' = F - x_d`` with an integrator disturbance ``x_d`` (N, opposing positive motion
    like our ``u_pd``); input the motor force ``F``, measurement ``q``. ``gain`` is the
    current-estimator gain ``M = P C^T (C P C^T + R)^-1`` of ``design.kalman_gain``.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    C: np.ndarray
    gain: np.ndarray
    poles: np.ndarray
    disturbance_pole: float
    sample_period: float

    def disturbance_bandwidth_hz(self) -> float:
        """Equivalent continuous-time frequency of the disturbance mode."""
        return abs(math.log(abs(self.disturbance_pole))) / self.sample_period / (2 * math.pi)

    def run(self, q: np.ndarray, force: np.ndarray, x0, input_delay: int = 0) -> np.ndarray:
        """Corrected estimates of every sample; ``force[k - input_delay]`` acts over [k, k+1)."""
        x = np.array(x0, dtype=float)
        phi, gam, gain = self.Phi, self.Gamma, self.gain
        out = np.empty((len(q), 3))
        for k in range(len(q)):
            x = x + gain * (q[k] - x[0])
            out[k] = x
            x = phi @ x + gam * force[max(k - input_delay, 0)]
        return out


def design_rigid_observer(mass: float, sample_period: float, force_noise: float,
                          disturbance_noise: float, encoder_noise: float) -> RigidObserver:
    """LQE (python-control ``c2d``, ``dlqe``) of the rigid plant with integrator disturbance.

    Zero-order-held noise enters as a force (N) and as the rate of the disturbance (N/s);
    ``encoder_noise`` (m) is the position measurement noise.
    """
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0 / mass], [0.0, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.0], [1.0 / mass, 1.0 / mass, 0.0], [0.0, 0.0, 1.0]])
    c = np.array([[1.0, 0.0, 0.0]])
    disc = control.c2d(control.ss(a, b, c, np.zeros((1, 3))), sample_period, method="zoh")
    phi, gam = np.asarray(disc.A), np.asarray(disc.B)
    qn = np.diag([force_noise**2, disturbance_noise**2])
    gain = kalman_gain(phi, gam[:, 1:], c, qn, np.array([[encoder_noise**2]]))
    poles, _, part = participation(phi - phi @ gain @ c, 2)
    z_d = poles[int(np.argmax(part))]
    return RigidObserver(Phi=phi, Gamma=gam[:, 0].copy(), C=c, gain=gain[:, 0].copy(),
                         poles=poles, disturbance_pole=float(abs(z_d)),
                         sample_period=sample_period)


def constant_velocity_phases(t, v_ref, a_ref, min_velocity, max_acceleration, settle,
                             end_margin) -> list[tuple[int, int]]:
    """Index ranges ``[start, stop)`` of constant reference velocity, transitions left out."""
    steady = (np.abs(a_ref) <= max_acceleration) & (np.abs(v_ref) > min_velocity)
    edges = np.diff(np.concatenate([[0], steady.astype(int), [0]]))
    phases = []
    for first, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        start = int(np.searchsorted(t, t[first] + settle - 1e-9))
        end = int(np.searchsorted(t, t[stop - 1] - end_margin + 1e-9, side="right"))
        if end - start >= 10:
            phases.append((start, end))
    return phases


def identify_models(data: RigData,
                    options: identify.Preprocessing = identify.Preprocessing()) -> dict:
    """IDIM-LS fits of the recording (as ``identify.identify``), parameter values per model.

    A model the recording cannot determine (a singular regressor, e.g. motion in one
    direction only for the asymmetric model) is left out.
    """
    recording = identify.Recording(t=data.t, q=data.q, force=data.force, source=data.source)
    dq, ddq, force, _ = identify.preprocess(recording, options)
    y = identify.decimate_matlab(force, options.decimation)
    fits = {}
    for model, names in identify.MODELS.items():
        w_full = identify.regressor(model, dq, ddq)
        w = np.column_stack([identify.decimate_matlab(w_full[:, k], options.decimation)
                             for k in range(w_full.shape[1])])
        try:
            fit = identify.least_squares(w, y, names)
        except np.linalg.LinAlgError:
            continue
        fits[model] = {k: v["value"] for k, v in fit["parameters"].items()}
    return fits


def _model_functions(rig: RigParams, identified: dict) -> dict:
    """Friction-plus-offset models to compare with: the rig's and the identified ones."""
    models = {"rig": rig.friction}
    if "symmetric" in identified:
        sym = identified["symmetric"]
        models["symmetric"] = lambda v: sym["Fv"] * v + sym["Fc"] * np.sign(v) + sym["offset"]
    if "asymmetric" in identified:
        asy = identified["asymmetric"]
        models["asymmetric"] = lambda v: np.where(
            v > 0, asy["Fv_plus"] * v + asy["Fc_plus"],
            np.where(v < 0, asy["Fv_minus"] * v - asy["Fc_minus"], 0.0))
    return models


def observer_check(rig: RigParams, data: RigData, flat: dict) -> dict:
    """Run the rigid observer over the recording; compare it with the friction models.

    Per constant-velocity phase: the mean disturbance estimate against the mean of each model
    evaluated at the measured (Butterworth-filtered, differentiated) velocity; ``overall`` is
    ``norm(estimates - models) / norm(models)`` over the phase means, in %.
    """
    obs_cfg = {k[len("observer."):]: v for k, v in flat.items() if k.startswith("observer.")}
    observer = design_rigid_observer(rig.mass, data.sample_period, obs_cfg["force_noise"],
                                     obs_cfg["disturbance_noise"], obs_cfg["encoder_noise"])
    _, velocity = filtered_motion(data)
    v0 = float(velocity[0])
    x0 = [float(data.q[0]), v0, float(rig.friction(v0))]
    estimate = observer.run(data.q, data.force, x0, int(obs_cfg["input_delay_samples"]))
    identified = identify_models(data)
    models = _model_functions(rig, identified)
    v_ref, a_ref, _ = reference_derivatives(data.q_ref, data.sample_period)
    phases = constant_velocity_phases(
        data.t, v_ref, a_ref, obs_cfg["phase_min_velocity"], obs_cfg["phase_max_acceleration"],
        obs_cfg["phase_settle"], obs_cfg["phase_end_margin"])
    rows = []
    for start, stop in phases:
        span = slice(start, stop)
        est = float(np.mean(estimate[span, 2]))
        row = {"t_start": float(data.t[start]), "t_end": float(data.t[stop - 1]),
               "reference_velocity": float(np.mean(v_ref[span])), "estimate_N": est}
        for name, model in models.items():
            mean = float(np.mean(model(velocity[span])))
            row[f"{name}_N"] = mean
            row[f"{name}_error_pct"] = float(100.0 * (est - mean) / abs(mean))
        rows.append(row)
    summary = {}
    if rows:
        est = np.array([r["estimate_N"] for r in rows])
        for name in models:
            ref = np.array([r[f"{name}_N"] for r in rows])
            errors = np.array([r[f"{name}_error_pct"] for r in rows])
            summary[name] = {"overall_error_pct": relative_error(est, ref),
                             "max_phase_error_pct": float(np.max(np.abs(errors)))}
    return {
        "poles": [[float(p.real), float(p.imag)] for p in np.asarray(observer.poles, complex)],
        "disturbance_bandwidth_hz": observer.disturbance_bandwidth_hz(),
        "input_delay_samples": int(obs_cfg["input_delay_samples"]),
        "phases": rows,
        "models": summary,
        "identified": identified,
        "_estimate": estimate,
    }
