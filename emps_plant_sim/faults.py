"""The plant's fault injection: which measurements are lost, for the node and offline alike."""

from __future__ import annotations

import numpy as np


class MeasurementLoss:
    """The seeded lost measurements (``fault.drop_measurement_fraction``, ``fault.seed``).

    One uniform number of ``numpy.random.default_rng(seed)`` per sample k >= 1, drawn in order
    of the samples; sample k is lost if its number is below the fraction at that time (the
    plant node's may change during a run). Sample 0, the start-up handshake, is never lost and
    draws nothing. One definition, so that ``scenario.measurement_drops`` loses exactly the
    samples the plant node does.
    """

    def __init__(self, seed: int = 0):
        self._rng = np.random.default_rng(seed)

    def lost(self, k: int, fraction: float) -> bool:
        """Return whether sample ``k`` is lost: ask for k = 1, 2, ... in turn, each once."""
        return k > 0 and bool(self._rng.random() < fraction)
