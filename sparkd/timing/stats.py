"""A fixed-size ring of samples with the percentiles the reports and benchmarks quote."""

from __future__ import annotations

import numpy as np


class Samples:
    """Keeps the newest `capacity` values; recording costs one array store."""

    def __init__(self, capacity: int = 1 << 16) -> None:
        self._values = np.empty(capacity)
        self._count = 0

    def record(self, value: float) -> None:
        self._values[self._count % self._values.size] = value
        self._count += 1

    def values(self) -> np.ndarray:
        """The retained values, oldest first."""
        n = self._values.size
        if self._count <= n:
            return self._values[: self._count].copy()
        start = self._count % n
        return np.concatenate([self._values[start:], self._values[:start]])

    def extend(self, other: Samples) -> None:
        """Record `other`'s retained values, oldest first (runs pooled for a benchmark)."""
        for value in other.values().tolist():
            self.record(value)

    @property
    def count(self) -> int:
        """Values recorded so far, retained or not."""
        return self._count

    def newer(self, than: int) -> np.ndarray:
        """The values recorded after the first `than` (as many of them as are retained)."""
        n = min(max(self._count - than, 0), self._values.size)
        return self._values[np.arange(self._count - n, self._count) % self._values.size]

    def summary(self, scale: float = 1.0) -> dict[str, float]:
        """p50, p99 and max of the retained values times `scale`, and n; zeros when empty."""
        v = self.values() * scale
        if v.size == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
        p50, p99 = np.percentile(v, [50, 99])
        return {"p50": float(p50), "p99": float(p99), "max": float(v.max()), "n": int(v.size)}

    def entry(self, unit: str = "us", scale: float = 1e6) -> dict[str, object]:
        """A benchmark's entry (bench/results.json): p50 and p99 in `unit` (seconds times
        `scale`), and n."""
        s = self.summary(scale)
        return {"unit": unit, "p50": s["p50"], "p99": s["p99"], "n": s["n"]}
