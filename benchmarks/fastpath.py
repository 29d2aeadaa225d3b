"""Benchmark-local prototypes of hot-path optimisations of the core (NOT used by the package).

Each class is a drop-in subclass of a core class that keeps its results (to round-off) and only
changes how one sample is computed, so ``offline.py`` can measure what each proposal would gain
if it were moved into the core:

* :class:`FastProfile` - ``Profile.sample`` with ``bisect`` and Python floats instead of numpy
  masks/``searchsorted`` on one-element arrays (two ``_state`` calls per sample).
* :class:`FastController` - ``Controller.step`` with fused, precomputed matrices: the observer
  correction and the state feedback are one 7x12 matrix-vector product, the prediction one 6x8
  product; Python floats in between, no per-step ``np.array`` of the reference.
* :class:`FastPlant` - ``PlantSimulator.step`` fast path when no stick/slip event can happen in
  the sample: one 15x7 product gives the 10 internal event values and the final state (the core
  computes the 10 full internal states and then the events from them with numpy masks); any
  event falls back to the exact core path from the unchanged state.
* :func:`fast_run` - ``scenario.run`` collecting rows in a list (no ``truth()`` dataclass, no
  13 numpy scalar stores per sample).
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from emps_control.controller import Controller, ControllerOutput
from emps_control.reference import Profile, ReferenceSample
from emps_plant_sim.simulator import SLIP, STICK, PlantSimulator


class FastProfile(Profile):
    """``Profile`` whose ``sample`` uses bisect and float arithmetic (same formulas)."""

    def __init__(self, base: Profile):
        super().__init__(base.name, base.segments, base.events, base.sample_period,
                         base.end_position)
        self._start_list = [s.start_time for s in self.segments]
        self._rows = [(s.start_time, s.position, s.velocity, s.acceleration, s.jerk)
                      for s in self.segments]

    def _pva(self, t: float):
        if not self.segments or not t > 0.0:
            return self.start_position, 0.0, 0.0
        if t >= self.duration:
            return self.end_position, 0.0, 0.0
        t0, p, v, a, j = self._rows[bisect.bisect_right(self._start_list, t) - 1]
        tau = t - t0
        return (p + v * tau + a * tau**2 / 2.0 + j * tau**3 / 6.0,
                v + a * tau + j * tau**2 / 2.0, a + j * tau)

    def sample(self, t: float) -> ReferenceSample:
        """Return the reference at ``t``, as ``Profile.sample``."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError("sample times must be finite")
        p, v, a = self._pva(t)
        a_next = self._pva(t + self.sample_period)[2]
        return ReferenceSample(p, v, a, (a_next - a) / self.sample_period)


