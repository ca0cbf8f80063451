"""The UR arms' inverse kinematics in closed form: every joint solution (up to eight) of a TCP
pose, from the standard DH table of a UR-shaped arm (a shoulder offset `d1`, two parallel
elbow links `a2`, `a3`, and a wrist of three offsets `d4`, `d5`, `d6`).

The derivation is the one published for the UR5 and UR10 (K. P. Hawkins, "Analytic Inverse
Kinematics for the Universal Robots UR-5/UR-10 Arms", Georgia Tech, 2013): θ1 from the wrist
centre, θ5 and θ6 from the flange's axes, then θ2, θ3, θ4 as a planar 2R chain with its end's
orientation. docs/architecture.md, "Inverse kinematics", says where it is used."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from controllers.kinematics import DHChain

UR_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
"""The twists of a UR arm's standard DH table [rad]."""
SINGULAR = 1e-9
"""|sin θ5| under this is the wrist singularity: θ6 is then free, and taken as 0."""


def is_ur_shaped(chain: DHChain) -> bool:
    """Whether the closed form applies to `chain`'s DH table."""
    a, d, alpha = chain.a, chain.d, chain.alpha
    return (
        np.allclose(alpha, UR_ALPHA, atol=1e-9)
        and abs(a[0]) + abs(a[3]) + abs(a[4]) + abs(a[5]) < 1e-12
        and abs(d[1]) + abs(d[2]) < 1e-12
        and abs(d[5]) > 0
    )


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])  # fmt: skip


def _rigid_inverse(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def solutions(chain: DHChain, position_m: np.ndarray, rotation: np.ndarray) -> list[np.ndarray]:
    """Every joint solution, each in (-π, π], that puts the TCP at `position_m` (base frame)
    with the orientation `rotation` (3×3); none where the pose is out of reach. ValueError
    for a chain that is not UR-shaped."""
    if not is_ur_shaped(chain):
        raise ValueError("the closed form needs a UR-shaped DH table (see is_ur_shaped)")
    flange = np.eye(4)
    flange[:3, :3] = rotation
    flange[:3, 3] = np.asarray(position_m, dtype=np.float64) - chain.tcp_offset_m * rotation[:, 2]
    return [np.array(q) for q in _solve(chain, flange)]


def _solve(chain: DHChain, t: np.ndarray) -> Iterator[tuple[float, ...]]:
    a, d, alpha = chain.a, chain.d, chain.alpha
    a2, a3, d1, d4, d5, d6 = a[1], a[2], d[0], d[3], d[4], d[5]
    wrist = t @ np.array([0.0, 0.0, -d6, 1.0])  # the wrist centre: frame 5's origin
    reach = math.hypot(wrist[0], wrist[1])
    if reach < abs(d4):
        return  # inside the shoulder's cylinder
    for shoulder in (1.0, -1.0):
        q1 = math.atan2(wrist[1], wrist[0]) + shoulder * math.acos(d4 / reach) + math.pi / 2
        s1, c1 = math.sin(q1), math.cos(q1)
        c5 = (t[0, 3] * s1 - t[1, 3] * c1 - d4) / d6
        if abs(c5) > 1.0 + 1e-12:
            continue
        for wrist_sign in (1.0, -1.0):
            q5 = wrist_sign * math.acos(max(-1.0, min(1.0, c5)))
            s5 = math.sin(q5)
            if abs(s5) < SINGULAR:
                q6 = 0.0
            else:
                q6 = math.atan2(-(t[0, 1] * s1 - t[1, 1] * c1) / s5,
                                (t[0, 0] * s1 - t[1, 0] * c1) / s5)  # fmt: skip
            # Frame 1 to frame 4: the planar chain of joints 2, 3 and 4.
            t14 = (_rigid_inverse(_dh(q1, d1, 0.0, alpha[0])) @ t
                   @ _rigid_inverse(_dh(q6, d6, 0.0, alpha[5]))
                   @ _rigid_inverse(_dh(q5, d5, 0.0, alpha[4])))  # fmt: skip
            x, y = t14[0, 3], t14[1, 3]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + 1e-12:
                continue
            for elbow in (1.0, -1.0):
                q3 = elbow * math.acos(max(-1.0, min(1.0, c3)))
                q2 = math.atan2(y, x) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                q4 = math.atan2(t14[1, 0], t14[0, 0]) - q2 - q3
                yield tuple(_wrapped(q) for q in (q1, q2, q3, q4, q5, q6))


def _wrapped(angle: float) -> float:
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


def nearest(
    candidates: list[np.ndarray], seed_q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray
) -> np.ndarray | None:
    """Of `candidates`, each joint moved by whole turns to lie nearest `seed_q` within
    [`q_min`, `q_max`], the one nearest the seed (largest joint change smallest); None if
    none fits the limits."""
    best, best_gap = None, math.inf
    for q in candidates:
        turns = np.round((seed_q - q) / (2.0 * math.pi))
        moved = q + 2.0 * math.pi * turns
        moved = np.where(moved > q_max, moved - 2.0 * math.pi, moved)
        moved = np.where(moved < q_min, moved + 2.0 * math.pi, moved)
        if np.any(moved < q_min) or np.any(moved > q_max):
            continue
        gap = float(np.abs(moved - seed_q).max())
        if gap < best_gap:
            best, best_gap = moved, gap
    return best
