"""Inverse kinematics against the forward kinematics: the closed form's every solution of a
random reachable pose, and the damped least-squares solver with joint limits and a posture."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from controllers.analytic_ik import is_ur_shaped, nearest, solutions
from controllers.inverse_kinematics import solve_pose
from controllers.joint_map import wrap_angle
from controllers.kinematics import DHChain
from sparkd.setup.config import Setup

angles = st.lists(st.floats(-math.pi, math.pi), min_size=6, max_size=6).map(np.array)


@pytest.fixture(scope="module")
def chain(setup: Setup) -> DHChain:
    return DHChain(setup.robot)


def _pose(chain: DHChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tcp = chain.frames(q)[7]
    return tcp[:3, 3], tcp[:3, :3]


def _conditioning(chain: DHChain, q: np.ndarray) -> float:
    """The pose Jacobian's smallest singular value at `q`."""
    frames = chain.frames(q)
    jac = np.vstack([chain.tcp_jacobian(q)[1], frames[:6, :3, 2].T])
    return float(np.linalg.svd(jac, compute_uv=False).min())


def _limits(setup: Setup) -> tuple[np.ndarray, np.ndarray]:
    return setup.robot.column("q_min_rad"), setup.robot.column("q_max_rad")


@given(q=angles)
def test_every_closed_form_solution_reaches_the_pose_and_one_is_the_arms_own(
    chain: DHChain, q: np.ndarray
) -> None:
    # Away from the singularities, where solutions merge or a joint is free: the wrist
    # (sin θ5 = 0), the straight elbow (sin θ3 = 0) and the wrist centre on the base's axis.
    assume(abs(math.sin(q[4])) > 1e-3 and abs(math.sin(q[2])) > 1e-3)
    position, rotation = _pose(chain, q)
    wrist = position - (chain.tcp_offset_m + chain.d[5]) * rotation[:, 2]
    assume(math.hypot(wrist[0], wrist[1]) > abs(chain.d[3]) + 1e-3)
    found = solutions(chain, position, rotation)
    assert 1 <= len(found) <= 8
    for x in found:
        reached, turned = _pose(chain, x)
        assert np.abs(reached - position).max() < 1e-9 and np.abs(turned - rotation).max() < 1e-9
    assert min(np.abs(wrap_angle(x - q)).max() for x in found) < 1e-6


def test_a_pose_out_of_reach_has_no_closed_form_solution(chain: DHChain) -> None:
    assert solutions(chain, np.array([2.0, 0.0, 0.5]), np.eye(3)) == []


def test_the_closed_form_refuses_an_arm_that_is_not_ur_shaped(setup: Setup) -> None:
    joints = [j.model_copy(update={"a_m": 0.05}) if k == 0 else j
              for k, j in enumerate(setup.robot.joints)]  # fmt: skip
    other = DHChain(setup.robot.model_copy(update={"joints": joints}))
    assert not is_ur_shaped(other)
    with pytest.raises(ValueError, match="UR-shaped"):
        solutions(other, np.array([0.3, 0.0, 0.3]), np.eye(3))


def test_nearest_takes_the_solution_closest_to_the_seed_within_the_limits(setup: Setup) -> None:
    low, high = _limits(setup)
    seed = np.zeros(6)
    near, far = np.full(6, 0.1), np.full(6, 1.0)
    assert np.array_equal(nearest([far, near], seed, low, high), near)
    # A turn away is the same pose: it is moved next to the seed.
    assert np.allclose(nearest([near + 2 * math.pi], seed, low, high), near)
    tight = np.full(6, 0.05)
    assert nearest([near, far], seed, -tight, tight) is None


@given(q=angles, offset=st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6).map(np.array))
def test_damped_least_squares_reaches_a_pose_from_a_seed_near_it(
    setup: Setup, chain: DHChain, q: np.ndarray, offset: np.ndarray
) -> None:
    # Target and seed well away from every singularity (a local solver's domain; near one the
    # closed form is the way): the Jacobian keeps its rank at both.
    assume(_conditioning(chain, q) > 0.02 and _conditioning(chain, q + offset) > 0.02)
    position, rotation = _pose(chain, q)
    low, high = _limits(setup)
    found = solve_pose(chain, q + offset, position, rotation, limits=(low, high))
    reached, turned = _pose(chain, found)
    assert np.abs(reached - position).max() < 1e-5 and np.abs(turned - rotation).max() < 1e-5
    assert np.all(found >= low) and np.all(found <= high)


def test_the_solver_keeps_to_joint_limits_it_is_given(setup: Setup, chain: DHChain) -> None:
    """A position the arm reaches with its shoulder turned: with the shoulder held within
    ±0.1 rad, the solver reaches it with the other joints instead, never past the limit."""
    start = np.array(setup.scene.arms[0].start_q_rad)
    goal, _ = _pose(chain, start + np.array([0.3, 0.2, -0.3, 0.0, 0.0, 0.0]))
    low, high = _limits(setup)
    low, high = low.copy(), high.copy()
    low[0], high[0] = start[0] - 0.1, start[0] + 0.1
    found = solve_pose(chain, start, goal, None, limits=(low, high))
    assert np.abs(_pose(chain, found)[0] - goal).max() < 1e-5
    assert low[0] - 1e-12 <= found[0] <= high[0] + 1e-12


def test_the_posture_pulls_a_position_only_solution_towards_it(
    setup: Setup, chain: DHChain
) -> None:
    """Three joints to spare for a position: the null-space term spends them on the posture,
    and the position is reached just as well."""
    rng = np.random.default_rng(7)
    posture = np.array(setup.scene.arms[0].start_q_rad)
    for _ in range(10):
        goal, _ = _pose(chain, posture + rng.uniform(-0.4, 0.4, 6))
        seed = posture + rng.uniform(-0.6, 0.6, 6)
        plain = solve_pose(chain, seed, goal, None)
        pulled = solve_pose(chain, seed, goal, None, posture_q=posture)
        assert np.abs(_pose(chain, pulled)[0] - goal).max() < 1e-5
        assert np.linalg.norm(pulled - posture) < np.linalg.norm(plain - posture)


def test_a_seed_outside_the_limits_is_refused(setup: Setup, chain: DHChain) -> None:
    low, high = _limits(setup)
    with pytest.raises(ValueError, match="outside the joint limits"):
        solve_pose(chain, high + 0.1, np.array([0.3, 0.0, 0.3]), None, limits=(low, high))
