"""The friction model of section 3.2 branch by branch, and its adaptation of M_S+-."""

import dataclasses
import math

import pytest

from emps_control.controller_schema import ControllerParamError
from emps_control.friction_model import FrictionModel, FrictionModelParams

TS = 1e-3
RES = 1.25e-6
PARAMS = FrictionModelParams(ms_pos_init=0.04, ms_neg_init=-0.05, deadband_counts=0,
                             adaptation_window=0.02, adaptation_time_constant=0.005,
                             enable=True, adapt=True)


def _model(**changes) -> FrictionModel:
    return FrictionModel(dataclasses.replace(PARAMS, **changes), TS, RES)


@pytest.mark.parametrize("error_counts", [-40.0, -1.0, 0.0, 1.0, 40.0])
def test_moving_reference_gives_the_break_away_torque_of_its_direction(error_counts):
    """While the reference moves, its sign alone decides, whatever the position error."""
    fm = _model()
    assert fm.evaluate(1e-6, error_counts * RES) == PARAMS.ms_pos_init
    assert fm.evaluate(-1e-6, error_counts * RES) == PARAMS.ms_neg_init
    assert fm.output == PARAMS.ms_neg_init


@pytest.mark.parametrize("band", [0, 2])
def test_standstill_follows_the_sign_of_the_error_outside_the_deadband(band):
    """At rest: one count beyond the deadband on either side gives M_S+ / M_S-, inside zero."""
    fm = _model(deadband_counts=band)
    for counts in range(-band - 3, band + 4):
        want = (PARAMS.ms_pos_init if counts > band else
                PARAMS.ms_neg_init if counts < -band else 0.0)
        assert fm.evaluate(0.0, counts * RES) == want, (band, counts)


def test_standstill_error_is_rounded_to_whole_counts():
    """The error is judged in the encoder's counts: below half a count is zero."""
    fm = _model()
    assert fm.evaluate(0.0, 0.49 * RES) == 0.0
    assert fm.evaluate(0.0, -0.49 * RES) == 0.0
    assert fm.evaluate(0.0, 0.51 * RES) == PARAMS.ms_pos_init
    assert fm.evaluate(0.0, -0.51 * RES) == PARAMS.ms_neg_init
    # reference - quantised position carries round-off; one count stays one count.
    assert fm.error_counts(0.01 - (0.01 - RES)) == 1
    assert fm.error_counts((0.01 - RES) - 0.01) == -1


def test_disabled_model_outputs_zero_and_does_not_adapt():
    """``enable`` false: zero output on every branch, and the adaptation filter stays empty."""
    fm = _model(enable=False)
    for velocity, error in ((0.01, 0.0), (-0.01, 0.0), (0.0, 5 * RES), (0.0, -5 * RES)):
        assert fm.evaluate(velocity, error) == 0.0
    _decelerate(fm, 0.01, x_ed=0.02, samples=50)
    fm.adapt_step(0.0, 0.02)
    assert (fm.ms_pos, fm.ms_neg, fm.updates, fm.filter) == (0.04, -0.05, 0, 0.0)


def _decelerate(fm, start_speed, x_ed, samples, sign=1.0):
    """Feed a reference decelerating linearly from ``start_speed`` towards (not to) zero."""
    for k in range(samples):
        fm.adapt_step(sign * start_speed * (1 - (k + 1) / (samples + 1)), x_ed)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_adaptation_adds_the_lagged_mean_of_x_ed_when_the_reference_stops(sign):
    """The first-order lag of x_ed during the deceleration is added to M_S of that direction."""
    fm = _model()
    x_ed, n = 0.004 * sign, 30
    _decelerate(fm, 0.015, x_ed, n, sign)
    alpha = 1 - math.exp(-TS / PARAMS.adaptation_time_constant)
    # The first sample only arms the filter's speed memory (no earlier, faster sample).
    lagged = x_ed * (1 - (1 - alpha) ** (n - 1))
    assert fm.filter == pytest.approx(lagged, rel=1e-12)
    assert (fm.ms_pos, fm.ms_neg) == (PARAMS.ms_pos_init, PARAMS.ms_neg_init)  # not yet
    fm.adapt_step(0.0, 123.0)                 # the stop: x_ed of this sample is not used
    if sign > 0:
        assert fm.ms_pos == pytest.approx(PARAMS.ms_pos_init + lagged, rel=1e-12)
        assert fm.ms_neg == PARAMS.ms_neg_init
    else:
        assert fm.ms_neg == pytest.approx(PARAMS.ms_neg_init + lagged, rel=1e-12)
        assert fm.ms_pos == PARAMS.ms_pos_init
    assert fm.updates == 1 and fm.filter == 0.0
    fm.adapt_step(0.0, 0.01)                  # staying at rest changes nothing more
    assert fm.updates == 1


