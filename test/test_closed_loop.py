"""Closed-loop acceptance of the controller and its compensations (offline, no ROS)."""

import numpy as np
import pytest

from emps_control import compensation
from emps_control.evaluate import adapt
from emps_control.scenario import SCENARIOS, Setup, load_force_of, metrics, run
from emps_plant_sim.simulator import PlantSimulator

BAND_UM = 1.25 * (1 + 1e-9)     # one encoder count; float slack of reference - counts * res
# Hunting at rest as issue #11 defines it, over the last 300 ms of a run: at most this many
# encoder count changes and this RMS of u_servo about its mean.
HUNTING_COUNT_CHANGES = 2
HUNTING_U_RMS_V = 0.5


def _assert_no_hunting(m, label):
    assert m["residual_count_changes"] <= HUNTING_COUNT_CHANGES, (label, m)
    assert m["residual_u_ac_rms_v"] <= HUNTING_U_RMS_V, (label, m)


@pytest.fixture(scope="module")
def setup():
    """Load the default configuration once."""
    return Setup.load()


def _run(setup, scenario, mode, scale=None, sample_period=None, plant=None, controller=None):
    controller = controller or setup.build_controller(mode, scale, sample_period)
    profile = setup.profile(scenario, sample_period)
    data = run(plant or setup.plant, controller, profile, load_force_of(scenario))
    return metrics(scenario, profile, data, setup.plant.encoder_resolution), data


def _results(setup, sample_period):
    return {(sc, m): _run(setup, sc, m, sample_period=sample_period)[0]
            for sc in SCENARIOS for m in compensation.NAMES}


@pytest.fixture(scope="module", params=[None, 0.0005], ids=["1ms", "0.5ms"])
def results(request, setup):
    """Run the three scenarios for every compensation at one sample period."""
    return _results(setup, request.param)


@pytest.fixture(scope="module")
def nominal(setup):
    """Run the three scenarios for every compensation at the nominal 1 ms (noise seed 0)."""
    return _results(setup, None)


@pytest.mark.parametrize("mode", ["none", "injected"])
def test_load_force_acts_in_the_sample_it_is_recorded_at(setup, mode):
    """The 150 N step pushes the carriage within the sample it starts in, not one later.

    Before it the drive rests: the screw sticks, so the true position does not change at
    all; the first sample with the force recorded is the last one at that position.
    """
    profile, force = setup.profile("disturbance"), load_force_of("disturbance")
    data = run(setup.plant, setup.build_controller(mode), profile, force)
    np.testing.assert_array_equal(data["load_force"], [force(t) for t in data["time"]])
    k = int(np.flatnonzero(data["load_force"])[0])
    assert np.all(data["position"][:k + 1] == data["position"][0])
    assert data["position"][k + 1] < data["position"][k]      # pushed towards -x at once


def test_none_leaves_friction_error_outside_band(results):
    """Without compensation friction leaves a steady error outside one count."""
    for scenario in SCENARIOS:
        final = abs(results[(scenario, "none")]["final_error_um"])
        assert final > BAND_UM, (scenario, final)


# At rest the drive's behaviour is a stick-slip process that a tiny change of a run (a noise
# seed, a 0.2 um feedforward term) tips one way or the other, so it is judged over the three
# scenarios and five noise seeds at the nominal 1 ms, as the README's table is. What the robust
# (delay-aware, loop-transfer-recovered) design misses of issue #11's goals is pinned strict,
# so that a retune which achieves it turns the test red (README, "Hunting").
REST_SEEDS = range(5)
REST_MODES = ("linear", "injected", "feedforward", "switched")


@pytest.fixture(scope="module")
def rest(setup):
    """Metrics of every (scenario, seed) run per compensating mode, nominal 1 ms."""
    out = {}
    for mode in REST_MODES:
        runs = []
        for scenario in SCENARIOS:
            for seed in REST_SEEDS:
                controller = setup.build_controller(mode)
                profile = setup.profile(scenario)
                data = run(setup.plant.replace(seed=seed), controller, profile,
                           load_force_of(scenario))
                runs.append(metrics(scenario, profile, data, setup.plant.encoder_resolution))
        out[mode] = runs
    return out


