"""The daemon on `--backend ur`: the guard, the link workers and the grippers together,
against the emulated controllers, with the unmodified ur-rtde client in the workers."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers.guard import ArmMode
from drivers.robotiq import RobotiqGripper, RobotiqParams
from sim.fault_port import ask
from sparkd.bench.ur import counted
from sparkd.control.signals import recover_on_signal
from sparkd.service import metrics
from sparkd.setup.config import Setup, with_follower
from sparkd.timing.clock import RealClock
from sparkd.wiring.robot import build_ur, open_ur_arms
from tests.support import realtime
from tests.support.leaders import FootLeader
from tests.support.ur import link_params, until, ur_controllers

pytestmark = pytest.mark.ur

SPARKD = str(Path(sys.executable).parent / "sparkd")


async def max_speed(host: str) -> float:
    return max(map(abs, (await ask(host, "stats"))["qd"]))


@pytest.mark.realtime  # the daemon and the link workers at 500 Hz on the real clock
async def test_a_killed_worker_stops_the_arm_and_only_the_pedal_moves_it_again(
    setup: Setup,
) -> None:
    hosts = ("127.0.0.131", "127.0.0.132")
    setup = setup.model_copy(update={"ur": link_params(*hosts)})
    clock = RealClock()
    with ur_controllers(*hosts):
        arms = await open_ur_arms(setup)
        start = {m.name: np.array(m.start_q_rad) for m in setup.scene.arms}
        leaders = {
            n: FootLeader(q + np.array([0.3, 0, 0, 0, 0, 0]), clock) for n, q in start.items()
        }
        daemon = build_ur(setup, clock, leaders, arms)  # type: ignore[arg-type]
        realtime.watch(daemon.control_loop)  # the test's own record, if it fails
        guard, left = daemon.controls["left"].guard, arms["left"]
        daemon.start()
        try:
            await until(lambda: daemon.control_loop.ticks > 5, 1.0, "the pedal seen up")
            leaders["left"].pedal = True
            await until(lambda: guard.mode is ArmMode.ALIGNING, 1.0, "the soft start began")
            await until(lambda: at_speed(hosts[0]), 3.0, "the arm moves")
            assert left.worker_pid is not None
            os.kill(left.worker_pid, signal.SIGKILL)
            await until(lambda: guard.mode is ArmMode.STOPPED, 1.0, "the guard stopped the arm")
            # The emulated controller's watchdog stops the arm; how fast it does is the
            # realtime UR link tests' to judge, not this one's on a loaded machine.
            await until(lambda: at_rest(hosts[0]), 3.0, "the watchdog stopped the arm")
            await until(lambda: left.restarts == 1 and left.streaming, 10.0, "a new worker")
            (restarts,) = metrics.ur_links(arms)()  # what the metrics endpoint serves
            assert [(s.labels["arm"], s.value) for s in restarts.samples] == [
                ("left", 1),
                ("right", 0),
            ]
            # The pedal is still down: the guard waits for it to come up and go down again.
            for _ in range(50):
                assert await max_speed(hosts[0]) < 1e-3
                assert guard.mode is ArmMode.STOPPED
            leaders["left"].pedal = False
            await until(lambda: guard.mode is ArmMode.IDLE, 2.0, "the pedal came up")
            leaders["left"].pedal = True
            await until(lambda: guard.mode is ArmMode.ALIGNING, 2.0, "engaged again")
            await until(lambda: at_speed(hosts[0]), 3.0, "the arm moves again")
        finally:
            daemon.enabled = False
            await daemon.shutdown()


async def at_rest(host: str) -> bool:
    return await max_speed(host) < 1e-3


async def at_speed(host: str) -> bool:
    return await max_speed(host) > 0.05


@pytest.mark.slow
@pytest.mark.realtime  # the link workers at 500 Hz on the real clock
async def test_the_workers_read_joint_torques_only_for_a_follower_that_reads_them(
    setup: Setup,
) -> None:
    """The mirror and the force controller on the wrist F/T sensor leave every controller
    cycle to speedJ; on residual joint torques, getJointTorques takes every other one."""
    hosts = ("127.0.0.135", "127.0.0.136")
    setup = setup.model_copy(update={"ur": link_params(*hosts)})
    with ur_controllers(*hosts):
        for follower, torques in [
            ("mirror", False), ("force:sparkd", False), ("force:sparkd-torque", True)
        ]:  # fmt: skip
            arms = await open_ur_arms(with_follower(setup, follower))
            try:
                _, counts = await counted(dict(zip(arms, hosts, strict=True)), asyncio.sleep(0.5))
            finally:
                await asyncio.gather(*(a.close() for a in arms.values()))
            for c in counts.values():
                assert c.speedj > 0 and (c.torques > 0) is torques, (follower, c)


async def test_the_gripper_closes_and_opens_through_the_emulated_urcap() -> None:
    hosts = ("127.0.0.133", "127.0.0.134")
    with ur_controllers(*hosts):
        gripper = RobotiqGripper(RobotiqParams(host=hosts[0]))

        task = asyncio.create_task(gripper.run())
        try:
            gripper.command(0.0, 1.0, 0.5)
            await until(lambda: gripper.state().width < 0.1, 5.0, "closed")
            gripper.command(1.0, 1.0, 0.5)
            await until(lambda: gripper.state().width > 0.9, 5.0, "open")
        finally:
            task.cancel()
    assert gripper.sent_commands == 2 and gripper.errors == 0


@pytest.mark.realtime
def test_sparkd_runs_two_emulated_ur5e_arms_end_to_end(tmp_path: Path) -> None:
    """`sparkd sim ur` beside `sparkd run --backend ur` with the scripted demo leader: refused
    before anything reaches the controllers, then run as declared unattended."""
    emulator = subprocess.Popen(
        [SPARKD, "sim", "ur", "--duration", "60"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emulator.stdout is not None
        assert emulator.stdout.readline().startswith("UR controllers on 127.0.0.2, 127.0.0.3")
        report = tmp_path / "r.json"
        run = [SPARKD, "run", "--backend", "ur", "--duration", "8", "--leader", "scripted:demo",
               "--report", str(report)]  # fmt: skip
        refused = subprocess.run(run, capture_output=True, text=True, timeout=60, check=False)
        assert refused.returncode == 2 and refused.stdout == "", refused.stderr
        assert refused.stderr.splitlines() == [
            "sparkd: error: --leader scripted:demo on --backend ur moves real arms with no "
            "person's pedal: give a person's leader (--leader serial[:PORTS]) or declare the "
            "run unattended (--unattended)"
        ]
        for host in ("127.0.0.2", "127.0.0.3"):  # no link worker ever spoke to a controller
            stats = asyncio.run(ask(host, "stats"))
            assert stats["packages_sent"] == 0 and stats["commands"] == {}, stats
        assert not report.exists()
        done = subprocess.run(
            [*run, "--unattended"], capture_output=True, text=True, timeout=60, check=False
        )
    finally:
        emulator.send_signal(signal.SIGINT)
        emulator.wait(timeout=10)
    assert done.returncode == 0, done.stderr
    result = json.loads(report.read_text())
    assert result["backend"] == "ur", done.stderr
    # Its own deadline record, for the judge of a failure (tests/support/realtime.py).
    realtime.record(result["overruns"] / (result["ticks"] + result["overruns"]))
    for arm in result["arms"].values():
        # Engaged through the soft start and followed the demo within a few centirad; the
        # link's extra 2–4 ms of delay shows as a larger tracking error than in the sim.
        # (Engaged time is counted in ticks: a loaded machine's missed deadlines shorten it.)
        assert arm["engaged_s"] > 3.5 and arm["estops"] == 0, done.stdout + done.stderr
        assert 0.3 < arm["max_speed_rad_s"] <= np.pi
        assert arm["tracking_error_rad"]["p99"] < 0.05


# The recovery needs the link up for UR's 5 s and more: on a machine that cannot hold 500 Hz
# the links drop meanwhile (worker exits 3), and the recovery rightly fails.
@pytest.mark.realtime
async def test_sigusr1_recovers_a_protective_stop_on_the_ur_backend(setup: Setup) -> None:
    """`systemctl kill -s USR1 sparkd` on real arms: the worker unlocks after UR's 5 s, the
    program plays again, and the arm waits for a new pedal press."""
    hosts = ("127.0.0.133", "127.0.0.134")
    setup = setup.model_copy(update={"ur": link_params(*hosts)})
    clock = RealClock()
    with ur_controllers(*hosts):
        arms = await open_ur_arms(setup)
        leaders = {m.name: FootLeader(np.array(m.start_q_rad), clock) for m in setup.scene.arms}
        daemon = build_ur(setup, clock, leaders, arms)  # type: ignore[arg-type]
        realtime.watch(daemon.control_loop)  # the test's own record, if it fails
        left = daemon.controls["left"]
        daemon.start()
        try:
            await ask(hosts[0], "pstop")
            await until(lambda: left.snapshot.protective_stop, 5.0, "the guard saw the stop")
            recover_on_signal(daemon)
            os.kill(os.getpid(), signal.SIGUSR1)

            def recovered() -> bool:
                return arms["left"].state().program_running and left.snapshot.mode is ArmMode.IDLE

            await until(recovered, 20.0, "the program plays again, the arm idle")
            stats = await ask(hosts[0], "stats")
            assert stats["safety_mode"] == 1 and stats["early_unlocks"] == 0
            assert stats["protective_stops"] == 1
            assert await max_speed(hosts[0]) < 1e-3  # nothing moves without a new press
        finally:
            daemon.enabled = False
            await daemon.shutdown()


UR_SAFETY_STOPS = {
    "SAFEGUARD_STOP": "safeguard stop",
    "SYSTEM_EMERGENCY_STOP": "system emergency stop",
    "ROBOT_EMERGENCY_STOP": "robot emergency stop",
    "VIOLATION": "safety violation",
    "FAULT": "safety fault",
}
"""The controller's safety stops the fault port can hold (`safety NAME`), and their causes."""


