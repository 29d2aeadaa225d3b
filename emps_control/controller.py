"""The LQG position controller with pluggable friction compensation: one sample at a time."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import compensation as comp
from .design import DISTURBANCE, STATES, Design
from .friction_model import FrictionModel
from .observer import Observer
from .reference import ReferenceSample


class ControllerOutput(NamedTuple):
    """Everything one sample of the controller produced."""

    u_servo: float          # V, applied to the plant (after saturation)
    u_observer: float       # V, what the observer was told the plant got
    x_ed: float             # N m, linear disturbance estimate
    m_frs: float            # N m, friction model output
    position_error: float   # m, reference minus measured carriage position
    structure: str          # the basic strategy active this sample


class Controller:
    """State feedback + reference feedforward + observer + friction compensation (fig. 3)."""

    def __init__(self, design: Design, friction_model: FrictionModel, compensation: str = "linear"):
        self.observer = Observer(design)
        self._use_design(design)
        self.friction_model = friction_model
        self._strategy = comp.create(compensation)
        self._pending = None
        self._structure = None
        self._m_frs = 0.0
        self._f_d = 0.0
        self.last = None
        self.reset()

    def _use_design(self, design: Design) -> None:
        """Take the gains of ``design`` (the observer must already use it)."""
        self.design = design
        self._feedback = np.concatenate([-design.feedback, design.K_r])   # on [x_e, y_r]
        self._k_d = float(design.K_d)
        self._gear = design.model.gear_ratio
        # One matrix per (observer augmented, measurement valid) on [x_e, y, y_r]: the first
        # STATES rows the corrected estimate (no correction without a measurement), the last
        # the feedback K_r y_r - K_p x_ep - K_u u_prev on that corrected estimate, so a sample
        # needs a single product.
        self._fused = {}
        for augmented in (True, False):
            for measured in (True, False):
                correct = (self.observer.correction(augmented) if measured
                           else np.hstack([np.eye(STATES), np.zeros((STATES, 2))]))
                feedback = np.concatenate([self._feedback[:STATES] @ correct, design.K_r])
                self._fused[augmented, measured] = np.vstack(
                    [np.hstack([correct, np.zeros((STATES, 4))]), feedback])

    @property
    def compensation(self) -> str:
        """Name of the chosen compensation strategy."""
        return (self._pending or self._strategy).name

    def set_compensation(self, name: str) -> None:
        """Switch strategy from the next sample on; the switch is bumpless (see compensation)."""
        self._pending = comp.create(name)

    def set_design(self, design: Design) -> None:
        """Swap in a redesign (e.g. another disturbance bandwidth) from the next sample on.

        The observer keeps its estimate: only gains change, so the design must describe the
        same state (same model structure) at the same sample period.
        """
        if design.sample_period != self.design.sample_period:
            raise ValueError(f"set_design: sample period {design.sample_period!r} s differs "
                             f"from the running {self.design.sample_period!r} s")
        self.observer.design = design
        self._use_design(design)

    def reset(self, keep_adapted: bool = True) -> None:
        """Observer to rest, friction model filter cleared (adapted ``M_S+-`` kept by default)."""
        self.observer.reset()
        self.observer.augmented = True     # as a new observer: the structure is chosen anew
        self.friction_model.reset(keep_adapted=keep_adapted)
        self._structure = None
        self._m_frs = 0.0
        self._f_d = 0.0
        self.last = None

    def resync(self, motor_velocity: float, carriage_position: float,
               keep_adapted: bool = True) -> None:
        """Start again from a measurement (after a gap or a safe stop): no jump of the estimate.

        Like :meth:`reset`, but the observer starts at the measured position and velocity
        (coupling untwisted, screw at the motor's speed, torque, disturbance and previous
        command zero) instead of at rest at x = 0, so the first correction does not see a huge
        innovation.
        """
        self.reset(keep_adapted=keep_adapted)
        x = np.zeros(STATES)
        phi = carriage_position / self.design.model.gear_ratio
        x[1] = x[3] = phi
        x[2] = x[4] = motor_velocity
        self.observer.reset(x)

    def hold_step(self) -> ControllerOutput:
        """Step a sample whose measurement never came: the plant held the last command over it.

        Prediction only, with exactly the input of the previous sample (the held ``u_servo``
        and the same friction model injection); the friction model does not run. Returns the
        held output (zero before the first step).
        """
        last = self.last
        if last is None:
            self.observer.predict(0.0, 0.0)
            self.last = ControllerOutput(0.0, 0.0, self.observer.disturbance, 0.0, 0.0, "hold")
            return self.last
        self.observer.predict(last.u_observer, self._f_d)
        self.last = last._replace(x_ed=self.observer.disturbance)
        return self.last

    def step(self, motor_velocity: float | None, carriage_position: float | None,
             ref: ReferenceSample) -> ControllerOutput:
        """Compute the control signal for this sample; a None measurement skips the correction.

        The hot path of every closed-loop sample, so written for speed: the correction and the
        state feedback are one product (see :meth:`_use_design`), the prediction another, and
        everything in between is Python floats.
        """
        if self._pending is not None:
            self._strategy, self._pending = self._pending, None
        obs = self.observer
        measured = motor_velocity is not None and carriage_position is not None
        y = (motor_velocity, carriage_position) if measured else (0.0, 0.0)
        x = self._fused[obs.augmented, measured].dot(
            np.array([*obs.x.tolist(), *y, *ref])).tolist()
        u_feedback = x.pop()
        if measured:
            if not obs.augmented:
                x[DISTURBANCE] = 0.0
            position_error = ref.position - carriage_position
        else:
            position_error = ref.position - self._gear * x[3]
        structure = self._strategy.select(ref.velocity != 0.0 or ref.acceleration != 0.0)
        fm = self.friction_model
        m_frs = fm.evaluate(ref.velocity, position_error) if structure.uses_friction_model else 0.0
        previous, self._structure = self._structure, structure
        obs.augmented = structure.augmented
        if previous is not None and previous is not structure and previous.name != structure.name:
            x = self._transfer(previous, structure, m_frs, x)
            u_feedback = float(self._feedback @ np.array([*x, *ref]))
        self._m_frs = m_frs
        x_ed = x[DISTURBANCE]
        if structure.uses_friction_model and measured:
            fm.adapt_step(ref.velocity, x_ed)     # not on a predicted (unmeasured) estimate
        law = structure.law(x_ed, m_frs, self._k_d, self.design.amp_gain)
        u_ctrl = u_feedback + law.u_disturbance
        saturation = self.design.saturation
        u_servo = min(max(u_ctrl + law.u_feedforward, -saturation), saturation)
        u_observer = u_servo - law.u_feedforward
        obs.predict(u_observer, law.f_d, x)
        self._f_d = law.f_d
        self.last = ControllerOutput(u_servo, u_observer, x_ed, m_frs, position_error,
                                     structure.name)
        return self.last

    def _transfer(self, previous: comp.Compensation, structure: comp.Compensation,
                  m_frs: float, x: list) -> list:
        """Return the estimate ``x`` in the new structure's representation (bumpless switch)."""
        if not structure.augmented:
            x = list(x)
            x[DISTURBANCE] = 0.0
            return x
        # The representation changes at the friction model output the old estimate refers to
        # (the previous sample's), so a new output of the model then acts through the new law
        # (e.g. the break-away kick at the start of a motion). Coming from a structure without
        # the model, the current output is used: the total disturbance estimate is kept.
        n_d, amp = self.design.N_d, self.design.amp_gain
        old = previous.offset(n_d, amp) if previous.augmented else np.zeros(STATES)
        m_ref = self._m_frs if previous.uses_friction_model else m_frs
        return (np.array(x) + m_ref * (old - structure.offset(n_d, amp))).tolist()
