"""Scripted solutions of the simulated bench's tasks, as each arm's waypoints: what the task
tests play through the daemon to show each task can be done, and undone."""

from __future__ import annotations

import numpy as np

from controllers.force.kinematics import base_transform
from controllers.kinematics import DHChain
from drivers.pick_place import (
    RELEASE_S,
    SQUEEZE_S,
    Move,
    Waypoint,
    pick_place_waypoints,
    waypoint_path,
)
from drivers.scripted_leader import ScriptedLeader, keyframe_script
from sim.rope import LAST_UNDER_T, direction, trefoil
from sim.scene_spec import SceneSpec
from sparkd.setup.config import Setup
from sparkd.timing.clock import Clock

WAIT_S = 5.0
"""The right arm waits this long before its first move: the arms meet in the middle only one
at a time."""
SIDE = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
"""The right gripper turned to reach from +x (its tool z along world −x), fingers closing
along world y."""

Plan = dict[str, list[Waypoint]]


def chess(scene: SceneSpec, drop: bool = False) -> Plan:
    """Each arm puts a red and a green king on its side's squares; `drop`: the left arm lets
    its red king fall from 15 cm beside its square instead."""
    p = [tuple(x.xy_m) for x in scene.props]
    s = [tuple(x.xy_m) for x in scene.squares]
    first = Move(p[0], (s[0][0], s[0][1] - 0.15), release_m=0.15) if drop else Move(p[0], s[0])
    z = scene.table.top_z_m
    return {
        "left": pick_place_waypoints([first, Move(p[3], s[1])], z),
        "right": pick_place_waypoints([Move(p[2], s[2], wait_s=WAIT_S), Move(p[5], s[3])], z),
    }


def markers(scene: SceneSpec, drop: bool = False) -> Plan:
    """Each arm drops two markers into the box from above; `drop`: the left's first misses."""
    p = [tuple(x.xy_m) for x in scene.props]
    cx, cy = scene.containers[0].xy_m
    z, grasp, release = scene.table.top_z_m, 0.095, 0.17
    first = (cx - 0.05, cy - (0.2 if drop else 0.0))
    left = [Move(p[0], first, grasp, release), Move(p[1], (cx - 0.05, cy), grasp, release)]
    right = [Move(p[2], (cx + 0.05, cy), grasp, release, wait_s=WAIT_S),
             Move(p[3], (cx + 0.05, cy), grasp, release)]  # fmt: skip
    return {"left": pick_place_waypoints(left, z), "right": pick_place_waypoints(right, z)}


def handover(scene: SceneSpec, drop: bool = False) -> Plan:
    """The left arm lifts the king by its top and holds it out; the right takes it from the
    side below the left's fingers, the left lets go, and the right sets it on the square.
    `drop`: the right never comes, and the left lets go in mid air."""
    z = scene.table.top_z_m
    (px, py), (sx, sy) = scene.props[0].xy_m, scene.squares[0].xy_m
    hx, hy, hz = -0.02, 0.5, z + 0.2
    neck = hz - 0.07 + 0.04  # where the right closes: the king's neck, under the left's fingers
    left = [
        Waypoint((px, py, z + 0.2), 0.0), Waypoint((px, py, z + 0.07), 0.0, steps=6),
        Waypoint(None, 1.0, dwell_s=SQUEEZE_S), Waypoint((px, py, z + 0.2), 1.0, steps=6),
        Waypoint((hx, hy, hz), 1.0, dwell_s=8.0), Waypoint(None, 0.0, dwell_s=RELEASE_S),
        Waypoint((hx, hy, hz + 0.08), 0.0, steps=4),
    ]  # fmt: skip
    right = [
        Waypoint(None, 0.0, dwell_s=6.0),
        Waypoint((hx + 0.15, hy, neck + 0.1), 0.0, rotation=SIDE),
        Waypoint((hx + 0.15, hy, neck), 0.0, steps=4),
        Waypoint((hx, hy, neck), 0.0, steps=6), Waypoint(None, 1.0, dwell_s=SQUEEZE_S + 3.0),
        Waypoint((hx, hy, neck + 0.03), 1.0, steps=3),
        Waypoint((sx, sy, neck + 0.03), 1.0, steps=4),
        # Its wrist keeps 5 cm over the table: the king is let go just above the square.
        Waypoint((sx, sy, z + 0.065), 1.0, steps=6), Waypoint(None, 0.0, dwell_s=RELEASE_S),
        Waypoint((sx + 0.12, sy, z + 0.065), 0.0, steps=4),
        Waypoint((sx + 0.12, sy, z + 0.2), 0.0, steps=4),
    ]  # fmt: skip
    return {"left": left, "right": [] if drop else right}


def knot(scene: SceneSpec, drop: bool = False) -> Plan:
    """The left arm takes the rope a little before it passes under for the last time and drags
    it 10 cm back the way it came, so the short end slips back out under the crossing strand;
    `drop`: the rope slips out of its grasp before the drag."""
    rope, z = scene.ropes[0], scene.table.top_z_m
    grasp_t = LAST_UNDER_T - 0.25
    (gx, gy), back = trefoil(rope, grasp_t), -direction(LAST_UNDER_T)
    (dx, dy) = (gx, gy) + 0.10 * back
    across = np.array([*(-direction(grasp_t)[1], direction(grasp_t)[0]), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    # Tool z down, the fingers closing across the rope (the tool's y axis).
    rotation = np.column_stack([np.cross(across, down), across, down])
    # The fingertips reach 1 cm past the TCP: they pass 6 mm over the table.
    grasp = z + 0.016
    left = [
        Waypoint((gx, gy, z + 0.12), 0.0, rotation=rotation),
        Waypoint((gx, gy, grasp), 0.0, steps=6), Waypoint(None, 1.0, dwell_s=SQUEEZE_S),
        Waypoint(None, 0.0 if drop else 1.0),
        Waypoint((dx, dy, grasp + 0.01), 0.0 if drop else 1.0, steps=8),
        Waypoint(None, 0.0, dwell_s=RELEASE_S),
        Waypoint((dx, dy, z + 0.15), 0.0, steps=4),
    ]  # fmt: skip
    return {"left": left, "right": []}


PLANS = {"chess": chess, "markers": markers, "handover": handover, "knot": knot}


def leaders(setup: Setup, plan: Plan, clock: Clock) -> dict[str, ScriptedLeader]:
    """Scripted leaders that play `plan` on `setup`'s bench (an arm without waypoints holds)."""
    chain = DHChain(setup.robot)
    out = {}
    for mount in setup.scene.arms:
        world_from_base = base_transform(mount.base_pos_m, mount.base_yaw_rad)
        path = waypoint_path(chain, world_from_base, np.array(mount.start_q_rad),
                             plan[mount.name])  # fmt: skip
        out[mount.name] = ScriptedLeader(keyframe_script(path), clock)
    return out
