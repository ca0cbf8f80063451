"""The paper's two terms, the torque target and the leader's pose, as one `Term`."""

from __future__ import annotations

import numpy as np
import torch

from controllers.force.kinematics import DTYPE
from controllers.force.terms.base import TermInputs


class JointTargets:
    """The paper's two terms: (θ − θ̂)² ("torque") and (θ − θ_spark)² ("follow") per joint
    [rad²], weighted M and 1 − M of their arm. The controller writes `targets` and `weights`
    before each tick."""

    names = ("torque", "follow")

    def __init__(self, n: int) -> None:
        self.targets = torch.zeros(2, n, 6, dtype=DTYPE)
        """θ̂ and θ_spark [rad], constants of the graph. Shape (2, n, 6)."""
        self.weights = torch.zeros(2, n, 6, dtype=DTYPE)
        """M and 1 − M of each arm, on every joint. Shape (2, n, 6)."""

    def active(self, x: TermInputs) -> bool:
        return True

    def __call__(self, x: TermInputs) -> torch.Tensor:
        return (x.theta - self.targets).square()

    def closed_form(self, x: TermInputs) -> tuple[np.ndarray, np.ndarray]:
        """The losses and the gradient 2·Σ weights·(θ − targets) (the targets are constants of
        the objective). Shapes (2, n, 6) and (n, 6)."""
        diff = x.q - self.targets.numpy()
        return np.square(diff), 2.0 * (self.weights.numpy() * diff).sum(axis=0)
