"""Robustness of the LQG loop as a servo engineer measures it: the loop broken at the plant input.

The linear controller (observer, state feedback and, with the disturbance model, the
disturbance feedforward ``-K_d x_ed``; no friction model, no saturation) is a discrete system
from the measurements ``y = [omega_m, x]`` to the command ``u``. The plant, with its own
command delay, maps ``u`` back to ``y``. The return ratio at the plant input is
``L(z) = -K(z) P(z)``; its frequency response on the unit circle gives, with python-control's
``stability_margins`` on that response:

* phase margin (deg) and the delay margin: the extra delay, in samples, that the loop takes
  before a gain crossover's phase reaches -180 deg (``phase / (omega Ts)``, least over the
  crossovers);
* gain margins both ways (dB): how much the loop gain may drop (``low``) or rise (``high``)
  before the Nyquist curve passes -1 (an integrating loop is conditionally stable, so both
  exist);
* the sensitivity peak ``Ms = max |1 / (1 + L)| = 1 / min |1 + L|``.

Friction makes a second plant of the same drive: while the screw sticks, the motor and current
loop swing on the coupling against a fixed end (a ~70 Hz mode the free plant does not have)
and the encoder stands still. A controller whose loop is unstable there makes the carriage
chatter each time it sticks; :func:`sticking_spectral_radius` checks that loop.
"""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np

from emps_plant_sim.model import linear_model, mechanics_matrices
from emps_plant_sim.params import PlantParams

from .design import DISTURBANCE, STATES, Design, delayed_zoh

STRUCTURES = ("with_disturbance_model", "without_disturbance_model")
FREQUENCY_POINTS = 5000   # log-spaced points from 0.01 Hz to just below Nyquist


def controller_system(design: Design, augmented: bool) -> control.StateSpace:
    """Return the linear controller ``y -> u`` (state: the observer's prediction).

    Per sample: ``x_hat = x + M (y - C x)``, ``u = -F x_hat`` with ``F`` the state feedback and,
    with the disturbance model, ``K_d`` on ``x_ed``; then ``x+ = Phi x_hat + Gamma u``.
    """
    gain = design.M_aug if augmented else design.M_plain
    feedback = design.feedback.copy()
    feedback[DISTURBANCE] = design.K_d if augmented else 0.0
    correct = np.eye(STATES) - gain @ design.C
    a_closed = design.Phi - np.outer(design.Gamma, feedback)
    states = np.arange(STATES) if augmented else np.delete(np.arange(STATES), DISTURBANCE)
    a = (a_closed @ correct)[np.ix_(states, states)]
    b = (a_closed @ gain)[states]
    c = -(feedback @ correct)[states]
    d = -(feedback @ gain)
    return control.ss(a, b, c[None, :], d[None, :], design.sample_period)


def plant_system(params: PlantParams, sample_period: float, delay: float) -> control.StateSpace:
    """Return the linear plant ``u -> y`` with its command delay (state ``[x_p, u_prev]``)."""
    model = linear_model(params)
    phi, gamma_prev, gamma_now = delayed_zoh(model.A_p, model.B_pc, sample_period, delay)
    a = np.block([[phi, gamma_prev], [np.zeros((1, 6))]])
    b = np.vstack([gamma_now, [[1.0]]])
    c = np.hstack([model.C_pm, np.zeros((2, 1))])
    return control.ss(a, b, c, np.zeros((2, 1)), sample_period)


def sticking_plant_system(params: PlantParams, sample_period: float,
                          delay: float) -> control.StateSpace:
    """Return the plant ``u -> y`` while the screw sticks.

    State ``[M_m, phi_m, omega_m, u_prev]``; the screw is fixed at zero, so the encoder reads
    a constant (zero).
    """
    a, b = mechanics_matrices(params, load_locked=True)
    phi, gamma_prev, gamma_now = delayed_zoh(a[:3, :3], b[:3, :1], sample_period, delay)
    a_d = np.block([[phi, gamma_prev], [np.zeros((1, 4))]])
    b_d = np.vstack([gamma_now, [[1.0]]])
    c = np.zeros((2, 4))
    c[0, 2] = 1.0
    return control.ss(a_d, b_d, c, np.zeros((2, 1)), sample_period)


def _sticking_poles(design: Design, augmented: bool, params: PlantParams, delay: float,
                    extra_samples: int = 0) -> np.ndarray:
    """Closed-loop poles with the screw stuck, ``extra_samples`` whole samples later."""
    plant = extra_delay(sticking_plant_system(params, design.sample_period, delay),
                        extra_samples)
    return np.linalg.eigvals(control.feedback(loop_at_input(design, augmented, plant), 1).A)


def sticking_spectral_radius(design: Design, augmented: bool, params: PlantParams,
                             delay: float) -> float:
    """Return the largest closed-loop pole magnitude with the screw stuck.

    1.0 is the integrator of the disturbance estimate (the standing position error); above 1
    the carriage chatters each time it sticks.
    """
    return float(np.max(np.abs(_sticking_poles(design, augmented, params, delay))))


