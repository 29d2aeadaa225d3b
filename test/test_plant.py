"""Acceptance tests of the EMPS plant simulator, mostly from the outside (step, measure, truth).

The figures the paper gives for the drive (section 2) are checked against the configured
plant: the ~100 Hz resonance, friction ~30 % of the 0.1575 N m motor torque, the 1.25 um
encoder; then the physics the closed-loop results rest on: stiction, convergence of the
stick/slip integration, dissipation, the sensors, determinism, the parameter validation, the
amplifier saturation, the linear model (A1) and the ``emps_plant_report`` CLI.
"""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from emps_control.config import load_config, load_plant_params
from emps_plant_sim.checks import is_finite_number
from emps_plant_sim.friction import Friction
from emps_plant_sim.model import linear_model, mechanics_matrices
from emps_plant_sim.params import (
    PARAMETER_NAMES,
    PlantParamError,
    PlantParams,
)
from emps_plant_sim.report import FIGURES, mechanics_response, plant_figures
from emps_plant_sim.simulator import PlantSimulator

BIN = pathlib.Path(sys.executable).parent
COUNT = 1.25e-6            # m, one encoder count [paper]
PAPER_MOTOR_TORQUE = 0.1575  # N m [paper]
FRICTIONLESS = {name: 0.0 for name in (
    "friction.coulomb_pos", "friction.coulomb_neg", "friction.breakaway_pos",
    "friction.breakaway_neg", "friction.viscous")}
TRUTH_FIELDS = ("motor_angle", "motor_velocity", "screw_angle", "screw_velocity",
                "carriage_position", "motor_torque", "friction_torque", "sticking")


@pytest.fixture(scope="module")
def params() -> PlantParams:
    """Return the plant of config/plant.yaml."""
    return load_plant_params()


@pytest.fixture(scope="module")
def raw() -> dict:
    """Flat parameter dict as read from config/plant.yaml (before validation)."""
    return load_config("plant", "plant_sim")


@pytest.fixture(scope="module")
def peak_velocity() -> float:
    """Peak carriage velocity of the reference profile (m/s)."""
    return float(load_config("reference", "reference_generator")["peak_velocity"])


def _run(sim: PlantSimulator, u, load=None) -> dict:
    """Step ``sim`` through the voltages ``u`` (optional load forces); record every sample."""
    rows = {name: [] for name in TRUTH_FIELDS + ("counts", "tacho", "measured_velocity")}
    for k, u_k in enumerate(u):
        if load is not None:
            sim.load_force = float(load[k])
        sim.step(float(u_k))
        truth, meas = sim.truth(), sim.measure()
        for name in TRUTH_FIELDS:
            rows[name].append(getattr(truth, name))
        rows["counts"].append(meas.encoder_counts)
        rows["tacho"].append(meas.tacho_voltage)
        rows["measured_velocity"].append(meas.motor_velocity)
    return {name: np.array(values) for name, values in rows.items()}


def _ramp_hold(level: float, samples_ramp: int, samples_hold: int) -> np.ndarray:
    """Ramp from 0 to ``level`` over ``samples_ramp`` samples, then hold ``level``."""
    ramp = level * np.arange(1, samples_ramp + 1) / samples_ramp
    return np.concatenate([ramp, np.full(samples_hold, level)])


def _manoeuvre(seconds_moving: float = 2.0, seconds_dwell: float = 1.0) -> np.ndarray:
    """Servo voltage that reverses the carriage 12 times with sticks in between, then rests."""
    t = np.arange(int(round((seconds_moving + seconds_dwell) / 1e-3))) * 1e-3
    u = (3.0 + 1.5 * np.sin(2 * np.pi * 0.7 * t)) * np.sin(2 * np.pi * 3.0 * t)
    return np.where(t < seconds_moving, u, 0.0)


def _energy(p: PlantParams, run: dict) -> np.ndarray:
    """Kinetic plus coupling energy of the mechanics (J)."""
    twist = run["motor_angle"] - run["screw_angle"]
    return (0.5 * p.motor_inertia * run["motor_velocity"] ** 2
            + 0.5 * p.load_inertia * run["screw_velocity"] ** 2 + 0.5 * p.stiffness * twist**2)


# ============================================================================ resonance
def test_linear_model_resonance_is_about_100_hz(params):
    """The compliant coupling gives the paper's ~100 Hz resonance."""
    f_r = linear_model(params).resonance_hz()
    assert 95.0 <= f_r <= 105.0
    # Two-mass formula: omega^2 = c (1/J_m + 1/J_l), damping aside.
    two_mass = math.sqrt(params.stiffness * (1 / params.motor_inertia + 1 / params.load_inertia))
    assert f_r == pytest.approx(two_mass / (2 * math.pi), rel=2e-3)


