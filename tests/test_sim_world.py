"""The MuJoCo bench (sim/): kinematics against the DH table, the speedj servo, the wrist F/T
reading, residual torques, the emulated protective stop and the gripper."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from controllers.kinematics import DHChain
from drivers.base import ArmState, SafetyMode
from sim.mjcf import ArmNames
from sim.rotation import rotvec_from_quat
from sim.scene import prop_name
from sim.scene_spec import ProtectiveStopLimits
from sim.world import World
from sparkd.setup.config import Setup
from tests.support.motion import UP, tcp_speed


@pytest.fixture
def world(setup: Setup) -> World:
    """A fresh bench from configs/sim.toml (`setup` comes from conftest)."""
    return World(setup.robot, setup.scene)


def rotation_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, independent of the quaternion path under test."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-15:
        return np.eye(3)
    k = rotvec / angle
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * skew + (1 - math.cos(angle)) * skew @ skew


def press_until_stopped(
    world: World, arm_name: str, chain: DHChain, extra_qd: np.ndarray | None = None
) -> tuple[ArmState, ArmState, list[float]]:
    """Drive the TCP down at 0.1 m/s (plus `extra_qd` [rad/s]) until the arm stops; the last
    NORMAL state, the first stopped one, and the TCP force's norm after every step [N]."""
    arm = world.arms[arm_name]
    extra = np.zeros(6) if extra_qd is None else extra_qd
    last_normal = arm.state()
    forces: list[float] = []
    max_s = 5.0
    for _ in range(round(max_s / world.timestep_s)):
        arm.speed_j(tcp_speed(chain, arm.state().q, -0.1 * UP) + extra, 4.0)
        world.step()
        forces.append(float(np.linalg.norm(arm.state().wrench[:3])))
        if arm.state().safety_mode != SafetyMode.NORMAL:
            return last_normal, arm.state(), forces
        last_normal = arm.state()
    pytest.fail(f"no protective stop within {max_s} s; last wrench {last_normal.wrench}")


# -- the model ------------------------------------------------------------------------------


def test_tcp_site_matches_the_dh_chain(world: World, setup: Setup) -> None:
    chain = DHChain(setup.robot)
    model = world.model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(7)
    for mount in setup.scene.arms:
        names = ArmNames.of(f"{mount.name}/", setup.robot)
        qpos = [model.joint(n).qposadr[0] for n in names.joints]
        base, tcp = model.body(names.base_body).id, model.site(names.tcp_site).id
        for _ in range(20):
            q = rng.uniform(-math.pi, math.pi, 6)
            data.qpos[qpos] = q
            mujoco.mj_kinematics(model, data)
            base_rot = data.xmat[base].reshape(3, 3)
            pos = base_rot.T @ (data.site_xpos[tcp] - data.xpos[base])
            rot = base_rot.T @ data.site_xmat[tcp].reshape(3, 3)
            expected = chain.frames(q)[7]
            np.testing.assert_allclose(pos, expected[:3, 3], rtol=0, atol=1e-9)
            np.testing.assert_allclose(rot, expected[:3, :3], rtol=0, atol=1e-9)


def test_state_reports_the_tcp_pose_in_the_base_frame(world: World, setup: Setup) -> None:
    chain = DHChain(setup.robot)
    rng = np.random.default_rng(8)
    for arm in world.arms.values():
        for _ in range(10):
            q = rng.uniform(-math.pi, math.pi, 6)
            arm.reset(q)
            mujoco.mj_forward(world.model, world.data)
            pose = arm.state().tcp_pose
            expected = chain.frames(q)[7]
            np.testing.assert_allclose(pose[:3], expected[:3, 3], rtol=0, atol=1e-9)
            assert np.linalg.norm(pose[3:]) <= math.pi + 1e-12
            np.testing.assert_allclose(
                rotation_from_rotvec(pose[3:]), expected[:3, :3], rtol=0, atol=1e-9
            )


def rotvec_from_matrix(rot: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).reshape(9))
    return np.array(rotvec_from_quat(tuple(quat.tolist())))


@pytest.mark.emulator
def test_rotvec_of_a_known_rotation() -> None:
    angle = 2.5
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    np.testing.assert_allclose(
        rotvec_from_matrix(rotation_from_rotvec(axis * angle)), axis * angle, atol=1e-12
    )
    np.testing.assert_allclose(rotvec_from_matrix(np.eye(3)), np.zeros(3), atol=1e-15)


