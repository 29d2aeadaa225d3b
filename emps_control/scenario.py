"""Offline closed loop of plant, reference and controller: the scenarios of the paper.

The same sample order is used by the ROS graph in lockstep: at sample k the plant's
measurement and the reference of time k*Ts go to the controller, whose command is held over
the next sample period.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from emps_plant_sim.faults import MeasurementLoss
from emps_plant_sim.params import PlantParams
from emps_plant_sim.simulator import LoadStep, PlantSimulator

from .config import load_config, load_plant_params
from .controller import Controller
from .design import DesignSettings, design
from .friction_model import FrictionModel, FrictionModelParams
from .metrics import compute_metrics
from .reference import Profile, build_profile

SCENARIOS = ("unidirectional", "reversal", "disturbance")
DISTURBANCE_FORCE = 150.0   # N, load force step of the paper's disturbance test
DISTURBANCE_TIME = 0.01     # s


@dataclasses.dataclass
class Setup:
    """Everything a closed-loop run is made of, loaded from config/*.yaml plus overrides."""

    plant: PlantParams            # the simulated plant
    model: PlantParams            # the controller's design model
    controller: dict              # flat controller parameters
    reference: dict               # flat reference parameters

    @classmethod
    def load(cls, overrides=(), plant_overrides=()) -> "Setup":
        """Load the defaults, updated by files with plant_sim/controller/reference sections.

        ``plant_overrides`` change the simulated plant only, not the design model.
        """
        controller = load_config("controller", "controller", overrides)
        model_file = controller.get("design_model_file") or None
        model_overrides = list(overrides) + ([model_file] if model_file else [])
        return cls(
            plant=load_plant_params(list(overrides) + list(plant_overrides)),
            model=load_plant_params(model_overrides),
            controller=controller,
            reference=load_config("reference", "reference_generator", overrides))

    def build_controller(self, compensation: str | None = None, scale: float | None = None,
                         sample_period: float | None = None) -> Controller:
        """Design a controller for this setup (optionally another mode, scale or period)."""
        flat = dict(self.controller)
        if scale is not None:
            flat["disturbance_bandwidth_scale"] = scale
        if sample_period is not None:
            # The same delay in samples at another rate, as the plant's (see run).
            flat["design_delay"] = flat["design_delay"] * sample_period / flat["sample_period"]
            flat["sample_period"] = sample_period
        d = design(self.model, DesignSettings.from_dict(flat))
        fm = FrictionModel(FrictionModelParams.from_dict(flat), d.sample_period,
                           self.model.encoder_resolution)
        return Controller(d, fm, compensation or flat["compensation"])

    def profile(self, scenario: str, sample_period: float | None = None) -> Profile:
        """Return the reference profile of a scenario."""
        flat = dict(self.reference)
        if sample_period is not None:
            flat["sample_period"] = sample_period
        name = "standstill" if scenario == "disturbance" else scenario
        return build_profile(name, flat)


def load_force_of(scenario: str):
    """Load force F_l(t) of a scenario (N)."""
    return LoadStep(DISTURBANCE_FORCE, DISTURBANCE_TIME) if scenario == "disturbance" \
        else LoadStep()


def measurement_drops(fraction: float, seed: int = 0):
    """Return ``lost(k)``: the seeded pattern of lost measurements of the plant's fault mode.

    Exactly the plant node's ``fault.drop_measurement_fraction`` / ``fault.seed``
    (:class:`~emps_plant_sim.faults.MeasurementLoss`), asked for any sample in any order.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"drop fraction {fraction!r} must be in [0, 1]")
    loss = MeasurementLoss(seed)
    pattern: list[bool] = []

    def lost(k: int) -> bool:
        while len(pattern) <= k:
            pattern.append(loss.lost(len(pattern), fraction))
        return pattern[k]

    return lost


def run(plant: PlantParams, controller: Controller, profile: Profile, load_force=None,
        duration: float | None = None, drop=None, lost=None) -> dict:
    """Simulate the closed loop; returns per-sample arrays (SI units).

    ``drop(k)`` returning True makes the measurement of sample k invalid: the controller
    still answers, with a prediction-only step (as the controller node answers a NaN
    measurement). ``lost(k)`` returning True loses sample k altogether (as the plant node's
    ``fault.drop_measurement_fraction``): no answer, the plant holds the previous command over
    the sample and the controller predicts with it (``Controller.hold_step``).
    """
    ts = controller.design.sample_period
    if abs(plant.sample_period - ts) > 1e-15:
        # The drive's timing scales with its sample period: the same internal steps per
        # sample, the same delay in samples.
        scale = ts / plant.sample_period
        plant = plant.replace(**{"sample_period": ts, "internal_step": plant.internal_step * scale,
                                 "amplifier.command_delay": plant.command_delay * scale})
    sim = PlantSimulator(plant)
    load_force = load_force or (lambda t: 0.0)
    n = int(round((profile.duration if duration is None else duration) / ts)) + 1
    keys = ("time", "ref_position", "ref_velocity", "position", "measured_position",
            "motor_velocity", "u_servo", "x_ed", "m_frs", "friction_torque", "ms_pos", "ms_neg",
            "load_force")
    rows = []
    fm = controller.friction_model
    gear = plant.gear_ratio
    for k in range(n):
        t = k * ts
        sim.load_force = force = load_force(t)
        meas = sim.measure()
        ref = profile.sample(t)
        if lost is not None and lost(k):
            result = controller.hold_step()
        elif drop is not None and drop(k):
            result = controller.step(None, None, ref)
        else:
            result = controller.step(meas.motor_velocity, meas.carriage_position, ref)
        # The true state of sample k (what PlantSimulator.truth gives) read directly: a
        # Truth per sample would be a noticeable share of the loop's time.
        x = sim.x.tolist()
        rows.append((t, ref.position, ref.velocity, gear * x[3], meas.carriage_position, x[2],
                     result.u_servo, result.x_ed, result.m_frs, sim.friction_torque(),
                     fm.ms_pos, fm.ms_neg, force))
        sim.step(result.u_servo)
    columns = np.array(rows, dtype=float).T
    out = dict(zip(keys, columns))
    out["error"] = out["ref_position"] - out["measured_position"]
    return out


TRANSIENT_WINDOW = 0.1   # s, length of the window after a reversal or disturbance step


def scenario_window(scenario: str, profile: Profile) -> tuple[float, float | None]:
    """Event time and window end of a scenario's metrics (see README, 'Metrics').

    Unidirectional: the whole motion and the rest after it. Reversal and disturbance: the
    transient, ``TRANSIENT_WINDOW`` after the velocity sign change or the load step.
    """
    if scenario == "unidirectional":
        return profile.events["start"], None
    event = profile.events["reversal"] if scenario == "reversal" else DISTURBANCE_TIME
    return event, event + TRANSIENT_WINDOW


def metrics(scenario: str, profile: Profile, data: dict, resolution: float) -> dict:
    """Metrics of a run over its scenario's window."""
    event, end = scenario_window(scenario, profile)
    settle_from = profile.events["end"] if scenario == "unidirectional" else event
    signals = (data["time"], data["error"], data["u_servo"])
    position = data["measured_position"]
    result = compute_metrics(*signals, event, end, resolution, position=position,
                             settle_end=end)
    settle = compute_metrics(*signals, settle_from, end, resolution, position=position,
                             settle_end=end)
    result["settle_time_ms"] = settle["settle_time_ms"]
    return result


__all__ = ["SCENARIOS", "Setup", "run", "measurement_drops", "metrics", "load_force_of"]
