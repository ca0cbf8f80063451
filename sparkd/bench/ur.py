"""`sparkd bench` for the UR link: two link workers with the real ur-rtde client against the
emulated controllers, both in processes of their own, as `--backend ur` runs them:
`ur.speedj_period_us`, `ur.command_to_applied_us`, `ur.worker_cpu_percent` and
`ur.speedj_rate_hz` (docs/architecture.md, "The bench").
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from drivers.ur.arm import UrArm
from drivers.ur.params import UrArmParams, UrLinkParams
from sim.control_script import JOINT_TORQUES, SPEEDJ, ZERO_FT
from sim.fault_port import ask
from sparkd.setup.config import ForceConfig, Setup
from sparkd.timing.clock import RealClock
from sparkd.timing.loop import Loop
from sparkd.timing.stats import Samples
from sparkd.wiring.robot import open_ur_arms

HOSTS = {"left": "127.0.0.91", "right": "127.0.0.92"}
BASE_SPEED = 0.05
STEP = 1e-7
"""Command k carries BASE_SPEED + k·STEP on the base joint [rad/s]: unique, and still slow."""
FORCE_PRESET = {False: "sparkd", True: "sparkd-torque"}
"""The force controller's preset that reads no joint torques (the wrist F/T sensor) and one
that does, by whether it does: each wires the link as `--follower force:PRESET` would."""

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Counts:
    """What one emulated controller counted between two of its `stats` replies."""

    seconds: float
    """Between the replies, on the emulator's clock [s]."""
    cycles: int
    doubled: int
    """Cycles that saw two commands or more (all but the last overwritten)."""
    speedj: int
    torques: int
    """getJointTorques requests."""
    zero_ft: int

    @classmethod
    def between(cls, before: dict, after: dict) -> Counts:
        """From one `stats` reply of the controller to a later one."""

        def grew(key: str) -> int:
            return after[key] - before[key]

        def commands(id_: int) -> int:
            return after["commands"].get(str(id_), 0) - before["commands"].get(str(id_), 0)

        return cls(
            seconds=after["at"] - before["at"], cycles=grew("cycles"), doubled=grew("doubled"),
            speedj=commands(SPEEDJ), torques=commands(JOINT_TORQUES), zero_ft=commands(ZERO_FT),
        )  # fmt: skip


async def counted(hosts: Mapping[str, str], during: Awaitable[T]) -> tuple[T, dict[str, Counts]]:
    """Await `during`; its result, and what the controller of each arm (name → host) counted
    meanwhile."""

    async def stats() -> list[dict]:
        return await asyncio.gather(*(ask(h, "stats") for h in hosts.values()))

    before = await stats()
    result = await during
    after = await stats()
    return result, {n: Counts.between(b, a) for n, b, a in zip(hosts, before, after, strict=True)}


def _cpu_s(pid: int) -> float | None:
    """CPU time the process has used [s]; None once it is gone (a worker restarted)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except FileNotFoundError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def stream_unique(arms: dict[str, UrArm], duration_s: float) -> dict[int, float]:
    """Command every arm each 2 ms for `duration_s`, command k at BASE_SPEED + k·STEP; when
    each was handed to the link (`time.perf_counter()`), by k."""
    sent: dict[int, float] = {}

    def tick(_: float) -> None:
        k = len(sent)
        sent[k] = time.perf_counter()
        for arm in arms.values():
            arm.speed_j(np.array([BASE_SPEED + k * STEP, 0, 0, 0, 0, 0]), 5.0)

    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(Loop("bench", 0.002, tick, RealClock()).run(), duration_s)
    return sent


async def command_delays(host: str, sent: dict[int, float]) -> Samples:
    """Command handed over → applied by a controller cycle [s], for each command of `sent`
    that the controller on `host` applied (the others were overtaken by newer ones)."""
    delays, began = Samples(), min(sent.values())
    for t, qd0, *_ in (await ask(host, "applied"))["applied"]:
        k = round((qd0 - BASE_SPEED) / STEP)
        if t >= began and qd0 > 0 and k in sent:
            delays.record(t - sent[k])
    return delays


@contextlib.asynccontextmanager
async def linked_arms(
    setup: Setup, link: UrLinkParams, joint_torques: bool
) -> AsyncIterator[dict[str, UrArm]]:
    """Both arms' link workers, wired for a force controller that reads joint torques or not."""
    force = ForceConfig(enabled=True, preset=FORCE_PRESET[joint_torques])
    arms = await open_ur_arms(setup.model_copy(update={"ur": link, "force": force}))
    try:
        assert all(a.joint_torques is joint_torques for a in arms.values())
        yield arms
    finally:
        await asyncio.gather(*(a.close() for a in arms.values()))