def test_simulator_resonance_peak_matches_linear_model(params):
    """A doublet into the frictionless simulator peaks where the linear model resonates.

    The motor-velocity frequency response is the ratio of the FFTs of the response and of
    the (zero-order-held) doublet; its peak between 50 and 300 Hz is the resonance.
    """
    q = params.replace(**FRICTIONLESS)
    u = np.zeros(1200)         # the resonance has decayed to round-off (e^-38) by then
    u[0], u[1] = 0.5, -0.5     # zero net impulse: no rigid-body drift
    run = _run(PlantSimulator(q), u)
    n_fft = 1 << 16
    freq = np.fft.rfftfreq(n_fft, q.sample_period)
    band = (freq > 50.0) & (freq < 300.0)
    h_sim = np.fft.rfft(run["motor_velocity"], n_fft)[band] / np.fft.rfft(u, n_fft)[band]
    f_sim = freq[band][np.argmax(np.abs(h_sim))]
    f_r = linear_model(q).resonance_hz()
    assert abs(f_sim - f_r) < 3.0, (f_sim, f_r)
    # The peak of the model's continuous response u -> omega_m sits a little above f_r
    # (the antiresonance at sqrt(c / J_l) pushes it): the simulator's is the same.
    fine = np.linspace(50.0, 300.0, 25001)
    lm = linear_model(q)
    h_lin = [(lm.C_pm[0] @ np.linalg.solve(2j * np.pi * f * np.eye(5) - lm.A_p, lm.B_pc))[0]
             for f in fine]
    f_lin = fine[np.argmax(np.abs(h_lin))]
    assert abs(f_sim - f_lin) < 0.5, (f_sim, f_lin)
    # The report's responses from motor torque: resonance in both, the antiresonance
    # sqrt(c / J_l) / 2 pi (the screw alone against the coupling) in the motor velocity.
    coarse = fine[::10]
    motor, carriage = mechanics_response(q, coarse)
    assert abs(coarse[np.argmax(np.abs(motor))] - f_sim) < 0.5
    assert abs(coarse[np.argmax(np.abs(carriage))] - f_r) < 1.0
    antiresonance = math.sqrt(q.stiffness / q.load_inertia) / (2 * math.pi)
    assert abs(coarse[np.argmin(np.abs(motor))] - antiresonance) < 0.5


@pytest.mark.parametrize("delay_steps", [0, 3, 10, 13, 20])
def test_frictionless_simulator_is_the_exact_discretisation_of_the_linear_model(params,
                                                                                delay_steps):
    """Without friction the plant is eq. (A1) with a delayed zero-order hold, to round-off.

    This ties the simulator's mechanics to the model the controller is designed on,
    including ``B_pd`` with the load force as ``u_pd = F_l * i`` and the command delay: over
    each sample the previous command acts for ``command_delay``, then the new one (0, 0.3 ms
    a whole sample, 1.3 and 2 samples).
    """
    q = params.replace(**FRICTIONLESS)
    q = q.replace(**{"amplifier.command_delay": delay_steps * q.internal_step})
    lm = linear_model(q)
    b = np.hstack([lm.B_pc, lm.B_pd])

    def zoh(duration):
        if duration == 0:
            return np.eye(5), np.zeros((5, 2))
        phi, gamma, *_ = scipy.signal.cont2discrete(
            (lm.A_p, b, np.eye(5), np.zeros((5, 2))), duration)
        return phi, gamma

    whole, rest = divmod(delay_steps, q.internal_steps)
    phi_first, gamma_first = zoh(rest * q.internal_step)
    phi_rest, gamma_rest = zoh(q.sample_period - rest * q.internal_step)
    rng = np.random.default_rng(1)
    n = 2000
    u = rng.uniform(-3.0, 3.0, n)
    load = np.where(np.arange(n) > 500, 40.0, 0.0)
    sim = PlantSimulator(q)
    x = np.zeros(5)
    sim_states, model_states = [], []
    for k in range(n):
        sim.load_force = load[k]
        sim.step(u[k])
        first = u[k - whole - 1] if k >= whole + 1 else 0.0
        second = u[k - whole] if k >= whole else 0.0
        x = phi_first @ x + gamma_first @ np.array([first, load[k] * q.gear_ratio])
        x = phi_rest @ x + gamma_rest @ np.array([second, load[k] * q.gear_ratio])
        sim_states.append(sim.x.copy())
        model_states.append(x)
    sim_states, model_states = np.array(sim_states), np.array(model_states)
    scale = np.max(np.abs(model_states), axis=0)
    assert np.all(np.abs(sim_states - model_states) <= 1e-9 * scale)


def test_command_delay_must_be_whole_internal_steps_within_bounds(params):
    """A delay beyond 4 samples or between internal steps is refused, naming the parameter."""
    for bad in (params.sample_period * 4.5, params.internal_step * 0.5, -1e-4):
        with pytest.raises(PlantParamError, match="amplifier.command_delay"):
            params.replace(**{"amplifier.command_delay": bad})


# ============================================================================ friction
def test_sliding_friction_is_coulomb_plus_viscous(params):
    """Per direction, sliding friction = Coulomb level + viscous coefficient * velocity."""
    friction = Friction.from_params(params)
    for omega in (1e-3, 0.5, 10.0, 78.5, 200.0):
        assert friction.sliding(omega) == pytest.approx(
            params.coulomb_pos + params.viscous * omega, rel=1e-12)
        assert friction.sliding(-omega) == pytest.approx(
            -params.coulomb_neg - params.viscous * omega, rel=1e-12)
    assert friction.breakaway_pos == params.breakaway_pos
    assert friction.breakaway_neg == -params.breakaway_neg


