"""The delay-aware design and its robustness figures: what emps_design_report prints is true.

The margins are checked against what they promise, by closing the loop: one more whole sample
of delay than the delay margin destabilises it, one less does not; the loop gain scaled just
inside a gain margin is stable, just outside unstable. The shipped design meets the goals of
issue #11 for both observer structures (pinned at the goals, not at today's values).
"""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

from emps_control import margins as mg
from emps_control.design import DesignSettings, design
from emps_control.design_report import main, report
from emps_control.scenario import Setup


@pytest.fixture(scope="module")
def setup():
    """Load the default configuration once."""
    return Setup.load()


@pytest.fixture(scope="module")
def result(setup):
    """Return the report of the shipped configuration."""
    return report(setup)


@pytest.fixture(scope="module")
def loops(setup):
    """Return the design, the nominal plant and each structure's loop at the plant input."""
    d = design(setup.model, DesignSettings.from_dict(setup.controller))
    plant = mg.plant_system(setup.plant, d.sample_period, setup.plant.command_delay)
    return d, plant, {name: mg.loop_at_input(d, name == mg.STRUCTURES[0], plant)
                      for name in mg.STRUCTURES}


def _radius(loop) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(control.feedback(loop, 1).A))))


@pytest.mark.parametrize("structure", mg.STRUCTURES)
def test_shipped_design_meets_the_robustness_goals(result, structure):
    """Delay margin >= 1 sample beyond the modelled one, GM >= 6 dB, PM >= 40 deg, Ms <= 2.

    With the plant's delay equal to the design's (one sample).
    """
    s = result["structures"][structure]
    assert result["design_delay_s"] == result["plant_delay_s"] == result["sample_period_s"]
    assert s["stable"]
    assert s["delay_margin_samples"] >= 1.0
    assert s["gain_margin_low_db"] >= 6.0 and s["gain_margin_high_db"] >= 6.0
    assert s["phase_margin_deg"] >= 40.0
    assert s["sensitivity_peak"] <= 2.0
    assert s["goals_missed"] == []
    # One more sample of delay than designed for: still stable.
    assert s["one_more_sample_spectral_radius"] < 1.0


@pytest.mark.parametrize("structure", mg.STRUCTURES)
def test_loop_stays_stable_while_the_screw_sticks(result, structure):
    """Stuck screw: no pole outside the unit circle (1.0 is the disturbance integrator)."""
    assert result["structures"][structure]["sticking_spectral_radius"] <= 1.0 + 1e-9


@pytest.fixture(scope="module")
def late_plant_override_result():
    """Return the report with config/controller_late_plant.yaml loaded."""
    from emps_control.config import config_file

    return report(Setup.load([str(config_file("controller_late_plant"))]))


@pytest.mark.parametrize("structure", mg.STRUCTURES)
def test_late_plant_override_keeps_the_stuck_screw_loop_stable_one_sample_later(
        late_plant_override_result, structure):
    """Issue #11.7 as a design figure: one sample later, the stuck-screw loop still decays.

    Its poles are the zeros of the mobility that Coulomb friction sees; one outside the unit
    circle is a stick-slip limit cycle at rest (see the next test). The least damped one,
    the disturbance integrator aside, is the motor swinging on the coupling (~70 Hz open
    loop, sqrt(c / J_m) / 2 pi).
    """
    mode = late_plant_override_result["structures"][structure]["one_more_sample_sticking_mode"]
    assert mode["abs"] < 1.0 and 50.0 < mode["hz"] < 120.0, mode


# The shipped tuning, spelled out so the test below keeps its meaning if the defaults change
# (lqr.position_tolerance 20 um, lqr.twist_tolerance 5 mrad, lqe.load_torque_noise 2 mN m): it
# meets the margin goals but, with the plant one sample late, hunts at rest at 70-90 Hz in
# every compensating mode.
CYCLING_TUNING = {"lqr.position_tolerance": 2e-5, "lqr.twist_tolerance": 5e-3,
                   "lqe.load_torque_noise": 2e-3}


