"""The force controller: autograd equals the closed form, the presets reproduce SPARK's two
published controllers, the torque term backs out of contact, and each extra term pushes the
right way through the torch kinematics."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from controllers.force import PRESET_NAMES, PRESETS, ForceParams
from controllers.force.autograd import AUTOGRAD_ENGINE, vjp
from controllers.force.closed_form import closed_form, deadband
from controllers.force.contact_force import estimate_tcp_force
from controllers.force.controller import TERM_NAMES, ForceController
from controllers.force.kinematics import POINT_FRAMES, TorchChain, base_transform
from controllers.force.terms import TermInputs
from controllers.kinematics import DHChain
from sparkd.setup.config import ForceConfig, Setup
from tests.support.examples import examples

DT = 0.002
NO_EXTRAS = {"floor_weight": 0.0, "clearance_weight": 0.0, "joint_limit_weight": 0.0}
PAPER_TERM_VARIANTS = {
    "paper": PRESETS["paper"],
    "spark-repo": PRESETS["spark-repo"],
    "spark-site": PRESETS["spark-site"],
    "sparkd-torque paper terms": PRESETS["sparkd-torque"].model_copy(update=NO_EXTRAS),
    "paper deadband normalised flipped": PRESETS["paper"].model_copy(
        update={
            "tau_min_nm": 5.0,
            "m_ceiling": 0.8,
            "torque_deadband_nm": 3.0,
            "per_joint_normalised": True,
            "torque_sign": -1.0,
        }
    ),
}

angles = st.floats(-2 * math.pi, 2 * math.pi)
torques = st.floats(-120.0, 120.0)
joints2 = st.lists(angles, min_size=12, max_size=12).map(lambda v: np.reshape(v, (2, 6)))
torque2 = st.lists(torques, min_size=12, max_size=12).map(lambda v: np.reshape(v, (2, 6)))
force2 = st.lists(st.floats(-60.0, 60.0), min_size=6, max_size=6).map(
    lambda v: np.reshape(v, (2, 3))
)
offsets2 = st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12).map(
    lambda v: np.reshape(v, (2, 6))
)


def scene(setup: Setup) -> tuple[list[tuple[list[float], float]], list[float]]:
    """Bases and floor heights of the default setup, as the daemon builds them."""
    arms = setup.scene.arms
    top = setup.scene.table.top_z_m
    return [(a.base_pos_m, a.base_yaw_rad) for a in arms], [top - a.base_pos_m[2] for a in arms]


def make(setup: Setup, params: ForceParams, bases=None, floor=None, **kw) -> ForceController:
    default_bases, default_floor = scene(setup)
    return ForceController(
        params,
        setup.robot,
        default_bases if bases is None else bases,
        default_floor if floor is None else floor,
        **kw,
    )


def home(setup: Setup) -> np.ndarray:
    return np.array([a.start_q_rad for a in setup.scene.arms])


@pytest.fixture(scope="module")
def paper_term_controllers(setup: Setup) -> dict[str, ForceController]:
    return {name: make(setup, p, graph_always=True) for name, p in PAPER_TERM_VARIANTS.items()}


@pytest.fixture(scope="module")
def capacity(setup: Setup) -> np.ndarray:
    return setup.robot.column("torque_max_nm")


# --- the paper terms --------------------------------------------------------------------------


@settings(max_examples=examples(150), deadline=None)
@given(st.sampled_from(sorted(PAPER_TERM_VARIANTS)), joints2, joints2, torque2)
def test_autograd_equals_closed_form(
    paper_term_controllers, capacity, variant, q, q_leader, tau
) -> None:
    controller = paper_term_controllers[variant]
    controller.reset()  # after a reset the low-pass takes the sample as it is
    out = controller.step(q_leader, q, tau, DT)
    expected = closed_form(controller.params, q_leader, q, tau, capacity)
    np.testing.assert_allclose(out.qd, expected, rtol=0, atol=1e-9)


@settings(max_examples=examples(100), deadline=None)
@given(st.sampled_from(sorted(PRESETS)), joints2, joints2, torque2, force2)
def test_every_preset_s_closed_forms_equal_its_autograd_graph(
    setup, preset, q, q_leader, tau, force
) -> None:
    shortcut, graph = make(setup, PRESETS[preset]), make(setup, PRESETS[preset], graph_always=True)
    a, b = shortcut.step(q_leader, q, tau, DT, force), graph.step(q_leader, q, tau, DT, force)
    np.testing.assert_allclose(a.qd, b.qd, rtol=0, atol=1e-12)
    assert a.terms == pytest.approx(b.terms, rel=1e-12, abs=1e-15)


def test_no_tick_builds_a_graph_even_with_every_term_active(setup, monkeypatch) -> None:
    controller, q = crowded(setup)
    monkeypatch.setattr(controller, "_graph", None)  # a graph built now would fail the step
    out = controller.step(q, q, np.zeros((2, 6)), DT)
    assert np.isfinite(out.qd).all() and out.terms["floor"] > 0 and out.terms["clearance"] > 0


def test_closed_form_is_the_gradient_of_the_loss_by_finite_differences(capacity) -> None:
    """Checks the factor 2: qd = −s·∂loss/∂θ with the loss written out in numpy."""
    p = PRESETS["paper"]
    rng = np.random.default_rng(3)
    q, q_leader, tau = (
        rng.uniform(-2, 2, (2, 6)),
        rng.uniform(-2, 2, (2, 6)),
        rng.normal(0, 30, (2, 6)),
    )
    m = np.minimum(np.abs(tau).max(axis=1) / p.tau_max_nm, 1.0)[:, None]
    hat = q - p.a_rad_per_nm * tau
    spark = q + (q_leader - q + math.pi) % (2 * math.pi) - math.pi

    def loss(theta: np.ndarray) -> float:
        return float((m * (theta - hat) ** 2 + (1 - m) * (theta - spark) ** 2).sum())

    eps = 1e-6
    grad = np.zeros((2, 6))
    for idx in np.ndindex(2, 6):
        dq = np.zeros((2, 6))
        dq[idx] = eps
        grad[idx] = (loss(q + dq) - loss(q - dq)) / (2 * eps)
    np.testing.assert_allclose(
        closed_form(p, q_leader, q, tau, capacity), -p.s_1_s * grad, atol=1e-7
    )


def test_direct_engine_matches_torch_autograd_grad(setup: Setup) -> None:
    rng = np.random.default_rng(7)
    fast = make(setup, PRESETS["sparkd-torque"], graph_always=True)
    public = make(setup, PRESETS["sparkd-torque"], direct_engine=False, graph_always=True)
    for _ in range(20):
        q = home(setup) + rng.normal(0, 0.5, (2, 6))
        args = (q + rng.normal(0, 0.3, (2, 6)), q, rng.normal(0, 40, (2, 6)), DT)
        a, b = fast.step(*args), public.step(*args)
        np.testing.assert_array_equal(a.qd, b.qd)
        assert a.terms == b.terms


def test_the_autograd_engine_reach_works_on_the_installed_torch() -> None:
    """`controllers.force.autograd` calls torch's private engine: it must still be there, give
    what the public `torch.autograd.grad` gives, and free the graph as that does."""
    assert AUTOGRAD_ENGINE is not None, f"torch {torch.__version__} has no _execution_engine"
    theta = torch.linspace(-1, 1, 12, dtype=torch.float64).reshape(2, 6).requires_grad_()
    w1, w2 = torch.rand(2, 6, dtype=torch.float64), torch.rand(2, dtype=torch.float64)

    def graph():
        return (theta.sin() * theta, theta.square().sum(dim=1))

    expected = torch.autograd.grad(graph(), theta, (w1, w2))[0]
    outputs = graph()
    assert torch.equal(vjp(outputs, theta, (w1, w2), engine=AUTOGRAD_ENGINE), expected)
    with pytest.raises(RuntimeError):  # the graph is freed, as torch.autograd.grad frees it
        torch.autograd.grad(outputs, theta, (w1, w2))
    assert torch.equal(vjp(graph(), theta, (w1, w2)), expected)
    assert torch.equal(vjp(graph(), theta, (w1, w2), engine=None), expected)
    assert theta.grad is None  # a vector-Jacobian product, not a backward into .grad


def test_reported_paper_terms_are_the_weighted_losses(setup: Setup) -> None:
    p = PRESETS["paper"]
    rng = np.random.default_rng(11)
    q, q_leader, tau = (
        home(setup),
        home(setup) + rng.normal(0, 0.2, (2, 6)),
        rng.normal(0, 20, (2, 6)),
    )
    out = make(setup, p).step(q_leader, q, tau, DT)
    m = np.minimum(np.abs(tau).max(axis=1) / 70.0, 1.0)
    assert out.terms["torque"] == pytest.approx(
        float((m * ((p.a_rad_per_nm * tau) ** 2).sum(axis=1)).sum()), rel=1e-12
    )
    assert out.terms["follow"] == pytest.approx(
        float(((1 - m) * ((q_leader - q) ** 2).sum(axis=1)).sum()), rel=1e-12
    )
    assert set(out.terms) == set(TERM_NAMES)
    assert out.terms["floor"] == out.terms["clearance"] == out.terms["joint_limits"] == 0.0
    np.testing.assert_allclose(out.m, m)
    np.testing.assert_allclose(out.tau_peak, np.abs(tau).max(axis=1))


@pytest.mark.parametrize(
    ("preset", "ceiling"),
    [("paper", 1.0), ("spark-repo", 0.99), ("spark-site", 1.0), ("sparkd-torque", 0.95)],
)
def test_m_saturates_at_its_ceiling(setup: Setup, preset: str, ceiling: float) -> None:
    tau = np.full((2, 6), 1e4)
    tau[1] *= -1
    out = make(setup, PRESETS[preset]).step(home(setup), home(setup), tau, DT)
    np.testing.assert_array_equal(out.m, [ceiling, ceiling])


def test_paper_m_is_max_torque_over_tau_max(setup: Setup) -> None:
    tau = np.zeros((2, 6))
    tau[0, 3], tau[1, 1] = -35.0, 14.0
    out = make(setup, PRESETS["paper"]).step(home(setup), home(setup), tau, DT)
    np.testing.assert_allclose(out.m, [0.5, 0.2], atol=1e-15)


def test_per_joint_normalisation_weighs_wrists_by_capacity(setup: Setup) -> None:
    tau = np.zeros((2, 6))
    tau[0, 4] = 28.0 * 30.0 / 150.0  # a 28 N·m wrist at a fifth of its capacity
    tau[1, 1] = 30.0  # a 150 N·m shoulder at a fifth of its capacity
    out = make(setup, PRESETS["sparkd-torque"]).step(home(setup), home(setup), tau, DT)
    np.testing.assert_allclose(out.m, [(30 - 10) / 50] * 2, atol=1e-12)


@pytest.mark.parametrize(
    ("preset", "tau_nm"), [("spark-repo", 11.9), ("spark-site", 4.9), ("sparkd-torque", 1.0)]
)
def test_torque_below_tau_min_gives_the_pure_follower(
    setup: Setup, preset: str, tau_nm: float
) -> None:
    rng = np.random.default_rng(5)
    q = home(setup)
    q_leader = q + rng.uniform(-4, 4, (2, 6))
    tau = tau_nm * np.sign(rng.normal(size=(2, 6)))
    p = PRESETS[preset]  # sparkd with its extra terms on: none is near its limit at home
    out = make(setup, p).step(q_leader, q, tau, DT)
    np.testing.assert_array_equal(out.m, [0.0, 0.0])
    wrapped = (q_leader - q + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(out.qd, 2 * p.s_1_s * wrapped, rtol=0, atol=1e-12)


def test_torque_within_the_deadband_only_scales_the_follower(setup: Setup) -> None:
    p = PRESETS["paper"].model_copy(update={"torque_deadband_nm": 20.0})
    q, tau = home(setup), np.full((2, 6), 14.0)
    q_leader = q + 0.3
    out = make(setup, p).step(q_leader, q, tau, DT)
    np.testing.assert_allclose(out.m, [0.2, 0.2])
    np.testing.assert_allclose(out.qd, 2 * p.s_1_s * 0.8 * 0.3, rtol=0, atol=1e-12)
    assert out.terms["torque"] == 0.0


# --- the published versions -------------------------------------------------------------------


def dz(tau: np.ndarray, width: float) -> np.ndarray:
    return np.sign(tau) * np.maximum(np.abs(tau) - width, 0.0)


@settings(max_examples=examples(60), deadline=None)
@given(joints2, offsets2, torque2)
def test_spark_repo_is_a_torque_scheduled_p_follower(setup: Setup, q, offset, tau) -> None:
    controller = make(setup, PRESETS["spark-repo"])
    q_leader = q + offset
    m = np.clip((np.abs(tau).max(axis=1) - 12.0) / (40.0 - 12.0), 0.0, 0.99)[:, None]
    out = controller.step(q_leader, q, tau, DT)
    np.testing.assert_allclose(out.qd, (1 - m) * 4.0 * (q_leader - q), rtol=0, atol=1e-12)
    # no torque effect: the opposite torque, or the torques shuffled, command the same speed
    np.testing.assert_array_equal(controller.step(q_leader, q, -tau, DT).qd, out.qd)
    np.testing.assert_array_equal(controller.step(q_leader, q, tau[:, ::-1], DT).qd, out.qd)


@settings(max_examples=examples(60), deadline=None)
@given(joints2, offsets2, torque2)
def test_spark_site_adds_its_tiny_admittance(setup: Setup, q, offset, tau) -> None:
    q_leader = q + offset
    m = np.clip((np.abs(tau).max(axis=1) - 8.0) / (60.0 - 8.0), 0.0, 1.0)[:, None]
    expected = (1 - m) * 4.0 * (q_leader - q) + m * 2e-4 * dz(tau, 5.0)
    out = make(setup, PRESETS["spark-site"]).step(q_leader, q, tau, DT)
    np.testing.assert_allclose(out.qd, expected, rtol=0, atol=1e-12)


def test_spark_site_torque_term_moves_along_tau(setup: Setup) -> None:
    """The published sign, reproduced: with sparkd's convention that is into the contact."""
    tau = np.array([[0.0, 30.0, -30.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 10.0, 0.0, 0.0]])
    out = make(setup, PRESETS["spark-site"]).step(home(setup), home(setup), tau, DT)
    assert (out.qd * tau).sum(axis=1)[0] > 0
    assert out.qd[0, 1] == pytest.approx((22 / 52) * 2e-4 * 25.0, rel=1e-12)  # 25 N·m over dz