@pytest.mark.parametrize("engaged", [False, True])
@pytest.mark.parametrize("volts", [4.0, -4.0, 6.0, -6.0])
def test_steady_sliding_balances_motor_torque_and_friction(params, engaged, volts):
    """From the outside: at constant voltage the drive settles where K_amp u = M_C + b omega.

    The settled screw velocity and the truth's friction torque give the friction curve the
    parameters describe, friction wheel included.
    """
    q = params.replace(**{"friction_wheel.engaged": engaged})
    levels = q.friction_levels()
    coulomb = levels["coulomb_pos"] if volts > 0 else -levels["coulomb_neg"]
    expected = (q.amp_gain * volts - coulomb) / levels["viscous"]
    sim = PlantSimulator(q)
    # Mechanical time constant J / b is 0.5 .. 0.7 s: 12 s settle to ~1e-7.
    for _ in range(12000):
        sim.step(volts)
    truth = sim.truth()
    assert not truth.sticking
    assert truth.screw_velocity == pytest.approx(expected, rel=1e-5)
    assert truth.friction_torque == pytest.approx(
        coulomb + levels["viscous"] * truth.screw_velocity, rel=1e-12)
    assert truth.friction_torque == pytest.approx(q.amp_gain * volts, rel=1e-5)


def test_friction_wheel_raises_friction_by_the_configured_amounts(params):
    """Engaging the wheel adds its Coulomb, break-away and viscous amounts on both sides."""
    off = Friction.from_params(params.replace(**{"friction_wheel.engaged": False}))
    on = Friction.from_params(params.replace(**{"friction_wheel.engaged": True}))
    assert on.coulomb_pos - off.coulomb_pos == pytest.approx(params.wheel_coulomb)
    assert off.coulomb_neg - on.coulomb_neg == pytest.approx(params.wheel_coulomb)
    assert on.breakaway_pos - off.breakaway_pos == pytest.approx(params.wheel_breakaway)
    assert off.breakaway_neg - on.breakaway_neg == pytest.approx(params.wheel_breakaway)
    for omega in (0.5, 78.5):
        assert on.sliding(omega) - off.sliding(omega) == pytest.approx(
            params.wheel_coulomb + params.wheel_viscous * omega, rel=1e-12)
        assert off.sliding(-omega) - on.sliding(-omega) == pytest.approx(
            params.wheel_coulomb + params.wheel_viscous * omega, rel=1e-12)


@pytest.mark.parametrize("engaged", [False, True])
def test_stribeck_curve_starts_at_break_away(params, engaged):
    """With a Stribeck velocity the sliding friction falls from break-away to Coulomb."""
    v_s = 2.0
    q = params.replace(**{"friction.stribeck_velocity": v_s, "friction_wheel.engaged": engaged})
    friction = Friction.from_params(q)
    for direction in (1, -1):
        at_zero = friction.sliding(direction * 1e-9, direction)
        assert at_zero == pytest.approx(friction.breakaway(direction), rel=1e-9)
        assert friction.sliding(0.0, direction) == friction.breakaway(direction)
        omegas = direction * np.linspace(1e-6, 5 * v_s, 200)
        static = np.array([friction.static_part(direction, w) for w in omegas])
        assert np.all(np.diff(direction * static) <= 0.0)      # decays monotonically
        excess = friction.breakaway(direction) - friction.coulomb(direction)
        assert friction.static_part(direction, direction * v_s) == pytest.approx(
            friction.coulomb(direction) + excess * math.exp(-1.0), rel=1e-12)
        fast = direction * 50.0
        assert friction.sliding(fast) == pytest.approx(
            friction.coulomb(direction) + friction.viscous * fast, rel=1e-9)
    # Disabled (the configured 0): plain Coulomb right from zero velocity.
    plain = Friction.from_params(params)
    assert plain.sliding(1e-9) == pytest.approx(params.coulomb_pos, rel=1e-6)


# ============================================================================ stiction
@pytest.mark.parametrize("direction", [1, -1])
def test_torque_below_break_away_does_not_move_the_carriage(params, direction):
    """A motor torque ramped to 90 % (and 99 %) of break-away and held leaves it stuck.

    The 0.3 s ramp is slow against the coupling (68 Hz against the locked screw), so the
    coupling torque follows the motor torque without overshoot.
    """
    friction = Friction.from_params(params)
    for fraction in (0.9, 0.99):
        level = fraction * friction.breakaway(direction)
        run = _run(PlantSimulator(params), _ramp_hold(level / params.amp_gain, 300, 1000))
        settled = slice(320, None)     # 40 current-loop time constants into the hold
        assert np.all(run["counts"] == 0)
        assert np.all(run["sticking"])
        assert np.all(run["screw_angle"] == 0.0)          # exactly at rest, not creeping
        assert np.all(run["motor_torque"][settled] == pytest.approx(level, rel=1e-9))
        # While stuck the friction balances the coupling torque (the held motor torque).
        assert run["friction_torque"][-1] == pytest.approx(level, rel=1e-4)


@pytest.mark.parametrize("direction", [1, -1])
def test_torque_above_break_away_moves_the_carriage(params, direction):
    """Ramped to 101 % (and 110 %) of break-away, the carriage breaks away that way."""
    friction = Friction.from_params(params)
    for fraction in (1.01, 1.1):
        level = fraction * friction.breakaway(direction)
        run = _run(PlantSimulator(params), _ramp_hold(level / params.amp_gain, 300, 1000))
        assert direction * run["counts"][-1] > 1000   # > 1.25 mm in the 1 s hold
        assert not run["sticking"][-1]
        assert np.all(direction * np.diff(run["counts"]) >= 0)


