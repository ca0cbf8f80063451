"""A TCP pose to joint angles: damped least squares on the full (position and rotation)
Jacobian, from a seed pose, for the scripted leaders that pick and place."""

from __future__ import annotations

import math

import numpy as np

from controllers.joint_map import wrap_angle
from controllers.kinematics import DHChain

DAMPING = 1e-4
"""λ² of the damped least squares step [m², rad²]."""


def rotation_error(goal: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The rotation vector that turns `rotation` into `goal` (both 3×3, base axes) [rad]."""
    turn = goal @ rotation.T
    angle = math.acos(max(-1.0, min(1.0, (float(np.trace(turn)) - 1.0) / 2.0)))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]])
    return angle / (2.0 * math.sin(angle)) * axis


def solve_pose(
    chain: DHChain,
    seed_q: np.ndarray,
    position_m: np.ndarray,
    rotation: np.ndarray | None,
    tolerance: float = 1e-6,
    iterations: int = 200,
    *,
    limits: tuple[np.ndarray, np.ndarray] | None = None,
    posture_q: np.ndarray | None = None,
    posture_gain: float = 0.3,
) -> np.ndarray:
    """Joint angles near `seed_q` that put the TCP at `position_m` (base frame) with the
    orientation `rotation` (3×3), or anywhere it likes with `rotation` None; ValueError if
    none is found within `iterations`.

    Each step is the damped least-squares step on the task's Jacobian; `posture_q` adds a pull
    towards it in the task's null space (`posture_gain` of the way per step), which only a
    task of fewer than six dimensions leaves room for; every step is clipped to `limits`
    (lowest, highest angles [rad])."""
    q = np.array(seed_q, dtype=np.float64)
    low, high = limits if limits is not None else (np.full(6, -np.inf), np.full(6, np.inf))
    if np.any(q < low) or np.any(q > high):
        raise ValueError("the seed is outside the joint limits")
    reached = False
    for _ in range(iterations):
        frames = chain.frames(q)
        _, jac = chain.tcp_jacobian(q)
        error = position_m - frames[7, :3, 3]
        if rotation is not None:
            jac_r = frames[:6, :3, 2].T  # joint i turns about frame i-1's z axis
            jac = np.vstack([jac, jac_r])
            error = np.concatenate([error, rotation_error(rotation, frames[7, :3, :3])])
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + DAMPING * np.eye(jac.shape[0]))
        pull = np.zeros(6)
        if posture_q is not None:
            # The exact null space (the damped inverse's would leak into the task).
            null = np.eye(6) - np.linalg.pinv(jac) @ jac
            pull = null @ (posture_gain * wrap_angle(posture_q - q))
        reached = float(np.abs(error).max()) < tolerance
        if reached and float(np.abs(pull).max()) < tolerance:
            break
        q = np.clip(q + pinv @ error + pull, low, high)
    else:
        if not reached:
            raise ValueError(f"no joint angles reach {np.round(position_m, 3).tolist()} m")
    near = seed_q + wrap_angle(q - seed_q)  # the same pose, no joint a turn from the seed
    return near if np.all(near >= low) and np.all(near <= high) else q
