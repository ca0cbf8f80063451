"""The clearance term between the two arms: keeps their wrists and TCPs a distance apart."""

from __future__ import annotations

import math

import numpy as np
import torch

from controllers.force.kinematics import DTYPE, POINT_FRAMES
from controllers.force.terms.base import TermInputs


class ArmClearance:
    """relu(d_min − ‖p_a − p_b‖)² for each `POINT_FRAMES` origin p_a of arm 0 against each
    p_b of arm 1, in the world (nine pairs) [m²]. Two arms only. Coincident points get no
    push (the norm's subgradient at 0), never a NaN."""

    names = ("clearance",)

    def __init__(self, weight: float, d_min_m: float) -> None:
        self.d_min_m = d_min_m
        # Rows pick p_a − p_b out of the points of arm 0, then those of arm 1.
        k = len(POINT_FRAMES)
        pairs = [(i, k + j) for i in range(k) for j in range(k)]
        diff = np.zeros((len(pairs), 2 * k))
        for row, (i, j) in enumerate(pairs):
            diff[row, i], diff[row, j] = 1.0, -1.0
        self._diff = torch.from_numpy(diff)
        self.weights = torch.full((len(pairs),), weight, dtype=DTYPE)
        self._weights_np = self.weights.numpy().reshape(k, k)

    def active(self, x: TermInputs) -> bool:
        arm_a, arm_b = x.world_points()
        return any(math.dist(a, b) < self.d_min_m for a in arm_a for b in arm_b)

    def __call__(self, x: TermInputs) -> torch.Tensor:
        gaps = self._diff @ x.points().view(2 * len(POINT_FRAMES), 3)
        dist = torch.linalg.vector_norm(gaps, dim=1)
        return (self.d_min_m - dist).clamp_min(0.0).square()

    def closed_form(self, x: TermInputs) -> tuple[np.ndarray, np.ndarray]:
        """relu(d_min − d)² per pair and its gradient: for gap g = p_a − p_b at distance d,
        ∂/∂g = −2·w·relu(d_min − d)·g/d, into arm 0 through J_a and arm 1 through −J_b."""
        points, jac = x.point_array(), x.jacobians()
        gaps = points[0][:, None, :] - points[1][None, :, :]  # (3 of arm 0, 3 of arm 1, xyz)
        dist = np.sqrt(np.square(gaps).sum(axis=2))
        short = np.maximum(self.d_min_m - dist, 0.0)
        unit = np.divide(gaps, dist[..., None], out=np.zeros_like(gaps), where=dist[..., None] > 0)
        pull = (-2.0 * self._weights_np * short)[..., None] * unit
        grad = np.stack((
            np.einsum("ijc,icq->q", pull, jac[0]), -np.einsum("ijc,jcq->q", pull, jac[1]),
        ))  # fmt: skip
        return np.square(short).ravel(), grad
