"""What one arm did during a run: the figures of the run report and the live status."""

from __future__ import annotations

import numpy as np

from controllers.guard import ArmMode, GuardOutput
from drivers.base import ArmState
from sparkd.timing.stats import Samples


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
        self.last: GuardOutput | None = None
        self._window_error = 0.0
        self._window_force = 0.0

    def record(self, state: ArmState, age_s: float, out: GuardOutput) -> None:
        self.last = out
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

    @property
    def engaged_s(self) -> float:
        """Time spent engaged [s]; a protective stop is not engaged, so it does not count."""
        return self.engaged_ticks * self.period_s

    def take_window_error(self) -> float:
        """The largest tracking error since the last call [rad]."""
        error, self._window_error = self._window_error, 0.0
        return error

    def take_window_force(self) -> float:
        """The largest TCP force since the last call [N] (a trial's peak, tick by tick)."""
        force, self._window_force = self._window_force, 0.0
        return force