def test_torque_step_below_break_away_breaks_away_by_coupling_overshoot(params):
    """A *step* of 70 % break-away torque moves the carriage: that is physics, not a bug.

    Against the stuck screw the motor and coupling form a lightly damped oscillator, so the
    coupling torque on the screw overshoots a torque step by nearly 2x; the locked-screw
    model predicts the peak beyond break-away, and the simulator duly breaks away.
    """
    level = 0.7 * params.breakaway_pos
    u = np.full(300, level / params.amp_gain)
    run = _run(PlantSimulator(params), u)
    assert np.max(run["motor_torque"]) <= level * (1 + 1e-12)
    assert not np.all(run["sticking"])
    assert run["counts"][-1] > 0
    # Locked-screw linear model: net screw torque c (phi_m - phi_l) + d omega_m for the step.
    a, b = mechanics_matrices(params, load_locked=True)
    c_net = np.array([[0.0, params.stiffness, params.damping, -params.stiffness, 0.0]])
    t = np.linspace(0.0, 0.05, 50001)
    _, y, _ = scipy.signal.lsim((a, b[:, :1], c_net, np.zeros((1, 1))),
                                np.full(t.size, level / params.amp_gain), t)
    assert np.max(y) > params.breakaway_pos
    assert 1.7 < np.max(y) / level < 2.0


def test_load_force_step_on_a_stuck_carriage_breaks_away_immediately(params):
    """150 N stepped onto the resting carriage (no motor torque) pushes it towards -x."""
    sim = PlantSimulator(params)
    sim.load_force = 150.0
    sim.step(0.0)
    truth = sim.truth()
    assert not truth.sticking
    assert truth.screw_velocity < 0.0
    run = _run(sim, np.zeros(100), np.full(100, 150.0))
    assert run["counts"][-1] < -100


# ============================================================================ 150 N hold
def test_holding_150_n_needs_less_than_the_motor_torque(params):
    """Statically: 150 N * i on the screw is within the amplifier's torque range."""
    hold = 150.0 * params.gear_ratio
    assert hold < params.max_motor_torque
    assert params.max_motor_torque == pytest.approx(PAPER_MOTOR_TORQUE)


def test_carriage_stays_stuck_with_150_n_and_a_holding_motor_torque(params):
    """Dynamically: 150 N and the motor torque 150 N * i ramped up together, then held 1 s."""
    hold_volts = 150.0 * params.gear_ratio / params.amp_gain
    assert abs(hold_volts) < params.saturation
    u = _ramp_hold(hold_volts, 300, 1000)
    load = _ramp_hold(150.0, 300, 1000)
    run = _run(PlantSimulator(params), u, load)
    assert np.all(run["sticking"])
    assert np.all(run["counts"] == 0)
    assert run["motor_torque"][-1] == pytest.approx(150.0 * params.gear_ratio, rel=1e-9)
    # The motor torque carries the load; friction is left with (almost) nothing.
    assert abs(run["friction_torque"][-1]) < 1e-6


# ============================================================================ convergence
@pytest.mark.parametrize("changes", [
    {},
    {"friction_wheel.engaged": True},
    {"friction.stribeck_velocity": 2.0},
], ids=["default", "friction_wheel", "stribeck"])
def test_stick_slip_integration_converges_with_the_internal_step(params, changes):
    """Halving and quartering the internal step changes the carriage by < 1 count anywhere.

    The manoeuvre reverses the carriage repeatedly and sticks it in between (and in a final
    dwell). Without Stribeck friction each internal step is exact and the transitions are
    root-found, so the trajectories agree to round-off; the Stribeck friction, which varies
    with the velocity, is integrated to second order in the internal step.
    """
    u = _manoeuvre()
    runs = {}
    for h in (1e-4, 5e-5, 2.5e-5):
        q = params.replace(**changes, sample_period=1e-3, internal_step=h)
        runs[h] = _run(PlantSimulator(q), u)
    base = runs[1e-4]
    # The manoeuvre really is stick/slip: several sticking spells, both directions.
    stick_starts = np.flatnonzero(np.diff(base["sticking"].astype(int)) == 1)
    assert stick_starts.size >= 6
    assert np.any(base["screw_velocity"] > 0.1) and np.any(base["screw_velocity"] < -0.1)
    assert np.all(base["sticking"][-500:])
    exact = "friction.stribeck_velocity" not in changes
    for fine, coarse in ((5e-5, 1e-4), (2.5e-5, 1e-4), (2.5e-5, 5e-5)):
        diff = np.max(np.abs(runs[fine]["carriage_position"] - runs[coarse]["carriage_position"]))
        assert diff < COUNT, (fine, coarse, diff)
        assert diff < (1e-12 if exact else 0.01 * COUNT), (fine, coarse, diff)
        assert np.array_equal(runs[fine]["sticking"], runs[coarse]["sticking"])


