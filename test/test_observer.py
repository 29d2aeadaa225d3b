"""The observer from the outside: it converges on the noise-free model and finds a constant load.

Run in the closed loop (``Controller`` on the frictionless simulator, where the plant is the
design model): the estimate is compared with the simulator's true state after each sample.
The estimate error dynamics do not depend on the control (separation), so a closed loop is as
good a test bed as an open one and keeps the drive within its travel.
"""

import numpy as np
import pytest
from lineartools import frictionless

from emps_control.observer import Observer
from emps_control.scenario import Setup
from emps_plant_sim.simulator import PlantSimulator

PLANT_STATES = 5    # [M_m, phi_m, omega_m, phi_l, omega_l], the simulator's state


@pytest.fixture(scope="module")
def setup():
    """Load the default configuration once."""
    return Setup.load()


def _estimate_errors(setup, mode, initial=None, load=0.0, seconds=0.3):
    """Per sample: estimate minus true plant state (next-sample prediction vs the plant there)."""
    controller = setup.build_controller(mode)
    if initial is not None:
        controller.observer.reset(initial)
    sim = PlantSimulator(frictionless(setup.plant))
    sim.load_force = load
    profile = setup.profile("reversal")
    ts = controller.design.sample_period
    errors, estimates = [], []
    for k in range(int(round(seconds / ts))):
        meas = sim.measure()
        out = controller.step(meas.motor_velocity, meas.carriage_position, profile.sample(k * ts))
        sim.step(out.u_servo)
        x = controller.observer.x
        errors.append(x[:PLANT_STATES] - sim.x)
        estimates.append(controller.observer.disturbance)
    return np.array(errors), np.array(estimates)


def _slowest_error_pole(design, augmented: bool) -> float:
    """Spectral radius of the estimate error dynamics e+ = (Phi - Phi M C) e."""
    n = 6 if augmented else PLANT_STATES
    gain = design.M_aug if augmented else design.M_plain
    f = (design.Phi - design.Phi @ gain @ design.C)[:n, :n]
    return float(np.max(np.abs(np.linalg.eigvals(f))))


@pytest.mark.parametrize("mode", ["none", "linear"])
def test_estimate_converges_from_a_wrong_start(setup, mode):
    """Started off (torque, angles, velocities, disturbance), the estimate meets the truth.

    With the plain observer (``none``) and with the disturbance model (``linear``), along the
    reversal's start. The error must fall as fast as the design's slowest error pole
    ``rho`` says: below ``rho**k`` of its start after k samples, give or take a factor 1000
    for the transient of the non-normal error dynamics.
    """
    controller = setup.build_controller(mode)
    rho = _slowest_error_pole(controller.design, mode == "linear")
    seconds = 2 * np.log(1e-6) / np.log(rho) * setup.plant.sample_period
    # The last entry is the previous command, 0 V at the start as in the plant.
    initial = np.array([0.02, 3e-3, 2.0, -2e-3, -1.0, 0.01 if mode == "linear" else 0.0, 0.0])
    errors, x_ed = _estimate_errors(setup, mode, initial, seconds=seconds)
    first = np.max(np.abs(errors[0]))
    size = np.max(np.abs(errors), axis=1)
    k = np.arange(len(size))
    print(mode, f"rho {rho:.4f}, first error {first:.3g}, last {size[-1]:.3g}")
    assert first > 1e-3                                      # the start really was wrong
    assert rho ** k[-1] < 1e-6                               # the run is long enough to tell
    # Until the round-off floor (1e-9 of the start) the error follows rho**k; then it stays.
    late = (k >= len(k) // 2) & (rho ** k * first > 1e-9 * first)
    assert np.any(late)
    assert np.all(size[late] < 1e3 * rho ** k[late] * first), np.max(size[late] / rho ** k[late])
    assert size[-1] < 1e-6 * first
    if mode == "linear":
        assert abs(x_ed[-1]) < 1e3 * rho ** k[-1] * initial[5]


@pytest.mark.parametrize("force", [40.0, -120.0])
def test_constant_load_is_estimated_without_bias(setup, force):
    """A constant load: x_ed converges to the load torque F*i, the plant estimate is unbiased.

    The plain observer has no disturbance state: the same load leaves its estimate biased.
    """
    rho = _slowest_error_pole(setup.build_controller("linear").design, True)
    settled = int(round(20 / -np.log(rho)))     # 20 time constants of the slowest error mode
    seconds = 2 * settled * setup.plant.sample_period
    errors, x_ed = _estimate_errors(setup, "linear", load=force, seconds=seconds)
    torque = force * setup.plant.gear_ratio
    assert x_ed[-1] == pytest.approx(torque, rel=1e-9)
    assert np.max(np.abs(x_ed[settled:] - torque)) < 1e-6 * abs(torque)
    plain, _ = _estimate_errors(setup, "none", load=force, seconds=seconds)
    bias = np.max(np.abs(plain[settled:]), axis=0)
    assert np.max(np.abs(errors[settled:]), axis=0) @ np.ones(PLANT_STATES) < 1e-6 * (
        bias @ np.ones(PLANT_STATES))


def test_injected_input_acts_as_the_disturbance_does(setup):
    """``f_d`` enters where the disturbance does, adding to it.

    Predicting with x_ed = d or with f_d = d gives the same plant states; the disturbance
    state itself only keeps its own value.
    """
    d = setup.build_controller("injected").design
    rng = np.random.default_rng(3)
    x = rng.normal(size=7) * np.array([0.01, 1e-3, 1.0, 1e-3, 1.0, 0.0, 1.0])
    torque = 0.03
    with_state, with_input = Observer(d), Observer(d)
    with_state.reset([*x[:5], torque, x[6]])
    with_input.reset(x)
    with_state.predict(1.5, 0.0)
    with_input.predict(1.5, torque)
    np.testing.assert_allclose(with_state.x[:PLANT_STATES], with_input.x[:PLANT_STATES],
                               rtol=1e-12, atol=1e-15)
    assert with_state.disturbance == pytest.approx(torque, rel=1e-12)
    assert with_input.disturbance == pytest.approx(0.0, abs=1e-12 * torque)


def test_plain_observer_keeps_no_disturbance(setup):
    """Without the disturbance model the disturbance state stays zero through predictions."""
    d = setup.build_controller("none").design
    obs = Observer(d)
    obs.augmented = False
    obs.reset([0.0, 0.0, 1.0, 0.0, 1.0, 0.05, 0.0])
    obs.predict(2.0, 0.04)
    assert obs.disturbance == 0.0
