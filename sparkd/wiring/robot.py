"""The one wiring path from a setup to a running robot: the simulated bench or the UR5e arms,
each arm's control path, and the follower the setup (and the mode) asks for. The CLI, the
tests and the benchmarks all build through here. MuJoCo and torch load only where they run."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

from controllers.gripper_map import GripperMap
from controllers.guard import ArmGuard
from controllers.kinematics import DHChain
from controllers.leader_check import LeaderRange
from controllers.workcell import ArmMount
from drivers.base import Arm, Glove, Gripper, LeaderArm
from drivers.robotiq import RobotiqGripper, RobotiqParams
from drivers.ur.arm import UrArm
from sparkd.control.arm_control import ArmControl
from sparkd.control.daemon import Daemon, Service
from sparkd.control.followers import Follower, MirrorFollower
from sparkd.control.telemetry import ArmTelemetry
from sparkd.setup.config import ConfigError, Setup, with_follower
from sparkd.setup.modes import Mode
from sparkd.timing.clock import Clock


def for_mode(setup: Setup, mode: Mode, follower: str | None = None) -> Setup:
    """`setup` with the follower that `mode` runs: the force modes run the force controller
    (`follower` may name its preset), the others the setup's `[force]` choice or `follower`."""
    if mode.force_control:
        if follower not in (None, "force") and not follower.startswith("force:"):
            raise ConfigError(f"--mode {mode.value} runs the force controller, not {follower}")
        return with_follower(setup, follower or "force")
    return with_follower(setup, follower)


def build_sim(
    setup: Setup,
    clock: Clock,
    leaders: dict[str, LeaderArm],
    gloves: dict[str, Glove] | None = None,
    services: Sequence[Service] = (),
) -> Daemon:
    """A daemon over the simulated bench of `setup`, each arm led by `leaders[name]` and
    feeding back to `gloves[name]` where there is one."""
    from sim.world import World  # MuJoCo: only where the arms are simulated

    world = World(setup.robot, setup.scene)
    chain = DHChain(setup.robot)
    controls = {
        m.name: _control(
            setup, m, leaders[m.name], world.arms[m.name], world.grippers[m.name], chain
        )
        for m in setup.scene.arms
    }
    follower = make_follower(setup, chain)
    return Daemon(setup, clock, controls, follower, world, gloves, services)


async def open_ur_arms(setup: Setup) -> dict[str, UrArm]:
    """Start a link worker for each arm of `setup`'s `[ur]` table and wait until all stream;
    a ConfigError names an arm that is missing or does not come up. The workers read joint
    torques only for a follower that needs them (the force controller on residual joint
    torques): otherwise speedJ goes out in every controller cycle."""
    link = setup.ur
    if link is None:
        raise ConfigError("--backend ur needs a [ur] table with each arm's controller address")
    missing = [m.name for m in setup.scene.arms if m.name not in link.arms]
    if missing:
        raise ConfigError(f"[ur.arms] has no entry for: {', '.join(missing)}")
    torques = setup.force.enabled and setup.force.params().needs_joint_torque
    arms = {
        m.name: UrArm(m.name, link.arms[m.name], link, joint_torques=torques)
        for m in setup.scene.arms
    }
    for arm in arms.values():
        arm.start()
    try:
        await asyncio.gather(*(a.ready(link.construct_timeout_s) for a in arms.values()))
    except TimeoutError as e:
        await asyncio.gather(*(a.close() for a in arms.values()))
        raise ConfigError(str(e)) from None
    return arms


def build_ur(
    setup: Setup,
    clock: Clock,
    leaders: dict[str, LeaderArm],
    arms: dict[str, UrArm],
    gloves: dict[str, Glove] | None = None,
    services: Sequence[Service] = (),
) -> Daemon:
    """A daemon over real UR5e arms (`open_ur_arms`) with their Robotiq grippers; closing it
    ends the link workers."""
    assert setup.ur is not None
    grippers = {}
    for name in arms:
        p = setup.ur.arms[name]
        host = str(p.gripper_host or p.host)
        grippers[name] = RobotiqGripper(RobotiqParams(host=host, port=p.gripper_port))
    chain = DHChain(setup.robot)
    controls = {
        m.name: _control(setup, m, leaders[m.name], arms[m.name], grippers[m.name], chain)
        for m in setup.scene.arms
    }
    jobs = [*services, *(g.run for g in grippers.values())]
    closers = [a.close for a in arms.values()]
    follower = make_follower(setup, chain)
    return Daemon(setup, clock, controls, follower, None, gloves, jobs, closers)


def _control(
    setup: Setup, mount: ArmMount, leader: LeaderArm, arm: Arm, gripper: Gripper, chain: DHChain
) -> ArmControl:
    """One arm's control path: its guard with the floor in its base frame (walking `chain`,
    which the follower shares), its telemetry."""
    period = 1.0 / setup.control.rate_hz
    floor = setup.scene.table.top_z_m - setup.guard.tcp_floor_below_table_m
    return ArmControl(
        name=mount.name,
        leader=leader,
        guard=ArmGuard(setup.guard, setup.robot, floor - mount.base_pos_m[2], period, chain),
        arm=arm,
        gripper=gripper,
        gripper_map=GripperMap(setup.gripper),
        telemetry=ArmTelemetry(period),
        leader_range=LeaderRange(setup.robot.column("q_min_rad"), setup.robot.column("q_max_rad")),
    )


def make_follower(setup: Setup, chain: DHChain | None = None) -> Follower:
    """The force controller when `[force] enabled`, else the mirror follower; `chain`: the
    kinematics the guards walk, for the force controller to share."""
    arms = [m.name for m in setup.scene.arms]
    if not setup.force.enabled:
        return MirrorFollower(setup.mirror, arms)
    # torch: only where the force controller runs.
    from controllers.force.controller import ForceController
    from sparkd.control.force_follower import ForceFollower

    top = setup.scene.table.top_z_m
    controller = ForceController(
        setup.force.params(),
        setup.robot,
        bases=[(m.base_pos_m, m.base_yaw_rad) for m in setup.scene.arms],
        floor_z_m=[top - m.base_pos_m[2] for m in setup.scene.arms],
        chain=chain,
    )
    return ForceFollower(controller, arms, setup.mirror)
