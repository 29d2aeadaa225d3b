"""What every parameter validation of both packages shares: the number check, the error.

Here, in the lowest layer, so that emps_plant_sim needs nothing of emps_control and the
plant, controller, reference and node checks use the same rule and report alike.
"""

from __future__ import annotations

import math
import numbers


def is_finite_number(value) -> bool:
    """Whether ``value`` is a finite real number (numpy's too); a bool is not a number here."""
    return (not isinstance(value, bool) and isinstance(value, numbers.Real)
            and math.isfinite(value))


def whole_nanoseconds(seconds: float, name: str = "sample_period") -> int:
    """Return ``seconds`` as integer nanoseconds; ValueError unless it is a whole number of them.

    The loop's stamps are integer nanoseconds, sample k's exactly k periods: a period off the
    nanosecond grid would make them drift from the sim time.
    """
    ns = round(seconds * 1e9)
    if abs(ns * 1e-9 - seconds) > 1e-15:
        raise ValueError(f"{name} {seconds!r} s is not a whole number of nanoseconds (stamps "
                         "would drift)")
    return ns


class ParameterError(ValueError):
    """A parameter breaks a rule; the message names the parameter, its value and the rule."""

    owner = "a"     # whose parameter: the subclasses say (plant, reference)

    def __init__(self, name: str, rule: str, value=None):
        self.name = name
        self.rule = rule
        super().__init__(f"{self.owner} parameter '{name}' = {value!r}: {rule}")