def test_unstable_stuck_screw_mode_predicts_the_limit_cycle_one_sample_late(setup):
    """The analysis explains the cycle: it runs where the stuck-screw loop is unstable.

    The shipped tuning, the plant one sample later than designed: the report's stuck-screw
    mode (with the disturbance model) lies outside the unit circle, and the closed loop on the
    simulator then swings the command at rest (u AC RMS > 1 V over the last 300 ms) at the
    mode's frequency, within 15 % (the describing-function view of a stick-slip cycle is an
    approximation), in every compensating mode. The late-plant override's mode is inside it
    (the test above) and no mode cycles (test_closed_loop).
    """
    from emps_control.scenario import run

    old = Setup.load()
    old.controller = dict(setup.controller, **CYCLING_TUNING)
    figures = report(old)["structures"][mg.STRUCTURES[0]]["one_more_sample_sticking_mode"]
    assert figures["abs"] > 1.0 and 70.0 < figures["hz"] < 95.0, figures
    late = old.plant.replace(**{"amplifier.command_delay": 2 * old.plant.sample_period})
    profile = old.profile("reversal")
    for mode in ("linear", "injected", "feedforward", "switched"):
        data = run(late, old.build_controller(mode), profile)
        rest = data["time"] >= data["time"][-1] - 0.3
        u = data["u_servo"][rest] - np.mean(data["u_servo"][rest])
        spectrum = np.abs(np.fft.rfft(u * np.hanning(u.size)))
        peak_hz = np.fft.rfftfreq(u.size, old.plant.sample_period)[np.argmax(spectrum)]
        print(f"{mode}: u AC RMS {np.std(u):.2f} V at {peak_hz:.1f} Hz, "
              f"predicted {figures['hz']:.1f} Hz")
        assert np.std(u) > 1.0, mode
        assert peak_hz == pytest.approx(figures["hz"], rel=0.15), mode


@pytest.mark.parametrize("structure", mg.STRUCTURES)
def test_delay_margin_is_the_delay_that_destabilises(loops, structure):
    """floor(margin) more samples of delay keep the loop stable, ceil(margin) do not."""
    _, plant, loop = loops
    figures = mg.margins(loop[structure])
    dm = figures.delay_margin_samples
    assert 1.0 <= dm < 20.0, dm
    d = loops[0]
    augmented = structure == mg.STRUCTURES[0]
    stable = _radius(mg.loop_at_input(d, augmented, mg.extra_delay(plant, math.floor(dm))))
    unstable = _radius(mg.loop_at_input(d, augmented, mg.extra_delay(plant, math.ceil(dm))))
    assert stable < 1.0 < unstable, (dm, stable, unstable)


@pytest.mark.parametrize("structure", mg.STRUCTURES)
def test_gain_margins_bound_the_stable_loop_gains(loops, structure):
    """A loop gain just inside either margin is stable, just outside it is not."""
    loop = loops[2][structure]
    figures = mg.margins(loop)
    high = 10 ** (figures.gain_margin_high_db / 20)
    assert _radius(loop * (0.97 * high)) < 1.0 < _radius(loop * (1.03 * high))
    if math.isfinite(figures.gain_margin_low_db):
        low = 10 ** (-figures.gain_margin_low_db / 20)
        assert _radius(loop * (1.03 * low)) < 1.0 < _radius(loop * (0.97 * low))


def test_sensitivity_peak_is_the_nearest_approach_to_minus_one(loops):
    """Ms = 1 / min |1 + L| over the unit circle, evaluated independently of python-control."""
    d, _, loop = loops
    system = loop[mg.STRUCTURES[0]]
    a, b, c, dd = (np.asarray(m) for m in (system.A, system.B, system.C, system.D))
    omega = np.linspace(1e-3, math.pi / d.sample_period * 0.9999, 40000)
    z = np.exp(1j * omega * d.sample_period)
    eye = np.eye(a.shape[0])
    response = np.array([(c @ np.linalg.solve(zi * eye - a, b) + dd)[0, 0] for zi in z])
    assert mg.margins(system).sensitivity_peak == pytest.approx(
        1 / np.min(np.abs(1 + response)), rel=2e-3)


# The old main's controller.yaml (before the delay was modelled): its design on the plant.
OLD_MAIN = {"design_delay": 0.0, "lqr.position_tolerance": 5e-6, "lqr.twist_tolerance": 0.05,
            "lqr.torque_tolerance": 0.5, "lqr.control_tolerance": 10.0,
            "lqe.motor_torque_noise": 2e-3, "lqe.disturbance_noise": 0.7,
            "lqe.tacho_noise": 0.05}


def test_old_main_design_fails_with_one_sample_of_delay(setup):
    """Issue #11's measurement: the old design tolerates a third of a sample of extra delay.

    On the plant without delay its delay margin is 0.3 samples (the issue: 0.32) and it misses
    the goals; on the shipped plant, which applies commands one sample late, it is unstable.
    """
    d = design(setup.model, DesignSettings.from_dict(dict(setup.controller, **OLD_MAIN)))
    undelayed = mg.structure_margins(d, setup.plant, 0.0)[mg.STRUCTURES[0]]
    assert 0.25 < undelayed.delay_margin_samples < 0.4, undelayed
    assert mg.goals_missed(undelayed)
    delayed = mg.structure_margins(d, setup.plant, setup.plant.command_delay)
    assert not delayed[mg.STRUCTURES[0]].stable, delayed