@pytest.mark.parametrize("mode", REST_MODES)
def test_no_hunting_at_rest_on_average(rest, mode):
    """Over the last 300 ms the carriage rests: on average at most 2 count changes a run."""
    changes = [m["residual_count_changes"] for m in rest[mode]]
    print(mode, "count changes per run:", changes)
    assert np.mean(changes) <= HUNTING_COUNT_CHANGES


@pytest.mark.parametrize("mode", REST_MODES)
def test_control_signal_is_quiet_at_rest(rest, mode):
    """u_servo's RMS about its mean over the last 300 ms is <= 0.5 V on average."""
    assert np.mean([m["residual_u_ac_rms_v"] for m in rest[mode]]) <= HUNTING_U_RMS_V


@pytest.mark.xfail(strict=True, reason=(
    "the slower, robust loop lets linear stick up to 5 counts off inside the stiction band: "
    "it ends within one count in 8 of 15 runs (5 seeds x 3 scenarios)"))
def test_linear_ends_within_one_count_after_every_run(rest):
    """Linear ends within one count of the reference, with no limit cycle, in every run."""
    for m in rest["linear"]:
        assert abs(m["final_error_um"]) <= BAND_UM and m["residual_um"] <= BAND_UM, m


@pytest.mark.xfail(strict=True, reason=(
    "the robust tuning's slow position loop (11.5 Hz state-feedback poles): linear has not "
    "reached the band 100 ms after the 150 N step"))
def test_linear_settles_within_the_window_of_every_scenario(nominal):
    """Linear reaches the one-count band within each scenario's window and stays there."""
    for scenario in SCENARIOS:
        assert nominal[(scenario, "linear")]["settle_time_ms"] is not None, scenario


def test_control_signal_at_rest_without_compensation_is_the_noise_floor(results):
    """Without compensation u_servo's AC RMS at rest is the noise floor of the metric.

    The drive stands still, so it is the tacho noise through the feedback alone.
    """
    for scenario in SCENARIOS:
        m = results[(scenario, "none")]
        assert m["residual_count_changes"] == 0, (scenario, m)
        assert 0.02 < m["residual_u_ac_rms_v"] < HUNTING_U_RMS_V, (scenario, m)


# Issue #11's aims for the ratios injected / linear (150 N: the peak, see the next test).
INJECTED_AIMS = {"reversal": {"peak": 0.5, "iae": 0.4}, "disturbance": {}}


@pytest.mark.parametrize("scenario", ["reversal", "disturbance"])
def test_injected_beats_linear_on_peak_and_iae(results, scenario):
    """Injected clearly beats linear: reversal peak <= 0.5x, IAE <= 0.4x; 150 N peak <= 0.6x.

    The ratios are issue #11's aims; at the load step the IAE must merely be lower.
    """
    lin, inj = results[(scenario, "linear")], results[(scenario, "injected")]
    peak_ratio = inj["peak_error_um"] / lin["peak_error_um"]
    iae_ratio = inj["iae_um_ms"] / lin["iae_um_ms"]
    print(f"{scenario}: injected / linear peak {peak_ratio:.3f}, IAE {iae_ratio:.3f}; settle "
          f"linear {lin['settle_time_ms']} ms, injected {inj['settle_time_ms']} ms")
    assert peak_ratio < 1.0 and iae_ratio < 1.0
    for key, ratio in (("peak", peak_ratio), ("iae", iae_ratio)):
        assert ratio <= INJECTED_AIMS[scenario].get(key, 1.0), (key, ratio)


