"""Friction compensation strategies of the paper, as plugins chosen by name.

Each strategy says how the disturbance estimate ``x_ed`` and the friction model output
``M_frs`` enter the control signal and the observer. All observer states are kept in one
representation per strategy; switching converts the estimate so the switch is bumpless:

* canonical (``linear``): ``x_ed`` is the whole disturbance, the observer sees the whole input;
* ``injected``: ``x_ed`` is the disturbance minus ``M_frs`` (the model is injected);
* ``feedforward``: the observer does not see the feedforward ``M_frs / K_amp``, so its plant
  state also lacks the steady-state response ``N_d * M_frs`` to it, and its previous command
  the feedforward voltage.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Law(NamedTuple):
    """One sample of a compensation law."""

    u_disturbance: float   # V, part of the controller output the observer sees
    u_feedforward: float   # V, part fed to the plant only
    f_d: float             # N m, injected into the observer's disturbance input


class Compensation:
    """Interface: a strategy name, its observer structure and its law."""

    name = ""
    augmented = True             # observer carries the disturbance model
    uses_friction_model = False  # needs M_frs (and may adapt it)
    disturbance_offset = 0.0     # x_ed = canonical x_ed - offset * M_frs
    state_offset = 0.0           # x_ep = canonical x_ep - offset * N_d * M_frs, and
                                 # u_prev = canonical u_prev - offset * M_frs / K_amp

    def select(self, moving: bool) -> "Compensation":
        """Return the structure active now (a composite picks one of the basic strategies)."""
        return self

    def law(self, x_ed: float, m_frs: float, k_d: float, amp_gain: float) -> Law:
        """Compensation terms for this sample."""
        raise NotImplementedError

    def offset(self, n_d: np.ndarray, amp_gain: float) -> np.ndarray:
        """Return how this structure's observer state differs from the canonical one.

        Per unit M_frs, on ``[x_ep, x_ed, u_prev]``.
        """
        return np.concatenate([self.state_offset * n_d, [self.disturbance_offset,
                                                         self.state_offset / amp_gain]])


class NoCompensation(Compensation):
    """Figure 6: observer without disturbance model, no disturbance feedforward."""

    name = "none"
    augmented = False

    def law(self, x_ed, m_frs, k_d, amp_gain):
        """No compensation at all."""
        return Law(0.0, 0.0, 0.0)


class LinearCompensation(Compensation):
    """Figure 9: augmented observer, ``-K_d * x_ed`` fed forward."""

    name = "linear"

    def law(self, x_ed, m_frs, k_d, amp_gain):
        """Linear disturbance feedforward."""
        return Law(-k_d * x_ed, 0.0, 0.0)


class InjectedCompensation(Compensation):
    """Figure 13: ``M_frs`` injected into the observer and fed forward with ``x_ed``."""

    name = "injected"
    uses_friction_model = True
    disturbance_offset = 1.0

    def law(self, x_ed, m_frs, k_d, amp_gain):
        """Model-based friction estimate fed forward through ``K_d``."""
        return Law(-k_d * (x_ed + m_frs), 0.0, m_frs)


class FeedforwardCompensation(Compensation):
    """Figure 19: linear observer, ``M_frs`` fed to the plant input through ``1/K_amp``."""

    name = "feedforward"
    uses_friction_model = True
    disturbance_offset = 1.0
    state_offset = 1.0

    def law(self, x_ed, m_frs, k_d, amp_gain):
        """Friction model output as pure feedforward, unseen by the observer."""
        return Law(-k_d * x_ed, m_frs / amp_gain, 0.0)


class SwitchedCompensation(Compensation):
    """Figure 13 while a reference motion is commanded, figure 19 at standstill."""

    name = "switched"
    uses_friction_model = True

    def __init__(self):
        self._moving = InjectedCompensation()
        self._standstill = FeedforwardCompensation()

    def select(self, moving):
        """Injected during motion, feedforward at standstill."""
        return self._moving if moving else self._standstill


STRATEGIES = {cls.name: cls for cls in (
    NoCompensation, LinearCompensation, InjectedCompensation, FeedforwardCompensation,
    SwitchedCompensation)}
NAMES = tuple(STRATEGIES)


def create(name: str) -> Compensation:
    """Instantiate a strategy by name."""
    try:
        return STRATEGIES[name]()
    except KeyError:
        raise ValueError(f"unknown compensation '{name}'; choose one of {', '.join(NAMES)}") \
            from None
