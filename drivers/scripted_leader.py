"""Scripted leader arms: built-in demo motions and keyframed trajectories, with a pedal schedule.

A `ScriptedLeader` behaves like a SPARK arm read at the device rate: `latest()` returns the
sample the device would have sent last, stamped with the time it was taken, and during a
scripted silence it keeps returning the last sample from before it, which ages like a dropped
link does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from controllers.bounds import bounded
from controllers.kinematics import DHChain
from controllers.robot_model import JOINT_ANGLE
from controllers.vectors import vector
from drivers.base import LeaderSample
from sparkd.timing.clock import Clock

Interval = tuple[float, float]

SCRIPT_END_S = 86_400.0
"""The latest time a trajectory names [s]: a day, longer than any run. A pedal held to the
end of a run is held until then."""
SCRIPT_TIME = bounded(0.0, SCRIPT_END_S, "s")
"""A time of a trajectory, from its start [s]."""
INTERVALS = list[vector(2, SCRIPT_TIME)]
"""Intervals [start, end) of a trajectory [s]."""


def _inside(t_s: float, intervals: Sequence[Interval]) -> bool:
    return any(a <= t_s < b for a, b in intervals)


@dataclass(frozen=True)
class LeaderScript:
    """One leader arm's motion as functions of time since the start [s]."""

    q: Callable[[float], np.ndarray]
    """Leader joint angles [rad] at a time. Shape (6,)."""
    gripper: Callable[[float], float]
    """Trigger position 0 … 1 at a time."""
    pedal: tuple[Interval, ...]
    """Intervals [start, end) in which the pedal is pressed [s]."""
    silent: tuple[Interval, ...] = ()
    """Intervals in which the device sends nothing [s]."""


class ScriptedLeader:
    """A `LeaderArm` that plays a `LeaderScript` on `clock`, at `rate_hz` samples per second.

    The script's time starts at the first reading, not at construction: a daemon that takes
    seconds to open its arms (the UR link workers) first sees the script's start, its pedal
    still up, as it would see a real operator's."""

    def __init__(self, script: LeaderScript, clock: Clock, rate_hz: float = 1000.0) -> None:
        self.script = script
        self.clock = clock
        self.rate_hz = rate_hz
        self._start_s: float | None = None
        self._last: LeaderSample | None = None

    @property
    def bad_frames(self) -> int:
        return 0

    def latest(self) -> LeaderSample | None:
        now = self.clock.now()
        if self._start_s is None:
            self._start_s = now
        seq = math.floor((now - self._start_s) * self.rate_hz + 1e-9)
        t_s = seq / self.rate_hz
        if seq < 0 or _inside(t_s, self.script.silent):
            return self._last
        if self._last is None or self._last.seq != seq:
            self._last = LeaderSample(
                q=self.script.q(t_s),
                gripper=min(max(float(self.script.gripper(t_s)), 0.0), 1.0),
                pedal=_inside(t_s, self.script.pedal),
                device_time_s=t_s,
                host_time_s=self._start_s + t_s,
                seq=seq & 0xFFFF,
            )
        return self._last


# Demo: hold 0.5 rad away from the follower's start (the soft start closes the gap), then
# oscillate every joint; the shoulder pan peaks at 1.125 rad/s. Amplitudes [rad] and angular
# frequencies [rad/s] per joint; the TCP stays well above the table.
_DEMO_AMPLITUDE = np.array([0.45, 0.2, 0.3, 0.4, 0.5, 0.5])
_DEMO_OMEGA = np.array([2.5, 1.8, 1.5, 2.0, 1.6, 2.0])
_DEMO_HOLD_S = 3.0
_DEMO_RAMP_S = 2.0


def demo_script(start_q: np.ndarray, pan_offset_rad: float, phase_rad: float) -> LeaderScript:
    """The demo motion around `start_q` with the pan joint `pan_offset_rad` away from it."""
    centre = np.array(start_q, dtype=np.float64)
    centre[0] += pan_offset_rad

    def q(t_s: float) -> np.ndarray:
        ramp = min(max((t_s - _DEMO_HOLD_S) / _DEMO_RAMP_S, 0.0), 1.0)
        shaped = ramp * ramp * (3.0 - 2.0 * ramp)
        moving = max(t_s - _DEMO_HOLD_S, 0.0)
        return centre + shaped * _DEMO_AMPLITUDE * np.sin(_DEMO_OMEGA * moving + phase_rad)

    def gripper(t_s: float) -> float:
        return 0.5 + 0.5 * math.sin(0.8 * max(t_s - _DEMO_HOLD_S, 0.0))

    return LeaderScript(q=q, gripper=gripper, pedal=((0.5, math.inf),))