class FastController(Controller):
    """``Controller`` with fused observer/feedback matrices (same law, same state)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        d = self.design
        n = 6
        eye = np.eye(n)
        k_p6 = np.concatenate([d.K_p, [0.0]])
        self._fused = {}
        for augmented, gain in ((True, d.M_aug), (False, d.M_plain)):
            corr = np.hstack([eye - gain @ d.C, gain, np.zeros((n, 4))])     # x+ from [x, y, r]
            pred = np.hstack([d.Phi, d.Gamma[:, None], d.Gamma_E[:, None]])  # from [x+, u, f_d]
            if not augmented:
                corr[5] = 0.0
                pred[5] = 0.0
            feedback = np.concatenate([-k_p6 @ corr[:, :8], d.K_r])          # u_fb from [x, y, r]
            self._fused[augmented] = (np.vstack([corr, feedback]), pred)
        self._k_d = float(d.K_d)
        self._amp = d.amp_gain
        self._sat = d.saturation

    def step(self, motor_velocity, carriage_position, ref):
        """Compute one sample, as ``Controller.step``."""
        if motor_velocity is None or carriage_position is None:
            return super().step(motor_velocity, carriage_position, ref)
        if self._pending is not None:
            self._strategy, self._pending = self._pending, None
        obs = self.observer
        corr, pred = self._fused[obs.augmented]
        z = np.dot(corr, [*obs.x.tolist(), motor_velocity, carriage_position, *ref]).tolist()
        u_feedback = z.pop()
        position_error = ref.position - carriage_position
        structure = self._strategy.select(ref.velocity != 0.0 or ref.acceleration != 0.0)
        fm = self.friction_model
        uses_model = structure.uses_friction_model
        m_frs = fm.evaluate(ref.velocity, position_error) if uses_model else 0.0
        previous = self._structure
        if previous is None or previous is structure or previous.name == structure.name:
            self._structure = structure
            obs.augmented = structure.augmented
        else:   # rare: a structure switch converts the state (core code, on the array)
            obs.x = np.array(z)
            self._transfer(structure, m_frs)
            z = obs.x.tolist()
            u_feedback = float(self.design.K_r @ np.array(ref)
                               - self.design.K_p @ np.array(z[:5]))
            pred = self._fused[obs.augmented][1]
        self._m_frs = m_frs
        x_ed = z[5]
        if uses_model:
            fm.adapt_step(ref.velocity, x_ed)
        law = structure.law(x_ed, m_frs, self._k_d, self._amp)
        u_ctrl = u_feedback + law.u_disturbance
        u_servo = min(max(u_ctrl + law.u_feedforward, -self._sat), self._sat)
        u_observer = u_servo - law.u_feedforward
        obs.x = np.dot(pred, [*z, u_observer, law.f_d])
        self.last = ControllerOutput(u_servo, u_observer, x_ed, m_frs, position_error,
                                     structure.name)
        return self.last


class FastPlant(PlantSimulator):
    """``PlantSimulator`` with a fused no-event fast path (exact core path on any event)."""

    def __init__(self, params, seed=None):
        super().__init__(params, seed)
        p = params
        self._w = {}
        for mode_id, mode in ((SLIP, self._slip), (STICK, self._stick)):
            full = np.concatenate([mode.sx, mode.sv], axis=2)            # (n, 5, 7)
            if mode_id == SLIP:
                events = full[:, 4, :]
            else:
                events = (p.stiffness * (full[:, 1, :] - full[:, 3, :])
                          + p.damping * full[:, 2, :])
            self._w[mode_id] = np.vstack([events, full[-1]])

    def step(self, u_servo: float) -> None:
        """Advance one sample, as ``PlantSimulator.step``."""
        sat = self.params.saturation
        u = min(max(float(u_servo), -sat), sat)
        if not math.isfinite(u) or self.mode not in self._w or (
                self.mode == SLIP and self.friction.stribeck_active(self.x[4])):
            return super().step(u_servo)
        n = self._n
        load = self.load_force * self._i
        if self.mode == SLIP:
            load += self.friction.static_part(self.direction, self.x[4])
        values = np.dot(self._w[self.mode], [*self.x.tolist(), u, load]).tolist()
        events = values[:n]
        if self.mode == SLIP:
            direction = self.direction
            if direction * min(events) <= 0.0 if direction > 0 else direction * max(events) <= 0.0:
                return super().step(u_servo)
        else:
            offset = self.load_force * self._i
            if (max(events) - offset > self.friction.breakaway_pos
                    or min(events) - offset < self.friction.breakaway_neg):
                return super().step(u_servo)
        self.u_applied = u
        self.x = np.array(values[n:])
        self.samples += 1
        self._measurement = self._measure()


RUN_KEYS = ("time", "ref_position", "ref_velocity", "position", "measured_position",
            "motor_velocity", "u_servo", "x_ed", "m_frs", "friction_torque", "ms_pos", "ms_neg",
            "load_force")


def fast_run(plant, controller, profile, load_force=None, duration=None,
             plant_class=PlantSimulator) -> dict:
    """``scenario.run`` (without ``drop``) collecting plain rows; same output dict."""
    ts = controller.design.sample_period
    if abs(plant.sample_period - ts) > 1e-15:
        plant = plant.replace(sample_period=ts, internal_step=ts / plant.internal_steps)
    sim = plant_class(plant)
    load_force = load_force or (lambda t: 0.0)
    n = int(round((profile.duration if duration is None else duration) / ts)) + 1
    fm = controller.friction_model
    gear = sim._i
    rows = []
    append = rows.append
    step, sample = controller.step, profile.sample
    for k in range(n):
        t = k * ts
        sim.load_force = f_l = load_force(t)
        meas = sim.measure()
        ref = sample(t)
        result = step(meas.motor_velocity, meas.carriage_position, ref)
        x = sim.x
        append((t, ref.position, ref.velocity, gear * x[3], meas.carriage_position, x[2],
                result.u_servo, result.x_ed, result.m_frs, sim.friction_torque(), fm.ms_pos,
                fm.ms_neg, f_l))
        sim.step(result.u_servo)
    table = np.array(rows, dtype=float).T
    out = dict(zip(RUN_KEYS, table))
    out["error"] = out["ref_position"] - out["measured_position"]
    return out