def test_injected_peak_after_the_load_step_meets_the_aim(nominal):
    """Issue #11's aim: after the 150 N step injected's peak <= 0.6x linear's."""
    lin, inj = nominal[("disturbance", "linear")], nominal[("disturbance", "injected")]
    assert inj["peak_error_um"] <= 0.6 * lin["peak_error_um"]


@pytest.mark.xfail(strict=True, reason=(
    "with the loop-transfer-recovered observer the mode that disturbance_bandwidth_scale moves "
    "(51.9 Hz) no longer sets the friction estimate's speed (a 13.7 Hz mode does): halving it "
    "changes linear's IAE by 1.06x, not > 1.2x; the paper's figs. 17-18 are not reproduced"))
def test_reduced_disturbance_bandwidth_hurts_linear_not_injected(setup):
    """Adapted M_S+-; scale 0.5 (figs. 17-18): linear degrades markedly, injected marginally."""
    ratios = {}
    for mode in ("linear", "injected"):
        values = {}
        for scale in (1.0, 0.5):
            learner = setup.build_controller("injected", scale)
            adapt(setup, learner, 6)
            controller = setup.build_controller(mode, scale)
            controller.friction_model.ms_pos = learner.friction_model.ms_pos
            controller.friction_model.ms_neg = learner.friction_model.ms_neg
            values[scale] = _run(setup, "reversal", mode, controller=controller)[0]
        ratios[mode] = {k: values[0.5][k] / values[1.0][k]
                        for k in ("iae_um_ms", "settle_time_ms")}
    print("scale 0.5 / 1.0 ratios:", ratios)
    assert ratios["linear"]["iae_um_ms"] > 1.2
    assert ratios["linear"]["settle_time_ms"] > 1.5
    assert 0.9 < ratios["injected"]["iae_um_ms"] < 1.1
    assert 0.9 < ratios["injected"]["settle_time_ms"] < 1.1


def _reversal_shape(data, event):
    """Peak, undershoot (excursion past zero after the peak) and fall time to the band."""
    t, e = data["time"], data["error"] * 1e6
    window = (t >= event) & (t <= event + 0.15)
    tw, ew = t[window], e[window]
    ip = int(np.argmax(np.abs(ew)))
    after = ew[ip:] * np.sign(ew[ip])
    undershoot = max(0.0, -after.min())
    inside = np.flatnonzero(np.abs(after) <= 1.25)
    return abs(ew[ip]), undershoot, (tw[ip + inside[0]] - tw[ip]) * 1e3


def test_feedforward_against_injected_as_our_plant_shows(setup):
    """Paper (figs. 20, 22): feedforward falls faster but undershoots more than injected.

    Our plant shows neither: with K_d much larger than 1/K_amp the injected kick reconstructs
    the friction step faster, so feedforward has the larger peak, the longer fall time and the
    smaller undershoot. This test pins that finding (see README, 'What we reproduce').
    """
    profile = setup.profile("reversal")
    event = profile.events["reversal"]
    shapes = {m: _reversal_shape(_run(setup, "reversal", m)[1], event)
              for m in ("injected", "feedforward")}
    print("reversal (peak um, undershoot um, fall ms):", shapes)
    inj, ff = shapes["injected"], shapes["feedforward"]
    assert ff[0] > inj[0]
    assert ff[2] > inj[2]
    assert ff[1] <= inj[1]


def _plant_friction_near_zero(setup):
    f = setup.plant.friction_levels()
    return f["coulomb_pos"], -f["coulomb_neg"], f["viscous"]


@pytest.mark.xfail(strict=True, reason=(
    "the slower observer lags the friction during the final deceleration: M_S+ converges to "
    "0.0354-0.0360 N m, up to 1.7 % below the Coulomb level 0.036 the rule should find"))