# --- torque direction -------------------------------------------------------------------------


@settings(max_examples=examples(60), deadline=None)
@given(joints2, torque2.filter(lambda t: (np.abs(t).max(axis=1) > 0.5).all()))
def test_paper_torque_term_backs_out_of_contact(setup: Setup, q, tau) -> None:
    out = make(setup, PRESETS["paper"]).step(q, q, tau, DT)  # θ_spark = θ
    assert ((out.qd * tau).sum(axis=1) < 0).all()
    flipped = PRESETS["paper"].model_copy(update={"torque_sign": -1.0})
    assert ((make(setup, flipped).step(q, q, tau, DT).qd * tau).sum(axis=1) > 0).all()


def test_sparkd_torque_term_backs_out_of_contact(setup: Setup) -> None:
    tau = np.zeros((2, 6))
    tau[0, 1], tau[0, 2], tau[1, 3] = 40.0, -25.0, 8.0
    out = make(setup, PRESETS["sparkd-torque"]).step(home(setup), home(setup), tau, DT)
    assert ((out.qd * tau).sum(axis=1) < 0).all()
    assert out.qd[0, 0] == 0.0  # only joints over the deadband move


# --- the contact-force budget (newtons at the TCP) ----------------------------------------------

BUDGET = PRESETS["sparkd"]
ESTIMATED = BUDGET.model_copy(update={"force_source": "joint_torque", "torque_lowpass_s": 0.0})


