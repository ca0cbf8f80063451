"""A SPARK arm's calibration: raw encoder counts to follower joint angles and a trigger position.

Per joint a sign and an offset that make the leader's reference pose read as the follower's
home (the joint map then wraps each angle into the follower's range); the seventh encoder is
the trigger, 0 (open) … 1 (closed). `calibrate_arm` computes it from `sparkd calibrate`'s poses.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from controllers.bounds import bounded
from controllers.joint_map import JointMap, JointMapParams, wrap_angle

CALIBRATION_VERSION = 1
ENCODER_ANGLE = bounded(0.0, 2 * math.pi, "rad")
"""An encoder's angle, as `counts_to_rad` gives it."""


class ArmCalibration(BaseModel):
    """One leader arm's calibration, as `sparkd calibrate` writes it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    joints: JointMapParams
    """Sign and offset per joint, applied to the encoder angles [rad]."""
    trigger_open_rad: Annotated[float, ENCODER_ANGLE]
    """Trigger encoder angle with the trigger released (gripper open) [rad]."""
    trigger_closed_rad: Annotated[float, ENCODER_ANGLE]
    """Trigger encoder angle with the trigger squeezed (gripper closed) [rad]."""


class CalibrationFile(BaseModel):
    """The calibration file of a pair of leader arms."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    version: Literal[1]
    """File format version; a file of another version must be calibrated anew."""
    arms: dict[Literal["left", "right"], ArmCalibration]


RAW = ArmCalibration(joints=JointMapParams(), trigger_open_rad=0.0, trigger_closed_rad=1.0)
"""No calibration: encoder angles as they are, the trigger read over its first radian. The
emulators' default, and what the calibration flow reads frames through."""


def counts_to_rad(raw: np.ndarray, bits: int) -> np.ndarray:
    """Encoder counts to angles 0 … 2π [rad]."""
    return np.asarray(raw, dtype=np.float64) * (2.0 * math.pi / (1 << bits))


class LeaderCalibration:
    """Applies an `ArmCalibration` to raw frames of one arm."""

    def __init__(
        self, cal: ArmCalibration, q_min: np.ndarray, q_max: np.ndarray, bits: int
    ) -> None:
        span = wrap_angle(np.array(cal.trigger_closed_rad - cal.trigger_open_rad))
        if abs(float(span)) < 1e-3:
            raise ValueError("calibration: the trigger's open and closed ends are the same angle")
        self.joint_map = JointMap(cal.joints, q_min, q_max)
        self.bits = bits
        self._trigger_open = cal.trigger_open_rad
        self._trigger_span = float(span)

    def joints(self, raw: np.ndarray) -> np.ndarray:
        """Follower joint angles [rad] of the first six counts. Shape (7,) or (6,) → (6,)."""
        return self.joint_map(counts_to_rad(raw[:6], self.bits))

    def trigger(self, raw_trigger: int) -> float:
        """Trigger position 0 (open) … 1 (closed) of the seventh encoder's count."""
        angle = float(counts_to_rad(np.array(raw_trigger), self.bits))
        t = float(wrap_angle(np.array(angle - self._trigger_open))) / self._trigger_span
        return min(max(t, 0.0), 1.0)


def calibrate_arm(
    reference: np.ndarray,
    moved: np.ndarray,
    trigger_open: int,
    trigger_closed: int,
    home_q: np.ndarray,
    bits: int,
) -> ArmCalibration:
    """The calibration from the flow's captures (all raw counts).

    `reference`: the seven counts with the leader held in the reference pose, which is the
    follower's `home_q`. `moved[i]`: the counts after joint i was moved in its positive
    direction. A joint that did not move (less than 2°) is an error: its sign is unknown.
    """
    ref = counts_to_rad(reference[:6], bits)
    deltas = np.array([wrap_angle(counts_to_rad(moved[i][i], bits) - ref[i]) for i in range(6)])
    still = np.flatnonzero(np.abs(deltas) < math.radians(2.0))
    if still.size:
        joints = ", ".join(str(i + 1) for i in still)
        raise ValueError(f"calibration: joint(s) {joints} did not move: move each one further")
    sign = np.where(deltas > 0, 1, -1)
    offset = wrap_angle(np.asarray(home_q) - sign * ref)
    return ArmCalibration(
        joints=JointMapParams(offset_rad=offset.tolist(), sign=sign.tolist()),
        trigger_open_rad=float(counts_to_rad(np.array(trigger_open), bits)),
        trigger_closed_rad=float(counts_to_rad(np.array(trigger_closed), bits)),
    )
