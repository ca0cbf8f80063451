"""The motion limits the guard composes; each maps a joint-speed command to a safer one.

All take and return joint speeds [rad/s], shape (6,). The hard limits (`scale_to_speed`,
`joint_envelope`, `tcp_floor`) never add motion: each joint's speed keeps its sign and its
magnitude only shrinks, so no limit speeds a joint up or turns it around. `rate_limit` is the
ramp, the only step whose output may be faster than its input's last command.
"""

from __future__ import annotations

import math

import numpy as np


class LimitError(ValueError):
    """A limit was given a cap that limits nothing: not finite, or not positive."""


def _check_cap(name: str, cap: np.ndarray | float) -> None:
    # A negative or NaN cap would scale nothing (every comparison with NaN is false), so a bad
    # setting that got this far must fail loudly rather than let the command through. In plain
    # Python: for six values that is cheaper than numpy's reductions, and it runs every tick.
    values = cap.tolist() if isinstance(cap, np.ndarray) else [cap]
    if not all(0 < v < math.inf for v in values):
        raise LimitError(f"{name} must be finite and positive, not {np.asarray(cap).tolist()}")


def scale_to_speed(qd: np.ndarray, cap: np.ndarray) -> np.ndarray:
    """`qd` scaled uniformly so that |qd_i| ≤ cap_i; the direction in joint space is kept."""
    _check_cap("speed cap", cap)
    over = (np.abs(qd) / cap).max()
    return qd / over if over > 1.0 else qd


def joint_envelope(
    qd: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, accel: float
) -> np.ndarray:
    """`qd` clipped so every joint can still stop at `accel` before leaving [lower, upper].

    Towards a limit the speed is at most √(2·a·d), d the distance left [rad]; beyond it, zero.
    """
    _check_cap("joint envelope acceleration", accel)
    up = np.sqrt(2.0 * accel * np.maximum(upper - q, 0.0))
    down = np.sqrt(2.0 * accel * np.maximum(q - lower, 0.0))
    return np.minimum(np.maximum(qd, -down), up)


def tcp_floor(
    qd: np.ndarray, tcp_z_m: float, jz: np.ndarray, floor_z_m: float, decel_m_s2: float
) -> np.ndarray:
    """`qd` slowed so that the TCP can still stop above the floor.

    `tcp_z_m` is the TCP's height [m] and `jz` the z row of its Jacobian [m/rad], shape (6,)
    (`DHChain.tcp_jacobian`). The TCP's downward speed is capped at √(2·a·h), h its height above
    the plane [m]. Only the joints that move the TCP down (jz_i·qd_i < 0) slow, all by one
    factor in [0, 1) that puts the TCP's vertical speed on the cap; the others keep their
    speed, and no joint speeds up or turns around. Below the plane the cap is zero: the arm
    may not sink, but it is not lifted either.
    """
    _check_cap("floor deceleration", decel_m_s2)
    if not math.isfinite(floor_z_m):
        raise LimitError(f"floor height must be finite, not {floor_z_m}")
    vz_min = -math.sqrt(2.0 * decel_m_s2 * max(tcp_z_m - floor_z_m, 0.0))
    if jz @ qd >= vz_min:
        return qd
    each = jz * qd
    down = each < 0.0
    vz_down, vz_up = float(each[down].sum()), float(each[~down].sum())
    # vz_up ≥ 0 ≥ vz_min > vz_down + vz_up: the factor is in [0, 1) (up to rounding).
    return np.where(down, qd * min((vz_min - vz_up) / vz_down, 1.0), qd)


def rate_limit(qd: np.ndarray, last: np.ndarray, max_step: float) -> np.ndarray:
    """A step from `last` toward `qd` whose largest joint change is at most `max_step` [rad/s]."""
    _check_cap("rate limit step", max_step)
    delta = qd - last
    biggest = np.abs(delta).max()
    return last + delta * (max_step / biggest) if biggest > max_step else qd.copy()
