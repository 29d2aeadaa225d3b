"""Nonlinear friction model of section 3.2, with the adaptation of the break-away torques."""

from __future__ import annotations

import dataclasses
import math

from .controller_schema import SCHEMA, ControllerParamError


@dataclasses.dataclass(frozen=True)
class FrictionModelParams:
    """Initial break-away torques and adaptation settings (controller schema: friction_model.*)."""

    ms_pos_init: float
    ms_neg_init: float
    deadband_counts: int
    adaptation_window: float
    adaptation_time_constant: float
    enable: bool
    adapt: bool

    @classmethod
    def from_dict(cls, flat: dict) -> "FrictionModelParams":
        """Read the ``friction_model.*`` parameters, validated with the controller schema."""
        names = [field.name for field in dataclasses.fields(cls)]
        values = SCHEMA.validate(flat, ControllerParamError,
                                 [f"friction_model.{name}" for name in names])
        return cls(**{name: values[f"friction_model.{name}"] for name in names})


class FrictionModel:
    """Output ``M_frs`` from the reference velocity and position error; adapts ``M_S+-``.

    The output is ``M_S+`` / ``M_S-`` for a positive / negative reference velocity. At zero
    reference velocity the sign of the position error decides, and an error of at most
    ``deadband_counts`` encoder counts gives zero. Adaptation runs only while the reference
    velocity is inside the window and its magnitude decreases: a first-order lag averages
    ``x_ed``; when the reference velocity reaches zero (or changes sign) the filter output is
    added to the break-away torque of the preceding direction and the filter is reset.
    ``enable`` false zeroes the output and stops adaptation; ``adapt`` switches adaptation.
    """

    def __init__(self, params: FrictionModelParams, sample_period: float, resolution: float):
        self.params = params
        self.resolution = resolution
        self._alpha = 1.0 - math.exp(-sample_period / params.adaptation_time_constant)
        self.enable = params.enable
        self.adapt = params.adapt
        self.reset()

    def reset(self, keep_adapted: bool = False) -> None:
        """Back to the initial break-away torques (unless kept) with the filter cleared."""
        if not keep_adapted:
            self.ms_pos = self.params.ms_pos_init
            self.ms_neg = self.params.ms_neg_init
            self.updates = 0          # adaptation steps since the last full reset
        self.filter = 0.0
        self._filtering = False
        self._direction = 0
        self._previous_speed = 0.0
        self.output = 0.0

    def error_counts(self, position_error: float) -> int:
        """Position error in whole encoder counts (the measurement's own resolution)."""
        return int(round(position_error / self.resolution))

    def evaluate(self, reference_velocity: float, position_error: float) -> float:
        """``M_frs`` for this sample (N m)."""
        if not self.enable:
            self.output = 0.0
        elif reference_velocity > 0:
            self.output = self.ms_pos
        elif reference_velocity < 0:
            self.output = self.ms_neg
        else:
            counts = self.error_counts(position_error)
            band = self.params.deadband_counts
            self.output = self.ms_pos if counts > band else self.ms_neg if counts < -band else 0.0
        return self.output

    def adapt_step(self, reference_velocity: float, x_ed: float) -> None:
        """One sample of the adaptation procedure."""
        speed = abs(reference_velocity)
        direction = (reference_velocity > 0) - (reference_velocity < 0)
        if self.enable and self.adapt:
            if self._filtering and (direction == 0 or direction != self._direction):
                if self._direction > 0:
                    self.ms_pos = max(0.0, self.ms_pos + self.filter)
                else:
                    self.ms_neg = min(0.0, self.ms_neg + self.filter)
                self.updates += 1
                self.filter = 0.0
                self._filtering = False
            elif 0 < speed < self.params.adaptation_window and speed < self._previous_speed:
                self._filtering = True
                self._direction = direction
                self.filter += self._alpha * (x_ed - self.filter)
        else:
            self.filter = 0.0
            self._filtering = False
        self._previous_speed = speed