@pytest.mark.emulator
def test_link_and_tool_masses_are_the_configs(world: World, setup: Setup) -> None:
    model = world.model
    for mount in setup.scene.arms:
        names = ArmNames.of(f"{mount.name}/", setup.robot)
        masses = [model.body(b).mass[0] for b in names.link_bodies]
        np.testing.assert_allclose(masses, setup.robot.column("mass_kg"), rtol=1e-12)
        gripper = model.body(names.gripper_body).id
        assert model.body_subtreemass[gripper] == pytest.approx(setup.robot.tool.mass_kg)


@pytest.mark.emulator
def test_world_starts_at_the_start_pose_with_the_props_at_rest(world: World, setup: Setup) -> None:
    assert world.time_s == 0.0
    for mount in setup.scene.arms:
        np.testing.assert_allclose(world.arms[mount.name].state().q, mount.start_q_rad, atol=1e-12)
    props = [world.model.body(prop_name(i, p)).id for i, p in enumerate(setup.scene.props)]
    start = world.data.xpos[props].copy()
    np.testing.assert_allclose(start[:, :2], [p.xy_m for p in setup.scene.props], atol=1e-3)
    np.testing.assert_allclose(start[:, 2], setup.scene.table.top_z_m, atol=1e-3)
    world.step_for(1.0)
    np.testing.assert_allclose(world.data.xpos[props], start, atol=1e-4)


# -- the arm servo --------------------------------------------------------------------------


@pytest.mark.emulator
def test_arms_hold_their_pose_without_commands(world: World) -> None:
    start = {name: arm.state().q for name, arm in world.arms.items()}
    world.step_for(2.0)
    for name, arm in world.arms.items():
        assert np.max(np.abs(arm.state().q - start[name])) < 1e-3
        assert arm.state().safety_mode == SafetyMode.NORMAL


@pytest.mark.emulator
def test_speed_j_ramps_at_the_given_acceleration_and_holds_the_speed(world: World) -> None:
    arm = world.arms["right"]
    target = np.array([0.3, -0.2, 0.25, 0.4, -0.5, 0.6])
    accel = 2.0
    ramp_s = np.max(np.abs(target)) / accel  # the leading joint's ramp; the others keep pace
    arm.speed_j(target, accel)
    world.step_for(ramp_s / 2)
    np.testing.assert_allclose(arm.state().qd / target, 0.5, atol=0.03)
    world.step_for(0.3 * ramp_s)
    assert np.all(arm.state().qd / target < 0.85)
    world.step_for(0.2 * ramp_s + 0.05)
    np.testing.assert_allclose(arm.state().qd, target, rtol=0.01)
    world.step_for(0.5)
    np.testing.assert_allclose(arm.state().qd, target, rtol=0.01)


@pytest.mark.emulator
def test_stop_decelerates_at_the_given_rate(world: World) -> None:
    arm = world.arms["left"]
    speed = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    arm.speed_j(speed, 10.0)
    world.step_for(0.3)
    arm.stop(4.0)
    world.step_for(0.125)
    assert arm.state().qd[5] == pytest.approx(0.5, abs=0.03)
    world.step_for(0.2)
    assert abs(arm.state().qd[5]) < 1e-3


@pytest.mark.emulator
def test_speed_j_rejects_bad_commands(world: World) -> None:
    arm = world.arms["left"]
    with pytest.raises(ValueError, match="finite"):
        arm.speed_j(np.array([0.0, math.nan, 0.0, 0.0, 0.0, 0.0]), 1.0)
    with pytest.raises(ValueError, match="6"):
        arm.speed_j(np.zeros(5), 1.0)
    with pytest.raises(ValueError, match="6"):
        arm.speed_j(np.zeros((6, 1)), 1.0)
    with pytest.raises(ValueError, match="accel"):
        arm.speed_j(np.zeros(6), 0.0)


# -- wrist wrench, residual torque, protective stop ------------------------------------------


