"""Scripted manipulation for a leader arm: keyframes through TCP waypoints (position, gripper
orientation, trigger), and pick-and-place moves made of them, for the scripted leaders that
solve the simulated tasks (tests, demos)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.inverse_kinematics import solve_pose
from controllers.kinematics import DHChain
from drivers.scripted_leader import SCRIPT_END_S, ArmTrajectory

JOINT_SPEED_RAD_S = 0.5
"""The fastest joint's speed between keyframes [rad/s]: well inside the guard's limits."""
SQUEEZE_S, RELEASE_S = 1.2, 0.8
"""How long the trigger is held squeezed before lifting, and released before rising [s]."""
VERTICAL_STEPS = 6
"""Keyframes on each way down or up, so the gripper moves straight up and down."""


@dataclass(frozen=True, slots=True)
class Waypoint:
    """The TCP at `xyz_m` (world; None: where it is) [m] with the gripper turned `rotation`
    (world axes; None: as before), the trigger at `grip` (0 released … 1 squeezed), held
    `dwell_s` [s], reached along a straight line cut into `steps` keyframes."""

    xyz_m: tuple[float, float, float] | None
    grip: float
    rotation: np.ndarray | None = None
    dwell_s: float = 0.0
    steps: int = 1


@dataclass(frozen=True, slots=True)
class Move:
    """Carry what stands at `pick_xy_m` to `place_xy_m` (world, on the table) [m]."""

    pick_xy_m: tuple[float, float]
    place_xy_m: tuple[float, float]
    grasp_m: float = 0.055
    """TCP height above the table top at the grasp [m] (a chess king's neck)."""
    release_m: float | None = None
    """TCP height above the table top where it lets go [m]; None: the grasp height (set the
    prop down), higher to drop it in."""
    wait_s: float = 0.0
    """How long the arm waits before it sets out (out of the other arm's way) [s]."""


def waypoint_path(
    chain: DHChain,
    world_from_base: np.ndarray,
    start_q: np.ndarray,
    waypoints: list[Waypoint],
    start_s: float = 1.0,
) -> ArmTrajectory:
    """Keyframes from `start_q` through `waypoints`, back at `start_q` at the end, the joints
    at most `JOINT_SPEED_RAD_S`; the pedal down from 0.5 s."""
    base_from_world = np.linalg.inv(world_from_base)
    q = np.asarray(start_q, dtype=np.float64)
    at_start = chain.frames(q)[7]
    tcp, rotation = at_start[:3, 3], at_start[:3, :3]
    times, qs, grips = [0.0, start_s], [q, q], [0.0, 0.0]

    def keyframe(target: np.ndarray, grip: float, dwell_s: float) -> None:
        span = max(float(np.abs(target - qs[-1]).max()) / JOINT_SPEED_RAD_S, 0.1)
        for after_s in (span, dwell_s) if dwell_s else (span,):
            times.append(times[-1] + after_s)
            qs.append(target)
            grips.append(grip)

    for point in waypoints:
        goal = tcp if point.xyz_m is None else (base_from_world @ np.array([*point.xyz_m, 1.0]))[:3]
        if point.rotation is not None:
            rotation = base_from_world[:3, :3] @ point.rotation
        for k in range(1, point.steps + 1):
            q = solve_pose(chain, q, tcp + (goal - tcp) * (k / point.steps), rotation)
            keyframe(q, point.grip, point.dwell_s if k == point.steps else 0.0)
        tcp = goal
    keyframe(np.asarray(start_q, dtype=np.float64), 0.0, 0.0)
    return ArmTrajectory(t_s=times, q_rad=[list(map(float, x)) for x in qs], gripper=grips,
                         pedal_s=[[0.5, SCRIPT_END_S]])  # fmt: skip


def pick_place_waypoints(
    moves: list[Move], table_z_m: float, travel_m: float = 0.2
) -> list[Waypoint]:
    """`moves` in turn, each from above its pick to above its place, `travel_m` over the
    table between them, straight down and up at either end."""
    out: list[Waypoint] = []
    for m in moves:
        release = m.grasp_m if m.release_m is None else m.release_m
        (px, py), (dx, dy), z = m.pick_xy_m, m.place_xy_m, table_z_m
        if m.wait_s:
            out.append(Waypoint(None, 0.0, dwell_s=m.wait_s))
        out += [
            Waypoint((px, py, z + travel_m), 0.0),
            Waypoint((px, py, z + m.grasp_m), 0.0, steps=VERTICAL_STEPS),
            Waypoint((px, py, z + m.grasp_m), 1.0, dwell_s=SQUEEZE_S),
            Waypoint((px, py, z + travel_m), 1.0, steps=VERTICAL_STEPS),
            Waypoint((dx, dy, z + travel_m), 1.0),
            Waypoint((dx, dy, z + release), 1.0, steps=VERTICAL_STEPS),
            Waypoint((dx, dy, z + release), 0.0, dwell_s=RELEASE_S),
            Waypoint((dx, dy, z + travel_m), 0.0, steps=VERTICAL_STEPS),
        ]
    return out