# ============================================================================ energy
@pytest.mark.parametrize("viscous", [0.0, 8e-5])
def test_mechanical_energy_decays_without_input(params, viscous):
    """Released from a twisted coupling with no friction and no input, energy only decays.

    It decays at twice the modal damping rate of the resonance, and, with no external torque
    at all, the total angular momentum stays zero. Viscous friction alone (second case)
    dissipates too; it also leaves a slow rigid-body drift (time constant J / b), so less of
    the energy is gone after 0.3 s.
    """
    q = params.replace(**dict(FRICTIONLESS, **{"friction.viscous": viscous}))
    sim = PlantSimulator(q)
    sim.set_state([0.0, 2e-3, 0.0, -1e-3, 0.0], 0)     # twisted by 3 mrad, at rest
    e0 = 0.5 * q.stiffness * 3e-3**2
    run = _run(sim, np.zeros(300))
    energy = np.concatenate([[e0], _energy(q, run)])
    assert np.all(np.diff(energy) <= 1e-15 * e0)
    assert energy[-1] < (1e-6 if viscous == 0.0 else 1e-5) * e0
    if viscous == 0.0:
        eig = np.linalg.eigvals(linear_model(q).A_p)
        sigma = -eig[np.abs(eig.imag) > 1.0].real[0]
        k = 100
        assert math.log(energy[k] / e0) == pytest.approx(-2 * sigma * k * q.sample_period,
                                                         rel=0.01)
        momentum = (q.motor_inertia * run["motor_velocity"]
                    + q.load_inertia * run["screw_velocity"])
        assert np.max(np.abs(momentum)) < 1e-12 * q.motor_inertia * 2.0


# ============================================================================ sensors
def test_tacho_converter_quantises_to_its_steps_and_clips_to_its_range(params):
    """With ``adc_bits`` the tacho voltage is the nearest converter step, within +-range."""
    q = params.replace(**{"tacho.noise_std": 0.0, "tacho.adc_bits": 12, "tacho.adc_range": 0.5})
    lsb = q.tacho_adc_lsb
    assert lsb == pytest.approx(1.0 / 4096)
    run = _run(PlantSimulator(q), _manoeuvre(3.0, 0.2))
    ideal = q.tacho_gain * run["motor_velocity"]
    steps = run["tacho"] / lsb
    inside = np.abs(ideal) < q.tacho_adc_range - lsb
    assert np.all(np.abs(steps - np.round(steps)) < 1e-9)
    assert np.all(np.abs(run["tacho"][inside] - ideal[inside]) <= lsb / 2 * (1 + 1e-9))
    assert np.max(np.abs(ideal)) > q.tacho_adc_range      # the manoeuvre overdrives it ...
    assert np.max(np.abs(run["tacho"])) == pytest.approx(q.tacho_adc_range)   # ... clipped


IDEAL_TACHO = {"tacho.noise_std": 0.0, "tacho.adc_bits": 0}


