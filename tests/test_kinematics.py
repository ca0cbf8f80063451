"""DH kinematics: the shipped UR5e is UR's published table, the flange lies where the table
puts it at poses worked out by hand, the float walk is the textbook product, and the Jacobian
is ∂p/∂q."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from controllers.kinematics import DHChain
from sparkd.setup.config import Setup

joint_q = st.lists(st.floats(-2 * math.pi, 2 * math.pi), min_size=6, max_size=6).map(np.array)


def textbook(chain: DHChain, q: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    for i in range(6):
        ct, st_, ca, sa = (
            math.cos(q[i]),
            math.sin(q[i]),
            math.cos(chain.alpha[i]),
            math.sin(chain.alpha[i]),
        )
        t = t @ np.array(
            [
                [ct, -st_ * ca, st_ * sa, chain.a[i] * ct],
                [st_, ct * ca, -ct * sa, chain.a[i] * st_],
                [0.0, sa, ca, chain.d[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return t


@given(joint_q)
def test_flange_pose_is_the_dh_matrix_product(setup: Setup, q: np.ndarray) -> None:
    chain = DHChain(setup.robot)
    frames = chain.frames(q)
    assert np.allclose(frames[6], textbook(chain, q), atol=1e-12)
    tcp = frames[6, :3, 3] + frames[6, :3, 2] * setup.robot.tool.tcp_offset_m
    assert np.allclose(frames[7, :3, 3], tcp, atol=1e-12)


@given(joint_q)
def test_jacobian_matches_finite_differences(setup: Setup, q: np.ndarray) -> None:
    chain = DHChain(setup.robot)
    p, jac = chain.tcp_jacobian(q)
    assert np.allclose(p, chain.tcp_position(q))
    eps = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = eps
        numeric = (chain.tcp_position(q + dq) - chain.tcp_position(q - dq)) / (2 * eps)
        assert np.allclose(jac[:, j], numeric, atol=1e-7)


def test_home_pose_reaches_forward_and_points_down(setup: Setup) -> None:
    chain = DHChain(setup.robot)
    home = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
    f = chain.frames(home)
    # UR5e at home: the flange 0.3922 m + the wrists out along -x, tool pointing down.
    assert f[7, 0, 3] < -0.45 and np.allclose(f[7, :3, 2], [0, 0, -1], atol=1e-9)


# UR's published DH table of the UR5e (Universal Robots, "DH parameters for calculations of
# kinematics and dynamics"), written out here so that the setup file is checked against it.
UR5E_A_M = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0]
UR5E_D_M = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996]
UR5E_ALPHA_RAD = [math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0]


def test_the_shipped_ur5e_is_ur_s_published_dh_table(setup: Setup) -> None:
    chain = DHChain(setup.robot)
    assert np.allclose(chain.a, UR5E_A_M) and np.allclose(chain.d, UR5E_D_M)
    assert np.allclose(chain.alpha, UR5E_ALPHA_RAD)


def test_the_flange_at_known_poses_is_where_the_dh_table_puts_it(setup: Setup) -> None:
    """Two poses worked out by hand from the table: all joints at zero (the arm stretched out
    along -x, the flange facing -y) and upright (shoulder at -π/2, wrist 1 at -π/2)."""
    chain = DHChain(setup.robot)
    a2, a3 = UR5E_A_M[1], UR5E_A_M[2]
    d1, d4, d5, d6 = UR5E_D_M[0], UR5E_D_M[3], UR5E_D_M[4], UR5E_D_M[5]
    zero = chain.frames(np.zeros(6))[6]
    assert np.allclose(zero[:3, 3], [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-9)
    assert np.allclose(zero[:3, 2], [0.0, -1.0, 0.0], atol=1e-9)  # the tool axis
    up = np.array([0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0])
    upright = chain.frames(up)[6]
    assert np.allclose(upright[:3, 3], [0.0, -(d4 + d6), d1 - a2 - a3 + d5], atol=1e-9)


def test_a_walk_kept_for_its_angles_is_never_served_for_others(setup: Setup) -> None:
    """The chain keeps its last walks by the angles' bytes: the same angles give the same
    frames, and angles changed in place (the same array) are walked afresh."""
    shared, fresh = DHChain(setup.robot), DHChain(setup.robot)
    rng = np.random.default_rng(9)
    q = rng.uniform(-3, 3, 6)
    first = shared.walk(q)
    assert shared.walk(q.copy()) is first  # kept
    for _ in range(20):
        q[rng.integers(6)] += rng.uniform(-0.5, 0.5)  # in place
        assert shared.walk(q) == fresh._walk(q)
        other = rng.uniform(-3, 3, 6)
        assert shared.walk(other) == fresh._walk(other)
    assert len(shared._walked) <= 4
