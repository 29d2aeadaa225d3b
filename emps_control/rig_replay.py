"""Check 1: the rig simulated with its own controller, compared with the measurement.

The rig's controller and the delay
----------------------------------
``vir(k) = kp kv (q_ref(k) - q(k)) - kv dq_f(k)``, ``dq_f(k) = (q_f(k) - q_f(k-1)) / dt``,
``q_f(k) = (q(k) + q(k-1)) / 2`` from the quantised position (the measured ``u_V`` obeys this
law to 0.24 %). As in the benchmark's simulation, ``vir`` passes a one-sample delay, the
+-10 V saturation and ``gtau``. The benchmark's errors (its ``Simulation_EMPS.m``) are
taken from sample 50 on, the position against the Butterworth-filtered measurement (4th
order, 100 Hz, forward-backward) and the force as ``gtau * vir_s``; reading ``vir_s`` as the
signal the plant gets, after the delay, is what reproduces the published 5.848 % (we get
5.90 %, and the velocity error 0.232 % against the published 0.229 %; against the undelayed
controller output the force error is 7.10 %). The data
themselves favour no extra delay (an IDIM-LS fit with the force shifted by -0.25 to -0.5
samples fits best, 3.95 % against 4.08 %); ``--delay 0`` gives a force error of 4.58 %. The
simulation starts at the measured initial position with the velocity of the first two
samples; the controller's memory is extrapolated with that velocity and the delay holds the
first measured ``vir``.
"""

from __future__ import annotations

import collections

import numpy as np

from . import identify
from .rig_data import RigData, filtered_motion, initial_velocity, relative_error
from .rig_params import RigParams, rig_simulator


def replay(rig: RigParams, data: RigData, delay: int | None = None) -> dict:
    """Simulate the rig with its own controller, driven by the recorded reference.

    Per sample ``k``: ``q`` the quantised position the controller reads, ``q_true`` and
    ``v_true`` the plant's, ``motor_force`` the force state at the sample instant (the one
    of the previous sample period), ``vir`` the controller output and ``u_applied`` the
    delayed, saturated voltage held over [k, k+1); ``force = gain * u_applied``.
    """
    delay = rig.delay_samples if delay is None else int(delay)
    ts, n = data.sample_period, len(data.t)
    q0, v0 = float(data.q[0]), initial_velocity(data)
    vir0 = float(data.force[0]) / rig.gain
    sim = rig_simulator(rig, q0, v0, force=rig.gain * vir0)
    line = collections.deque([vir0] * delay)
    q_f_prev = q0 - 1.5 * v0 * ts          # (q(-1) + q(-2)) / 2 extrapolated
    q_prev = q0 - v0 * ts
    out = {k: np.empty(n) for k in ("q", "q_true", "v_true", "motor_force", "vir", "u_applied")}
    kpkv, kv, sat, q_ref = rig.kp * rig.kv, rig.kv, rig.saturation, data.q_ref
    for k in range(n):
        q = q0 if k == 0 else sim.measure().carriage_position
        q_f = 0.5 * q + 0.5 * q_prev
        vir = kpkv * (q_ref[k] - q) - kv * (q_f - q_f_prev) / ts
        q_prev, q_f_prev = q, q_f
        line.append(vir)
        u = min(max(line.popleft(), -sat), sat)
        x = sim.x
        out["q"][k], out["q_true"][k], out["v_true"][k] = q, x[3], x[4]   # i = 1 m/rad
        out["motor_force"][k] = x[0]     # what our ground_truth topic would carry at k
        out["vir"][k], out["u_applied"][k] = vir, u
        sim.step(u)
    out["force"] = rig.gain * out["u_applied"]
    out["delay_samples"] = delay
    return out


def replay_errors(rig: RigParams, data: RigData, sim: dict,
                  options: identify.Preprocessing = identify.Preprocessing()) -> dict:
    """Relative errors of the simulation against the measurement (%), and tracking errors.

    ``force``, ``position``, ``velocity``: the benchmark's definitions (module docstring),
    from sample ``border`` (50) on; a recording whose force is the force state at the sample
    (our bags) is compared with the simulated force state instead. ``*_raw``: every sample,
    quantised simulated position against the raw measurement, and the undelayed controller
    output against the force.
    """
    q_f, dq_f = filtered_motion(data, options)
    force = sim["force"] if data.force_kind == "command" else sim["motor_force"]
    keep = slice(max(options.border - 1, 0), None)
    error_sim = data.q_ref - sim["q"]
    error_meas = data.q_ref - data.q
    return {
        "force_error_pct": relative_error(force[keep], data.force[keep]),
        "position_error_pct": relative_error(sim["q_true"][keep], q_f[keep]),
        "velocity_error_pct": relative_error(sim["v_true"][keep], dq_f[keep]),
        "position_error_raw_pct": relative_error(sim["q"], data.q),
        "controller_output_error_pct": relative_error(rig.gain * sim["vir"], data.force),
        "position_difference_rms_um": float(1e6 * np.sqrt(np.mean((sim["q"] - data.q) ** 2))),
        "position_difference_max_um": float(1e6 * np.max(np.abs(sim["q"] - data.q))),
        "tracking_rms_mm_simulated": float(1e3 * np.sqrt(np.mean(error_sim**2))),
        "tracking_max_mm_simulated": float(1e3 * np.max(np.abs(error_sim))),
        "tracking_rms_mm_measured": float(1e3 * np.sqrt(np.mean(error_meas**2))),
        "tracking_max_mm_measured": float(1e3 * np.max(np.abs(error_meas))),
        "delay_samples": int(sim["delay_samples"]),
        "border": options.border,
    }
