"""Token buckets, one per key: what bounds how often a stranger may ask the robot for work (the
offers of a client address, the events of a peer's session, the log lines about either)."""

from __future__ import annotations

from sparkd.timing.clock import Clock

MAX_TRACKED_KEYS = 1024
"""Keys a rate limit keeps before it forgets those that are back to full."""


class RateLimit:
    """A token bucket per key (a client address, or one key for a single bucket): `burst`
    requests at once, then `rate_per_s`. A key whose bucket is full again is forgotten once
    many are tracked, so a stream of new keys cannot grow the table without bound."""

    def __init__(self, clock: Clock, rate_per_s: float, burst: int) -> None:
        self.clock, self.rate_per_s, self.burst = clock, rate_per_s, burst
        self._buckets: dict[str, tuple[float, float]] = {}
        """Per key: the tokens left and when they were counted (`clock.now()`)."""

    def take(self, key: str = "") -> bool:
        """One request under `key`: False when its bucket is empty."""
        now = self.clock.now()
        left = self._level(key, now)
        if left < 1:
            return False
        self._buckets[key] = (left - 1, now)
        if len(self._buckets) > MAX_TRACKED_KEYS:
            for full in [k for k in self._buckets if self._level(k, now) >= self.burst]:
                del self._buckets[full]
        return True

    def _level(self, key: str, now: float) -> float:
        left, then = self._buckets.get(key, (self.burst, now))
        return min(self.burst, left + (now - then) * self.rate_per_s)
