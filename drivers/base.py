"""The driver protocols: what the daemon may ask of a leader arm, a follower arm and a gripper.

Drivers hide devices, not policy: none of them decides to move an arm. Units are SI, angles in
radians, arrays numpy float64; samples are immutable snapshots (latest-sample-wins slots).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class LeaderError(enum.IntFlag):
    """Why a leader sample cannot be trusted; any bit set makes the guard disengage that arm."""

    NONE = 0
    ENCODER = 1
    """An encoder reported an error flag (or its frame failed the parity check)."""
    MAGNET = 2
    """An encoder's magnetic field is out of range: the angle may be wrong."""


@dataclass(frozen=True, slots=True)
class LeaderSample:
    """One reading of a leader arm."""

    q: np.ndarray
    """Joint angles in follower joint space [rad]: a hardware driver applies the arm's
    calibration (`controllers.leader_calibration`) to the encoder counts. Shape (6,)."""
    gripper: float
    """Trigger position, 0 = released (open) … 1 = squeezed (closed), calibrated."""
    pedal: bool
    """The enable pedal of this arm is pressed."""
    device_time_s: float
    """The device's own clock when it read the encoders [s]."""
    host_time_s: float
    """The daemon's clock when the sample arrived [s]; the watchdog ages samples by it."""
    seq: int
    """Sequence number of the device frame."""
    errors: LeaderError = LeaderError.NONE


class LeaderArm(Protocol):
    """A leader arm read by a driver that keeps only its newest sample."""

    def latest(self) -> LeaderSample | None:
        """The newest sample, or None before the first one arrived."""
        ...

    @property
    def bad_frames(self) -> int:
        """Frames dropped because they failed a check since connect."""
        ...


class SafetyMode(enum.IntEnum):
    """The UR controller's safety mode (RTDE `safety_mode`); values are UR's."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9


@dataclass(frozen=True, slots=True)
class ArmState:
    """One consistent snapshot of a follower arm, as its controller reported it."""

    q: np.ndarray
    """Joint angles [rad]. Shape (6,)."""
    qd: np.ndarray
    """Joint speeds [rad/s]. Shape (6,)."""
    tcp_pose: np.ndarray
    """TCP pose in the arm's base frame: x, y, z [m] and a rotation vector [rad]. Shape (6,)."""
    wrench: np.ndarray
    """External force [N] and torque [N·m] on the tool, at the TCP, in base axes. Shape (6,).
    Pressing the tool down onto a table reads +Fz (the table pushes up)."""
    joint_torque: np.ndarray
    """Residual joint torque [N·m]: what the motors exert beyond the arm's own dynamics.
    Pressing the gripper onto a table makes it point into the table. Shape (6,)."""
    safety_mode: SafetyMode
    program_running: bool
    """The controller runs the program that executes speed commands."""
    timestamp_s: float
    """Controller time of this snapshot [s]; a value that stops advancing means a lost link."""


class Arm(Protocol):
    """A follower arm that takes UR `speedj`-style joint speed commands."""

    def state(self) -> ArmState:
        """The newest snapshot; never blocks."""
        ...

    def speed_j(self, qd: np.ndarray, accel_rad_s2: float) -> None:
        """Ramp every joint linearly at `accel_rad_s2` to `qd` [rad/s] and hold it until the next
        command (UR speedj semantics). Ignored while the controller's program is not running."""
        ...

    def stop(self, decel_rad_s2: float) -> None:
        """Decelerate to rest at `decel_rad_s2`."""
        ...

    async def recover(self) -> None:
        """Unlock a protective stop and restart the program; only ever on explicit request."""
        ...

    def zero_ft(self) -> None:
        """Take the current wrist wrench as zero (done on engage, before contact work)."""
        ...


@dataclass(frozen=True, slots=True)
class GripperState:
    """A parallel gripper's reading."""

    width: float
    """Opening, 0 = closed … 1 = fully open."""
    object_detected: bool
    """The fingers stopped on an object before reaching the commanded width."""


class Gripper(Protocol):
    """A parallel gripper commanded by normalised width, speed and force."""

    def command(self, width: float, speed: float, force: float) -> None:
        """Move to `width` (0 closed … 1 open) at `speed` and with `force`, both 0 … 1."""
        ...

    def state(self) -> GripperState:
        """The newest reading; never blocks."""
        ...


def clip_fraction(value: float) -> float:
    """A gripper's normalised width, speed or force, clipped into 0 … 1."""
    return min(1.0, max(0.0, float(value)))


class Glove(Protocol):
    """A force glove: six vibration motors, one per direction, in the order +x −x +y −y +z −z."""

    def set_levels(self, levels: np.ndarray) -> None:
        """Drive the motors at `levels` 0 … 1, shape (6,). Never blocks; a glove with a device-side
        timeout stops its motors by itself when commands stop coming."""
        ...


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """One picture and when it was taken."""

    image: np.ndarray
    """RGB, uint8. Shape (height, width, 3)."""
    captured_s: float
    """`time.monotonic()` when the scene was as shown [s]; video latency is measured from it."""


class Camera(Protocol):
    """A camera that keeps only its newest frame (never a queue: a viewer that falls behind
    skips frames instead of watching the past)."""

    async def next_frame(self, after_s: float) -> CameraFrame:
        """The newest frame captured after `after_s`, waiting for one if there is none yet."""
        ...

    def latest(self) -> CameraFrame | None:
        """The newest frame now, None before the first (a recording's sample: no waiting)."""
        ...

    async def run(self) -> None:
        """Capture until cancelled (the daemon runs it as a service)."""
        ...

    @property
    def delivered(self) -> int:
        """Frames captured so far."""
        ...
