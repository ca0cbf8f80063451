"""Benchmarks of the SPARK leader path: decoding (`leader.decode_frames_per_s`), the pty hop
(`leader.pty_latency_us`) and sample → command (`leader.sample_to_command_us`). What each
measures: docs/architecture.md, "The bench".
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from controllers.leader_calibration import RAW, LeaderCalibration
from drivers.scripted_leader import LeaderScript
from drivers.spark.leader import SerialLeader
from drivers.wire.leader_frame import (
    LeaderFrame,
    LeaderStreamDecoder,
    encode_leader_frame,
    encode_leader_json,
)
from sim.esp32_emulator import Esp32Emulator
from sparkd.setup.config import Setup, write_calibration
from sparkd.timing.clock import RealClock
from sparkd.timing.stats import Samples
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim

Entry = dict[str, object]


def _frames(n: int) -> list[LeaderFrame]:
    rng = np.random.default_rng(0)
    return [
        LeaderFrame(k & 0xFFFF, k * 1000, tuple(rng.integers(0, 16384, 7).tolist()), 0, 0,
                    k % 2 == 0, False, 0, None)
        for k in range(n)
    ]  # fmt: skip


def decode_rate(wire: bytes, frames: int, repeats: int = 5) -> float:
    """Frames per second through `feed`, the best of `repeats` passes over `wire`."""
    best = math.inf
    for _ in range(repeats):
        decoder = LeaderStreamDecoder()
        start = time.perf_counter()
        for k in range(0, len(wire), 1024):
            decoder.feed(wire[k : k + 1024])
        best = min(best, time.perf_counter() - start)
        assert decoder.frames == frames
    return frames / best


def bench_decode() -> dict[str, Entry]:
    frames = _frames(20_000)
    v1 = b"".join(encode_leader_frame(f) for f in frames)
    legacy = b"".join(encode_leader_json(f) for f in frames[:5_000])
    return {
        "leader.decode_frames_per_s": {"unit": "frames/s", "value": decode_rate(v1, 20_000)},
        "leader.decode_frames_per_s.legacy_json": {
            "unit": "frames/s",
            "value": decode_rate(legacy, 5_000),
        },
    }


def _moving(start_q: np.ndarray) -> LeaderScript:
    return LeaderScript(
        q=lambda t: start_q + 0.2 * np.sin(t + np.arange(6)),
        gripper=lambda t: 0.0,
        pedal=((0.5, math.inf),),
    )


async def bench_pty_latency(setup: Setup, frames: int) -> Entry:
    clock = RealClock()
    start_q = np.array(setup.scene.arms[0].start_q_rad)
    emulator = Esp32Emulator(_moving(start_q), RAW, clock)
    robot = setup.robot
    cal = LeaderCalibration(RAW, robot.column("q_min_rad"), robot.column("q_max_rad"), 14)
    leader = SerialLeader(emulator.path, cal, clock)
    link = asyncio.create_task(leader.link.run())
    await leader.link.connected.wait()
    sending = asyncio.create_task(emulator.run(frames))
    latency = Samples()
    while not sending.done():
        leader.arrived.clear()
        try:
            await asyncio.wait_for(leader.arrived.wait(), 0.5)
        except TimeoutError:
            break
        frame, sample = leader.frame, leader.latest()
        if frame is not None and sample is not None:
            latency.record(sample.host_time_s - (emulator.start_s + frame.t_us * 1e-6))
    link.cancel()
    await asyncio.gather(link, sending, return_exceptions=True)
    emulator.unplug()
    return latency.entry()


async def bench_sample_to_command(setup: Setup, duration_s: float) -> Entry:
    clock = RealClock()
    start_q = np.array(setup.scene.arms[0].start_q_rad)
    emulator = Esp32Emulator(_moving(start_q), RAW, clock)
    with TemporaryDirectory() as tmp:
        cal = Path(tmp) / "calibration.toml"
        write_calibration(cal, {"left": RAW})
        leaders, services = make_leaders(f"serial:left={emulator.path}", setup, clock, cal)
    daemon = build_sim(setup, clock, leaders, services=services)
    sending = asyncio.create_task(emulator.run())
    await daemon.run(duration_s)
    sending.cancel()
    await asyncio.gather(sending, return_exceptions=True)
    emulator.unplug()
    return daemon.controls["left"].telemetry.leader_age.entry()


async def bench_serial(setup: Setup, duration_s: float) -> dict[str, Entry]:
    """All three, the timed ones over `duration_s` each."""
    results = bench_decode()
    results["leader.pty_latency_us"] = await bench_pty_latency(setup, round(duration_s * 1000))
    results["leader.sample_to_command_us"] = await bench_sample_to_command(setup, duration_s)
    return results
