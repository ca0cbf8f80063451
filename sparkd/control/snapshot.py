"""What one arm's control path did in its latest tick, published for the readers off that path
(the haptics, the remote side, the status line, the report): they read this, never the guard's
or the telemetry's own state, so the control path can change inside without breaking them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.guard import ArmMode


@dataclass(frozen=True, slots=True)
class ArmSnapshot:
    """One arm after a control tick (or before the first, at rest)."""

    mode: ArmMode
    """The guard's mode after the tick."""
    reason: str
    """Why the guard is in `mode` ("" where nothing needs saying)."""
    protective_stops: int
    """Protective stops the guard has seen since the start."""
    q_rad: np.ndarray
    """Measured joint angles [rad]. Shape (6,)."""
    tcp_pose: np.ndarray
    """Measured TCP pose in the arm's base frame [m, rad] (UR's x, y, z, rx, ry, rz)."""
    wrench: np.ndarray
    """Measured TCP wrench [N, N·m] (Fx, Fy, Fz, Tx, Ty, Tz)."""
    blend_ratio: float | None
    """The force controller's M for this arm, None under the mirror follower."""
    leader_bad_samples: int
    """Leader samples dropped as implausible since the start."""
    homing: bool = False
    """The arm follows the way home (`home`), not the operator's leader."""
    time_s: float = 0.0
    """The tick's time on the daemon's clock [s]."""
    qd_rad_s: np.ndarray | None = None
    """Measured joint speeds [rad/s]. Shape (6,); None before the first tick."""
    qd_sent_rad_s: np.ndarray | None = None
    """The joint speeds the guard sent [rad/s]. Shape (6,); None before the first tick."""
    leader_q_rad: np.ndarray | None = None
    """The leader's joint angles the tick followed, in follower joint space [rad]. Shape (6,);
    None without a plausible sample."""
    leader_gripper: float | None = None
    """The leader's trigger, 0 released … 1 squeezed; None without a plausible sample."""
    pedal: bool = False
    """The leader's pedal was pressed."""

    @property
    def engaged(self) -> bool:
        """The arm follows its leader."""
        return self.mode is ArmMode.ENGAGED

    @property
    def protective_stop(self) -> bool:
        """The arm is in a protective stop and waits for a recovery."""
        return self.mode is ArmMode.PROTECTIVE_STOP
