"""The plant's command latency histogram, as ``plant_state`` carries it (no rclpy here).

Cumulative since start or reset like the other counters of ``plant_state``, so that a tool
takes the difference of two messages (a lost message loses nothing) and gets exact-to-the-bin
percentiles of any interval; the benchmarks parse it back with :meth:`LatencyHistogram.parse`.
"""

from __future__ import annotations

LATENCY_BIN = 1e-5      # s, resolution of the command latency histogram in plant_state ...
LATENCY_BINS = 1000     # ... up to 10 ms; longer latencies share the last bin


class LatencyHistogram:
    """Command latencies since start or reset, in ``LATENCY_BIN`` bins (``LATENCY_BINS`` of them).

    Latency: from the publication of a measurement to the arrival at the plant of the command
    that answers it (monotonic wall time). Latencies beyond the last bin's lower edge (10 ms)
    share it.
    """

    def __init__(self):
        self.bins: dict[int, int] = {}
        self.count = 0
        self.max = 0.0

    def add(self, latency: float) -> None:
        """Count one command's latency (s)."""
        b = min(int(latency / LATENCY_BIN), LATENCY_BINS - 1)
        self.bins[b] = self.bins.get(b, 0) + 1
        self.count += 1
        if latency > self.max:
            self.max = latency

    def quantile(self, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` (s; the maximum in the last bin)."""
        if not self.count:
            return float("nan")
        seen = 0
        for b in sorted(self.bins):
            seen += self.bins[b]
            if seen >= q * self.count:
                return (b + 1) * LATENCY_BIN if b < LATENCY_BINS - 1 else self.max
        return self.max

    def text(self) -> str:
        """``bin:count`` pairs, space separated (bin = latency // LATENCY_BIN)."""
        return " ".join(f"{b}:{c}" for b, c in sorted(self.bins.items()))

    @classmethod
    def parse(cls, text: str, maximum: float = 0.0) -> LatencyHistogram:
        """Return the histogram of a :meth:`text` and its maximum (s), as in ``plant_state``."""
        histogram = cls()
        for pair in text.split():
            b, c = pair.split(":")
            histogram.bins[int(b)] = int(c)
        histogram.count = sum(histogram.bins.values())
        histogram.max = maximum
        return histogram

    def since(self, earlier: LatencyHistogram) -> LatencyHistogram:
        """Return the latencies counted after ``earlier``, an older state of this histogram."""
        window = LatencyHistogram()
        window.bins = {b: c - earlier.bins.get(b, 0) for b, c in self.bins.items()
                       if c > earlier.bins.get(b, 0)}
        window.count = sum(window.bins.values())
        window.max = self.max
        return window