def poses(setup: Setup, count: int, seed: int) -> list[np.ndarray]:
    """Arm poses around home, far from singularities, both arms."""
    rng = np.random.default_rng(seed)
    return [home(setup) + rng.uniform(-0.4, 0.4, (2, 6)) for _ in range(count)]


def tcp_jacobians(setup: Setup, q: np.ndarray) -> np.ndarray:
    chain = DHChain(setup.robot)
    return np.stack([chain.tcp_jacobian(arm)[1] for arm in q])


def test_m_follows_the_tcp_force_in_newtons_whatever_the_pose(setup: Setup) -> None:
    """12 N on the tool gives M = (12 − 5)/(20 − 5) in every pose, read off the F/T sensor or
    estimated from the joint torques it causes; the torque form's M moves with the pose (for
    48 N, where its ramp is on)."""
    force = np.array([[0.0, 0.0, 12.0], [7.2, -9.6, 0.0]])  # both 12 N
    torque_m = []
    for q in poses(setup, 6, seed=11):
        tau = -np.einsum("aij,ai->aj", tcp_jacobians(setup, q), force)  # τ = −Jᵀ·F
        for params, ft in ((BUDGET, force), (ESTIMATED, None)):
            out = make(setup, params).step(q, q, tau, DT, ft)
            np.testing.assert_allclose(out.m, [7.0 / 15.0] * 2, atol=2e-3)
            np.testing.assert_allclose(out.force_n, [12.0, 12.0], rtol=3e-3)
        # 48 N through the torque form: its M depends on the pose
        torque_m.append(make(setup, PRESETS["sparkd-torque"]).step(q, q, 4 * tau, DT).m)
    assert np.ptp(np.array(torque_m), axis=0).min() > 0.05


