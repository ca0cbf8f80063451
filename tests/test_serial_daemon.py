"""The daemon driving the simulated arms from SPARK arms on real ptys, on the real clock."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import subprocess
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from controllers.guard import ArmMode
from controllers.leader_calibration import RAW, LeaderCalibration
from drivers.scripted_leader import LeaderScript
from drivers.spark.leader import SerialLeader
from sim.esp32_emulator import Esp32Emulator
from sim.glove_emulator import GloveEmulator
from sparkd.control.arm_control import ArmControl
from sparkd.control.daemon import Daemon
from sparkd.setup.config import Setup, write_calibration
from sparkd.timing.clock import RealClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim

START = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])


def nearby(offset: float = 0.2) -> LeaderScript:
    """Held a little away from the follower's start, the pedal up (`press` presses it)."""
    target = START + np.array([offset, 0.0, 0.0, 0.0, 0.0, 0.0])
    return LeaderScript(q=lambda t: target.copy(), gripper=lambda t: 0.0, pedal=())


async def press(emulator: Esp32Emulator, probe: Probe, control: ArmControl) -> None:
    """Press the emulated leader's pedal once the daemon has seen it up (a pedal held since
    before the daemon started would rightly not engage)."""
    await probe.until(lambda: control.leader.latest() is not None and control.snapshot.reason
                      == "pedal up")  # fmt: skip
    t = emulator.clock.now() - emulator.start_s
    emulator.script = replace(emulator.script, pedal=((t, math.inf),))