@pytest.mark.parametrize("factor", [0.5, 1.5])
def test_adaptation_converges_to_sliding_friction_near_zero_velocity(setup, factor):
    """The rule adds the mean x_ed = F - M_S while sliding slowly, so M_S -> F(v -> 0).

    The mean is taken while the reference decelerates inside the adaptation window, so the
    adapted torque lies between the Coulomb level and the sliding friction at the window's
    edge speed (Coulomb plus viscous there), and stays there from the second cycle on.
    """
    controller = setup.build_controller("injected")
    fm = controller.friction_model
    fm.ms_pos, fm.ms_neg = fm.params.ms_pos_init * factor, fm.params.ms_neg_init * factor
    history = []
    for _ in range(4):
        adapt(setup, controller, 1)
        history.append((fm.ms_pos, fm.ms_neg))
    target_pos, target_neg, viscous = _plant_friction_near_zero(setup)
    edge = viscous * fm.params.adaptation_window / setup.plant.gear_ratio   # N m at the edge
    print("M_S+- per cycle:", history, "Coulomb", target_pos, target_neg, "+- up to", edge)
    for ms_pos, ms_neg in history[1:]:
        assert target_pos <= ms_pos <= target_pos + edge
        assert target_neg - edge <= ms_neg <= target_neg
    # Converged: the last cycle moves M_S+- by well under the band it lies in.
    assert abs(history[-1][0] - history[-2][0]) < 0.1 * edge
    assert abs(history[-1][1] - history[-2][1]) < 0.1 * edge
    assert fm.updates == 8     # one update per direction and cycle
    settled = history[-1]
    fm.adapt = False
    run(setup.plant, controller, setup.profile("reversal"))
    assert (fm.ms_pos, fm.ms_neg) == settled


def test_enable_off_zeroes_output_and_stops_adaptation(setup):
    """With enable off the model output is zero and nothing adapts."""
    controller = setup.build_controller("injected")
    fm = controller.friction_model
    fm.enable, fm.adapt = False, True
    data = run(setup.plant, controller, setup.profile("reversal"))
    assert np.all(data["m_frs"] == 0.0)
    assert (fm.ms_pos, fm.ms_neg) == (fm.params.ms_pos_init, fm.params.ms_neg_init)


ROBUSTNESS = [("motor.inertia", "motor_inertia"), ("screw.inertia", "screw_inertia"),
              ("coupling.stiffness", "stiffness"), ("friction", None)]


def _mismatched_plant(base, name, field, factor):
    if field is None:
        keys = ("coulomb_pos", "coulomb_neg", "breakaway_pos", "breakaway_neg", "viscous")
        return base.replace(**{f"friction.{k}": getattr(base, k) * factor for k in keys})
    return base.replace(**{name: getattr(base, field) * factor})


@pytest.mark.parametrize("factor", [0.7, 1.3])
@pytest.mark.parametrize("name,field", ROBUSTNESS)
def test_robust_to_plant_30_percent_off_design(setup, name, field, factor):
    """Every mode stays stable (bounded); injected still beats linear at the reversal.

    How each ends at rest is printed and reported in the README (and judged for switched in
    the next test); with the robust tuning linear and switched may stick a few counts off.
    """
    plant = _mismatched_plant(setup.plant, name, field, factor)
    peaks, residuals, runs = {}, {}, {}
    for mode in ("none", "linear", "injected", "feedforward", "switched"):
        m, data = _run(setup, "reversal", mode, plant=plant)
        error = np.abs(data["error"])
        assert np.all(np.isfinite(data["u_servo"])) and np.max(np.abs(data["u_servo"])) <= 10.0
        # Bounded, i.e. stable: an unstable loop leaves the um scale for the travel, while
        # stiction holds `none` (no integral action) up to ~190 um off with these mismatches.
        assert error.max() < 1e-3, (mode, error.max())
        peaks[mode], residuals[mode], runs[mode] = m["peak_error_um"], m["residual_um"], m
    print(name, factor, "peaks", peaks, "residuals", residuals)
    assert peaks["injected"] < peaks["linear"], peaks


