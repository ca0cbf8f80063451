"""The UR link worker's dashboard pre-check: its decision for each answer of the emulated
dashboard (the real ur-rtde DashboardClient asking), and an arm in local control that stays
stopped, is retried and links once it is switched to remote control."""

from __future__ import annotations

import asyncio
import logging

import numpy as np
import pytest
from dashboard_client import DashboardClient

from drivers.ur.arm import UrArm
from drivers.ur.params import EXIT_REFUSED
from drivers.ur.worker import NORMAL, PROTECTIVE_STOP, NotReady, precheck
from sim.fault_port import ask
from sim.ur_controller import ArmController
from sim.world import World
from sparkd.setup.config import Setup
from sparkd.timing.clock import SimClock
from tests.support.ur import link_params, stream, until, ur_controllers

pytestmark = pytest.mark.ur


async def decision(host: str) -> int | str:
    """The pre-check against the dashboard on `host`: the safety status it starts in, or why
    the arm is not ready. In a thread: the client blocks (with the GIL released) while this
    loop serves the dashboard."""
    try:
        return await asyncio.to_thread(precheck, DashboardClient(host))
    except NotReady as e:
        return str(e)


async def test_the_precheck_names_what_keeps_the_arm_from_the_link(setup: Setup) -> None:
    world = World(setup.robot, setup.scene)
    controller = ArmController("127.0.0.61", world.arms["left"], world.grippers["left"], SimClock())
    host, dashboard = controller.host, controller.dashboard
    await dashboard.start()
    try:
        assert await decision(host) == NORMAL
        controller.fault("local", "")
        assert await decision(host) == "not in remote control: switch the pendant to Remote Control"
        controller.fault("remote", "")
        dashboard.answer("power off")
        assert str(await decision(host)).startswith("robot mode is POWER_OFF")
        dashboard.answer("power on")
        assert str(await decision(host)).startswith("robot mode is IDLE")
        dashboard.answer("brake release")
        controller.fault("safety", "ROBOT_EMERGENCY_STOP")
        assert str(await decision(host)).startswith("safety status is ROBOT_EMERGENCY_STOP")
        controller.fault("safety", "NORMAL")
        controller.fault("play", "pick.urp")
        assert str(await decision(host)).startswith("program pick.urp is PLAYING on the arm")
        dashboard.answer("stop")
        assert await decision(host) == NORMAL
        controller.fault("pstop", "")
        controller.begin_cycle(0.0, 0.002)  # one cycle: the controller sees the arm's stop
        world.step()
        controller.end_cycle(0.0, 0.002)
        assert await decision(host) == PROTECTIVE_STOP  # the worker recovers it on request
    finally:
        await dashboard.close()
    # Nothing listens on this address.
    assert str(await decision("127.0.0.62")).startswith("the dashboard does not answer")


async def test_an_arm_in_local_control_stays_stopped_and_links_once_remote(
    caplog: pytest.LogCaptureFixture,
) -> None:
    hosts = ("127.0.0.141", "127.0.0.142")
    link = link_params(*hosts)
    caplog.set_level(logging.INFO, logger="drivers.ur.arm")
    with ur_controllers(*hosts):
        await ask(hosts[0], "local")
        left = UrArm("left", link.arms["left"], link)
        left.start()
        try:
            await until(lambda: left.exits[EXIT_REFUSED] >= 2, 30.0, "a second refused try")
            assert set(left.exits) == {EXIT_REFUSED}  # the pre-check's, not ur-rtde's refusal
            assert left.not_ready is not None and "not in remote control" in left.not_ready
            # The daemon's view: no link, unknown angles (which the guard refuses to move).
            assert not left.streaming and np.isnan(left.state().q).all()
            stats = await ask(hosts[0], "stats")
            assert stats["runtime_state"] == 1 and "9" not in stats["commands"]
            assert (await ask(hosts[0], "applied"))["applied"] == []
            said = [
                r.getMessage() for r in caplog.records
                if r.levelno >= logging.WARNING and "remote control" in r.getMessage()
            ]  # fmt: skip
            assert len(said) == 1, said  # once, not at every retry
            await ask(hosts[0], "remote")
            await left.ready(30.0)
            assert left.not_ready is None
            qd = [0.2, 0.0, 0.0, 0.0, 0.0, 0.0]
            await stream({"left": left}, np.array(qd), 0.5)
            applied = (await ask(hosts[0], "applied"))["applied"]
            assert qd in [a[1:] for a in applied]  # the daemon's command reached the arm
        finally:
            await left.close()
