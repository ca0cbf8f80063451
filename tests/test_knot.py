"""The knot check (`sim.knot`) against knots whose determinants are known, and the knot task's
rope (`sim.rope`): tied at the start, in the shape its scripted untying relies on."""

from __future__ import annotations

import numpy as np
import pytest

from sim.knot import closed_curve, crossings, determinant
from sim.rope import LAST_UNDER_T, centre_line, trefoil
from sim.scene_spec import Rope
from sim.task_spec import TaskSpec
from sparkd.setup.config import load_task


def _open(points: np.ndarray) -> np.ndarray:
    """A closed knot's points with a short stretch cut out: the rope it ties."""
    return points[5:-5]


def _curve(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.column_stack([x, y, z])


T = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
TREFOIL = _curve(np.sin(T) + 2 * np.sin(2 * T), np.cos(T) - 2 * np.cos(2 * T), -np.sin(3 * T))
FIGURE_EIGHT = _curve((2 + np.cos(2 * T)) * np.cos(3 * T), (2 + np.cos(2 * T)) * np.sin(3 * T),
                      np.sin(4 * T))  # fmt: skip


@pytest.mark.parametrize(
    ("name", "points", "expected"),
    [
        ("a straight rope", _curve(T, 0 * T, 0 * T), 1),
        # A loop that crosses itself once and a coil crossing itself twice tie nothing.
        ("a loop", _curve(np.cos(T) + 0.3 * T, np.sin(T), 0.1 * T), 1),
        ("a coil", _curve(np.cos(2 * T) + 0.2 * T, np.sin(2 * T), 0.1 * T), 1),
        # The trefoil's determinant is 3, its mirror image's too, the figure-eight's 5.
        ("an overhand knot", _open(TREFOIL), 3),
        ("its mirror image", _open(TREFOIL * [1, 1, -1]), 3),
        ("a figure-eight knot", _open(FIGURE_EIGHT), 5),
        # The trefoil with the strand at one crossing moved to the other side: no knot.
        ("a trefoil with one crossing changed",
         _open(TREFOIL + np.where(np.abs(T - 2.365)[:, None] < 0.3, [0, 0, 3.0], 0)), 1),
    ],
)  # fmt: skip
def test_the_determinant_of_known_knots(name: str, points: np.ndarray, expected: int) -> None:
    assert determinant(points) == expected, name


def test_a_turned_or_moved_knot_keeps_its_determinant() -> None:
    angle = 0.7
    turn = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                     [0, 0, 1]])  # fmt: skip
    assert determinant(_open(TREFOIL) @ turn.T * 0.02 + [0.3, -0.2, 0.8]) == 3


def test_the_knot_task_starts_tied_and_ends_short_just_past_its_last_crossing() -> None:
    (rope,) = load_task("knot").ropes
    nodes = centre_line(rope, 0.75)
    assert determinant(nodes) == 3
    step = np.linalg.norm(np.diff(nodes, axis=0), axis=1).mean()
    # Of the rope's own crossings (not the closure's), the last one along it is where it
    # passes under at LAST_UNDER_T: what the scripted untying pulls it back through.
    last_node = len(nodes) - 1
    found = [c for c in crossings(closed_curve(nodes)) if max(c) < last_node]
    assert len(found) == 3
    under, over = max(found, key=max)
    assert under > over
    k = int(under)
    at = nodes[k] + (under - k) * (nodes[k + 1] - nodes[k])
    assert np.linalg.norm(at[:2] - trefoil(rope, LAST_UNDER_T)) < 0.005
    # The short end lies 2–4 cm along the rope past it.
    assert 0.02 < (last_node - under) * step < 0.04


def test_the_rope_is_a_setting_with_bounds() -> None:
    with pytest.raises(ValueError, match="scale_m"):
        Rope(xy_m=(0.0, 0.5), scale_m=0.2)


def test_a_task_is_refused_an_untie_goal_for_a_rope_it_lacks() -> None:
    task = load_task("knot").model_dump()
    with pytest.raises(ValueError, match=r"goal.rope = 1, but the task has 1 rope"):
        TaskSpec.model_validate(task | {"goal": {"kind": "untied", "rope": 1}})
    with pytest.raises(ValueError, match="props or ropes"):
        TaskSpec.model_validate(task | {"ropes": []})
