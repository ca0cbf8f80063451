"""Whether a rope is knotted, from its nodes alone: the determinant of the knot its centre line
makes once its ends are joined far above everything (1 for no knot, 3 for an overhand knot).
How and why: docs/trials.md, "The knot"."""

from __future__ import annotations

import numpy as np

CLOSURE_M = 5.0
"""How far out and up the ends are joined [m]: over everything, so the joining arc adds only
crossings over the rope, which cannot tie it."""


def closed_curve(nodes: np.ndarray) -> np.ndarray:
    """`nodes` (n, 3) [m] and two points far out above its ends: the closed polygon."""
    centre = nodes[:, :2].mean(axis=0)

    def far(point: np.ndarray) -> np.ndarray:
        out = point[:2] - centre
        out /= max(float(np.linalg.norm(out)), 1e-9)
        return np.array([*(centre + CLOSURE_M * out), CLOSURE_M])

    return np.vstack([nodes, far(nodes[-1]), far(nodes[0])])


def crossings(polygon: np.ndarray) -> list[tuple[float, float]]:
    """The crossings of the closed `polygon` (m, 3) seen from above, each as (where along it
    the lower strand passes, where the upper one does), in segments from node 0."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    d = (b - a)[:, :2]
    m = len(polygon)
    i, j = np.triu_indices(m, k=2)
    keep = ~((i == 0) & (j == m - 1))  # neighbours across the closure share a node
    i, j = i[keep], j[keep]
    w = a[j, :2] - a[i, :2]
    den = d[i, 0] * d[j, 1] - d[i, 1] * d[j, 0]
    ok = np.abs(den) > 1e-15
    den = np.where(ok, den, 1.0)
    u = (w[:, 0] * d[j, 1] - w[:, 1] * d[j, 0]) / den
    v = (w[:, 0] * d[i, 1] - w[:, 1] * d[i, 0]) / den
    hit = ok & (u >= 0) & (u < 1) & (v >= 0) & (v < 1)
    i, j, u, v = i[hit], j[hit], u[hit], v[hit]
    zi = a[i, 2] + u * (b[i, 2] - a[i, 2])
    zj = a[j, 2] + v * (b[j, 2] - a[j, 2])
    here, there = i + u, j + v
    lower_first = zi < zj
    return [(float(h), float(t)) if low else (float(t), float(h))
            for h, t, low in zip(here, there, lower_first, strict=True)]  # fmt: skip


def determinant(nodes: np.ndarray) -> int:
    """The knot determinant of `nodes` (n, 3) closed far above: |det| of the diagram's
    colouring matrix with a row and a column struck out."""
    found = crossings(closed_curve(np.asarray(nodes, dtype=np.float64)))
    n = len(found)
    if n < 3:  # no knot has fewer crossings
        return 1
    unders = np.sort([under for under, _ in found])

    def arc(position: float) -> int:
        """The arc (between two passes under) that `position` lies on."""
        return int(np.searchsorted(unders, position, side="right") - 1) % n

    matrix = np.zeros((n, n))
    for row, (under, over) in enumerate(found):
        leaving = arc(under)
        matrix[row, arc(over)] += 2.0
        matrix[row, leaving] -= 1.0
        matrix[row, (leaving - 1) % n] -= 1.0
    return round(abs(float(np.linalg.det(matrix[1:, 1:]))))