def test_the_estimate_inverts_the_jacobian_transpose(setup: Setup) -> None:
    rng = np.random.default_rng(4)
    for q in poses(setup, 5, seed=12):
        force = rng.uniform(-40, 40, (2, 3))
        jac = tcp_jacobians(setup, q)
        tau = -np.einsum("aij,ai->aj", jac, force)
        # the damping λ biases it by well under 1 %
        np.testing.assert_allclose(estimate_tcp_force(jac, tau), force, rtol=0.01, atol=0.05)


def test_the_arm_yields_along_the_force_and_follows_without_one(setup: Setup) -> None:
    controller = make(setup, BUDGET.model_copy(update={"torque_lowpass_s": 0.0}))
    for q in poses(setup, 5, seed=13):
        force = np.array([[0.0, 0.0, 18.0], [10.0, 10.0, -5.0]])
        out = controller.step(q, q, np.zeros((2, 6)), DT, force)
        tcp_speed = np.einsum("aij,aj->ai", tcp_jacobians(setup, q), out.qd)
        cosine = (tcp_speed * force).sum(axis=1) / (
            np.linalg.norm(tcp_speed, axis=1) * np.linalg.norm(force, axis=1)
        )
        assert (cosine > 0.99).all()  # the TCP moves along the force it feels
        under = controller.step(q + 0.1, q, np.zeros((2, 6)), DT, np.full((2, 3), 0.5))
        np.testing.assert_array_equal(under.m, [0.0, 0.0])  # under 5 N: the pure follower
        np.testing.assert_allclose(under.qd, 2 * BUDGET.s_1_s * 0.1, rtol=1e-12)