def speedj_rate(counts: dict[str, Counts]) -> dict[str, object]:
    """speedJ commands each controller took per second; the value is the worse arm's."""
    per_arm = {n: c.speedj / c.seconds for n, c in counts.items()}
    return {"unit": "Hz", "value": min(per_arm.values()), "per_arm": per_arm}


async def bench_ur(setup: Setup, duration_s: float) -> dict[str, dict[str, object]]:
    """Stream `duration_s` of 500 Hz commands to both emulated arms, their workers reading no
    joint torques (the F/T path), and measure; then as long again reading them, for the
    speedJ rate they leave."""
    link = UrLinkParams(arms={n: UrArmParams(host=h) for n, h in HOSTS.items()})  # type: ignore[arg-type]
    emulator = subprocess.Popen(
        [sys.executable, "-m", "sparkd.cli", "sim", "ur", "--hosts", ",".join(HOSTS.values()),
         "--duration", str(2 * duration_s + 60)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emulator.stdout is not None and emulator.stdout.readline()
        async with linked_arms(setup, link, joint_torques=False) as arms:
            pids = {n: a.worker_pid for n, a in arms.items()}
            cpu = {n: _cpu_s(p) for n, p in pids.items() if p is not None}
            began = time.perf_counter()
            sent, counts = await counted(HOSTS, stream_unique(arms, duration_s))
            wall = time.perf_counter() - began
            now_cpu = {n: _cpu_s(p) for n, p in pids.items() if p is not None}
            # A worker that lost its link during the run was restarted: its CPU is not counted.
            used = {
                n: c - cpu[n] for n, c in now_cpu.items() if c is not None and cpu[n] is not None
            }
            restarts = sum(a.restarts for a in arms.values())
            reports = {n: a.report() for n, a in arms.items()}
            delays = Samples()
            for host in HOSTS.values():
                for value in (await command_delays(host, sent)).values():
                    delays.record(value)
        async with linked_arms(setup, link, joint_torques=True) as arms:
            _, torque_counts = await counted(HOSTS, stream_unique(arms, duration_s))
            restarts += sum(a.restarts for a in arms.values())
    finally:
        emulator.kill()
        emulator.wait()
    periods = {n: {"p50": r.period_p50_us, "p99": r.period_p99_us} for n, r in reports.items() if r}
    percent = {n: 100.0 * u / wall for n, u in used.items()}
    d = delays.summary(1e6)
    results: dict[str, dict[str, object]] = {
        "ur.speedj_period_us": {
            "unit": "us",
            "p50": max(p["p50"] for p in periods.values()),
            "p99": max(p["p99"] for p in periods.values()),
            "per_arm": periods,
        },
        "ur.command_to_applied_us": {"unit": "us", "p50": d["p50"], "p99": d["p99"], "n": d["n"]},
        "ur.worker_restarts": {"unit": "count", "value": restarts},
        "ur.speedj_rate_hz": speedj_rate(counts),
        "ur.speedj_rate_hz.joint_torques": speedj_rate(torque_counts),
    }
    if percent:
        results["ur.worker_cpu_percent"] = {
            "unit": "%",
            "value": max(percent.values()),
            "per_arm": percent,
        }
    return results
