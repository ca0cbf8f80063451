"""A rope tied in an overhand knot, lying on the table: its centre line (an open trefoil) and
its MJCF, a chain of capsules on ball joints. The shape and its figures: docs/trials.md,
"The knot"."""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from sim.mjcf import fmt
from sim.scene_spec import Rope

START_T = np.pi / 3 + 0.3
"""Where along the trefoil the rope's long end leaves the knot (its lobe at π/3) [rad]."""
LAST_UNDER_T = 6.554
"""Where the rope passes under for the last time (the trefoil's passes: sim.knot; a test
checks this one) [rad]."""
END_T = LAST_UNDER_T + 0.3
"""Where the short end lies, just past that crossing [rad]."""
TAIL_M = 0.08
"""The long end's straight length out of the knot [m]."""
SEGMENT_M = 0.015
"""Length of each capsule [m]."""
HEIGHT_SHARE = 0.6
"""The trefoil's height, as a share of its scale: its strands cross clear of each other."""
MASS_KG = 0.03
BEND_DAMPING = 0.002
"""Damping of each ball joint [N·m·s/rad]: the rope settles without stiffening."""
BEND_STIFFNESS = 0.0005
"""Stiffness of each ball joint [N·m/rad]: a slack cord's, that holds no shape of its own."""


def trefoil(rope: Rope, t: float) -> np.ndarray:
    """The point of the knot's centre line at parameter `t` on the table frame's xy [m]."""
    x, y = np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t)
    return np.asarray(rope.xy_m) + rope.scale_m * np.array([x, y])


def direction(t: float) -> np.ndarray:
    """The unit direction in which the rope runs at parameter `t`, seen from above."""
    d = np.array([np.cos(t) + 4 * np.cos(2 * t), -np.sin(t) + 4 * np.sin(2 * t)])
    return d / np.linalg.norm(d)


def centre_line(rope: Rope, top_z_m: float) -> np.ndarray:
    """The rope's nodes (n, 3) in world coordinates, `SEGMENT_M` apart [m]: the long end
    straight out of the lobe, then the trefoil from `START_T` to `END_T`."""
    ts = np.linspace(START_T, END_T, 4000)
    lift = top_z_m + rope.radius_m + HEIGHT_SHARE * rope.scale_m * (1 - np.sin(3 * ts))
    knot = np.column_stack([np.array([trefoil(rope, t) for t in ts]), lift])
    out = knot[0, :2] - np.asarray(rope.xy_m)
    out /= np.linalg.norm(out)
    tail = knot[0] + np.outer(np.linspace(TAIL_M, 0, 40, endpoint=False), [*out, 0.0])
    line = np.vstack([tail, knot])
    at = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    even = np.arange(0.0, at[-1], SEGMENT_M)
    return np.column_stack([np.interp(even, at, line[:, k]) for k in range(3)])


def _frames(nodes: np.ndarray) -> list[np.ndarray]:
    """Each segment's frame (x along it), each turned from the one before by the least
    rotation: the chain starts without twist."""
    along = np.diff(nodes, axis=0)
    along /= np.linalg.norm(along, axis=1)[:, None]
    side = np.cross([0.0, 0.0, 1.0], along[0])
    side /= np.linalg.norm(side)
    frames = [np.column_stack([along[0], side, np.cross(along[0], side)])]
    for before, after in itertools.pairwise(along):
        axis = np.cross(before, after)
        sin, cos = float(np.linalg.norm(axis)), float(before @ after)
        k = axis / sin if sin > 1e-12 else np.zeros(3)
        skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        frames.append((np.eye(3) + sin * skew + (1 - cos) * skew @ skew) @ frames[-1])
    return frames


def _quat(matrix: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, matrix.flatten())
    return q


def add_rope(world: ET.Element, name: str, nodes: np.ndarray, rope: Rope,
             geom: dict[str, str], rgba: str) -> None:  # fmt: skip
    """The chain through `nodes` under `world`: body `<name>_<k>` for segment k, the first
    one free, each next on a ball joint at its parent's far end."""
    frames = _frames(nodes)
    lengths = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    mass = MASS_KG / len(lengths)
    parent = world
    for k, (frame, length) in enumerate(zip(frames, lengths, strict=True)):
        if k == 0:
            body = ET.SubElement(parent, "body", name=f"{name}_0", pos=fmt(nodes[0]),
                                 quat=fmt(_quat(frame)))  # fmt: skip
            ET.SubElement(body, "freejoint", name=name)
        else:
            body = ET.SubElement(parent, "body", name=f"{name}_{k}",
                                 pos=fmt((lengths[k - 1], 0.0, 0.0)),
                                 quat=fmt(_quat(frames[k - 1].T @ frame)))  # fmt: skip
            ET.SubElement(body, "joint", type="ball", damping=fmt(BEND_DAMPING),
                          stiffness=fmt(BEND_STIFFNESS), armature="1e-6")  # fmt: skip
        ET.SubElement(body, "geom", name=f"{name}_{k}", type="capsule",
                      fromto=fmt((0.0, 0.0, 0.0, length, 0.0, 0.0)), size=fmt(rope.radius_m),
                      mass=fmt(mass), rgba=rgba, condim="4", friction="1 0.005 0.0001",
                      **geom)  # fmt: skip
        parent = body


def rope_bodies(model: mujoco.MjModel, name: str) -> list[int]:
    """The bodies of rope `name`, from its long end."""
    bodies: list[int] = []
    while (
        body := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{name}_{len(bodies)}")
    ) >= 0:
        bodies.append(body)
    return bodies


def rope_nodes(model: mujoco.MjModel, data: mujoco.MjData, bodies: list[int]) -> np.ndarray:
    """The nodes (n + 1, 3) of the rope of `bodies` now [m]: each segment's start, and the
    last one's end."""
    last = bodies[-1]
    length = 2 * model.geom_size[model.body_geomadr[last], 1]  # a capsule's half length
    end = data.xpos[last] + data.xmat[last].reshape(3, 3)[:, 0] * length
    return np.vstack([data.xpos[bodies], end])