def sticking_mode(design: Design, augmented: bool, params: PlantParams, delay: float,
                  extra_samples: int = 0) -> tuple[float, float]:
    """Return ``(|z|, Hz)`` of the least damped stuck-screw pole, the integrator at 1 aside.

    Why it matters at rest: the poles of this loop are the zeros of the drive's closed-loop
    mobility (screw velocity per friction torque). A pole outside the unit circle puts those
    zeros outside it, the mobility's phase then passes -180 deg at that frequency and Coulomb
    friction, a relay on the screw velocity, sustains a stick-slip cycle there (describing
    function); inside it, the phase turns back before -180 deg and no such cycle exists.
    """
    poles = _sticking_poles(design, augmented, params, delay, extra_samples)
    poles = poles[np.abs(poles - 1.0) > 1e-6]
    pole = poles[int(np.argmax(np.abs(poles)))]
    return float(abs(pole)), float(abs(np.angle(pole)) / (2 * math.pi * design.sample_period))


def loop_at_input(design: Design, augmented: bool, plant: control.StateSpace):
    """Return ratio ``L = -K P`` at the plant input."""
    return -controller_system(design, augmented) * plant


@dataclasses.dataclass(frozen=True)
class Margins:
    """Robustness figures of one loop (see the module docstring)."""

    stable: bool
    spectral_radius: float
    phase_margin_deg: float
    delay_margin_samples: float
    gain_margin_low_db: float
    gain_margin_high_db: float
    sensitivity_peak: float
    crossover_hz: tuple

    def as_dict(self) -> dict:
        """JSON-ready figures."""
        return {**dataclasses.asdict(self), "crossover_hz": list(self.crossover_hz)}


def frequency_grid(sample_period: float) -> np.ndarray:
    """Angular frequencies (rad/s) of the analysis, up to just below the Nyquist frequency."""
    return np.logspace(math.log10(2 * math.pi * 0.01), math.log10(math.pi / sample_period)
                       - 1e-6, FREQUENCY_POINTS)


def margins(loop: control.StateSpace) -> Margins:
    """Margins of a discrete return ratio, from python-control on its frequency response."""
    ts = loop.dt
    omega = frequency_grid(ts)
    response = control.frequency_response(loop, omega)
    frd = control.FRD(response.complex, omega, smooth=True)
    gm, pm, _, _, wgc, _ = control.stability_margins(frd, returnall=True)
    gm, pm, wgc = np.atleast_1d(gm), np.atleast_1d(pm), np.atleast_1d(wgc)
    finite = np.isfinite(gm) & (gm > 0)
    low = [-20 * math.log10(g) for g in gm[finite] if g < 1]
    high = [20 * math.log10(g) for g in gm[finite] if g > 1]
    # pm is 180 + phase at each crossover, wrapped to (-180, 180]: extra delay only lowers
    # the phase, so a negative one is 360 + pm degrees away from -180 the delaying way.
    delays = [math.radians(p % 360.0) / (w * ts) for p, w in zip(pm, wgc) if w > 0]
    closed = control.feedback(loop, 1)
    radius = float(np.max(np.abs(np.linalg.eigvals(closed.A))))
    return Margins(
        stable=radius < 1.0, spectral_radius=radius,
        phase_margin_deg=float(np.min(np.abs(pm))) if pm.size else math.inf,
        delay_margin_samples=float(min(delays)) if delays else math.inf,
        gain_margin_low_db=float(min(low)) if low else math.inf,
        gain_margin_high_db=float(min(high)) if high else math.inf,
        sensitivity_peak=float(1.0 / np.min(np.abs(1.0 + response.complex))),
        crossover_hz=tuple(float(w / (2 * math.pi)) for w in np.sort(wgc)))


def extra_delay(plant: control.StateSpace, samples: int) -> control.StateSpace:
    """Return the plant with ``samples`` more whole samples of command delay (a shift register)."""
    if samples == 0:
        return plant
    shift = control.ss(np.eye(samples, k=-1), np.eye(samples, 1), np.eye(1, samples, samples - 1),
                       np.zeros((1, 1)), plant.dt)
    return plant * shift


def structure_margins(design: Design, params: PlantParams, plant_delay: float) -> dict:
    """Margins of both observer structures on the plant ``params`` with ``plant_delay``."""
    plant = plant_system(params, design.sample_period, plant_delay)
    return {name: margins(loop_at_input(design, name == STRUCTURES[0], plant))
            for name in STRUCTURES}


# What a servo engineer accepts (issue #11): margins with one sample of delay beyond the one
# the design models, both gain margins, phase margin, sensitivity peak.
GOALS = {"delay_margin_samples": (">=", 1.0), "gain_margin_low_db": (">=", 6.0),
         "gain_margin_high_db": (">=", 6.0), "phase_margin_deg": (">=", 40.0),
         "sensitivity_peak": ("<=", 2.0)}


def goals_missed(figures: Margins) -> list[str]:
    """Names of the goals a loop misses (empty when it meets them all)."""
    values = figures.as_dict()
    return [name for name, (sense, limit) in GOALS.items()
            if not (values[name] >= limit if sense == ">=" else values[name] <= limit)]
