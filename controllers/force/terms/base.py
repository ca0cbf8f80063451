"""What every term of the force controller's objective shares: the `Term` protocol, and the
`TermInputs` of one tick, which computes the arms' points once for all the terms."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import torch

from controllers.force.kinematics import POINT_FRAMES, TorchChain
from controllers.kinematics import DHChain, Point, Rotation


class TermInputs:
    """What the terms of one tick see. The world points are computed once, on first use: in
    floats by `DHChain` for `Term.active` and the closed forms (with their Jacobians), in torch
    (in the graph) for the autograd losses."""

    def __init__(
        self, theta: torch.Tensor, chain: TorchChain, dh: DHChain, bases: np.ndarray
    ) -> None:
        self.theta = theta
        """Joint angles, the graph's leaf [rad]. Shape (n, 6)."""
        self.q = theta.detach().numpy()
        """The same angles as numpy, a view of the leaf's storage [rad]. Shape (n, 6)."""
        self.chain = chain
        self.dh = dh
        self._bases = torch.from_numpy(bases)
        # per arm: cos yaw, sin yaw and the position of the base (a base only turns about z)
        self._placements = [
            (float(b[0, 0]), float(b[1, 0]), float(b[0, 3]), float(b[1, 3]), float(b[2, 3]))
            for b in bases
        ]
        self._yaw = np.array([(p[0], p[1]) for p in self._placements])
        """cos and sin of each base's yaw. Shape (n, 2)."""
        self._points: torch.Tensor | None = None
        self._world: list[list[Point]] | None = None
        self._walks: list[list[tuple[Rotation, Point]]] = []
        self._point_array: np.ndarray | None = None
        self._jacobians: np.ndarray | None = None
        self._base: tuple[np.ndarray, np.ndarray] | None = None

    def clear(self) -> None:
        """Forget the last tick's points."""
        self._points = self._world = self._point_array = self._jacobians = self._base = None

    def points(self) -> torch.Tensor:
        """The `POINT_FRAMES` of every arm in the world [m], in the graph. Shape (n, 3, 3)."""
        if self._points is None:
            self._points = self.chain.points(self.theta, self._bases)
        return self._points

    def world_points(self) -> list[list[Point]]:
        """The same points in floats, from `DHChain` outside the graph [m], per arm. A few
        dozen floats are faster in plain Python than through numpy calls."""
        if self._world is None:
            self._world, self._walks = [], []
            for q, (c, s, x, y, z) in zip(self.q, self._placements, strict=True):
                frames = self.dh.walk(q)
                self._walks.append(frames)
                self._world.append(
                    [
                        (c * px - s * py + x, s * px + c * py + y, pz + z)
                        for px, py, pz in (frames[f][1] for f in POINT_FRAMES)
                    ]
                )
        return self._world

    def point_array(self) -> np.ndarray:
        """`world_points` as one array [m]. Shape (n, 3, 3)."""
        if self._point_array is None:
            self._point_array = np.array(self.world_points())
        return self._point_array

    def base_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """The `POINT_FRAMES` origins [m], shape (n, 3 points, 3 xyz), and their Jacobians
        ∂p/∂θ [m/rad], shape (n, 3 points, 3 xyz, 6 joints), in each arm's base frame,
        outside the graph. Column j of a point p is z_j × (p − o_j), joint j + 1 turning about
        frame j's z axis at its origin (zero for a point on that axis, so no joint past a
        point moves it)."""
        if self._base is None:
            self.world_points()
            axes = np.array([[(r[2], r[5], r[8]) for r, _ in walk[:6]] for walk in self._walks])
            origins = np.array([[o for _, o in walk[:6]] for walk in self._walks])
            points = np.array([[walk[f][1] for f in POINT_FRAMES] for walk in self._walks])
            d = points[:, :, None, :] - origins[:, None, :, :]  # (n, 3, 6, 3)
            z = axes[:, None, :, :]
            jx = z[..., 1] * d[..., 2] - z[..., 2] * d[..., 1]
            jy = z[..., 2] * d[..., 0] - z[..., 0] * d[..., 2]
            jz = z[..., 0] * d[..., 1] - z[..., 1] * d[..., 0]
            self._base = points, np.stack((jx, jy, jz), axis=2)
        return self._base

    def jacobians(self) -> np.ndarray:
        """`base_kinematics`' Jacobians turned by each base's yaw into the world [m/rad].
        Shape (n, 3 points, 3 xyz, 6 joints)."""
        if self._jacobians is None:
            jx, jy, jz = np.moveaxis(self.base_kinematics()[1], 2, 0)
            c, s = self._yaw[:, 0, None, None], self._yaw[:, 1, None, None]
            self._jacobians = np.stack((c * jx - s * jy, s * jx + c * jy, jz), axis=2)
        return self._jacobians


class Term(Protocol):
    """One part of the objective: a new term is a new class, not a branch in an old one.

    A term returns its unweighted losses (an array; a term with several `names` has one row
    per name) and holds `weights` of the same shape, which the controller hands `vjp` as the
    output gradient: the objective is Σ weights·losses, and no weighting or summing node
    enters the graph. A hinge term that is slack everywhere has zero value and zero gradient;
    it says so in `active`, checked outside the graph (as mink's collision limits ignore
    pairs beyond their detection distance), and stays out of that tick's graph.
    """

    names: tuple[str, ...]
    """The names its losses are reported under, one per row."""
    weights: torch.Tensor
    """Weight of each loss. Shape that of the losses."""

    def active(self, x: TermInputs) -> bool:
        """Whether any loss can be non-zero this tick."""
        ...

    def __call__(self, x: TermInputs) -> torch.Tensor:
        """Unweighted losses, shape that of `weights`."""
        ...


@runtime_checkable
class AnalyticTerm(Term, Protocol):
    """A term that also gives its gradient in closed form, in numpy, outside the graph: the
    controller's default path (docs/architecture.md says why). Its torch losses stay the
    reference that the tests hold the closed form to."""

    def closed_form(self, x: TermInputs) -> tuple[np.ndarray, np.ndarray]:
        """The unweighted losses (as `__call__` gives them) and ∂(Σ weights·losses)/∂θ [per
        rad], shape (n, 6)."""
        ...