def test_cli_writes_json_and_plots(tmp_path, capsys):
    """--json holds the documented keys; --plots writes the Bode, |S|/|T| and Nyquist PNGs."""
    out = tmp_path / "design.json"
    assert main(["--json", str(out), "--plots", str(tmp_path / "plots")]) == 0
    printed = capsys.readouterr()
    assert "delay margin" in printed.out and "K_d*K_amp" in printed.out
    data = json.loads(out.read_text())
    for name in mg.STRUCTURES:
        s = data["structures"][name]
        for key in ("delay_margin_samples", "gain_margin_low_db", "gain_margin_high_db",
                    "phase_margin_deg", "sensitivity_peak", "observer_poles",
                    "one_more_sample_sticking_mode"):
            assert key in s, key
    assert {"K_p", "K_u", "K_r", "K_d", "K_d_times_K_amp"} <= set(data["gains"])
    assert data["disturbance_mode"]["bandwidth_hz"] > 0
    for png in ("loop_bode.png", "loop_sensitivity.png", "loop_nyquist.png"):
        assert (tmp_path / "plots" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_reports_a_bad_parameter_file(tmp_path, capsys):
    """An unknown parameter in --params: exit code 2 and the reason, no traceback."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  ros__parameters:\n    no_such_thing: 1\n")
    assert main(["--params", str(bad)]) == 2
    assert "no_such_thing" in capsys.readouterr().err


def test_lqe_measurement_noise_is_the_plant_sensors(setup):
    """The LQE's tacho and encoder noise are what plant.yaml's sensors produce (issue #11.5).

    Tacho: white noise plus the converter's quantisation (step^2 / 12), in rad/s through the
    tacho gain; encoder: quantisation of one count (resolution / sqrt 12). Within 2 %.
    """
    plant, lqe = setup.plant, setup.controller
    tacho = (math.sqrt(plant.tacho_noise_std ** 2 + plant.tacho_adc_lsb ** 2 / 12)
             / plant.tacho_gain)
    assert lqe["lqe.tacho_noise"] == pytest.approx(tacho, rel=0.02)
    assert lqe["lqe.encoder_noise"] == pytest.approx(plant.encoder_resolution / math.sqrt(12),
                                                     rel=0.02)


@pytest.mark.parametrize("frequency_hz", [5.0, 34.0, 100.0])
def test_analysed_loop_is_the_loop_that_runs(setup, loops, frequency_hz):
    """The margins are those of the controller that runs, not of a model of it.

    A small sine ``d`` added to the command at the plant input of the frictionless simulator
    (ideal sensors) closed by ``Controller`` (linear): the controller answers with
    ``u = -T d``, ``T = L / (1 + L)`` of the loop that margins.py analyses. Checked at the
    crossover, below and at the resonance, to 1 % in magnitude and 1 degree in phase.
    """
    from lineartools import frictionless

    from emps_control.reference import ReferenceSample
    from emps_plant_sim.simulator import PlantSimulator

    d, _, loop = loops
    controller = setup.build_controller("linear")
    sim = PlantSimulator(frictionless(setup.plant))
    ts, amplitude = d.sample_period, 0.05
    w = 2 * math.pi * frequency_hz
    n_settle, n_cycles = 2000, max(1, int(round(frequency_hz)))     # whole periods: 1 s
    n = n_settle + int(round(n_cycles / frequency_hz / ts))
    rest = ReferenceSample(0.0, 0.0, 0.0, 0.0)
    u = np.empty(n)
    for k in range(n):
        meas = sim.measure()
        u[k] = controller.step(meas.motor_velocity, meas.carriage_position, rest).u_servo
        sim.step(u[k] + amplitude * math.sin(w * k * ts))
    k = np.arange(n_settle, n)
    basis = np.column_stack([np.sin(w * k * ts), np.cos(w * k * ts)])
    (a, b), *_ = np.linalg.lstsq(basis, u[n_settle:], rcond=None)
    measured = complex(a, b) / amplitude          # u = Im{(a + j b) e^{j w t}}: its phasor
    response = control.frequency_response(loop[mg.STRUCTURES[0]], [w]).complex[0]
    expected = -response / (1 + response)
    assert abs(measured) == pytest.approx(abs(expected), rel=0.01)
    assert abs(np.degrees(np.angle(measured / expected))) < 1.0
