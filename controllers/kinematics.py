"""Forward kinematics and the TCP position Jacobian from a standard DH table.

Frame i is reached from frame i-1 by Rot_z(q_i) · Trans_z(d_i) · Trans_x(a_i) · Rot_x(α_i);
frame 6 is the tool flange and the TCP sits `tcp_offset_m` along its z axis. The guard walks
the chain every control tick, in plain floats (why: docs/architecture.md, "The guard").
"""

from __future__ import annotations

import math

import numpy as np

from controllers.robot_model import RobotModel

Rotation = tuple[float, float, float, float, float, float, float, float, float]
"""A 3×3 rotation matrix, row by row."""
Point = tuple[float, float, float]
_WALKS_KEPT = 4
"""Walks `DHChain` keeps: two arms' angles of this tick, and room to spare."""


class DHChain:
    """Kinematics of one arm in its own base frame."""

    def __init__(self, model: RobotModel) -> None:
        self.a = model.column("a_m")
        self.d = model.column("d_m")
        self.alpha = model.column("alpha_rad")
        self.tcp_offset_m = model.tool.tcp_offset_m
        self._links = [
            (float(a), float(d), math.cos(al), math.sin(al))
            for a, d, al in zip(self.a, self.d, self.alpha, strict=True)
        ]
        self._walked: dict[bytes, list[tuple[Rotation, Point]]] = {}
        """The last few walks by their angles' bytes: in a control tick the force controller
        and each arm's guard walk the same angles, through one shared chain."""

    def walk(self, q: np.ndarray) -> list[tuple[Rotation, Point]]:
        """Rotation and origin of frames 0..6 and the TCP, in the base frame. Length 8. The
        list is shared with later calls at the same angles: read it, never change it."""
        key = np.asarray(q, dtype=np.float64).tobytes()
        frames = self._walked.get(key)
        if frames is None:
            if len(self._walked) >= _WALKS_KEPT:
                self._walked.clear()
            frames = self._walked[key] = self._walk(q)
        return frames

    def _walk(self, q: np.ndarray) -> list[tuple[Rotation, Point]]:
        r: Rotation = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        px = py = pz = 0.0
        out: list[tuple[Rotation, Point]] = [(r, (px, py, pz))]
        for qi, (a, d, ca, sa) in zip(q.tolist(), self._links, strict=True):
            ct, st = math.cos(qi), math.sin(qi)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
            tx, ty = a * ct, a * st
            px += r00 * tx + r01 * ty + r02 * d
            py += r10 * tx + r11 * ty + r12 * d
            pz += r20 * tx + r21 * ty + r22 * d
            # r · [[ct, -st·ca, st·sa], [st, ct·ca, -ct·sa], [0, sa, ca]]
            c0, c1 = r00 * ct + r01 * st, r01 * ct - r00 * st
            c2, c3 = r10 * ct + r11 * st, r11 * ct - r10 * st
            c4, c5 = r20 * ct + r21 * st, r21 * ct - r20 * st
            r = (
                c0, c1 * ca + r02 * sa, r02 * ca - c1 * sa,
                c2, c3 * ca + r12 * sa, r12 * ca - c3 * sa,
                c4, c5 * ca + r22 * sa, r22 * ca - c5 * sa,
            )  # fmt: skip
            out.append((r, (px, py, pz)))
        tool = self.tcp_offset_m
        out.append((r, (px + r[2] * tool, py + r[5] * tool, pz + r[8] * tool)))
        return out

    def frames(self, q: np.ndarray) -> np.ndarray:
        """Homogeneous transforms of frames 0..6 and the TCP. Shape (8, 4, 4)."""
        out = np.zeros((8, 4, 4))
        for i, (r, p) in enumerate(self.walk(q)):
            out[i, :3, :3] = np.reshape(r, (3, 3))
            out[i, :3, 3] = p
            out[i, 3, 3] = 1.0
        return out

    def tcp_position(self, q: np.ndarray) -> np.ndarray:
        """TCP position in the base frame [m]. Shape (3,)."""
        return np.array(self.walk(q)[7][1])

    def tcp_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position [m], shape (3,), and its Jacobian ∂p/∂q [m/rad], shape (3, 6).

        Column i is z_i × (p − o_i): joint i turns about the z axis of frame i-1.
        """
        frames = self.walk(q)
        px, py, pz = frames[7][1]
        jac = np.empty((3, 6))
        for i, (r, (ox, oy, oz)) in enumerate(frames[:6]):
            zx, zy, zz = r[2], r[5], r[8]
            dx, dy, dz = px - ox, py - oy, pz - oz
            jac[0, i] = zy * dz - zz * dy
            jac[1, i] = zz * dx - zx * dz
            jac[2, i] = zx * dy - zy * dx
        return np.array((px, py, pz)), jac