def test_near_the_table_the_tcp_approaches_it_slowly_and_moves_freely_otherwise(
    setup: Setup,
) -> None:
    q = home(setup)
    chain = DHChain(setup.robot)
    down = np.stack([chain.tcp_jacobian(arm)[1] for arm in q])[:, 2]  # ∂z/∂θ per arm
    leader = q - 0.3 * down / np.linalg.norm(down, axis=1, keepdims=True)  # far below
    tcp_z = [chain.tcp_position(arm)[2] for arm in q]
    near = make(setup, BUDGET, floor=[tcp_z[0] - 0.02, tcp_z[1] - 0.5])  # arm 0 2 cm over it
    out = near.step(leader, q, np.zeros((2, 6)), DT, np.zeros((2, 3)))
    vz = (down * out.qd).sum(axis=1)
    assert vz[0] == pytest.approx(-BUDGET.approach_speed_m_s, rel=1e-9)  # capped
    assert vz[1] < -5 * BUDGET.approach_speed_m_s  # 50 cm over the table: not capped
    sideways = out.qd[0] - (vz[0] / (down[0] @ down[0])) * down[0]
    free = make(setup, BUDGET, floor=[-1.0, -1.0]).step(leader, q, np.zeros((2, 6)), DT,
                                                        np.zeros((2, 3))).qd[0]  # fmt: skip
    np.testing.assert_allclose(  # only the vertical part was changed
        sideways, free - ((down[0] @ free) / (down[0] @ down[0])) * down[0], atol=1e-9
    )


def test_near_the_table_the_tcp_moves_no_faster_than_the_zone_speed(setup: Setup) -> None:
    q = home(setup)
    chain = DHChain(setup.robot)
    tcp_z = [chain.tcp_position(arm)[2] for arm in q]
    near = make(setup, BUDGET, floor=[tcp_z[0] - 0.02, tcp_z[1] - 0.5])  # arm 0 2 cm over it
    out = near.step(q + 0.3, q, np.zeros((2, 6)), DT, np.zeros((2, 3)))  # a leader far away
    speeds = np.linalg.norm(np.einsum("aij,aj->ai", tcp_jacobians(setup, q), out.qd), axis=1)
    assert speeds[0] == pytest.approx(BUDGET.zone_speed_m_s, rel=1e-9)
    assert speeds[1] > 5 * BUDGET.zone_speed_m_s


def test_the_budget_needs_the_ft_force_or_reads_the_torques(setup: Setup) -> None:
    q = home(setup)
    with pytest.raises(ValueError, match=r"F/T force must be \(2, 3\)"):
        make(setup, BUDGET).step(q, q, np.zeros((2, 6)), DT)
    assert not BUDGET.needs_joint_torque and ESTIMATED.needs_joint_torque
    assert PRESETS["paper"].needs_joint_torque
    nan = np.array([[0.0, 0.0, np.nan], [0.0, 0.0, 3.0]])
    out = make(setup, BUDGET).step(q + 0.1, q, np.zeros((2, 6)), DT, nan)
    assert np.isnan(out.qd[0]).all() and np.isfinite(out.qd[1]).all()


