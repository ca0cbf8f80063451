"""The serial leader driver through real pseudo-terminals, fed by the ESP32 emulator."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from controllers.leader_calibration import RAW, LeaderCalibration
from drivers.base import LeaderError
from drivers.scripted_leader import LeaderScript
from drivers.spark.leader import SerialLeader
from drivers.wire.leader_frame import LeaderFrame
from sim.esp32_emulator import Esp32Emulator, Faults
from sparkd.setup.config import Setup
from sparkd.timing.clock import RealClock

START = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])


def wave() -> LeaderScript:
    """Every joint moving, so consecutive frames differ."""
    return LeaderScript(
        q=lambda t: START + 0.3 * np.sin(2.0 * t + np.arange(6)),
        gripper=lambda t: 0.5 + 0.5 * math.sin(t),
        pedal=((0.0, math.inf),),
    )


def calibration(setup: Setup) -> LeaderCalibration:
    robot = setup.robot
    return LeaderCalibration(RAW, robot.column("q_min_rad"), robot.column("q_max_rad"), 14)


async def until(event_source: SerialLeader, done, timeout_s: float = 2.0) -> None:
    """Wait on the leader's sample events until `done()` holds."""

    async def wait() -> None:
        while not done():
            event_source.arrived.clear()
            await event_source.arrived.wait()

    await asyncio.wait_for(wait(), timeout_s)


class Collected:
    """Every frame the leader's decoder accepts (test instrumentation of the driver)."""

    def __init__(self, leader: SerialLeader) -> None:
        self.frames: list[LeaderFrame] = []
        feed = leader.decoder.feed

        def collecting(data: bytes) -> list[LeaderFrame]:
            out = feed(data)
            self.frames.extend(out)
            return out

        leader.decoder.feed = collecting  # type: ignore[method-assign]


@pytest.fixture
async def link_tasks():
    tasks: list[asyncio.Task] = []
    yield tasks
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


@pytest.mark.slow
async def test_10s_at_1khz_loses_no_frame(setup: Setup, link_tasks) -> None:
    clock = RealClock()
    emulator = Esp32Emulator(wave(), RAW, clock)
    leader = SerialLeader(emulator.path, calibration(setup), clock)
    link_tasks.append(asyncio.create_task(leader.link.run()))
    await asyncio.wait_for(leader.link.connected.wait(), 2.0)
    await emulator.run(frames=10_000)
    await until(leader, lambda: leader.frame is not None and leader.frame.seq == 9_999)
    assert emulator.frames_sent == 10_000 and emulator.write_failures == 0
    assert leader.decoder.frames == 10_000
    assert leader.seq_gaps == 0 and leader.bad_frames == 0
    emulator.unplug()


async def test_bit_errors_never_pass_and_the_rest_arrives(setup: Setup, link_tasks) -> None:
    clock = RealClock()
    emulator = Esp32Emulator(wave(), RAW, clock, faults=Faults(bit_error_rate=1e-3, seed=7))
    leader = SerialLeader(emulator.path, calibration(setup), clock)
    got = Collected(leader)
    link_tasks.append(asyncio.create_task(leader.link.run()))
    await asyncio.wait_for(leader.link.connected.wait(), 2.0)
    await emulator.run(frames=3_000)
    last = emulator.log[-1].seq
    await until(leader, lambda: bool(got.frames) and got.frames[-1].seq >= last - 5)
    sent = {f.seq: f for f in emulator.log}
    # At 1e-3 a 27-byte frame is hit one time in five: hundreds of corrupted frames...
    assert emulator.frames_faulted > 300
    # ... none of which is accepted: every accepted frame is exactly one that was sent,
    assert all(f == sent[f.seq] for f in got.frames)
    # ... while the intact ones arrive (a hit delimiter can take its clean neighbour along).
    assert len(got.frames) >= emulator.frames_sent - emulator.frames_faulted
    assert leader.bad_frames >= emulator.frames_faulted // 2
    emulator.unplug()


