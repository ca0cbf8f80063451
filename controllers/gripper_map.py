"""Trigger position to gripper width, sent only on a real change and rate-limited.

The trigger position comes calibrated (0 open … 1 closed, `controllers.leader_calibration`).

A Robotiq 2F-85 takes commands over a socket at a few tens of hertz at most, so the daemon
sends a new width only when it moved by more than `resolution` and `min_interval_s` has passed.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict

from controllers.bounds import bounded, positive


class GripperMapParams(BaseModel):
    """How the trigger drives the gripper."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    resolution: Annotated[float, positive(1.0)] = 0.02
    """Smallest width change worth a command (fraction of the stroke)."""
    min_interval_s: Annotated[float, bounded(0.0, 1.0, "s")] = 0.05
    """Least time between two commands [s]."""
    speed: Annotated[float, bounded(0.0, 1.0)] = 0.5
    """Finger speed setting, 0 … 1."""
    force: Annotated[float, bounded(0.0, 1.0)] = 0.3
    """Grip force setting, 0 … 1."""


class GripperMap:
    """Turns trigger readings into the few width commands worth sending."""

    def __init__(self, params: GripperMapParams) -> None:
        self.params = params
        self._sent: float | None = None
        self._sent_at = -float("inf")

    @staticmethod
    def width(trigger: float) -> float:
        """Width 0 (closed) … 1 (open) for a trigger position 0 (open) … 1 (closed)."""
        return 1.0 - min(max(trigger, 0.0), 1.0)

    def step(self, trigger: float, now_s: float) -> float | None:
        """The width to send now, or None when nothing should be sent."""
        width = self.width(trigger)
        if self._sent is not None and abs(width - self._sent) < self.params.resolution:
            return None
        if now_s - self._sent_at < self.params.min_interval_s:
            return None
        self._sent, self._sent_at = width, now_s
        return width
