"""The force controller in the daemon, on the simulated bench and the simulated clock."""

from __future__ import annotations

import asyncio

import mujoco
import numpy as np
import pytest

from controllers.force.contact_force import estimate_tcp_force
from controllers.force.kinematics import base_transform
from controllers.kinematics import DHChain
from drivers.base import SafetyMode
from drivers.scripted_leader import (
    ScriptedLeader,
    keyframe_script,
    push_script,
)
from sim.scene_spec import ProtectiveStopLimits
from sim.world import World
from sparkd.bench.estops import (
    HANDOVER_MIDDLE,
    HANDOVER_SPEED_M_S,
    Trial,
    handover_paths,
    markdown,
    plot,
    run_trial,
    start_pose,
    summarise,
)
from sparkd.control.force_follower import ForceFollower
from sparkd.control.report import report
from sparkd.setup.config import Setup, with_follower
from sparkd.timing.clock import SimClock
from sparkd.wiring.robot import build_sim
from tests.support.motion import UP, tcp_speed

PUSHES = {("mirror", 150.0): 1, ("force sparkd", 150.0): 0, ("mirror", 25.0): 1,
          ("force sparkd", 25.0): 0}  # fmt: skip
"""(follower, stop limit [N]) pushed 3 cm below the table, and the protective stops each
takes."""


@pytest.fixture(scope="module")
def pushes(setup: Setup) -> dict[tuple[str, float], Trial]:
    """One real trial of each case in `PUSHES`, shared by the tests that judge them."""
    return {
        (f, limit): asyncio.run(run_trial(setup, f, limit, depth_m=0.03, speed_m_s=0.1, seed=0))
        for f, limit in PUSHES
    }


@pytest.mark.parametrize("case", list(PUSHES))
def test_pushing_3cm_below_the_table_stops_the_mirror_but_not_the_force_controller(
    pushes: dict[tuple[str, float], Trial], case: tuple[str, float]
) -> None:
    t, limit = pushes[case], case[1]
    assert t.estops == PUSHES[case]
    if t.estops == 0:
        assert t.contact_s > 0.5  # it did touch, and stayed
    else:
        assert t.peak_force_n > limit


def test_at_25n_the_newton_budget_settles_the_push_under_its_ceiling(
    pushes: dict[tuple[str, float], Trial], setup: Setup
) -> None:
    """The seed's setting: a 25 N stop limit. The sparkd preset holds the 3 cm push at a
    contact force between its 5 N start and its 20 N ceiling, without a stop."""
    t = pushes[("force sparkd", 25.0)]
    params = with_follower(setup, "force:sparkd").force.params()
    assert t.estops == 0 and params.force_min_n < t.settled_force_n < params.force_max_n


@pytest.mark.slow
async def test_in_contact_the_force_controller_only_moves_to_relieve_the_torque(
    setup: Setup,
) -> None:
    """Pressed into the table by a leader 3 cm below it, the arm settles: it never moves the TCP
    further into the table once in contact, and the torque stops growing. (It may slide along
    the table: the follow term is joint-space, the table a Cartesian plane; sliding does work
    against friction but does not press harder.)"""
    s = with_follower(setup, "force:sparkd-torque")
    left_mount = s.scene.arms[0]
    chain = DHChain(s.robot)
    start = np.array(left_mount.start_q_rad)
    table = s.scene.table.top_z_m - left_mount.base_pos_m[2]
    drop = chain.tcp_position(start)[2] - table + 0.03
    clock = SimClock()
    leaders = {
        m.name: ScriptedLeader(push_script(chain, np.array(m.start_q_rad), drop, 1.0, 0.1), clock)
        for m in s.scene.arms
    }
    daemon = build_sim(s, clock, leaders)
    left = daemon.controls["left"]
    contact_at: list[float] = []
    settled: list[tuple[float, float]] = []  # (TCP vertical speed [m/s], max|τ| [N·m])

    def watch(now: float) -> None:
        state = left.arm.state()
        f = state.wrench[:3]
        if not contact_at and float(np.sqrt(f @ f)) > 5.0:
            contact_at.append(now)
        if contact_at and now > contact_at[0] + 0.5:
            _, jac = chain.tcp_jacobian(state.q)
            settled.append((float(jac[2] @ state.qd), float(np.abs(state.joint_torque).max())))

    daemon.add_loop("watch", daemon.control_loop.period_s, watch)
    await daemon.run(8.0)
    assert left.guard.protective_stops == 0 and contact_at and len(settled) > 1000
    vz, tau = np.array(settled).T
    assert vz.min() > -1e-3  # never pressing on into the table
    assert tau.max() < 1.05 * tau[0]  # the torque does not grow once settled
    assert tau[0] > 10.0  # and it is a real contact, not a graze
    r = report(daemon, "local", "sim", "sim", 8.0)
    arm = r["force"]["arms"]["left"]
    assert 0.0 < arm["m"]["max"] <= s.force.params().m_ceiling
    assert set(r["force"]["terms_max"]) == {
        "torque",
        "follow",
        "floor",
        "clearance",
        "joint_limits",
    }


def arm_contacts(world: World) -> int:
    """Contacts between a geom of the left arm and one of the right arm."""
    m, d = world.model, world.data
    count = 0
    for c in d.contact[: d.ncon]:
        names = {m.body(m.geom_bodyid[g]).name.split("/")[0] for g in (c.geom1, c.geom2)}
        count += names == {"left", "right"}
    return count