class Probe:
    """Checks a condition every control tick of the daemon and wakes whoever awaits it."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self._waiting: list[tuple[Callable[[], bool], asyncio.Future[float]]] = []
        daemon.add_loop("probe", daemon.control_loop.period_s, self._tick)

    def _tick(self, now_s: float) -> None:
        for cond, fut in list(self._waiting):
            if not fut.done() and cond():
                fut.set_result(now_s)
                self._waiting.remove((cond, fut))

    async def until(self, cond: Callable[[], bool], timeout_s: float = 5.0) -> float:
        """The daemon time at which `cond` first held."""
        fut: asyncio.Future[float] = asyncio.get_running_loop().create_future()
        self._waiting.append((cond, fut))
        return await asyncio.wait_for(fut, timeout_s)


def serial_daemon(setup: Setup, emulator: Esp32Emulator, tmp_path: Path, clock: RealClock):
    cal = tmp_path / "calibration.toml"
    write_calibration(cal, {"left": RAW})
    leaders, services = make_leaders(f"serial:left={emulator.path}", setup, clock, cal)
    daemon = build_sim(setup, clock, leaders, services=services)
    return daemon, Probe(daemon)


async def test_unplug_stops_the_arm_and_a_replug_reconnects_within_a_second(
    setup: Setup, tmp_path: Path
) -> None:
    clock = RealClock()
    emulator = Esp32Emulator(nearby(), RAW, clock, link=tmp_path / "usb-SPARK-left")
    daemon, probe = serial_daemon(setup, emulator, tmp_path, clock)
    left = daemon.controls["left"]
    link = left.leader.link  # type: ignore[attr-defined]
    daemon.start()
    frames = asyncio.create_task(emulator.run())
    try:
        await press(emulator, probe, left)
        await probe.until(lambda: left.guard.mode is ArmMode.ENGAGED)
        unplugged = clock.now()
        emulator.unplug()
        stopped = await probe.until(lambda: left.guard.mode is ArmMode.STOPPED)
        assert stopped - unplugged < setup.guard.leader_timeout_s + 0.05  # a few ticks of jitter
        await probe.until(lambda: not left.telemetry.last.qd.any())  # type: ignore[union-attr]
        emulator.plug_in()
        replugged = clock.now()
        await asyncio.wait_for(link.connected.wait(), 1.0)
        assert link.connects == 2 and clock.now() - replugged < 1.0
        # Fresh samples with the pedal still held: the arm waits for a new press.
        await probe.until(lambda: left.leader.latest().host_time_s > replugged)  # type: ignore[union-attr]
        await probe.until(lambda: "release the pedal" in left.telemetry.last.reason)  # type: ignore[union-attr]
        assert left.guard.mode is ArmMode.STOPPED
    finally:
        frames.cancel()
        await daemon.shutdown()
        emulator.unplug()


async def test_the_published_json_firmware_at_30hz_drives_a_sim_arm(
    setup: Setup, tmp_path: Path
) -> None:
    clock = RealClock()
    emulator = Esp32Emulator(nearby(0.3), RAW, clock, protocol="json")
    daemon, probe = serial_daemon(setup, emulator, tmp_path, clock)
    left = daemon.controls["left"]
    daemon.start()
    frames = asyncio.create_task(emulator.run())
    try:
        await press(emulator, probe, left)
        await probe.until(lambda: left.guard.mode is ArmMode.ENGAGED, timeout_s=8.0)
        # Engaged within the alignment tolerance of the leader's pose as the encoders read it
        # (0.3 rad off the start, give or take a 14-bit step).
        sample = left.leader.latest()
        assert sample is not None
        target = START + np.array([0.3, 0, 0, 0, 0, 0])
        assert np.max(np.abs(sample.q - target)) < 2 * np.pi / 2**14
        assert np.max(np.abs(left.arm.state().q - sample.q)) < setup.guard.align_tolerance_rad
        assert left.leader.bad_frames == 0
    finally:
        frames.cancel()
        await daemon.shutdown()
        emulator.unplug()


async def _sparkd_run(
    tmp_path: Path, duration_s: float, leader: str, *args: str
) -> tuple[asyncio.subprocess.Process, Path]:
    """`sparkd run` on the simulated bench from the leader `leader` with its calibration
    written first; the process and where its report will be."""
    cal = tmp_path / "calibration.toml"
    write_calibration(cal, {"left": RAW})
    report = tmp_path / "r.json"
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sparkd.cli", "run", "--clock", "real", "--duration",
        str(duration_s), "--leader", leader, "--calibration", str(cal), "--report", str(report),
        *args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    return proc, report


async def test_the_cli_runs_the_sim_arms_from_serial_leader_and_glove(tmp_path: Path) -> None:
    clock = RealClock()
    leader = Esp32Emulator(replace(nearby(), pedal=()), RAW, clock)
    glove = GloveEmulator(clock)
    frames = asyncio.create_task(leader.run())
    proc, report = await _sparkd_run(tmp_path, 6.0, f"serial:{leader.path}",
                                     "--glove", f"serial:left={glove.path}")  # fmt: skip
    # The daemon is up once its haptics loop talks to the glove; only then is the pedal pressed
    # (a pedal held since the daemon started would rightly not engage).
    await asyncio.wait_for(glove.changed.wait(), 30.0)
    t = clock.now() - leader.start_s
    leader.script = replace(leader.script, pedal=((t + 0.1, math.inf),))
    _, err = await proc.communicate()
    frames.cancel()
    leader.unplug()
    assert proc.returncode == 0, err.decode()
    arms = json.loads(report.read_text())["arms"]
    assert arms["left"]["engaged_s"] > 1.0 and arms["right"]["engaged_s"] == 0.0
    # The glove heard from the daemon all along, and was switched off at the end.
    assert len(glove.history) > 50
    assert glove.history[-1][1] == (0.0,) * 6
    glove.close()


async def test_sim_esp32_prints_ptys_that_stream_leader_frames(setup: Setup) -> None:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sparkd.cli", "sim", "esp32", "--gloves", "--duration", "20",
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None
    lines = [(await asyncio.wait_for(proc.stdout.readline(), 30.0)).decode() for _ in range(4)]
    paths = dict(line.strip().split(": ", 1) for line in lines)
    assert set(paths) == {"left leader", "right leader", "left glove", "right glove"}
    clock = RealClock()
    robot = setup.robot
    cal = LeaderCalibration(RAW, robot.column("q_min_rad"), robot.column("q_max_rad"), 14)
    leader = SerialLeader(paths["right leader"], cal, clock)
    link = asyncio.create_task(leader.link.run())
    try:
        for _ in range(20):
            leader.arrived.clear()
            await asyncio.wait_for(leader.arrived.wait(), 5.0)
        assert leader.decoder.frames >= 20 and leader.bad_frames == 0
    finally:
        link.cancel()
        proc.terminate()
        await proc.wait()
    assert proc.returncode == 0  # SIGTERM ends it cleanly


async def test_a_pedal_held_from_the_start_is_named_as_the_reason_the_arm_does_not_move(
    tmp_path: Path,
) -> None:
    """A new user's first run: SPARK's published firmware on a pty, its pedal held from the
    start. The status line, the log and the report all say what to do."""
    clock = RealClock()
    leader = Esp32Emulator(replace(nearby(), pedal=((0.0, math.inf),)), RAW, clock,
                           protocol="json")  # fmt: skip
    frames = asyncio.create_task(leader.run())
    proc, report = await _sparkd_run(tmp_path, 4.0, f"serial:left={leader.path}", "--status")
    _, err = await proc.communicate()
    frames.cancel()
    leader.unplug()
    assert proc.returncode == 0, err.decode()
    why = "release the pedal, then press it to engage"
    lines = err.decode().splitlines()
    assert any(f"left idle ({why}) err" in line for line in lines if " Hz | " in line)
    # One log line when the reason began, none for the seconds it lasted.
    # (A loaded host's pause can make the leader stale for a moment: a change, and a line.)
    said = [line.removeprefix("sparkd: left: ") for line in lines if "sparkd: left: " in line]
    assert f"idle: {why}" in said and said[-1] == "idle: motion disabled by the daemon"
    assert all(a != b for a, b in itertools.pairwise(said))
    left = json.loads(report.read_text())["arms"]["left"]
    assert left["mode"] == "idle" and left["reason"] == why
    assert left["still_s"][why] > 1.0 and left["engaged_s"] == 0.0
