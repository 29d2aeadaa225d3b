"""EMPS plant simulator: exact linear steps between friction events located by root finding.

Between stick/slip transitions the plant is linear with constant inputs (zero-order-held
servo voltage, constant Coulomb torque and load force), so each internal step is the exact
matrix-exponential solution. A transition (screw velocity crossing zero, or the net torque on
a sticking screw reaching a break-away torque) is located inside its internal step with
Brent's method on the exact solution, so the result converges as the internal step shrinks.
While the screw sticks its rows of the state equation are zero: it stays exactly at rest.

Computational delay: the command given for sample k acts from ``t_k + command_delay`` on (a
whole number of internal steps) until the next command takes over, one sample later. With
``command_delay = q Ts + r`` (``0 <= r < Ts``) a sample is two spans of internal steps: the
command of sample ``k - q - 1`` for ``r``, then that of ``k - q``: the exact discretisation of
the delayed zero-order hold.
"""

from __future__ import annotations

import collections
import math
from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.optimize

from .friction import Friction
from .model import mechanics_matrices
from .params import PlantParams

STICK, SLIP = 0, 1
_ROOT_XTOL = 1e-13  # s, event time accuracy


class LoadStep(NamedTuple):
    """The load force F_l(t) of the disturbance test: ``force`` (N) from sim time ``time`` (s) on.

    One definition for the offline scenarios and the plant node, so that both apply the force
    from the same sample: ``k * Ts`` rounds, hence the 1e-12 s slack.
    """

    force: float = 0.0
    time: float = 0.0

    def __call__(self, t: float) -> float:
        """Return F_l(t) (N)."""
        return self.force if t >= self.time - 1e-12 else 0.0


class Measurement(NamedTuple):
    """What the sensors give at a sample instant."""

    motor_velocity: float      # rad/s, tacho voltage divided by the tacho gain
    carriage_position: float   # m, encoder counts times resolution
    encoder_counts: int
    tacho_voltage: float       # V


class Truth(NamedTuple):
    """The plant's true state at a sample instant (what no sensor gives the controller)."""

    time: float
    motor_angle: float
    motor_velocity: float
    screw_angle: float
    screw_velocity: float
    carriage_position: float
    carriage_velocity: float
    motor_torque: float
    friction_torque: float
    load_force: float
    sticking: bool