def test_switched_ends_in_band_without_hunting_across_the_mismatch_set(setup):
    """Issue #11.6: switched ends within one count and does not hunt, for every mismatch."""
    for name, field in ROBUSTNESS:
        for factor in (0.7, 1.3):
            plant = _mismatched_plant(setup.plant, name, field, factor)
            m, _ = _run(setup, "reversal", "switched", plant=plant)
            assert m["residual_um"] <= BAND_UM, (name, factor, m)
            assert m["residual_count_changes"] <= HUNTING_COUNT_CHANGES, (name, factor, m)


def test_switched_is_injected_in_motion_and_feedforward_at_standstill(setup):
    """Switched equals injected during motion and feedforward at standstill."""
    profile = setup.profile("reversal")
    end = int(round(profile.events["end"] / setup.plant.sample_period))
    start = int(round(profile.events["start"] / setup.plant.sample_period))
    _, sw = _run(setup, "reversal", "switched")
    _, inj = _run(setup, "reversal", "injected")
    # Before the motion both are at rest with zero error; during it switched is injected.
    np.testing.assert_array_equal(sw["u_servo"][start + 1:end], inj["u_servo"][start + 1:end])
    _, sw_d = _run(setup, "disturbance", "switched")
    _, ff_d = _run(setup, "disturbance", "feedforward")
    np.testing.assert_array_equal(sw_d["u_servo"], ff_d["u_servo"])


@pytest.mark.parametrize("old,new", [("linear", "injected"), ("injected", "linear"),
                                     ("injected", "feedforward"), ("feedforward", "linear"),
                                     ("none", "linear"), ("linear", "switched")])
def test_mode_switch_mid_run_is_bumpless(setup, old, new):
    """Switching during the cruise: u continues as the new law implies, without a kick.

    With ideal sensors, so the loop's own sample-to-sample variation is not tacho noise.
    """
    profile = setup.profile("reversal")
    plant = setup.plant.replace(**{"tacho.noise_std": 0.0, "tacho.adc_bits": 0})
    ts = setup.plant.sample_period
    k_switch = int(round((profile.events["cruise_start"] + 0.05) / ts))
    controller = setup.build_controller(old)
    reference = setup.build_controller(old)
    def switch_at(k):
        if k == k_switch:
            controller.set_compensation(new)
        return False        # never drop a measurement: the hook only switches the mode

    data = run(plant, controller, profile, drop=switch_at)
    ref = run(plant, reference, profile)
    du = np.abs(np.diff(data["u_servo"]))
    typical = np.abs(np.diff(ref["u_servo"][k_switch - 20:k_switch]))
    # The step at the switch is no larger than the loop's own sample-to-sample variation.
    assert du[k_switch - 1] <= max(3 * typical.max(), 0.05), (du[k_switch - 1], typical.max())
    assert controller.compensation == new


def test_deterministic(setup):
    """Two runs of the same scenario are identical."""
    _, a = _run(setup, "reversal", "switched")
    _, b = _run(setup, "reversal", "switched")
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