@pytest.mark.emulator
def test_a_free_hanging_gripper_reads_no_wrench(world: World) -> None:
    arm = world.arms["left"]
    start = arm.state().q
    tilted = start + np.array([0.3, 0.2, -0.4, 1.1, 0.7, 0.5])
    for q in (start, tilted):
        arm.reset(q)
        world.step_for(0.02)
        wrench = arm.state().wrench
        assert np.linalg.norm(wrench[:3]) < 2.0, wrench
        assert np.linalg.norm(wrench[3:]) < 0.3, wrench
    arm.zero_ft()
    assert np.max(np.abs(arm.state().wrench)) < 1e-12
    arm.reset(start)
    world.step_for(0.02)
    # Payload compensation, not the offset, keeps it at zero in another orientation.
    assert np.linalg.norm(arm.state().wrench[:3]) < 2.0


@pytest.mark.emulator
async def test_pressing_on_the_table_trips_a_protective_stop(world: World, setup: Setup) -> None:
    chain = DHChain(setup.robot)
    arm = world.arms["left"]
    limit_n = setup.scene.protective_stop.tool_force_n
    before, stopped, forces = press_until_stopped(world, "left", chain)

    # Pressing down: the table pushes up on the tool, and the residual torque points into the
    # table (moving along −τ raises the TCP).
    assert before.wrench[2] > 0.5 * limit_n
    assert before.wrench[2] > 3 * np.linalg.norm(before.wrench[:2])
    _, jac = chain.tcp_jacobian(before.q)
    assert -before.joint_torque @ jac[2] > 0
    # The check reads the force averaged over its window: the step that tripped brought the
    # window's mean over the limit, the step before left it under, though single steps
    # were over it before then.
    window = round(setup.scene.protective_stop.force_window_s / world.timestep_s)
    assert np.mean(forces[-window - 1 : -1]) <= limit_n < np.mean(forces[-window:])
    assert max(forces[:-1]) > limit_n
    assert stopped.safety_mode == SafetyMode.PROTECTIVE_STOP
    assert not stopped.program_running
    assert arm.protective_stops == 1

    # Stopped: it holds where it stopped and ignores speed commands.
    for _ in range(round(1.0 / world.timestep_s)):
        arm.speed_j(tcp_speed(chain, arm.state().q, -0.1 * UP), 4.0)
        world.step()
    assert np.max(np.abs(arm.state().q - stopped.q)) < 1e-3
    assert arm.state().safety_mode == SafetyMode.PROTECTIVE_STOP
    assert arm.protective_stops == 1

    await arm.recover()
    assert arm.state().safety_mode == SafetyMode.NORMAL
    assert arm.state().program_running
    arm.speed_j(tcp_speed(chain, arm.state().q, 0.05 * UP), 4.0)
    world.step_for(0.5)
    assert arm.state().safety_mode == SafetyMode.NORMAL
    assert arm.state().tcp_pose[2] > stopped.tcp_pose[2] + 0.01
    assert np.linalg.norm(arm.state().wrench[:3]) < 2.0
    assert arm.protective_stops == 1


@pytest.mark.emulator
def test_a_load_on_the_tcp_reads_in_base_axes(world: World, setup: Setup) -> None:
    arm = world.arms["left"]  # its base is turned −90° about z: base x is world −y
    names = ArmNames.of("left/", setup.robot)
    gripper = world.model.body(names.gripper_body).id
    tcp = world.data.site_xpos[world.model.site(names.tcp_site).id].copy()
    force_world = np.array([3.0, -5.0, 8.0])
    for point, expected_torque_world in (
        (tcp, np.zeros(3)),
        (tcp + 0.1 * UP, np.cross(0.1 * UP, force_world)),
    ):
        # xfrc_applied acts at the body's CoM: add the moment of moving it to `point`.
        lever = point - world.data.xipos[gripper]
        world.data.xfrc_applied[gripper] = [*force_world, *np.cross(lever, force_world)]
        world.step_for(0.1)
        wrench = arm.state().wrench
        to_base = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        np.testing.assert_allclose(wrench[:3], to_base @ force_world, atol=0.3)
        np.testing.assert_allclose(wrench[3:], to_base @ expected_torque_world, atol=0.05)