class _Mode:
    """Exact discretisation of one friction mode (sliding or sticking)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, step: float, steps: int):
        n, m = b.shape
        self.states = n
        self.augmented = np.zeros((n + m, n + m))
        self.augmented[:n, :n] = a
        self.augmented[:n, n:] = b
        # A state whose derivative is identically zero (the screw while it sticks) stays
        # exactly constant; expm's round-off would let it creep by ~1e-16 of the other states
        # per step. Its rows of every discretisation are set to the identity's.
        self._frozen = ~self.augmented.any(axis=1)
        self._frozen_rows = np.eye(n + m)[self._frozen]
        phi, gamma = self._discretise(step)
        # The durations propagate() is asked for most (a whole internal step, and half of one
        # for the Stribeck midpoint), discretised once.
        self._cache = {step: (phi, gamma), step / 2: self._discretise(step / 2)}
        # Stacked powers on [x, inputs]: rows 5k..5k+4 give the state after k+1 internal steps,
        # so one product gives every internal state of a span.
        sx = np.empty((steps, n, n))
        sv = np.empty((steps, n, m))
        px, pv = phi.copy(), gamma.copy()
        for k in range(steps):
            sx[k], sv[k] = px, pv
            px, pv = phi @ px, phi @ pv + gamma
        self.stack = np.concatenate([sx, sv], axis=2).reshape(steps * n, n + m)
        # Per span length: the no-event fast path's matrix (see PlantSimulator._fast_matrix).
        self.fast: dict[int, np.ndarray] = {}

    def _discretise(self, duration: float):
        n = self.states
        full = scipy.linalg.expm(self.augmented * duration)
        full[self._frozen] = self._frozen_rows
        return full[:n, :n], full[:n, n:]

    def propagate(self, x: np.ndarray, inputs: np.ndarray, duration: float) -> np.ndarray:
        """Exact state after ``duration`` seconds with constant inputs."""
        cached = self._cache.get(duration)
        phi, gamma = cached if cached is not None else self._discretise(duration)
        return phi @ x + gamma @ inputs


class PlantSimulator:
    """The EMPS drive: amplifier, current loop, two-mass mechanics, friction, sensors."""

    def __init__(self, params: PlantParams, seed: int | None = None):
        self.params = params
        self.friction = Friction.from_params(params)
        self._seed = params.seed if seed is None else seed
        self._h = params.internal_step
        self._n = params.internal_steps
        friction = self.friction
        self._slip = _Mode(*mechanics_matrices(params, viscous=friction.viscous), self._h, self._n)
        self._stick = _Mode(*mechanics_matrices(params, load_locked=True), self._h, self._n)
        self._i = params.gear_ratio
        # The sample's two spans (see the module docstring); empty ones are skipped.
        whole, rest = divmod(params.delay_steps, self._n)
        self._history_length = whole + 2
        self._spans = tuple((index, steps) for index, steps in ((0, rest), (1, self._n - rest))
                            if steps)
        for _, steps in self._spans:
            for mode in (self._slip, self._stick):
                mode.fast[steps] = self._fast_matrix(mode, steps)
        self._fast_operand = np.zeros(7)
        self.reset()

    def _fast_matrix(self, mode: _Mode, steps: int) -> np.ndarray:
        """One product on [x, inputs] for a span of ``steps`` internal steps without events.

        Gives the event value at the end of each internal step (screw velocity while sliding;
        coupling torque, load force aside, while sticking) and the state at the span's end.
        """
        rows = mode.stack[:5 * steps]
        end = rows[-5:]
        if mode is self._slip:
            return np.vstack([rows[4::5], end])
        c, d = self.params.stiffness, self.params.damping
        return np.vstack([c * (rows[1::5] - rows[3::5]) + d * (rows[2::5] - rows[4::5]), end])

    # ------------------------------------------------------------------------- state
    def reset(self) -> None:
        """Carriage at rest at x = 0, sticking, 0 V acting, noise generator re-seeded."""
        self.x = np.zeros(5)
        self.mode = STICK
        self.direction = 0
        self.samples = 0
        self.load_force = 0.0
        self.u_applied = 0.0
        # Commands of the last samples, oldest first: u_{k-q-1} ... u_k (0 V before the start).
        self._commands = collections.deque([0.0] * self._history_length,
                                           maxlen=self._history_length)
        self._rng = np.random.default_rng(self._seed)
        self._measurement = self._measure()

    def set_state(self, x, direction: int) -> None:
        """Put the drive in the state ``x``, sliding in ``direction`` (+1, -1) or sticking (0).

        ``x`` is ``[M_m, phi_m, omega_m, phi_l, omega_l]`` (N m, rad, rad/s, rad, rad/s), as
        :attr:`x`: for a replay that starts from a recorded state instead of rest. A sticking
        screw is at rest; a sliding one does not move against its direction. The sensors are
        read anew at that state (a noise draw, if any); time, commands and load force stay.
        A state that breaks a rule raises ``ValueError`` and changes nothing.
        """
        state = np.array(x, dtype=float)
        if state.shape != (5,) or not np.isfinite(state).all():
            raise ValueError(f"state must be 5 finite numbers, got {x!r}")
        if direction not in (-1, 0, 1):
            raise ValueError(f"direction must be -1, 0 or 1, got {direction!r}")
        if (state[4] != 0.0) if direction == 0 else (direction * state[4] < 0.0):
            raise ValueError(f"screw velocity {state[4]!r} contradicts direction {direction}")
        self.x = state
        self.direction = int(direction)
        self.mode = SLIP if direction else STICK
        self._measurement = self._measure()

    @property
    def time(self) -> float:
        """Simulated time in s (an integer number of samples, free of drift)."""
        return self.samples * self.params.sample_period

    def measure(self) -> Measurement:
        """Sensor readings at the current sample instant (noise drawn once per sample)."""
        return self._measurement

    def truth(self) -> Truth:
        """Return the true state at the current sample instant."""
        torque, angle, velocity, screw_angle, screw_velocity = self.x.tolist()
        i = self._i
        # Positional, in the field order (half the cost of keywords): runs for every sample.
        return Truth(
            self.time, angle, velocity, screw_angle, screw_velocity, i * screw_angle,
            i * screw_velocity, torque, self.friction_torque(), self.load_force,
            self.mode == STICK)

    def friction_torque(self) -> float:
        """Friction torque acting on the screw now (N m, signed, opposing motion)."""
        if self.mode == STICK:
            return self._net_torque(self.x.tolist())
        return self.friction.sliding(float(self.x[4]), self.direction)

    # ------------------------------------------------------------------------- stepping
    def step(self, u_servo: float) -> None:
        """Advance one sample period with the command ``u_servo`` (V) computed for it.

        The command is clipped to the amplifier range (:attr:`u_applied`) and acts from
        ``command_delay`` after the sample instant on; until then earlier commands act.
        """
        sat = self.params.saturation
        u = min(max(float(u_servo), -sat), sat)
        if not math.isfinite(u):
            raise ValueError(f"u_servo must be finite, got {u_servo!r}")
        commands = self._commands
        commands.append(u)
        for index, steps in self._spans:
            self._advance(commands[index], steps)
        self.u_applied = u
        self.samples += 1
        self._measurement = self._measure()

    def _advance(self, u: float, steps: int) -> None:
        """Advance ``steps`` internal steps with the voltage ``u`` acting."""
        if not self._no_event_span(u, steps):
            self._span_with_events(u, steps)

    def _no_event_span(self, u: float, steps: int) -> bool:
        """Advance a span if none of its internal steps ends outside the current mode.

        All but a few spans around each stick/slip transition take this path, so it is
        written for speed: the inputs of :meth:`_inputs` inline, one product, and Python
        ``min``/``max`` on the event values (a numpy reduction costs more than the product).
        Leaves the state alone when it returns False.
        """
        x = self.x
        load = self.load_force * self._i
        if self.mode == SLIP:
            velocity = x[4]
            if self.friction.stribeck_active(velocity):
                return False        # friction varies over the sample: internal steps
            mode = self._slip
            load += self.friction.static_part(self.direction, velocity)
        else:
            mode = self._stick
        z = self._fast_operand
        z[:5] = x
        z[5] = u
        z[6] = load
        values = mode.fast[steps].dot(z)
        events = values[:steps].tolist()
        if self.mode == SLIP:
            ok = min(events) > 0.0 if self.direction > 0 else max(events) < 0.0
        else:   # sticking: the net torque is the coupling torque (the events) less ``load``
            ok = (max(events) - load <= self.friction.breakaway_pos
                  and min(events) - load >= self.friction.breakaway_neg)
        if ok:
            self.x = values[steps:]
        return ok

    def _span_with_events(self, u: float, steps: int) -> None:
        """Advance a span in which the mode changes (or Stribeck friction acts)."""
        remaining = steps
        while remaining:
            if self.mode == SLIP and self.friction.stribeck_active(self.x[4]):
                self._internal_step(u)   # friction varies with velocity: one step at a time
                remaining -= 1
                continue
            mode = self._current()
            inputs = self._inputs(u)
            states = (mode.stack[:remaining * 5] @ np.concatenate((self.x, inputs))).reshape(
                remaining, 5)
            hit = self._first_event(states)
            if hit is None:
                self.x = states[-1]
                break
            if hit:
                self.x = states[hit - 1]
            self._internal_step(u)
            remaining -= hit + 1

    def _current(self) -> _Mode:
        return self._slip if self.mode == SLIP else self._stick

    def _inputs(self, u: float, mode: _Mode | None = None, span: float = 0.0) -> np.ndarray:
        """Constant inputs ``[u, u_pd less its viscous part]`` for the next ``span`` seconds."""
        load = self.load_force * self._i
        if self.mode == SLIP:
            velocity = self.x[4]
            if mode is not None and span > 0.0 and self.friction.stribeck_active(velocity):
                # Stribeck friction varies with the velocity: hold it at its value at the
                # predicted midpoint velocity, second-order accurate in the internal step
                # (its value at the start would be first order only).
                start = load + self.friction.static_part(self.direction, velocity)
                velocity = mode.propagate(self.x, np.array([u, start]), span / 2)[4]
            load += self.friction.static_part(self.direction, velocity)
        return np.array([u, load])

    def _net_torque(self, x: np.ndarray | list) -> float:
        """Torque the coupling and the load force put on the screw, friction aside."""
        p = self.params
        return p.stiffness * (x[1] - x[3]) + p.damping * (x[2] - x[4]) - self.load_force * self._i

    def _event_value(self, x: np.ndarray) -> float:
        """Positive while the current mode holds; crosses zero at a transition."""
        if self.mode == SLIP:
            return self.direction * x[4]
        torque = self._net_torque(x)
        return min(self.friction.breakaway_pos - torque, torque - self.friction.breakaway_neg)

    def _first_event(self, states: np.ndarray):
        """Index of the first internal step whose end leaves the current mode, else None."""
        if self.mode == SLIP:
            bad = np.flatnonzero(self.direction * states[:, 4] <= 0.0)
        else:
            p = self.params
            torque = (p.stiffness * (states[:, 1] - states[:, 3]) + p.damping * states[:, 2]
                      - self.load_force * self._i)
            bad = np.flatnonzero((torque > self.friction.breakaway_pos)
                                 | (torque < self.friction.breakaway_neg))
        return int(bad[0]) if bad.size else None

    def _internal_step(self, u: float) -> None:
        """One internal step, locating and applying every transition inside it."""
        left = self._h
        while left > _ROOT_XTOL:
            mode = self._current()
            inputs = self._inputs(u, mode, left)
            end = mode.propagate(self.x, inputs, left)
            if self._event_value(end) > 0.0:
                self.x = end
                return
            start = 0.0
            if self._event_value(self.x) <= 0.0:
                if self.mode == STICK:
                    # Already at or beyond a break-away torque (a load-force step, a state set
                    # from outside): break away now, not after holding the screw a moment.
                    self._transition(self.x)
                    continue
                # Just broke away (velocity exactly zero): search after the first instant.
                start = min(1e-9, left / 2)
                if self._event_value(mode.propagate(self.x, inputs, start)) <= 0.0:
                    self._transition(mode.propagate(self.x, inputs, start))
                    left -= start
                    continue
            tau = scipy.optimize.brentq(
                lambda s: self._event_value(mode.propagate(self.x, inputs, s)),
                start, left, xtol=_ROOT_XTOL)
            self._transition(mode.propagate(self.x, inputs, tau))
            left -= tau

    def _transition(self, x: np.ndarray) -> None:
        """Apply the stick/slip rule at an event state ``x``."""
        x = x.copy()
        torque = self._net_torque(x)
        bp, bn = self.friction.breakaway_pos, self.friction.breakaway_neg
        if self.mode == STICK:
            # Break-away towards the threshold the torque is at or beyond (the root lies on it,
            # to within the root tolerance); with no static friction (bp = bn = 0) that is the
            # torque's sign.
            self.mode, self.direction = SLIP, (1 if torque - bp >= bn - torque else -1)
        else:
            x[4] = 0.0
            torque = self._net_torque(x)
            if torque > bp:
                self.mode, self.direction = SLIP, 1
            elif torque < bn:
                self.mode, self.direction = SLIP, -1
            else:
                self.mode, self.direction = STICK, 0
        self.x = x

    # ------------------------------------------------------------------------- sensors
    def _measure(self) -> Measurement:
        p = self.params
        noise = self._rng.normal(0.0, p.tacho_noise_std) if p.tacho_noise_std > 0 else 0.0
        _, _, velocity, screw_angle, _ = self.x.tolist()   # floats: cheaper arithmetic
        tacho = p.tacho_gain * velocity + p.tacho_offset + noise
        lsb = p.tacho_adc_lsb
        if lsb:     # the drive's converter: nearest step, clipped to its input range
            tacho = min(max(math.floor(tacho / lsb + 0.5) * lsb, -p.tacho_adc_range),
                        p.tacho_adc_range)
        # Round to the nearest count: the quantisation error is symmetric, +-half a count.
        counts = math.floor(self._i * screw_angle / p.encoder_resolution + 0.5)
        return Measurement(tacho / p.tacho_gain, counts * p.encoder_resolution, counts, tacho)
