"""The TCP-floor term: keeps each arm's TCP a margin above the table plane."""

from __future__ import annotations

import numpy as np
import torch

from controllers.force.kinematics import DTYPE, TCP
from controllers.force.terms.base import TermInputs


class TcpFloor:
    """relu(z_floor + margin − z_tcp)² per arm: the TCP stays above the table plane [m²]."""

    names = ("floor",)

    def __init__(self, weight: float, floor_world_z_m: np.ndarray, margin_m: float) -> None:
        limit = np.asarray(floor_world_z_m, dtype=np.float64) + margin_m
        self.limit_m = limit.tolist()
        """Height under which the term pushes, per arm, world z [m]."""
        self._limit = torch.from_numpy(limit)
        self.weights = torch.full(limit.shape, weight, dtype=DTYPE)
        self._limit_np, self._weights_np = limit, self.weights.numpy()

    def active(self, x: TermInputs) -> bool:
        arms = zip(x.world_points(), self.limit_m, strict=True)
        return any(points[TCP][2] < z for points, z in arms)

    def __call__(self, x: TermInputs) -> torch.Tensor:
        z = x.points()[:, TCP, 2]
        return (self._limit - z).clamp_min(0.0).square()

    def closed_form(self, x: TermInputs) -> tuple[np.ndarray, np.ndarray]:
        """relu(limit − z)² and its gradient −2·w·relu(limit − z)·∂z/∂θ."""
        depth = np.maximum(self._limit_np - x.point_array()[:, TCP, 2], 0.0)
        slope = -2.0 * self._weights_np * depth
        return np.square(depth), slope[:, None] * x.jacobians()[:, TCP, 2, :]