class _PlainController:
    """``Controller.step`` written out plainly in numpy: correction, switch, law, prediction."""

    def __init__(self, setup, mode):
        probe = setup.build_controller(mode)          # its design and a friction model of its own
        self.d, self.fm = probe.design, probe.friction_model
        self.strategy = compensation.create(mode)
        self.structure, self.m_frs, self.augmented, self.x = None, 0.0, True, np.zeros(7)
        self.f_d = 0.0

    def step(self, motor_velocity, carriage_position, ref):
        """Return ``u_servo`` and ``x_ed``; the estimate is left corrected (see predict)."""
        d, x, measured = self.d, self.x, motor_velocity is not None
        if measured:
            gain = d.M_aug if self.augmented else d.M_plain
            x = x + gain @ (np.array([motor_velocity, carriage_position]) - d.C @ x)
            if not self.augmented:
                x[5] = 0.0
            error = ref.position - carriage_position
        else:
            error = ref.position - d.model.gear_ratio * x[3]
        structure = self.strategy.select(ref.velocity != 0.0 or ref.acceleration != 0.0)
        m_frs = self.fm.evaluate(ref.velocity, error) if structure.uses_friction_model else 0.0
        previous, self.structure, self.augmented = self.structure, structure, structure.augmented
        if previous is not None and previous.name != structure.name:
            if structure.augmented:
                old = previous.offset(d.N_d, d.amp_gain) if previous.augmented else np.zeros(7)
                m_ref = self.m_frs if previous.uses_friction_model else m_frs
                x = x + m_ref * (old - structure.offset(d.N_d, d.amp_gain))
            else:
                x[5] = 0.0
        self.m_frs = m_frs
        if structure.uses_friction_model and measured:
            self.fm.adapt_step(ref.velocity, x[5])
        law = structure.law(x[5], m_frs, float(d.K_d), d.amp_gain)
        # x[6]: the previous command, which acts for the computational delay.
        u = (d.K_r @ np.array(ref) - d.K_p @ x[:5] - d.K_u * x[6] + law.u_disturbance
             + law.u_feedforward)
        self.x, self.f_d = x, law.f_d
        return min(max(u, -d.saturation), d.saturation), x[5]

    def predict(self, u_observer):
        """Time update with the controller's ``u_observer`` (the two stay on one trajectory)."""
        d = self.d
        self.x = d.Phi @ self.x + d.Gamma * u_observer + d.Gamma_E * self.f_d
        if not self.augmented:
            self.x[5] = 0.0


@pytest.mark.parametrize("mode", compensation.NAMES)
def test_fused_controller_step_is_the_plain_law(setup, mode):
    """The fused all-float ``Controller.step`` is the plain law to round-off.

    Over the reversal, with every 20th measurement invalid, every 17th lost altogether (the
    plant holds the last command, ``hold_step`` predicts with it and with the same friction
    model injection) and a compensation switch in the cruise, the plain numpy evaluation
    gets the same measurements and references.
    """
    controller, plain = setup.build_controller(mode), _PlainController(setup, mode)
    profile = setup.profile("reversal")
    sim = PlantSimulator(setup.plant)
    ts = setup.plant.sample_period
    k_switch = int(round((profile.events["cruise_start"] + 0.02) / ts))
    new = {"linear": "none", "none": "injected"}.get(mode, "linear")
    held = 0
    for k in range(int(round(profile.duration / ts)) + 1):
        ref, meas = profile.sample(k * ts), sim.measure()
        if k % 17 == 5 and controller.last is not None:
            out = controller.hold_step()
            plain.predict(out.u_observer)
            np.testing.assert_allclose(controller.observer.x, plain.x, rtol=1e-9, atol=1e-12)
            sim.step(out.u_servo)
            held += abs(plain.f_d) > 0.0
            continue
        y = (None, None) if k % 20 == 3 else (meas.motor_velocity, meas.carriage_position)
        if k == k_switch:
            controller.set_compensation(new)
            plain.strategy = compensation.create(new)
        out = controller.step(*y, ref)
        u_servo, x_ed = plain.step(*y, ref)
        plain.predict(out.u_observer)
        assert abs(out.u_servo - u_servo) < 1e-9, (k, out.u_servo, u_servo)
        assert abs(out.x_ed - x_ed) < 1e-12, (k, out.x_ed, x_ed)
        np.testing.assert_allclose(controller.observer.x, plain.x, rtol=1e-9, atol=1e-12)
        sim.step(out.u_servo)
    if compensation.create(mode).uses_friction_model and mode != "feedforward":
        assert held >= 3       # lost samples with the friction model injected were tested