@pytest.mark.slow
@pytest.mark.parametrize(("follower", "collide"), [("mirror", True), ("force:sparkd", False)])
async def test_a_handover_approach_ends_without_contact_with_the_clearance_term(
    setup: Setup, follower: str, collide: bool
) -> None:
    s = with_follower(setup, follower)
    clock = SimClock()
    paths = handover_paths(s, HANDOVER_MIDDLE, HANDOVER_SPEED_M_S)
    leaders = {name: ScriptedLeader(keyframe_script(p), clock) for name, p in paths.items()}
    daemon = build_sim(s, clock, leaders)
    assert daemon.world is not None
    contacts = []
    daemon.add_loop("watch", 0.002, lambda _: contacts.append(arm_contacts(daemon.world)))
    await daemon.run(max(p.t_s[-1] for p in paths.values()) + 1.0)
    assert (max(contacts) > 0) is collide
    if not collide:
        assert isinstance(daemon.follower, ForceFollower)
        assert daemon.follower.terms["clearance"].summary()["max"] > 0.0
        for c in daemon.controls.values():
            assert c.arm.state().safety_mode is SafetyMode.NORMAL


def test_the_estops_table_and_plot_show_the_trials_that_ran(
    pushes: dict[tuple[str, float], Trial], tmp_path
) -> None:
    rows = summarise(list(pushes.values()))
    assert [((r["follower"], r["stop_limit_n"]), r["trials_with_estop"]) for r in rows] == list(
        PUSHES.items()
    )
    for row, trial in zip(rows, pushes.values(), strict=True):
        assert row["peak_force_n_max"] == trial.peak_force_n
        assert row["contact_s_median"] == trial.contact_s
        assert row["settled_force_n_median"] == trial.settled_force_n
    table = markdown(rows, {"mirror": 0.02, "force sparkd": 0.021})
    mirror = round(pushes[("mirror", 150.0)].peak_force_n)
    assert table.count("\n") == len(rows) + 2 + 5  # and the tracking table
    assert f"| press | 150 N | mirror | 3 cm | 0.1 m/s | 1/1 | {mirror} / {mirror} N |" in table
    assert "| press | 25 N | force sparkd | 3 cm | 0.1 m/s | 0/1 |" in table
    assert "| force sparkd | 0.0210 rad | 1.05× |" in table
    plot(rows, tmp_path / "estops.png")
    assert (tmp_path / "estops.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def true_contact_force(world: World, arm: str) -> np.ndarray:
    """The force the world's contacts put on `arm`'s bodies, summed, in world axes [N]."""
    m, d = world.model, world.data
    total = np.zeros(3)
    wrench = np.zeros(6)
    for k, c in enumerate(d.contact[: d.ncon]):
        owners = [m.body(m.geom_bodyid[g]).name.split("/")[0] for g in (c.geom1, c.geom2)]
        if owners.count(arm) != 1:
            continue
        mujoco.mj_contactForce(m, d, k, wrench)
        on_geom2 = np.reshape(c.frame, (3, 3)).T @ wrench[:3]  # the normal points 1 → 2
        total += on_geom2 if owners[1] == arm else -on_geom2
    return total


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_estimated_tcp_force_matches_mujoco_s_contact_force(setup: Setup, seed: int) -> None:
    """Pressed onto the table from three start poses, the force estimated from the residual
    joint torques (F = −(J·Jᵀ + λ²)⁻¹·J·τ) and the F/T sensor's are within 10 % of what the
    contacts put on the arm, pressing on at 5 mm/s (quasi-static)."""
    limits = ProtectiveStopLimits(tool_force_n=500.0)
    start = start_pose(setup, np.random.default_rng(seed))
    mounts = [setup.scene.arms[0].model_copy(update={"start_q_rad": start.tolist()})]
    scene = setup.scene.model_copy(update={"arms": mounts, "protective_stop": limits})
    world = World(setup.robot, scene)
    arm, chain = world.arms["left"], DHChain(setup.robot)
    to_base = base_transform(scene.arms[0].base_pos_m, scene.arms[0].base_yaw_rad)[:3, :3].T
    while np.linalg.norm(true_contact_force(world, "left")) < 30.0:  # press, then hold
        arm.speed_j(tcp_speed(chain, arm.state().q, -0.05 * UP), 4.0)
        world.step()
        assert world.time_s < 5.0, "the gripper never pressed on the table"
    checked = 0
    for k in range(round(0.7 / world.timestep_s)):  # pressing on at a crawl, quasi-static
        arm.speed_j(tcp_speed(chain, arm.state().q, -0.005 * UP), 4.0)
        world.step()
        if k < round(0.2 / world.timestep_s):
            continue  # slowing from the approach
        state = arm.state()
        true = to_base @ true_contact_force(world, "left")
        _, jac = chain.tcp_jacobian(state.q)
        estimate = estimate_tcp_force(jac[None], state.joint_torque[None])[0]
        for measured in (estimate, state.wrench[:3]):
            assert np.linalg.norm(measured - true) <= 0.1 * np.linalg.norm(true)
        checked += np.linalg.norm(true) > 5.0
    assert checked == round(0.5 / world.timestep_s)  # pressed the whole time