@pytest.mark.emulator
def test_only_contacts_count_as_residual_torque(world: World, setup: Setup) -> None:
    # Wrist 3 turns the tool about the TCP, so pushing it against a (narrowed) limit leaves the
    # press unchanged; the limit's reaction torque is the arm's own business, not a contact's.
    names = ArmNames.of("left/", setup.robot)
    wrist_3 = world.model.joint(names.joints[5]).id
    start = world.arms["left"].state().q[5]
    world.model.jnt_range[wrist_3] = (start - 1.0, start + 0.01)
    push = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    before, _, _ = press_until_stopped(world, "left", DHChain(setup.robot), extra_qd=push)
    assert before.q[5] >= start + 0.01  # at the limit while pressing
    assert before.wrench[2] > 50.0
    assert abs(before.joint_torque[5]) < 2.0  # the servo pushes the limit with ~15 N·m


@pytest.mark.emulator
def test_the_joint_torque_limit_trips_a_protective_stop(setup: Setup) -> None:
    limits = ProtectiveStopLimits(tool_force_n=500.0, joint_torque_nm=[30.0] * 6)
    world = World(setup.robot, setup.scene.model_copy(update={"protective_stop": limits}))
    before, stopped, _ = press_until_stopped(world, "right", DHChain(setup.robot))
    assert np.max(np.abs(before.joint_torque)) <= 30.0 < np.max(np.abs(stopped.joint_torque))
    assert np.linalg.norm(stopped.wrench[:3]) < 1000.0
    assert world.arms["right"].protective_stops == 1
    assert world.arms["left"].state().safety_mode == SafetyMode.NORMAL


# -- gripper --------------------------------------------------------------------------------


@pytest.mark.emulator
def test_gripper_moves_to_the_commanded_width_at_the_commanded_speed(
    world: World, setup: Setup
) -> None:
    tool = setup.robot.tool
    gripper = world.grippers["left"]
    assert gripper.state().width == pytest.approx(1.0)
    fast = 2 * tool.finger_speed_max_m_s / tool.stroke_m  # width per second, both fingers
    slow = 2 * tool.finger_speed_min_m_s / tool.stroke_m

    gripper.command(0.0, 1.0, 0.5)
    world.step_for(0.1)
    assert gripper.state().width == pytest.approx(1.0 - 0.1 * fast, abs=0.03)
    world.step_for(0.4)
    assert gripper.state().width == pytest.approx(0.0, abs=0.005)
    assert not gripper.state().object_detected

    gripper.command(1.0, 0.0, 0.5)
    world.step_for(0.5)
    assert gripper.state().width == pytest.approx(0.5 * slow, abs=0.02)

    gripper.command(0.6, 1.0, 0.5)
    world.step_for(0.5)
    assert gripper.state().width == pytest.approx(0.6, abs=0.005)
    assert not gripper.state().object_detected


@pytest.mark.emulator
def test_gripper_closing_on_a_piece_detects_it_and_lifts_it(world: World, setup: Setup) -> None:
    chain = DHChain(setup.robot)
    arm, gripper = world.arms["left"], world.grippers["left"]
    names = ArmNames.of("left/", setup.robot)
    base = world.model.body(names.base_body).id
    base_rot, base_pos = world.data.xmat[base].reshape(3, 3), world.data.xpos[base]
    # The king stands in front of the left arm.
    index, king_prop = next((i, p) for i, p in enumerate(setup.scene.props) if p.kind == "king")
    king = world.model.body(prop_name(index, king_prop)).id
    piece = world.data.xpos[king].copy()

    def move_tcp_to(target_world: np.ndarray, duration_s: float) -> None:
        target = base_rot.T @ (target_world - base_pos)
        for _ in range(round(duration_s / world.timestep_s)):
            q = arm.state().q
            velocity = 3.0 * (target - chain.tcp_position(q))
            velocity *= min(1.0, 0.2 / max(float(np.linalg.norm(velocity)), 1e-9))
            arm.speed_j(tcp_speed(chain, q, velocity), 4.0)
            world.step()

    move_tcp_to(piece + 0.2 * UP, 1.5)
    move_tcp_to(piece + 0.045 * UP, 1.5)
    gripper.command(0.0, 0.5, 0.3)
    world.step_for(0.6)
    held = gripper.state()
    assert held.object_detected
    assert 0.2 < held.width < 0.4  # the piece is 22–28 mm wide where the pads hold it
    move_tcp_to(piece + 0.2 * UP, 1.0)
    assert world.data.xpos[king][2] > piece[2] + 0.1
    assert gripper.state().object_detected
    # Its weight now hangs on the wrist: −Fz of about 55 g · g.
    assert arm.state().wrench[2] == pytest.approx(-0.055 * 9.81, abs=0.2)