# --- torch kinematics -------------------------------------------------------------------------


@settings(max_examples=examples(40), deadline=None)
@given(st.lists(angles, min_size=18, max_size=18).map(lambda v: np.reshape(v, (3, 6))))
def test_torch_fk_matches_dh_chain(setup: Setup, q: np.ndarray) -> None:
    chain, fk = DHChain(setup.robot), TorchChain(setup.robot)
    points = fk.points(torch.from_numpy(q)).numpy()
    for k in range(3):
        frames = chain.frames(q[k])
        for i, frame in enumerate(POINT_FRAMES):  # wrist, flange, TCP
            np.testing.assert_allclose(points[k, i], frames[frame, :3, 3], rtol=0, atol=1e-12)
    base = np.stack([base_transform((0.4 * k, -0.2, 0.75), 0.7 * k - 1.0) for k in range(3)])
    world = fk.points(torch.from_numpy(q), torch.from_numpy(base)).numpy()
    local = np.concatenate([points, np.ones((3, len(POINT_FRAMES), 1))], axis=2)
    np.testing.assert_allclose(world, np.einsum("kij,kpj->kpi", base, local)[..., :3], atol=1e-12)


# --- extra terms ------------------------------------------------------------------------------


def only(term: str) -> ForceParams:
    weights = {"floor": "floor_weight", "clearance": "clearance_weight"}
    keep = weights.get(term, "joint_limit_weight")
    return PRESETS["sparkd-torque"].model_copy(
        update={k: v for k, v in NO_EXTRAS.items() if k != keep}
    )


def crowded(setup: Setup, **options: bool) -> tuple[ForceController, np.ndarray]:
    """The sparkd controller with the arms 10 cm apart, the floor plane at the TCPs and the
    pans 0.2 rad past their margin: every extra term active at the pose returned."""
    q = home(setup)
    q[:, 0] = 2 * math.pi - 0.1
    tcp_z = DHChain(setup.robot).tcp_position(q[0])[2]
    yaw = setup.scene.arms[0].base_yaw_rad
    bases = [((-0.05, 0.0, 0.75), yaw), ((0.05, 0.0, 0.75), yaw)]
    return make(setup, PRESETS["sparkd-torque"], bases=bases, floor=[tcp_z, tcp_z], **options), q


@pytest.fixture(scope="module")
def lean_and_full(setup: Setup) -> tuple[ForceController, ForceController, np.ndarray]:
    """The crowded controller (closed forms, slack terms left out), and one that builds every
    term into every tick's torch graph (the reference)."""
    lean, q = crowded(setup)
    full, _ = crowded(setup, graph_always=True)
    for term in full.terms:
        term.active = lambda x: True  # type: ignore[method-assign]
    return lean, full, q


@settings(max_examples=examples(60), deadline=None)
@given(
    st.lists(st.floats(-0.3, 0.3), min_size=12, max_size=12).map(lambda v: np.reshape(v, (2, 6)))
)
def test_the_closed_forms_equal_autograd_with_the_terms_on_and_off(lean_and_full, dq) -> None:
    lean, full, q0 = lean_and_full
    q = q0 + dq  # the terms switch on and off across these poses
    tau = np.full((2, 6), 7.0)
    a, b = lean.step(q + 0.1, q, tau, DT), full.step(q + 0.1, q, tau, DT)
    np.testing.assert_allclose(a.qd, b.qd, rtol=0, atol=1e-9)
    assert a.terms == pytest.approx(b.terms, rel=1e-9, abs=1e-15)