@pytest.mark.slow
@pytest.mark.realtime  # the daemon and the link workers at 500 Hz on the real clock
async def test_each_safety_stop_of_the_controller_holds_the_arm_until_normal_and_pressed(
    setup: Setup,
) -> None:
    """The emulated controller put in each of UR's safety stops while the arm moves: the guard
    sends zero and says which stop it is, and the arm moves again only once the status is
    normal, the program plays again (a new link worker uploads it) and the pedal has been
    released and pressed; a press during the stop does nothing."""
    hosts = ("127.0.0.137", "127.0.0.138")
    link = link_params(*hosts).model_copy(update={"restart_backoff_s": (0.2, 0.2)})
    setup = setup.model_copy(update={"ur": link})
    clock = RealClock()
    with ur_controllers(*hosts, lifetime_s=150.0):
        arms = await open_ur_arms(setup)
        start = {m.name: np.array(m.start_q_rad) for m in setup.scene.arms}
        leaders = {n: FootLeader(q, clock) for n, q in start.items()}
        daemon = build_ur(setup, clock, leaders, arms)  # type: ignore[arg-type]
        realtime.watch(daemon.control_loop)  # the test's own record, if it fails
        left, foot = daemon.controls["left"], leaders["left"]
        away = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
        daemon.start()
        try:
            await until(lambda: daemon.control_loop.ticks > 5, 1.0, "the pedal seen up")
            for k, (status, cause) in enumerate(UR_SAFETY_STOPS.items()):
                foot.q = start["left"] + (away if k % 2 == 0 else -away)  # somewhere to go
                foot.pedal = True
                await until(lambda: at_speed(hosts[0]), 5.0, f"the arm moves before {status}")
                await ask(hosts[0], f"safety {status}")
                await until(lambda c=cause: left.snapshot.reason.startswith(c + ": "), 1.0, status)
                assert left.snapshot.mode is ArmMode.STOPPED
                await until(lambda: not np.any(left.snapshot.qd_sent_rad_s), 1.0, "zero sent")
                await until(lambda: at_rest(hosts[0]), 3.0, f"at rest in {status}")
                foot.pedal = False  # released and pressed during the stop: nothing
                ticks = daemon.control_loop.ticks
                await until(lambda t=ticks: daemon.control_loop.ticks > t + 20, 1.0, "ticks")
                foot.pedal = True
                for _ in range(20):
                    assert await max_speed(hosts[0]) < 1e-3, status
                    assert left.snapshot.mode is ArmMode.STOPPED, status
                await ask(hosts[0], "safety NORMAL")

                def playing() -> bool:
                    return arms["left"].streaming and left.arm.state().program_running

                await until(playing, 20.0, f"the program plays again after {status}")
                for _ in range(50):  # normal and playing, the pedal held: still nothing
                    assert await max_speed(hosts[0]) < 1e-3, status
                    assert left.snapshot.mode is ArmMode.STOPPED, status
                foot.pedal = False
                await until(lambda: left.snapshot.mode is ArmMode.IDLE, 2.0, "the pedal up")
            foot.pedal = True  # and pressed: the arm follows again
            await until(lambda: at_speed(hosts[0]), 5.0, "the arm moves after the last stop")
        finally:
            daemon.enabled = False
            await daemon.shutdown()