class ArmTrajectory(BaseModel):
    """Keyframes of one leader arm, played with linear interpolation and held after the last."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    t_s: list[Annotated[float, SCRIPT_TIME]] = Field(min_length=1)
    """Keyframe times, increasing [s]."""
    q_rad: list[vector(6, JOINT_ANGLE)]
    """Leader joint angles at each keyframe [rad]."""
    gripper: list[Annotated[float, bounded(0.0, 1.0)]] | None = None
    """Trigger position at each keyframe, 0 … 1; released throughout when absent."""
    pedal_s: INTERVALS = []
    """Intervals [start, end) in which the pedal is pressed [s]."""
    silent_s: INTERVALS = []
    """Intervals in which the leader sends nothing [s]."""

    @model_validator(mode="after")
    def _consistent(self) -> ArmTrajectory:
        if any(b <= a for a, b in zip(self.t_s, self.t_s[1:], strict=False)):
            raise ValueError("t_s must increase")
        if len(self.q_rad) != len(self.t_s):
            raise ValueError(f"q_rad has {len(self.q_rad)} rows for {len(self.t_s)} times")
        if self.gripper is not None and len(self.gripper) != len(self.t_s):
            raise ValueError(f"gripper has {len(self.gripper)} values for {len(self.t_s)} times")
        return self


class TrajectoryFile(BaseModel):
    """A trajectory file: keyframes per arm name."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    left: ArmTrajectory | None = None
    right: ArmTrajectory | None = None


def keyframe_script(traj: ArmTrajectory) -> LeaderScript:
    """A script that interpolates `traj` linearly."""
    times = np.array(traj.t_s)
    qs = np.array(traj.q_rad)
    grips = np.array(traj.gripper if traj.gripper is not None else [0.0] * len(times))

    def q(t_s: float) -> np.ndarray:
        return np.array([np.interp(t_s, times, qs[:, j]) for j in range(6)])

    def gripper(t_s: float) -> float:
        return float(np.interp(t_s, times, grips))

    return LeaderScript(
        q=q,
        gripper=gripper,
        pedal=tuple((a, b) for a, b in traj.pedal_s),
        silent=tuple((a, b) for a, b in traj.silent_s),
    )


def straight_path(
    chain: DHChain, start_q: np.ndarray, delta_m: np.ndarray, steps: int
) -> np.ndarray:
    """Joint angles that move the TCP along a straight line by `delta_m` from `start_q` [m]
    (base frame, shape (3,)).

    Each step is the minimum-norm joint motion for its share of the line (the Jacobian's
    pseudo-inverse), corrected back onto the line. Shape (steps + 1, 6).
    """
    q = np.array(start_q, dtype=np.float64)
    start = chain.tcp_position(q)
    path = [q.copy()]
    for k in range(1, steps + 1):
        goal = start + np.asarray(delta_m) * (k / steps)
        for _ in range(3):
            p, jac = chain.tcp_jacobian(q)
            q = q + np.linalg.pinv(jac) @ (goal - p)
        path.append(q.copy())
    return np.array(path)


def straight_down_path(
    chain: DHChain, start_q: np.ndarray, drop_m: float, steps: int
) -> np.ndarray:
    """`straight_path` of the TCP straight down by `drop_m` [m]."""
    return straight_path(chain, start_q, np.array([0.0, 0.0, -drop_m]), steps)


def push_path(
    chain: DHChain, start_q: np.ndarray, drop_m: float, start_s: float, speed_m_s: float
) -> ArmTrajectory:
    """Hold at `start_q`, then from `start_s` lower the TCP by `drop_m` at `speed_m_s`, and
    hold; the pedal down from 0.5 s. With the drop reaching below the table top this presses
    the gripper into the table."""
    path = straight_down_path(chain, start_q, drop_m, steps=50)
    times = start_s + np.linspace(0.0, drop_m / speed_m_s, len(path))
    return ArmTrajectory(t_s=times.tolist(), q_rad=path.tolist(), pedal_s=[[0.5, SCRIPT_END_S]])


def push_script(
    chain: DHChain, start_q: np.ndarray, drop_m: float, start_s: float, speed_m_s: float
) -> LeaderScript:
    """`push_path` as a script."""
    return keyframe_script(push_path(chain, start_q, drop_m, start_s, speed_m_s))