def test_noise_free_measurements_are_what_the_state_implies(params):
    """Tacho velocity equals omega_m; encoder counts are x / resolution rounded to nearest."""
    params = params.replace(**IDEAL_TACHO)
    run = _run(PlantSimulator(params), _manoeuvre(1.0, 0.2))
    np.testing.assert_allclose(run["measured_velocity"], run["motor_velocity"],
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(run["tacho"], params.tacho_gain * run["motor_velocity"],
                               rtol=1e-15, atol=0)
    expected = np.floor(run["carriage_position"] / params.encoder_resolution + 0.5)
    assert np.array_equal(run["counts"], expected.astype(int))
    assert np.all(np.abs(run["counts"] * params.encoder_resolution - run["carriage_position"])
                  <= params.encoder_resolution / 2 * (1 + 1e-9))
    assert len(set(run["counts"])) > 100        # the manoeuvre does move across counts


def test_encoder_counts_and_position_of_a_measurement(params):
    """``carriage_position`` is the counts times the resolution, 1.25 um [paper]."""
    assert params.encoder_resolution == pytest.approx(COUNT)
    sim = PlantSimulator(params)
    _run(sim, _ramp_hold(3.5, 100, 200))
    meas, truth = sim.measure(), sim.truth()
    assert meas.carriage_position == meas.encoder_counts * params.encoder_resolution
    assert abs(meas.carriage_position - truth.carriage_position) <= COUNT / 2


def test_tacho_offset_appears_in_the_measured_velocity(params):
    """An offset voltage shifts the measured velocity by offset / gain."""
    q = params.replace(**IDEAL_TACHO, **{"tacho.offset": 0.05})
    run = _run(PlantSimulator(q), _manoeuvre(0.5, 0.1))
    np.testing.assert_allclose(run["measured_velocity"],
                               run["motor_velocity"] + 0.05 / q.tacho_gain, rtol=1e-12,
                               atol=1e-12)


def test_tacho_noise_has_the_configured_std_and_is_seeded(params):
    """Noise std matches ``tacho.noise_std``; the same seed repeats it, another does not."""
    std = 0.01
    q = params.replace(**{"tacho.noise_std": std, "tacho.offset": 0.002, "tacho.adc_bits": 0})
    n = 20000
    run = _run(PlantSimulator(q, seed=3), np.zeros(n))       # carriage at rest
    noise = run["tacho"] - q.tacho_offset
    assert np.all(run["motor_velocity"] == 0.0)
    # Sample std of N normal draws: relative standard error 1 / sqrt(2N) = 0.5 %.
    assert np.std(noise) == pytest.approx(std, rel=5 / math.sqrt(2 * n))
    assert abs(np.mean(noise)) < 5 * std / math.sqrt(n)
    np.testing.assert_allclose(run["measured_velocity"], run["tacho"] / q.tacho_gain, rtol=1e-15)
    same = _run(PlantSimulator(q, seed=3), np.zeros(n))["tacho"]
    other = _run(PlantSimulator(q, seed=4), np.zeros(n))["tacho"]
    assert np.array_equal(run["tacho"], same)
    assert not np.allclose(run["tacho"], other)
    # Default seed comes from the parameters; reset() restarts the sequence.
    sim = PlantSimulator(q)
    first = _run(sim, np.zeros(50))["tacho"]
    sim.reset()
    assert np.array_equal(_run(sim, np.zeros(50))["tacho"], first)
    assert np.array_equal(_run(PlantSimulator(q, seed=q.seed), np.zeros(50))["tacho"], first)


def test_tacho_noise_does_not_touch_the_physics(params):
    """Measurement noise changes the readings only, never the true trajectory."""
    u = _manoeuvre(0.5, 0.1)
    quiet = _run(PlantSimulator(params), u)
    noisy = _run(PlantSimulator(params.replace(**{"tacho.noise_std": 0.05})), u)
    for name in TRUTH_FIELDS:
        assert np.array_equal(quiet[name], noisy[name]), name
    assert not np.array_equal(quiet["tacho"], noisy["tacho"])


# ============================================================================ determinism
def test_same_manoeuvre_gives_bit_identical_trajectories(params):
    """Two runs (fresh, and after reset) of one manoeuvre agree bit for bit."""
    u = _manoeuvre(1.0, 0.3)
    load = np.where(np.arange(u.size) > 600, 20.0, 0.0)
    q = params.replace(**{"tacho.noise_std": 0.01})
    sim = PlantSimulator(q)
    first = _run(sim, u, load)
    second = _run(PlantSimulator(q), u, load)
    sim.reset()
    third = _run(sim, u, load)
    for name in first:
        assert np.array_equal(first[name], second[name]), name
        assert np.array_equal(first[name], third[name]), name


# ============================================================================ set state
def test_a_set_state_continues_like_the_run_it_was_taken_from(params):
    """A fresh plant set to a sliding run's state goes on bit for bit as that run does.

    Without command delay only the present command acts, so state and direction are all
    that carry over from one sample to the next.
    """
    q = params.replace(**IDEAL_TACHO, **{"amplifier.command_delay": 0.0})
    u = _manoeuvre(1.0, 0.3)
    whole = _run(PlantSimulator(q), u)
    split = 1 + int(np.flatnonzero(~whole["sticking"][200:] & (whole["screw_velocity"][200:]
                                                                 != 0.0))[0]) + 200
    source = PlantSimulator(q)
    _run(source, u[:split])                          # at the state after sample split - 1
    copy = PlantSimulator(q)
    copy.set_state(source.x, int(np.sign(source.truth().screw_velocity)))
    assert copy.truth()[1:] == source.truth()[1:]      # all but the time
    assert copy.measure() == source.measure()           # the sensors read the new state
    continued = _run(copy, u[split:])
    for name in continued:
        assert np.array_equal(continued[name], whole[name][split:]), name


def test_a_set_state_sticks_or_slides_as_its_direction_says(params):
    """Direction 0 is a sticking screw that holds; +1 a sliding one that friction stops."""
    sim = PlantSimulator(params)
    sim.set_state([0.0, 0.01, 0.0, 0.01, 0.0], 0)
    assert sim.truth().sticking and sim.measure().carriage_position == pytest.approx(
        params.gear_ratio * 0.01, abs=params.encoder_resolution)
    run = _run(sim, np.zeros(50))
    assert np.all(run["sticking"]) and np.all(run["screw_velocity"] == 0.0)
    sim.set_state([0.0, 0.0, 5.0, 0.0, 5.0], 1)
    assert not sim.truth().sticking and sim.truth().screw_velocity == 5.0
    run = _run(sim, np.zeros(2000))
    assert np.all(run["screw_velocity"] >= 0.0) and run["sticking"][-1]


@pytest.mark.parametrize(("state", "direction"), [
    ([0.0, 0.0, 0.0, 0.0], 0),                       # four numbers
    ([0.0, 0.0, 0.0, math.nan, 0.0], 0),             # not finite
    ([0.0, 0.0, 1.0, 0.0, 1.0], 2),                  # no such direction
    ([0.0, 0.0, 1.0, 0.0, 1.0], 0),                  # sticking but moving
    ([0.0, 0.0, -1.0, 0.0, -1.0], 1),                # sliding against its direction
])
def test_a_bad_state_is_refused_and_changes_nothing(params, state, direction):
    """A state that breaks a rule raises ValueError; the plant is as it was."""
    sim = PlantSimulator(params)
    _run(sim, np.full(300, 3.0))
    before = (sim.truth(), sim.measure())
    with pytest.raises(ValueError):
        sim.set_state(state, direction)
    assert (sim.truth(), sim.measure()) == before


# ============================================================================ bad parameters
@pytest.mark.parametrize(("value", "finite"), [
    (1, True), (-2.5, True), (0.0, True), (np.float32(1.5), True), (np.int64(3), True),
    (True, False), (np.nan, False), (-math.inf, False), ("1.0", False), (None, False),
    ([1.0], False), (1j, False),
])
def test_a_finite_number_is_a_real_finite_non_bool(value, finite):
    """The one check every parameter validation starts with (emps_plant_sim.checks)."""
    assert is_finite_number(value) is finite


BAD_VALUES = [
    ("motor.inertia", 0.0), ("motor.inertia", -3e-5),
    ("screw.inertia", 0.0), ("screw.inertia", -2.5e-5),
    ("coupling.stiffness", 0.0), ("coupling.stiffness", -5.6),
    ("coupling.damping", -1e-4), ("carriage.mass", 0.0), ("screw.lead", 0.0),
    ("friction.breakaway_pos", 0.030),     # below coulomb_pos = 0.036
    ("friction.breakaway_neg", 0.020),     # below coulomb_neg = 0.038
    ("friction.viscous", -1e-5),
    ("internal_step", 3e-4),               # 0.001 / 3e-4 is not whole
    ("internal_step", 2e-3),               # longer than the sample period
    ("coupling.stiffness", "5.6"),         # string
    ("motor.inertia", True),               # bool where a number belongs
    ("encoder.resolution", None),
    ("friction_wheel.engaged", 1),         # number where a bool belongs
    ("seed", 1.5), ("seed", -1), ("seed", True),
    ("amplifier.saturation", math.inf),
    ("tacho.noise_std", -0.01),
]


@pytest.mark.parametrize(("name", "value"), BAD_VALUES)
def test_bad_parameter_value_is_rejected_by_name(raw, name, value):
    """Each rule violation raises PlantParamError naming the parameter."""
    flat = dict(raw, **{name: value})
    with pytest.raises(PlantParamError) as info:
        PlantParams.from_dict(flat)
    assert info.value.name == name
    assert f"'{name}'" in str(info.value)


@pytest.mark.parametrize("name", PARAMETER_NAMES)
def test_nan_anywhere_is_rejected_by_name(raw, name):
    """NaN in any parameter is an error naming it."""
    with pytest.raises(PlantParamError) as info:
        PlantParams.from_dict(dict(raw, **{name: math.nan}))
    assert info.value.name == name


@pytest.mark.parametrize("name", PARAMETER_NAMES)
def test_missing_parameter_is_rejected_by_name(raw, name):
    """Leaving out any parameter is an error naming it."""
    flat = {k: v for k, v in raw.items() if k != name}
    with pytest.raises(PlantParamError, match="is missing") as info:
        PlantParams.from_dict(flat)
    assert info.value.name == name


def test_bad_parameters_through_replace_and_override_files(params, tmp_path):
    """The same validation guards ``replace`` and ROS 2 parameter override files."""
    with pytest.raises(PlantParamError) as info:
        params.replace(**{"coupling.stiffness": -1.0})
    assert info.value.name == "coupling.stiffness"
    with pytest.raises(PlantParamError) as info:
        params.replace(**{"no.such": 1.0})
    assert info.value.name == "no.such"
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant_sim:\n  ros__parameters:\n    motor:\n      inertia: -1.0\n")
    with pytest.raises(PlantParamError) as info:
        load_plant_params(overrides=[str(bad)])
    assert info.value.name == "motor.inertia"


def test_configured_parameters_are_valid_and_round_trip(params, raw):
    """config/plant.yaml passes validation; to_dict inverts from_dict."""
    assert params.to_dict() == {k: raw[k] for k in PARAMETER_NAMES}
    assert PlantParams.from_dict(params.to_dict()) == params
    assert params.internal_steps == 10


# ============================================================================ saturation
@pytest.mark.parametrize("volts", [50.0, -50.0, 10.5])
def test_servo_voltage_is_clipped_to_the_amplifier_range(params, volts):
    """Beyond +-10 V the motor torque converges to K_amp * 10 V and never exceeds it."""
    limit = params.amp_gain * params.saturation
    sim = PlantSimulator(params)
    run = _run(sim, np.full(50, volts))
    assert sim.u_applied == math.copysign(params.saturation, volts)
    assert np.all(np.abs(run["motor_torque"]) <= limit * (1 + 1e-12))
    assert run["motor_torque"][-1] == pytest.approx(math.copysign(limit, volts), rel=1e-12)
    at_limit = _run(PlantSimulator(params), np.full(50, math.copysign(params.saturation, volts)))
    for name in TRUTH_FIELDS:
        assert np.array_equal(run[name], at_limit[name]), name


def test_non_finite_servo_voltage_is_refused(params):
    """A NaN command raises instead of corrupting the state."""
    sim = PlantSimulator(params)
    with pytest.raises(ValueError):
        sim.step(math.nan)


# ============================================================================ linear model
def test_linear_model_matrices(params):
    """Shapes of eq. (A1), the input and disturbance columns, and the measurement map."""
    lm = linear_model(params)
    assert lm.A_p.shape == (5, 5)
    assert lm.B_pc.shape == lm.B_pd.shape == (5, 1)
    assert lm.C_pm.shape == (2, 5)
    assert lm.D_pmc.shape == lm.D_pmd.shape == (2, 1)
    assert not lm.D_pmc.any() and not lm.D_pmd.any()
    # Control input: the voltage drives the motor torque state through the current loop.
    np.testing.assert_allclose(
        lm.B_pc.ravel(), [params.amp_gain / params.current_time_constant, 0, 0, 0, 0])
    # Disturbance input: a positive u_pd decelerates the screw (and only the screw).
    np.testing.assert_allclose(lm.B_pd.ravel(), [0, 0, 0, 0, -1 / params.load_inertia])
    assert (lm.A_p @ np.zeros(5) + lm.B_pd[:, 0] * 1.0)[4] < 0.0
    # Measurements: [motor velocity, carriage position = i * phi_l].
    x = np.array([0.1, 2.0, 3.0, 4.0, 5.0])
    np.testing.assert_allclose(lm.C_pm @ x, [3.0, params.gear_ratio * 4.0])
    # Rigid-body consistency: equal motor and screw motion leaves the coupling unloaded.
    rigid = np.array([0.0, 1.0, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(lm.A_p @ rigid, 0.0, atol=1e-12)
    assert lm.gear_ratio == pytest.approx(params.lead / (2 * math.pi))


def test_linear_model_motor_torque_is_the_current_loop_lag(params):
    """The M_m row is a first-order lag to K_amp u: DC gain K_amp, time constant T_i."""
    lm = linear_model(params)
    assert lm.A_p[0, 0] == pytest.approx(-1 / params.current_time_constant)
    assert not lm.A_p[0, 1:].any()
    dc = -lm.B_pc[0, 0] / lm.A_p[0, 0]
    assert dc == pytest.approx(params.amp_gain)
    phi = scipy.linalg.expm(lm.A_p * 0.01)
    assert phi[0, 0] == pytest.approx(math.exp(-0.01 / params.current_time_constant))


# ============================================================================ report CLI
def _report(*args: str, cwd) -> subprocess.CompletedProcess:
    script = BIN / "emps_plant_report"
    command = [str(script)] if script.is_file() else [
        sys.executable, "-m", "emps_control.plant_report"]
    return subprocess.run([*command, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)


def test_plant_figures_are_consistent(params, peak_velocity):
    """The figures match the parameters and the paper (friction ~30 % of the motor torque)."""
    figures = plant_figures(params, peak_velocity)
    assert set(figures) == set(FIGURES)
    assert figures["resonance_hz"] == pytest.approx(linear_model(params).resonance_hz())
    assert figures["max_motor_torque_nm"] == pytest.approx(PAPER_MOTOR_TORQUE)
    sliding = params.coulomb_neg + params.viscous * peak_velocity / params.gear_ratio
    assert figures["max_friction_torque_nm"] == pytest.approx(
        max(params.breakaway_pos, params.breakaway_neg, sliding,
            params.coulomb_pos + params.viscous * peak_velocity / params.gear_ratio))
    assert figures["friction_share"] == pytest.approx(
        figures["max_friction_torque_nm"] / figures["max_motor_torque_nm"])
    assert 0.25 <= figures["friction_share"] <= 0.35          # "about 30 %" [paper]
    assert figures["hold_150n_torque_nm"] == pytest.approx(150.0 * params.gear_ratio)
    assert figures["encoder_resolution_um"] == pytest.approx(1.25)
    assert figures["sample_period_s"] == params.sample_period
    # Sliding fast enough, viscous friction beats break-away.
    fast = plant_figures(params, 1.0)
    assert fast["max_friction_torque_nm"] == pytest.approx(
        params.coulomb_neg + params.viscous / params.gear_ratio)


def test_report_json_writes_the_seven_figures(params, peak_velocity, tmp_path):
    """``emps_plant_report --json`` writes exactly the 7 keys, equal to plant_figures."""
    out = tmp_path / "figures.json"
    result = _report("--json", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    figures = json.loads(out.read_text(encoding="utf-8"))
    assert set(figures) == {
        "resonance_hz", "max_motor_torque_nm", "max_friction_torque_nm", "friction_share",
        "hold_150n_torque_nm", "encoder_resolution_um", "sample_period_s"}
    expected = plant_figures(params, peak_velocity)
    for key, value in expected.items():
        assert figures[key] == pytest.approx(value, rel=1e-12), key
    assert f"{figures['resonance_hz']:.2f}" in result.stdout
    assert "Hz" in result.stdout and "N m" in result.stdout


def test_report_applies_parameter_overrides(params, peak_velocity, tmp_path):
    """``--params`` files override the plant (here: the friction wheel engaged)."""
    wheel = tmp_path / "wheel.yaml"
    wheel.write_text("plant_sim:\n  ros__parameters:\n    friction_wheel:\n      engaged: true\n")
    out = tmp_path / "figures.json"
    result = _report("--params", str(wheel), "--json", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    figures = json.loads(out.read_text(encoding="utf-8"))
    engaged = params.replace(**{"friction_wheel.engaged": True})
    assert figures == pytest.approx(plant_figures(engaged, peak_velocity))
    assert figures["max_friction_torque_nm"] > plant_figures(params, peak_velocity)[
        "max_friction_torque_nm"]


def test_report_plots_are_png_files(tmp_path):
    """``--plots DIR`` writes both figures as valid, non-empty PNGs."""
    folder = tmp_path / "plots"
    result = _report("--plots", str(folder), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    for name in ("friction_characteristic.png", "frequency_response.png"):
        data = (folder / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(data) > 10000, name


@pytest.mark.parametrize(("yaml_text", "name"), [
    ("    coupling:\n      stiffness: -5.6\n", "coupling.stiffness"),
    ("    motor:\n      inertia: fast\n", "motor.inertia"),
    ("    internal_step: 0.0003\n", "internal_step"),
])
def test_report_bad_parameters_exit_2_naming_the_parameter(tmp_path, yaml_text, name):
    """A bad ``--params`` file gives exit status 2 and the parameter's name on stderr."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant_sim:\n  ros__parameters:\n" + yaml_text)
    out = tmp_path / "figures.json"
    result = _report("--params", str(bad), "--json", str(out), cwd=tmp_path)
    assert result.returncode == 2
    assert name in result.stderr
    assert not out.exists()
    assert "resonance" not in result.stdout
