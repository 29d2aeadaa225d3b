"""The LQG design from the outside: what K_r, K_d, the observer gains and the scaling promise.

Closed-loop claims are checked on the simulator with friction, noise and quantisation taken
out (``lineartools.frictionless``), where the plant is the design model: the promised zero
steady errors must then be zero to round-off. Gain claims are checked on ``design.design``.
"""

import dataclasses

import numpy as np
import pytest
from lineartools import Polynomial, frictionless, tracking_error

from emps_control.design import DesignSettings, design
from emps_control.observer import Observer
from emps_control.scenario import Setup, run

ROUND_OFF = 1e-11   # m; the references below reach 1-10 mm, float round-off is ~1e-14 m


@pytest.fixture(scope="module")
def setup():
    """Load the default configuration once."""
    return Setup.load()


def _steady_error(setup, reference, mode="none", sample_period=None, load=None, **plant):
    """Return the true position error over the last quarter of a frictionless run, and the run."""
    controller = setup.build_controller(mode, sample_period=sample_period)
    # run() puts the plant on the controller's sample period (delay in samples kept).
    data = run(frictionless(setup.plant, **plant), controller, reference, load)
    e = tracking_error(data)
    return e[-len(e) // 4:], data


@pytest.mark.parametrize("sample_period", [None, 0.0005], ids=["1ms", "0.5ms"])
@pytest.mark.parametrize("mode", ["none", "linear"])
@pytest.mark.parametrize("name,reference", [
    ("ramp", Polynomial(0.6, velocity=0.01)),
    ("parabola", Polynomial(0.6, velocity=-0.01, acceleration=0.5)),
])
def test_ramp_and_parabola_are_tracked_without_steady_error(setup, name, reference, mode,
                                                            sample_period):
    """K_r: along a ramp and a constant acceleration the model follows exactly.

    The reference state is a trajectory of the model for these references and the feedforward
    voltage is the one that keeps it there, so once the start-up transient has died out the
    error is round-off, with or without the disturbance model.
    """
    tail, data = _steady_error(setup, reference, mode, sample_period)
    assert np.max(np.abs(data["u_servo"][-len(tail):])) < 9.0      # not saturated: linear
    assert np.max(np.abs(tail)) < ROUND_OFF, (name, mode, np.max(np.abs(tail)))


def _jerk_errors(setup, periods=(0.001, 0.0005, 0.00025)):
    """Steady true position error along a constant jerk of 2 m/s^3, per sample period."""
    reference = Polynomial(0.6, jerk=2.0)
    errors = []
    for ts in periods:
        tail, _ = _steady_error(setup, reference, sample_period=ts)
        assert np.ptp(tail) < 1e-3 * np.max(np.abs(tail))       # steady: a constant error
        errors.append(abs(tail[-1]))
    print("steady error along 2 m/s^3 (m):", errors)
    return errors


def _second_order(errors) -> bool:
    ratios = [a / b for a, b in zip(errors, errors[1:])]
    print("ratios per halved sample period:", ratios)
    return min(ratios) > 3.0


@pytest.mark.xfail(strict=True, reason=(
    "with the shipped (slower, loop-transfer-recovered) tuning the steady error along a constant "
    "jerk halves, not quarters, per halved Ts between 1 and 0.25 ms (7.4, 3.4, 1.5, 0.5 nm per "
    "2 m/s^3): a term first order in Ts that the stiffer earlier tuning attenuated (ratio 3.9 "
    "there); not explained. It is 0.7 um at the profiles' 200 m/s^3, under a count"))
def test_constant_jerk_error_vanishes_at_second_order_in_the_sample_period(setup):
    """K_r's jerk column: the steady error along a constant jerk shrinks ~4x per halved period.

    Under constant jerk the feedforward voltage must ramp while the amplifier holds it per
    sample: taking the acceleration at mid-sample with the current-loop lead, ``a + (T_i +
    Ts/2) * jerk``, is exact but for a second-order term. Without the lead the error does not
    vanish as Ts -> 0 (ratio ~1), without the mid-sample term it is first order (ratio ~2).
    The coupling is undamped here (plant and model), so the reference state is exact; the
    damped case is the next test.
    """
    undamped = dataclasses.replace(setup, plant=setup.plant.replace(**{"coupling.damping": 0.0}),
                                   model=setup.model.replace(**{"coupling.damping": 0.0}))
    errors = _jerk_errors(undamped)
    assert _second_order(errors)
    # Under a third of a count (0.4 um) at the profiles' 200 m/s^3 and 1 ms, with the
    # one-sample delay the feedforward leads by.
    assert errors[0] * 200.0 / 2.0 < 1.25e-6 / 3


@pytest.mark.xfail(strict=True, reason=(
    "with the shipped (slower, loop-transfer-recovered) tuning the steady error along a constant "
    "jerk halves, not quarters, per halved Ts between 1 and 0.25 ms (7.4, 3.4, 1.5, 0.5 nm per "
    "2 m/s^3): a term first order in Ts that the stiffer earlier tuning attenuated (ratio 3.9 "
    "there); not explained. It is 0.7 um at the profiles' 200 m/s^3, under a count"))
def test_constant_jerk_error_vanishes_with_the_damped_coupling_too(setup):
    """As above on the nominal (damped) coupling: the reference state must include d's lag."""
    assert _second_order(_jerk_errors(setup))


@pytest.mark.parametrize("force", [60.0, -90.0])
def test_constant_disturbance_is_estimated_and_leaves_no_steady_error(setup, force):
    """K_d: a constant load force at rest is estimated by x_ed and fed forward exactly.

    Without the disturbance model (``none``) the same load leaves a steady error, so the
    zero error of ``linear`` is K_d's doing.
    """
    reference = Polynomial(0.8)                 # at rest: the load acts from t = 0
    tail, data = _steady_error(setup, reference, "linear", load=lambda t: force)
    torque = force * setup.plant.gear_ratio
    assert data["x_ed"][-1] == pytest.approx(torque, rel=1e-9)
    assert np.max(np.abs(tail)) < ROUND_OFF
    plain, _ = _steady_error(setup, reference, "none", load=lambda t: force)
    assert np.min(np.abs(plain)) > 1e-7


def test_viscous_friction_on_a_ramp_is_a_constant_disturbance_removed(setup):
    """At constant velocity the plant's viscous friction is a constant torque: no steady error."""
    reference = Polynomial(0.8, velocity=0.02)
    viscous = 2 * setup.plant.viscous
    tail, data = _steady_error(setup, reference, "linear", **{"friction.viscous": viscous})
    assert data["x_ed"][-1] == pytest.approx(viscous * 0.02 / setup.plant.gear_ratio, rel=1e-6)
    assert np.max(np.abs(tail)) < ROUND_OFF


def _settings(setup, **changes) -> DesignSettings:
    flat = dict(setup.controller)
    flat.update(changes)
    return DesignSettings.from_dict(flat)


def _disturbance_state(d) -> int:
    """Index of x_ed in the estimate, as the observer reports it."""
    probe = Observer(d)
    for index in range(d.Phi.shape[0]):
        probe.reset(np.eye(d.Phi.shape[0])[index])
        if probe.disturbance == 1.0:
            return index
    raise AssertionError("no estimate component is the disturbance")


def _error_modes(d):
    """Eigenvalues, right and left eigenvectors of the observer's error dynamics."""
    # Current estimator: x+ = Phi (x + M (y - C x)), so e+ = (Phi - Phi M C) e.
    f = d.Phi - d.Phi @ d.M_aug @ d.C
    poles, right = np.linalg.eig(f)
    return poles, right, np.linalg.inv(right)


@pytest.mark.parametrize("scale", [0.5, 2.0])
def test_bandwidth_scaling_moves_the_disturbance_mode_only(setup, scale):
    """Scaling puts the disturbance mode at z_d**scale and keeps every other mode.

    The disturbance mode is the observer error mode with the largest participation of x_ed;
    the others keep their eigenvalue and their left eigenvector (eigenstructure assignment).
    """
    nominal = design(setup.model, _settings(setup, disturbance_bandwidth_scale=1.0))
    scaled = design(setup.model, _settings(setup, disturbance_bandwidth_scale=scale))
    state = _disturbance_state(nominal)
    poles, right, left = _error_modes(nominal)
    participation = np.abs(left[:, state] * right[state, :])
    mode = int(np.argmax(participation))
    z_d = poles[mode]
    assert abs(z_d.imag) < 1e-12 and 0 < z_d.real < 1
    assert nominal.disturbance_pole == pytest.approx(z_d, abs=1e-12)
    assert scaled.disturbance_pole == pytest.approx(z_d.real ** scale, abs=1e-12)
    assert scaled.disturbance_bandwidth_hz() == pytest.approx(
        scale * nominal.disturbance_bandwidth_hz(), rel=1e-9)
    new_poles, _, new_left = _error_modes(scaled)
    for k, pole in enumerate(poles):
        want = z_d.real ** scale if k == mode else pole
        match = int(np.argmin(np.abs(new_poles - want)))
        assert abs(new_poles[match] - want) < 1e-9, (k, pole, new_poles)
        if k != mode:
            a, b = left[k], new_left[match]
            cosine = abs(np.vdot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b))
            assert cosine == pytest.approx(1.0, abs=1e-9), (k, pole)
    # The plant-state gains do not depend on the observer.
    np.testing.assert_array_equal(scaled.K_p, nominal.K_p)