def test_a_sign_change_without_a_stop_ends_the_adaptation_too():
    """A reversal through zero between two samples updates the direction it leaves."""
    fm = _model()
    _decelerate(fm, 0.01, 0.003, 20)
    fm.adapt_step(-0.001, 0.0)
    assert fm.ms_pos > PARAMS.ms_pos_init and fm.ms_neg == PARAMS.ms_neg_init
    assert fm.updates == 1


@pytest.mark.parametrize("speeds", [
    [0.03, 0.029, 0.028, 0.027],        # decelerating, but outside the window
    [0.001, 0.002, 0.003, 0.004],       # inside the window, accelerating
    [0.005, 0.005, 0.005, 0.005],       # inside the window, constant
])
def test_no_adaptation_outside_the_window_or_while_not_decelerating(speeds):
    """Only a decreasing reference speed inside the window feeds the filter."""
    fm = _model()
    for v in speeds:
        fm.adapt_step(v, 0.01)
    assert fm.filter == 0.0
    fm.adapt_step(0.0, 0.01)
    assert (fm.ms_pos, fm.updates) == (PARAMS.ms_pos_init, 0)


def test_adapt_off_clears_the_filter_and_keeps_the_torques():
    """``adapt`` false mid-deceleration drops what was filtered; no update at the stop."""
    fm = _model()
    _decelerate(fm, 0.015, 0.004, 10)
    assert fm.filter != 0.0
    fm.adapt = False
    fm.adapt_step(0.005, 0.004)
    fm.adapt_step(0.0, 0.004)
    assert fm.filter == 0.0 and fm.updates == 0
    assert (fm.ms_pos, fm.ms_neg) == (PARAMS.ms_pos_init, PARAMS.ms_neg_init)


def test_adapted_torques_keep_their_sign():
    """A correction larger than M_S stops at zero: M_S+ >= 0 and M_S- <= 0 always."""
    fm = _model()
    _decelerate(fm, 0.015, -1.0, 40)
    fm.adapt_step(0.0, 0.0)
    assert fm.ms_pos == 0.0
    _decelerate(fm, 0.015, 1.0, 40, sign=-1.0)
    fm.adapt_step(0.0, 0.0)
    assert fm.ms_neg == 0.0


def test_reset_keeps_or_restores_the_adapted_torques():
    """``reset(keep_adapted=True)`` keeps M_S+-, a full reset goes back to the initial values."""
    fm = _model()
    _decelerate(fm, 0.015, 0.004, 30)
    fm.adapt_step(0.0, 0.0)
    adapted = fm.ms_pos
    _decelerate(fm, 0.015, 0.004, 5)
    fm.reset(keep_adapted=True)
    assert fm.ms_pos == adapted and fm.updates == 1 and fm.filter == 0.0
    fm.reset()
    assert (fm.ms_pos, fm.ms_neg, fm.updates) == (PARAMS.ms_pos_init, PARAMS.ms_neg_init, 0)


FLAT = {f"friction_model.{k}": v for k, v in dataclasses.asdict(PARAMS).items()}


def test_params_from_dict_round_trip():
    """The flat ``friction_model.*`` parameters give exactly the dataclass."""
    assert FrictionModelParams.from_dict(FLAT) == PARAMS


@pytest.mark.parametrize("key,value,match", [
    ("ms_pos_init", -0.01, "ms_pos_init"),
    ("ms_neg_init", 0.01, "ms_neg_init"),
    ("ms_pos_init", float("nan"), "finite"),
    ("ms_neg_init", True, "finite"),
    ("deadband_counts", 1.5, "deadband_counts"),
    ("deadband_counts", -1, "deadband_counts"),
    ("adaptation_window", 0.0, "adaptation_window"),
    ("adaptation_time_constant", -1.0, "adaptation_time_constant"),
    ("enable", 1, "enable"),
    ("adapt", "yes", "adapt"),
    ("adapt", None, "missing"),
])
def test_bad_params_are_refused_by_name(key, value, match):
    """Each invalid parameter raises a ControllerParamError naming it."""
    flat = dict(FLAT)
    if value is None:
        del flat[f"friction_model.{key}"]
    else:
        flat[f"friction_model.{key}"] = value
    with pytest.raises(ControllerParamError, match=match):
        FrictionModelParams.from_dict(flat)