@pytest.mark.parametrize("mode", compensation.NAMES)
def test_reset_gives_a_fresh_controller(setup, mode):
    """After ``reset(keep_adapted=False)`` a used controller runs exactly as a new one."""
    used = setup.build_controller(mode)
    _run(setup, "reversal", mode, controller=used)
    used.reset(keep_adapted=False)
    new = setup.build_controller(mode)
    assert used.observer.augmented == new.observer.augmented
    np.testing.assert_array_equal(used.observer.x, new.observer.x)
    _, again = _run(setup, "reversal", mode, controller=used)
    _, fresh = _run(setup, "reversal", mode)
    for key in fresh:
        np.testing.assert_array_equal(again[key], fresh[key], err_msg=key)


@pytest.fixture(scope="module")
def late_plant_runs(setup):
    """Run the reversal with the plant's delay one sample longer than designed (2 vs 1 ms)."""
    plant = setup.plant.replace(**{"amplifier.command_delay": 2 * setup.plant.sample_period})
    return {mode: _run(setup, "reversal", mode, plant=plant)
            for mode in ("linear", "injected", "feedforward", "switched")}


def test_one_sample_more_plant_delay_than_designed_stays_bounded(late_plant_runs):
    """Issue #11.7: with the plant one sample later than designed every mode stays bounded."""
    for mode, (m, data) in late_plant_runs.items():
        assert np.all(np.isfinite(data["u_servo"])), mode
        assert np.max(np.abs(data["error"])) < 100e-6, (mode, m)


@pytest.mark.xfail(strict=True, reason=(
    "with the plant one sample later than designed Coulomb friction sustains a limit cycle at "
    "rest in every compensating mode: 5-15 um residual, 59-163 count changes in 300 ms "
    "(README, 'Plant delay one sample longer than designed')"))
def test_one_sample_more_plant_delay_leaves_no_limit_cycle_above_one_count(late_plant_runs):
    """Issue #11.7: ... and rests with no limit cycle larger than one count."""
    for mode, (m, data) in late_plant_runs.items():
        tail = data["time"] >= data["time"][-1] - 0.3
        counts = np.round(data["measured_position"][tail] / 1.25e-6)
        assert np.ptp(counts) <= 1, (mode, m)


def test_the_late_plant_override_removes_the_limit_cycle(setup):
    """config/controller_late_plant.yaml: one sample more plant delay, and the drive rests.

    The shipped tuning sustains a 70-90 Hz stick-slip cycle (72-138 count changes in 300 ms on
    average per mode: the strict xfail above), as its stuck-screw loop one sample later is
    unstable (test_design_report). The override keeps that loop stable and meets issue #11.6's
    hunting goal one sample late, on average over the reversal and the 150 N load, 5 tacho
    noise seeds each (<= 2 count changes, u AC RMS <= 0.5 V), no mode moves more than one
    count in the last 300 ms of the reversal (the test above), and the margin goals hold.
    """
    from emps_control.config import config_file
    from emps_control.design_report import report

    override = Setup.load([str(config_file("controller_late_plant"))])
    late = override.plant.replace(**{"amplifier.command_delay": 2 * override.plant.sample_period})
    for mode in REST_MODES:
        runs = [_run(override, scenario, mode, plant=late.replace(seed=seed))
                for scenario in ("reversal", "disturbance") for seed in REST_SEEDS]
        changes = np.mean([m["residual_count_changes"] for m, _ in runs])
        u_ac = np.mean([m["residual_u_ac_rms_v"] for m, _ in runs])
        print(f"{mode}: the override, plant +1 sample: count changes {changes:.1f}, "
              f"u AC {u_ac:.2f} V")
        assert changes <= HUNTING_COUNT_CHANGES and u_ac <= HUNTING_U_RMS_V, (mode, changes, u_ac)
        _, reversal = runs[0]
        tail = reversal["time"] >= reversal["time"][-1] - 0.3
        assert np.ptp(np.round(reversal["measured_position"][tail] / 1.25e-6)) <= 1, mode
    for name, figures in report(override)["structures"].items():
        assert figures["goals_missed"] == [], (name, figures)
        assert figures["one_more_sample_sticking_mode"]["abs"] < 1.0, (name, figures)
