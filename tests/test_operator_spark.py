"""`sparkd operator`'s bridge with SPARK hardware on real ptys (the ESP32 emulator for the leader
arm, the glove emulator for the force glove) against the robot in every remote mode: the
leader drives the simulated arm, and the glove buzzes only in the glove modes."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from controllers.guard import ArmMode
from controllers.kinematics import DHChain
from controllers.leader_calibration import RAW
from drivers.base import SafetyMode
from drivers.scripted_leader import push_script
from sim.esp32_emulator import Esp32Emulator
from sim.glove_emulator import GloveEmulator
from sparkd.remote.operator_bridge import OperatorBridge
from sparkd.setup.config import Setup, write_calibration
from sparkd.setup.modes import Mode
from sparkd.wiring.leaders import make_gloves, make_leaders
from tests.support.remote import remote_daemon, token
from tests.support.ur import until

PRESS_M = 0.03
"""How far below the table top the leader takes the gripper [m]."""


@pytest.mark.parametrize(
    "mode",
    [
        "remote-basic",
        # The press's wrench points straight down, and the force controller backs off in
        # time, only with the arm driven at its real rate.
        pytest.param("remote-fg", marks=pytest.mark.realtime),
        pytest.param("remote-fc", marks=pytest.mark.realtime),
        pytest.param("remote-fgc", marks=pytest.mark.realtime),
    ],
)
async def test_spark_hardware_drives_the_robot_in_each_remote_mode(
    setup: Setup, tmp_path: Path, mode: str
) -> None:
    async with remote_daemon(setup, mode) as (daemon, remote):
        clock = daemon.clock
        left = daemon.controls["left"]
        start_q = np.array(setup.scene.arms[0].start_q_rad)
        chain = DHChain(setup.robot)
        table_in_base = setup.scene.table.top_z_m - setup.scene.arms[0].base_pos_m[2]
        drop = chain.tcp_position(start_q)[2] - table_in_base + PRESS_M
        # Pedal down from 0.5 s, then the gripper goes down into the table from 1.5 s.
        script = push_script(chain, start_q, drop, start_s=1.5, speed_m_s=0.15)
        esp32 = Esp32Emulator(script, RAW, clock)
        glove = GloveEmulator(clock)
        calibration = tmp_path / "calibration.toml"
        write_calibration(calibration, {"left": RAW})
        leaders, services = make_leaders(f"serial:left={esp32.path}", setup, clock, calibration)
        gloves, glove_services = make_gloves(f"serial:left={glove.path}", setup, clock)
        bridge = OperatorBridge(remote.signalling.url, token(remote), leaders, gloves, clock)
        jobs = [esp32.run(), bridge.run(), *(s() for s in (*services, *glove_services))]
        tasks = [asyncio.create_task(job) for job in jobs]
        try:
            following = (ArmMode.ALIGNING, ArmMode.ENGAGED)
            await until(lambda: left.guard.mode in following, 10.0, "the SPARK arm engaged")
            # Down to the table: the force reaches the operator's glove in the glove modes.
            await until(lambda: np.linalg.norm(left.arm.state().wrench[:3]) > 20.0, 10.0,
                        "the gripper presses on the table")  # fmt: skip
            await until(lambda: bridge.haptics_received > 50, 2.0, "haptics arrive")
            glove.changed.clear()
            await asyncio.wait_for(glove.changed.wait(), 2.0)
            buzzed = [levels for _, levels in glove.history if any(levels)]
            if Mode(mode).glove:
                # The table pushes up (base +z: the tool's −z, motor 5, in the default tool
                # frame, the tool pointing down): that motor leads, driven more over the press
                # than any other and the hardest of all. (The force controller yields along
                # the force, friction included, so a moment's sideways drag may lead a sample:
                # one run had 3 of 6 samples led by a sideways motor.)
                drive = np.sum(buzzed, axis=0)
                assert buzzed and drive[5] == drive.max(), drive
                assert max(v[5] for v in buzzed) == max(max(v) for v in buzzed)
            else:
                assert not buzzed  # no glove mode: the glove hears only zeros
            stopped = lambda: left.arm.state().safety_mode is SafetyMode.PROTECTIVE_STOP  # noqa: E731
            if Mode(mode).force_control:
                # The force controller backs off instead of pressing on: no protective stop,
                # while the leader still holds 3 cm below the table.
                pressed = clock.now()
                await until(lambda: clock.now() > pressed + 1.5, 3.0, "the press held")
                assert not stopped() and left.guard.protective_stops == 0
            else:
                await until(stopped, 5.0, "the mirror presses on into a protective stop")
            assert remote.leaders.bad_messages == 0 and remote.leaders.received > 100
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            glove.close()
