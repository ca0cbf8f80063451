"""The emulated UR controller against the unmodified ur-rtde control and receive clients."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from sim.ur_controller import ArmController
from sim.world import World
from sparkd.setup.config import Setup
from sparkd.timing.clock import SimClock
from tests.support.ur import ur_controllers

# Every test here checks the emulated controller itself (against ur-rtde, or directly).
pytestmark = pytest.mark.emulator

CLIENT = textwrap.dedent(
    """
    import json, sys, time
    import rtde_control, rtde_receive
    host = sys.argv[1]
    c = rtde_control.RTDEControlInterface(host)
    r = rtde_receive.RTDEReceiveInterface(host, 500.0, ["timestamp", "actual_q", "actual_qd"])
    out = {"running": c.isProgramRunning()}
    q_start = r.getActualQ()
    for _ in range(500):  # 1 s of speedJ at 500 Hz, as the UR link worker streams it
        t = c.initPeriod()
        c.speedJ([0.1, 0.0, 0.0, 0.0, 0.0, -0.2], 2.0, 0.002)
        c.waitPeriod(t)
    time.sleep(0.01)
    out["q_moving"] = r.getActualQ()
    c.speedStop(10.0)
    time.sleep(0.01)
    out["q_start"] = q_start
    out["qd_stopped"] = r.getActualQd()
    c.setWatchdog(50.0)
    c.kickWatchdog()
    time.sleep(0.2)  # the client stalls: no input update for 200 ms, four watchdog periods
    out["running_after_stall"] = c.isProgramRunning()
    print(json.dumps(out), flush=True)
    """
)


@pytest.mark.realtime
@pytest.mark.ur
def test_the_control_client_uploads_streams_stops_and_trips_the_watchdog() -> None:
    host = "127.0.0.51"
    with ur_controllers(host, "127.0.0.54", lifetime_s=8.0) as server:
        done = subprocess.run(
            [sys.executable, "-c", CLIENT, host], capture_output=True, text=True, timeout=30,
            check=False,
        )  # fmt: skip
        summary, _ = server.communicate(timeout=30)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["running"] is True  # the uploaded rtde_control program plays
    moved = np.subtract(got["q_moving"], got["q_start"])
    # 1 s at 0.1 / -0.2 rad/s after a 2 rad/s² ramp of the leading joint (0.1 s).
    assert abs(moved[0] - 0.09) < 0.01 and abs(moved[5] + 0.18) < 0.02
    assert np.abs(got["qd_stopped"]).max() < 1e-3  # speedStop returns only once at rest
    assert got["running_after_stall"] is False  # the RTDE watchdog stopped the program
    left = json.loads(summary.splitlines()[0])
    assert left["host"] == host and left["program_stops"][-1][1].startswith("watchdog")
    # A client pacing itself with initPeriod/waitPeriod, not locked to the controller's
    # cycles, lets a few cycles see two commands; the UR link worker must not (test_ur_link).
    # (5 of 3978 with busy loops on both of this machine's cores.)
    assert left["cycles"] > 2000
    assert left["doubled"] < 0.01 * left["cycles"]


@pytest.mark.ur
def test_a_second_control_client_is_refused_the_registers_in_use() -> None:
    host = "127.0.0.55"
    second = textwrap.dedent(
        """
        import sys, rtde_control
        first = rtde_control.RTDEControlInterface(sys.argv[1])
        try:
            rtde_control.RTDEControlInterface(sys.argv[1])
        except RuntimeError as e:
            print(e)
        """
    )
    with ur_controllers(host, "127.0.0.56", lifetime_s=8.0):
        done = subprocess.run(
            [sys.executable, "-c", second, host], capture_output=True, text=True, timeout=30,
            check=False,
        )  # fmt: skip
    assert "in use" in done.stdout, done.stdout + done.stderr


async def test_a_protective_stop_can_be_unlocked_only_5s_after_it_happened(setup: Setup) -> None:
    world = World(setup.robot, setup.scene)
    clock = SimClock()
    controller = ArmController("127.0.0.1", world.arms["left"], world.grippers["left"], clock)
    controller.script.load()
    controller.fault("pstop", "")
    await clock.run_until(2.0)
    controller.begin_cycle(0.0, 2.0)
    world.step()
    controller.end_cycle(0.0, 2.0)
    dashboard = controller.dashboard
    assert dashboard.answer("safetymode") == "Safetymode: PROTECTIVE_STOP"
    assert controller.state.values["runtime_state"] == 1  # the program stopped with it
    await clock.run_until(6.5)
    assert dashboard.answer("unlock protective stop").startswith("Cannot unlock")
    assert controller.stats()["early_unlocks"] == 1  # what a client that does not wait shows
    await clock.run_until(7.1)
    assert dashboard.answer("unlock protective stop") == "Protective stop releasing"
    controller.end_cycle(0.0, 7.1)
    assert dashboard.answer("safetymode") == "Safetymode: NORMAL"
    assert dashboard.answer("fly") == "could not understand: 'fly'"


async def upload(controller: ArmController) -> int:
    """Send ur-rtde's program to the controller's script port; the runtime state after it."""
    port = controller.script_port
    _, writer = await asyncio.open_connection(port.host, port.port)
    writer.write(b"def rtde_control():\n  textmsg(1)\nend\n")
    writer.close()
    await writer.wait_closed()
    await port.handled()
    return int(controller.state.values["runtime_state"])


async def test_the_refuse_fault_keeps_an_uploaded_program_from_starting(setup: Setup) -> None:
    world = World(setup.robot, setup.scene)
    controller = ArmController("127.0.0.57", world.arms["left"], world.grippers["left"], SimClock())
    await controller.script_port.start()
    try:
        for refuse, state in (("on", 1), ("off", 2)):
            controller.fault("refuse", refuse)
            assert await upload(controller) == state
    finally:
        await controller.script_port.close()


async def test_a_program_sent_over_the_network_starts_only_on_a_ready_controller(
    setup: Setup,
) -> None:
    world = World(setup.robot, setup.scene)
    controller = ArmController("127.0.0.58", world.arms["left"], world.grippers["left"], SimClock())
    dashboard = controller.dashboard
    await controller.script_port.start()
    try:
        controller.fault("local", "")
        assert dashboard.answer("is in remote control") == "false"
        assert await upload(controller) == 1  # local control runs nothing sent over the network
        controller.fault("remote", "")
        controller.fault("safety", "ROBOT_EMERGENCY_STOP")
        assert dashboard.answer("safetystatus") == "Safetystatus: ROBOT_EMERGENCY_STOP"
        assert await upload(controller) == 1
        controller.fault("safety", "NORMAL")
        dashboard.answer("power off")
        assert dashboard.answer("robotmode") == "Robotmode: POWER_OFF"
        assert await upload(controller) == 1
        dashboard.answer("power on")
        dashboard.answer("brake release")
        assert dashboard.answer("robotmode") == "Robotmode: RUNNING"
        controller.fault("play", "pick.urp")
        assert dashboard.answer("programState") == "PLAYING pick.urp"
        assert not controller.script.running  # the pendant's program runs, not ur-rtde's
        assert await upload(controller) == 2  # ur-rtde's program replaces it
        assert controller.script.running
        # A script sent over the network is not the loaded program.
        assert dashboard.answer("programState") == "STOPPED pick.urp"
    finally:
        await controller.script_port.close()


@pytest.mark.parametrize(
    "status",
    ["SAFEGUARD_STOP", "SYSTEM_EMERGENCY_STOP", "ROBOT_EMERGENCY_STOP", "VIOLATION", "FAULT",
     "RECOVERY"],
)  # fmt: skip
async def test_a_safety_stop_ends_the_program_and_it_stays_ended_once_cleared(
    setup: Setup, status: str
) -> None:
    world = World(setup.robot, setup.scene)
    controller = ArmController("127.0.0.59", world.arms["left"], world.grippers["left"], SimClock())
    dashboard = controller.dashboard
    await controller.script_port.start()
    try:
        assert await upload(controller) == 2
        controller.fault("safety", status)
        assert controller.state.values["runtime_state"] == 1  # the program stopped
        controller.begin_cycle(0.0, 0.002)
        world.step()
        controller.end_cycle(0.0, 0.002)  # every cycle reports the status held
        assert dashboard.answer("safetystatus") == f"Safetystatus: {status}"
        assert controller.state.values["safety_status_bits"] == 1 << (
            controller.state.values["safety_mode"] - 1  # type: ignore[operator]
        )
        assert await upload(controller) == 1  # nothing starts while it lasts
        controller.fault("safety", "NORMAL")
        controller.end_cycle(0.0, 0.004)
        assert dashboard.answer("safetystatus") == "Safetystatus: NORMAL"
        assert controller.state.values["runtime_state"] == 1  # cleared, still ended
        assert await upload(controller) == 2  # a new upload plays
    finally:
        await controller.script_port.close()


async def test_reduced_safety_keeps_the_program_and_a_bad_status_is_refused(setup: Setup) -> None:
    world = World(setup.robot, setup.scene)
    controller = ArmController("127.0.0.60", world.arms["left"], world.grippers["left"], SimClock())
    controller.script.load()
    controller.fault("safety", "REDUCED")
    assert controller.dashboard.answer("safetystatus") == "Safetystatus: REDUCED"
    assert controller.state.values["runtime_state"] == 2  # normal operation, tighter limits
    with pytest.raises(ValueError, match=r"^safety 'PROTECTIVE_STOP': not one of NORMAL, "):
        controller.fault("safety", "PROTECTIVE_STOP")  # that is `pstop`, with UR's 5 s rule
