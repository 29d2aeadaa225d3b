"""Check 3: our LQG, each compensation mode, tracking the rig's reference on the simulated rig."""

from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.linalg

from . import compensation as comp
from .controller import Controller
from .design import FEEDBACK_STATES, Design, DesignSettings, design
from .friction_model import FrictionModel, FrictionModelParams
from .reference import ReferenceSample
from .rig_data import RigData, initial_velocity, reference_derivatives
from .rig_params import RigParams, plant_params, rig_simulator

LQG_ERROR_BOUND = 1e-3
"""m: a mode counts as stable if its tracking error stays finite and below this after start."""

SETTLE_TIME = 0.1
"""s, initial transient left out of ``max_settled_mm`` (the record starts 0.1 mm behind)."""


def lqg_design(rig: RigParams, flat: dict) -> Design:
    """Our LQG design (:func:`design.design`) for the rig's two-mass mapping.

    The rigid mapping works as a design model: the coupling and current-loop modes are
    stable and discretise to poles near zero, the rigid modes are observable from the
    position. The rig has no tacho, so the design gets a tacho noise of 1000 m/s (its gain
    column is below 1e-9) and the controller is fed the observer's own prediction of it.
    The LQE's measurement covariance then spans 22 decades; scipy warns about the
    ill-conditioned (diagonal) matrix, but the position gain agrees with an encoder-only
    design to 6e-5 relative, so the warning is silenced here.
    """
    settings = {"sample_period": rig.sample_period,
                "design_delay": flat["lqg.design_delay"],
                "disturbance_bandwidth_scale": flat["lqg.disturbance_bandwidth_scale"]}
    for key, value in flat.items():
        if key.startswith(("lqg.lqr.", "lqg.lqe.")):
            settings[key[len("lqg."):]] = value
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        return design(plant_params(rig), DesignSettings.from_dict(settings))


def _friction_model(rig: RigParams, flat: dict, d: Design) -> FrictionModel:
    """Friction model initialised with the identified levels (break-away = Coulomb)."""
    fm = {k[len("lqg."):]: v for k, v in flat.items() if k.startswith("lqg.friction_model.")}
    fm.setdefault("friction_model.ms_pos_init", rig.coulomb_pos)
    fm.setdefault("friction_model.ms_neg_init", -rig.coulomb_neg)
    return FrictionModel(FrictionModelParams.from_dict(fm), d.sample_period,
                         rig.encoder_resolution)


def run_lqg(rig: RigParams, data: RigData, d: Design, flat: dict, mode: str) -> dict:
    """Our controller with compensation ``mode`` tracking the recorded reference on the rig.

    Plant and observer start at the measured initial position and velocity, the observer's
    disturbance at the rig's friction there, in the representation of the mode's structure.
    """
    ts, n = data.sample_period, len(data.t)
    q0, v0 = float(data.q[0]), initial_velocity(data)
    force0 = float(data.force[0])
    sim = rig_simulator(rig, q0, v0, force=force0)
    controller = Controller(d, _friction_model(rig, flat, d), mode)
    v_ref, a_ref, jerk = reference_derivatives(data.q_ref, ts)
    structure = comp.create(mode).select(bool(v_ref[0] != 0.0 or a_ref[0] != 0.0))
    x0 = np.array([force0, q0, v0, q0, v0, float(rig.friction(v0)), 0.0])
    if structure.uses_friction_model:
        m_frs = controller.friction_model.evaluate(float(v_ref[0]), float(data.q_ref[0]) - q0)
        x0 -= m_frs * structure.offset(d.N_d, d.amp_gain)
    controller.observer.reset(x0)
    c_tacho = d.C[0]
    q_meas, u = np.empty(n), np.empty(n)
    for k in range(n):
        q = q0 if k == 0 else sim.measure().carriage_position
        tacho = float(c_tacho @ controller.observer.x)     # no tacho: zero innovation
        ref = ReferenceSample(float(data.q_ref[k]), float(v_ref[k]), float(a_ref[k]),
                              float(jerk[k]))
        result = controller.step(tacho, q, ref)
        q_meas[k], u[k] = q, result.u_servo
        sim.step(result.u_servo)
    return {"q": q_meas, "u": u, "error": data.q_ref - q_meas}


def lqg_metrics(data: RigData, run: dict) -> dict:
    """RMS and maximum tracking error (mm), the maximum after the start, peak voltage."""
    error = run["error"]
    settled = data.t >= data.t[0] + SETTLE_TIME
    finite = bool(np.all(np.isfinite(error)))
    max_settled = float(np.max(np.abs(error[settled]))) if finite else math.inf
    return {
        "rms_mm": float(1e3 * np.sqrt(np.mean(error**2))) if finite else math.inf,
        "max_mm": float(1e3 * np.max(np.abs(error))) if finite else math.inf,
        "max_settled_mm": 1e3 * max_settled,
        "u_max_V": float(np.max(np.abs(run["u"]))),
        "stable": finite and max_settled < LQG_ERROR_BOUND,
    }


def lqg_table(rig: RigParams, data: RigData, flat: dict, modes=comp.NAMES) -> dict:
    """Tracking errors of our LQG with each compensation mode on the simulated rig."""
    d = lqg_design(rig, flat)
    rows = FEEDBACK_STATES
    closed = np.linalg.eigvals(d.Phi[np.ix_(rows, rows)] - np.outer(d.Gamma[rows],
                                                                    d.feedback[rows]))
    slow = closed[np.abs(closed) > 1e-3]
    runs = {mode: run_lqg(rig, data, d, flat, mode) for mode in modes}
    return {
        "design": {
            "state_feedback_bandwidth_hz": float(np.min(np.abs(np.log(slow.astype(complex))))
                                                 / rig.sample_period / (2 * math.pi)),
            "disturbance_bandwidth_hz": d.disturbance_bandwidth_hz(),
        },
        "modes": {mode: lqg_metrics(data, run) for mode, run in runs.items()},
        "rig_controller_measured_rms_mm": float(
            1e3 * np.sqrt(np.mean((data.q_ref - data.q) ** 2))),
        "_runs": runs,
    }