@settings(max_examples=examples(100), deadline=None)
@given(joints2)
def test_the_points_jacobians_are_their_finite_differences(setup: Setup, q) -> None:
    bases, _ = scene(setup)
    transforms = np.stack([base_transform(pos, yaw) for pos, yaw in bases])
    theta = torch.zeros(2, 6, dtype=torch.float64)
    x = TermInputs(theta, TorchChain(setup.robot), DHChain(setup.robot), transforms)

    def at(theta: np.ndarray) -> np.ndarray:
        x.q[...] = theta
        x.clear()
        return x.point_array().copy()

    at(q)
    jac = x.jacobians().copy()
    eps = 1e-6
    for arm, joint in np.ndindex(2, 6):
        dq = np.zeros((2, 6))
        dq[arm, joint] = eps
        numeric = (at(q + dq) - at(q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[arm, :, :, joint], numeric[arm], atol=1e-7)
        assert not numeric[1 - arm].any()  # one arm's joints never move the other's points


def test_a_term_with_no_closed_form_goes_through_autograd(setup: Setup) -> None:
    controller, q = crowded(setup)
    reference, _ = crowded(setup, graph_always=True)
    del controller._closed[len(controller.terms) - 1]  # the joint-limit term: autograd only
    tau = np.full((2, 6), 7.0)
    a, b = controller.step(q + 0.1, q, tau, DT), reference.step(q + 0.1, q, tau, DT)
    assert a.terms["joint_limits"] > 0
    np.testing.assert_allclose(a.qd, b.qd, rtol=0, atol=1e-9)


def test_every_term_is_active_when_crowded(setup: Setup) -> None:
    controller, q = crowded(setup)
    out = controller.step(q, q, np.zeros((2, 6)), DT)
    assert out.terms["floor"] > 0 and out.terms["clearance"] > 0 and out.terms["joint_limits"] > 0


def test_extra_terms_are_zero_far_from_their_limits(setup: Setup) -> None:
    q = home(setup)  # TCPs 34 cm over the table, 80 cm apart, joints far from ±2π
    out = make(setup, PRESETS["sparkd-torque"]).step(q, q, np.zeros((2, 6)), DT)
    assert out.terms["floor"] == out.terms["clearance"] == out.terms["joint_limits"] == 0.0
    np.testing.assert_array_equal(out.qd, np.zeros((2, 6)))


def test_floor_term_raises_the_tcp(setup: Setup) -> None:
    p = only("floor")
    q = home(setup)
    chain = DHChain(setup.robot)
    tcp, jac = chain.tcp_jacobian(q[0])
    floor = tcp[2] - 0.005  # TCP 5 mm over the floor: 15 mm into the 20 mm margin
    out = make(setup, p, floor=[floor, floor]).step(q, q, np.zeros((2, 6)), DT)
    depth = p.floor_margin_m - 0.005
    assert out.terms["floor"] == pytest.approx(2 * p.floor_weight * depth**2, rel=1e-9)
    for k in range(2):
        assert jac[2] @ out.qd[k] > 0
        # qd = −s·∇(w·δ²) = 2·s·w·δ·∂z/∂θ: the gradient went through the torch kinematics
        np.testing.assert_allclose(
            out.qd[k], 2 * p.s_1_s * p.floor_weight * depth * jac[2], atol=1e-9
        )


def test_clearance_term_pushes_the_arms_apart(setup: Setup) -> None:
    p = only("clearance")
    q = np.stack([home(setup)[0]] * 2)
    gap = np.array([0.10, 0.02, 0.0])  # the same pose 10 cm apart: wrists and TCPs too close
    bases = [((0.0, 0.0, 0.0), 0.0), (tuple(gap), 0.0)]
    out = make(setup, p, bases=bases, floor=[-1.0, -1.0]).step(q, q, np.zeros((2, 6)), DT)
    chain = DHChain(setup.robot)
    frames = chain.frames(q[0])
    points = [frames[f, :3, 3] for f in POINT_FRAMES]
    dists = [np.linalg.norm(b + gap - a) for a in points for b in points]
    expected = p.clearance_weight * sum(max(0.15 - d, 0.0) ** 2 for d in dists)
    assert out.terms["clearance"] == pytest.approx(expected, rel=1e-9)
    d = float(np.linalg.norm(gap))
    _, jac = chain.tcp_jacobian(q[0])
    u = gap / d  # from arm 0's TCP to arm 1's (both bases unrotated)
    assert u @ (jac @ out.qd[1] - jac @ out.qd[0]) > 0
    far = make(setup, p, bases=[((0.0, 0.0, 0.0), 0.0), ((0.5, 0.0, 0.0), 0.0)], floor=[-1.0, -1.0])
    assert far.step(q, q, np.zeros((2, 6)), DT).terms["clearance"] == 0.0


def test_clearance_needs_two_arms(setup: Setup) -> None:
    controller = make(setup, PRESETS["sparkd-torque"], bases=[((0.0, 0.0, 0.75), 0.0)], floor=[0.0])
    assert "clearance" not in {name for t in controller.terms for name in t.names}
    out = controller.step(home(setup)[:1], home(setup)[:1], np.zeros((1, 6)), DT)
    assert out.qd.shape == (1, 6) and out.terms["clearance"] == 0.0


def test_joint_limit_term_pushes_back_toward_the_middle(setup: Setup) -> None:
    p = only("joint_limits")
    q = home(setup)
    q[0, 0] = 2 * math.pi - 0.1  # 0.2 rad past the 0.3 rad margin
    q[1, 5] = -2 * math.pi + 0.25  # 0.05 rad past it on the other side
    out = make(setup, p).step(q, q, np.zeros((2, 6)), DT)
    gain = 2 * p.s_1_s * p.joint_limit_weight
    expected = np.zeros((2, 6))
    expected[0, 0], expected[1, 5] = -gain * 0.2, gain * 0.05
    np.testing.assert_allclose(out.qd, expected, rtol=0, atol=1e-9)
    assert out.terms["joint_limits"] == pytest.approx(p.joint_limit_weight * (0.2**2 + 0.05**2))


# --- torque low-pass, reset and bad input -----------------------------------------------------


def test_torque_lowpass_and_reset(setup: Setup) -> None:
    controller = make(setup, PRESETS["sparkd-torque"])  # 10 ms time constant
    q = home(setup)
    first, second = np.full((2, 6), 2.0), np.full((2, 6), 50.0)
    assert controller.step(q, q, first, DT).tau_peak.tolist() == [2.0, 2.0]
    filtered = 2.0 + (50.0 - 2.0) * DT / (DT + 0.01)
    np.testing.assert_allclose(controller.step(q, q, second, DT).tau_peak, filtered)
    np.testing.assert_allclose(controller.step(q, q, second, 0.0).tau_peak, filtered)  # holds
    controller.reset()
    assert controller.step(q, q, second, DT).tau_peak.tolist() == [50.0, 50.0]


def test_non_finite_torque_stops_that_arm_and_holds_its_filter(setup: Setup) -> None:
    controller = make(setup, PRESETS["sparkd-torque"])
    q = home(setup)
    controller.step(q + 0.1, q, np.full((2, 6), 4.0), DT)
    tau = np.full((2, 6), 4.0)
    tau[1, 2] = np.nan
    out = controller.step(q + 0.1, q, tau, DT)
    assert np.isfinite(out.qd[0]).all() and np.isnan(out.qd[1]).all()
    recovered = controller.step(q + 0.1, q, np.full((2, 6), 4.0), DT)
    assert np.isfinite(recovered.qd).all()
    np.testing.assert_allclose(recovered.tau_peak, [4.0, 4.0])


def test_wrong_shapes_are_refused(setup: Setup) -> None:
    with pytest.raises(ValueError, match=r"shape \(2, 6\)"):
        make(setup, PRESETS["paper"]).step(np.zeros((2, 6)), np.zeros(6), np.zeros((2, 6)), DT)


def test_presets_are_the_tables_of_the_toml_in_its_order() -> None:
    assert PRESET_NAMES == ("paper", "spark-repo", "spark-site", "sparkd-torque", "sparkd")
    assert tuple(PRESETS) == PRESET_NAMES
    assert all(isinstance(p, ForceParams) for p in PRESETS.values())


def test_an_unknown_preset_is_refused_with_the_allowed_names() -> None:
    with pytest.raises(
        ValidationError, match="paper, spark-repo, spark-site, sparkd-torque, sparkd"
    ):
        ForceConfig(preset="sparky")
    assert ForceConfig().preset == "sparkd"


def test_params_and_presets_load_no_torch() -> None:
    code = (
        "import sys, controllers.force, controllers.force.closed_form, sparkd.setup.config;"
        "assert 'torch' not in sys.modules, 'torch loaded'"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=Path(__file__).resolve().parent.parent,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr


def test_params_are_validated() -> None:
    base = PRESETS["paper"].model_dump()
    with pytest.raises(ValueError, match="tau_max_nm"):
        ForceParams.model_validate({**base, "tau_min_nm": 80.0})
    with pytest.raises(ValueError, match="torque_sign"):
        ForceParams.model_validate({**base, "torque_sign": 0.5})
    assert ForceParams.model_validate({**base, "torque_sign": -1}).torque_sign == -1.0


@given(st.floats(-1e3, 1e3), st.floats(0.0, 50.0))
def test_deadband_subtracts_and_clips(x: float, width: float) -> None:
    expected = math.copysign(max(abs(x) - width, 0.0), x)
    assert deadband(np.array([x]), width)[0] == pytest.approx(expected, abs=1e-12)