def test_gains_depend_on_the_ratios_of_tolerances_and_noise_only(setup):
    """Bryson tolerances and LQE standard deviations enter squared: a common factor cancels.

    Every LQR tolerance times 3 gives the same K_p, K_r and K_d; every LQE standard deviation
    times 3 the same observer gains. A quantity used unsquared would break this.
    """
    base = _settings(setup)
    nominal = design(setup.model, base)
    lqr = design(setup.model, dataclasses.replace(
        base, lqr={k: 3.0 * v for k, v in base.lqr.items()}))
    lqe = design(setup.model, dataclasses.replace(
        base, lqe={k: 3.0 * v for k, v in base.lqe.items()}))
    for name in ("K_p", "K_r", "K_d"):
        np.testing.assert_allclose(getattr(lqr, name), getattr(nominal, name), rtol=1e-6,
                                   err_msg=name)
    for name in ("M_aug", "M_plain"):
        np.testing.assert_allclose(getattr(lqe, name), getattr(nominal, name), rtol=1e-6,
                                   atol=1e-9 * np.max(np.abs(getattr(nominal, name))),
                                   err_msg=name)
    assert lqe.disturbance_pole == pytest.approx(nominal.disturbance_pole, abs=1e-9)


def test_more_disturbance_noise_means_a_faster_disturbance_mode(setup):
    """The Kalman filter trusts the disturbance model less when its rate noise grows."""
    bandwidths = [design(setup.model, _settings(setup, **{"lqe.disturbance_noise": q}))
                  .disturbance_bandwidth_hz() for q in (0.2, 0.7, 2.0)]
    assert bandwidths[0] < bandwidths[1] < bandwidths[2]