async def test_split_concatenated_dropped_and_boot_noise_are_survived(
    setup: Setup, link_tasks
) -> None:
    clock = RealClock()
    faults = Faults(split=True, concat=3, drop_byte_rate=2e-3, seed=3)
    emulator = Esp32Emulator(wave(), RAW, clock, faults=faults)
    leader = SerialLeader(emulator.path, calibration(setup), clock)
    got = Collected(leader)
    link_tasks.append(asyncio.create_task(leader.link.run()))
    await asyncio.wait_for(leader.link.connected.wait(), 2.0)
    emulator.boot()  # the reset that opening the port triggers on a dev board
    await emulator.run(frames=1_500)
    await until(leader, lambda: bool(got.frames) and got.frames[-1].seq >= 1_490)
    sent = {f.seq: f for f in emulator.log}
    assert all(f == sent[f.seq] for f in got.frames)
    assert len(got.frames) >= emulator.frames_sent - emulator.frames_faulted
    assert leader.decoder.skipped_blocks >= 1  # the boot messages, not counted as link faults
    emulator.unplug()


async def test_samples_are_calibrated_and_flag_encoder_errors(setup: Setup, link_tasks) -> None:
    clock = RealClock()
    faults = Faults(encoder_error=((0.3, 0.6),))
    emulator = Esp32Emulator(wave(), RAW, clock, faults=faults)
    leader = SerialLeader(emulator.path, calibration(setup), clock)
    link_tasks.append(asyncio.create_task(leader.link.run()))
    run = asyncio.create_task(emulator.run(frames=800))
    await until(leader, lambda: (s := leader.latest()) is not None and s.device_time_s > 0.1)
    sample = leader.latest()
    assert sample is not None and sample.errors is LeaderError.NONE and sample.pedal
    # 14-bit counts: angles come back within half a count of the script's at the frame's time,
    # which the frame carries in whole µs (the wave moves 0.6 rad/s at most: 6e-7 rad in 1 µs).
    half_count = math.pi / 16384
    assert np.max(np.abs(sample.q - wave().q(sample.device_time_s))) < half_count + 6e-7
    assert sample.gripper == pytest.approx(wave().gripper(sample.device_time_s), abs=1e-3)
    await until(leader, lambda: leader.latest().device_time_s > 0.35)  # type: ignore[union-attr]
    assert leader.latest().errors & LeaderError.ENCODER  # type: ignore[union-attr]
    await until(leader, lambda: leader.latest().device_time_s > 0.65)  # type: ignore[union-attr]
    assert leader.latest().errors is LeaderError.NONE  # type: ignore[union-attr]
    await run
    emulator.unplug()


async def test_legacy_json_frames_are_read(setup: Setup, link_tasks) -> None:
    clock = RealClock()
    emulator = Esp32Emulator(wave(), RAW, clock, protocol="json")
    leader = SerialLeader(emulator.path, calibration(setup), clock)
    link_tasks.append(asyncio.create_task(leader.link.run()))
    await emulator.run(frames=15)  # half a second at the firmware's 30 Hz
    await until(leader, lambda: leader.decoder.frames >= 14)
    sample = leader.latest()
    assert sample is not None and sample.pedal
    assert np.max(np.abs(sample.q - wave().q(sample.device_time_s))) < 2e-3  # ms timestamps
    assert leader.bad_frames == 0
    emulator.unplug()


async def test_a_device_stuck_mid_frame_leaves_no_partial_sample(setup: Setup, link_tasks) -> None:
    clock = RealClock()
    emulator = Esp32Emulator(wave(), RAW, clock)
    leader = SerialLeader(emulator.path, calibration(setup), clock)
    got = Collected(leader)
    link_tasks.append(asyncio.create_task(leader.link.run()))
    await asyncio.wait_for(leader.link.connected.wait(), 2.0)
    await emulator.run(frames=200)
    await until(leader, lambda: leader.decoder.frames == 200)
    emulator.stop_mid_frame()
    assert leader.decoder.pending_bytes == 0  # nothing of it yet
    # It comes back talking: the cut frame and the next one share a block and are dropped
    # together, and everything after arrives.
    emulator.silent = False
    await emulator.run(frames=300)
    await until(leader, lambda: leader.frame is not None and leader.frame.seq == 299)
    sent = {f.seq: f for f in emulator.log}
    assert all(f == sent[f.seq] for f in got.frames)
    assert leader.decoder.frames == 299 and leader.bad_frames == 1
    emulator.unplug()
