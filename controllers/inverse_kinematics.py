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
    rotation: np.ndarray,
    tolerance: float = 1e-6,
    iterations: int = 200,
) -> np.ndarray:
    """Joint angles near `seed_q` that put the TCP at `position_m` (base frame) with the
    orientation `rotation` (3×3); ValueError if none is found within `iterations`."""
    q = np.array(seed_q, dtype=np.float64)
    for _ in range(iterations):
        frames = chain.frames(q)
        _, jac_p = chain.tcp_jacobian(q)
        jac_r = frames[:6, :3, 2].T  # joint i turns about frame i-1's z axis
        error = np.concatenate(
            [position_m - frames[7, :3, 3], rotation_error(rotation, frames[7, :3, :3])]
        )
        if float(np.abs(error).max()) < tolerance:
            return seed_q + wrap_angle(q - seed_q)  # the same pose, no joint a turn from the seed
        jac = np.vstack([jac_p, jac_r])
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + DAMPING * np.eye(6), error)
    raise ValueError(f"no joint angles reach {np.round(position_m, 3).tolist()} m")
