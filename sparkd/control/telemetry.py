"""What one arm did during a run: the figures of the run report, the live status and the
metrics, the reasons it did not move among them."""

from __future__ import annotations

import re
from collections import Counter

import numpy as np

from controllers.guard import ArmMode, GuardOutput
from drivers.base import ArmState
from sparkd.timing.stats import Samples

MOVING = (ArmMode.ALIGNING, ArmMode.ENGAGED)
"""The modes in which an arm follows its leader."""
STOPS = (ArmMode.STOPPED, ArmMode.PROTECTIVE_STOP)
"""The modes an arm is stopped in: by its guard (an input it could not trust, or any safety stop
of its controller, the cause named: "safeguard stop") or by its controller's protective stop."""
_FIGURE = re.compile(r"-?\d+(\.\d+)?")


def reason_cause(reason: str) -> str:
    """The guard's `reason` without its details and figures ("leader late by 0.031 s" is
    "leader late by … s", "refused: gap too large: …" is "refused"): a log line per change of
    cause, not per changed figure, and a bounded set of metric labels."""
    return _FIGURE.sub("…", reason.split(": ", 1)[0])


class ArmTelemetry:
    """Accumulates one arm's tracking error, speeds, forces and engaged time, tick by tick."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.tracking_error = Samples()
        """Largest joint error while engaged and aligned [rad], one value per tick."""
        self.leader_age = Samples()
        """Age of the leader sample when the command computed from it was sent [s]."""
        self.max_speed_rad_s = 0.0
        self.peak_tcp_force_n = 0.0
        self.engaged_ticks = 0
        self.still_ticks: Counter[str] = Counter()
        """Ticks spent not following the leader, by `reason_cause`."""
        self.stops: Counter[str] = Counter()
        """Stops (guard stops and protective stops), by `reason_cause` at their start."""
        self.last: GuardOutput | None = None
        self.cause = ""
        """`reason_cause` of the last tick's reason, worked out only when the reason changes."""
        self._reason = ""
        self._window_error = 0.0
        self._window_force = 0.0

    def record(self, state: ArmState, age_s: float, out: GuardOutput) -> bool:
        """Take the tick's state and guard output in; whether the arm's mode or its reason's
        cause changed with it."""
        # Before its first tick the guard is idle, with nothing to say.
        was_mode = ArmMode.IDLE if self.last is None else self.last.mode
        was_cause = self.cause
        self.last = out
        if out.reason != self._reason:
            self._reason, self.cause = out.reason, reason_cause(out.reason)
        if out.mode not in MOVING:
            self.still_ticks[self.cause] += 1
        if out.mode in STOPS and out.mode is not was_mode:
            self.stops[self.cause] += 1
        if age_s < 1.0:
            self.leader_age.record(age_s)
        self.max_speed_rad_s = max(self.max_speed_rad_s, float(np.abs(state.qd).max()))
        f = state.wrench[:3]
        force = float(np.sqrt(f @ f))
        self.peak_tcp_force_n = max(self.peak_tcp_force_n, force)
        self._window_force = max(self._window_force, force)
        if out.mode is ArmMode.ENGAGED:
            error = out.gap_rad  # the guard measured it against the same leader sample
            self.tracking_error.record(error)
            self._window_error = max(self._window_error, error)
            self.engaged_ticks += 1
        return out.mode is not was_mode or self.cause != was_cause

    @property
    def engaged_s(self) -> float:
        """Time spent engaged [s]; a protective stop is not engaged, so it does not count."""
        return self.engaged_ticks * self.period_s

    @property
    def still_s(self) -> dict[str, float]:
        """Time spent not following the leader, by cause [s], the longest first."""
        return {cause: n * self.period_s for cause, n in self.still_ticks.most_common()}

    def take_window_error(self) -> float:
        """The largest tracking error since the last call [rad]."""
        error, self._window_error = self._window_error, 0.0
        return error

    def take_window_force(self) -> float:
        """The largest TCP force since the last call [N] (a trial's peak, tick by tick)."""
        force, self._window_force = self._window_force, 0.0
        return force
