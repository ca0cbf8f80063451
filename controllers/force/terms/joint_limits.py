"""The joint-limit term: keeps every joint a margin inside its position limits."""

from __future__ import annotations

import numpy as np
import torch

from controllers.force.kinematics import DTYPE
from controllers.force.terms.base import TermInputs
from controllers.robot_model import RobotModel


class JointLimitMargin:
    """relu(|θ − mid| − (half_range − margin))² per joint: joints stay `margin` inside their
    position limits [rad²]."""

    names = ("joint_limits",)

    def __init__(self, weight: float, model: RobotModel, margin_rad: float, n: int) -> None:
        lo, hi = model.column("q_min_rad"), model.column("q_max_rad")
        self.mid = (lo + hi) / 2.0
        self.reach = (hi - lo) / 2.0 - margin_rad
        """Distance from the middle at which the term starts [rad]. Shape (6,)."""
        self._mid, self._reach = torch.from_numpy(self.mid), torch.from_numpy(self.reach)
        self.weights = torch.full((n, 6), weight, dtype=DTYPE)
        self._weights_np = self.weights.numpy()

    def active(self, x: TermInputs) -> bool:
        return bool((np.abs(x.q - self.mid) > self.reach).any())

    def __call__(self, x: TermInputs) -> torch.Tensor:
        return ((x.theta - self._mid).abs() - self._reach).clamp_min(0.0).square()

    def closed_form(self, x: TermInputs) -> tuple[np.ndarray, np.ndarray]:
        """relu(|θ − mid| − reach)² and its gradient 2·w·relu(…)·sign(θ − mid)."""
        off = x.q - self.mid
        over = np.maximum(np.abs(off) - self.reach, 0.0)
        return np.square(over), 2.0 * self._weights_np * over * np.sign(off)
