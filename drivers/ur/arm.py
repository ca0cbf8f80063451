"""A real UR5e behind the `Arm` protocol: the daemon's side of a supervised UR link worker.

`UrArm` never calls ur-rtde: its `Arm` methods write and read the shared channel
(`drivers.ur.shm`), microseconds on the tick, and its supervisor task starts, watches, kills and
restarts the worker (`drivers.ur.worker`). How and why: docs/architecture.md, "The UR5e link".
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import sys
import time

import numpy as np

from drivers.base import ArmState, SafetyMode
from drivers.ur.params import EXIT_REFUSED, UrArmParams, UrLinkParams
from drivers.ur.shm import Channel, Command, Phase, Report

log = logging.getLogger(__name__)

WATCH_S = 0.02
"""How often the supervisor looks at a running worker's heartbeat [s]."""
TERMINATE_S = 3.0
"""How long a worker may take to stop the arm and disconnect (ur-rtde sleeps 0.5 s per
interface) before it is killed [s]."""


class ArmLost(Exception):
    """The arm's link went down while a request was waiting on it."""


class UrArm:
    """One UR5e arm through its link worker; `start()` runs the supervisor.

    `joint_torques`: whether the worker reads the residual joint torques, which takes every
    other controller cycle from speedJ (250 Hz instead of 500 Hz); without them the state's
    `joint_torque` is zeros. It defaults to True so that a caller that does not say gets
    correct torques at the slower rate rather than zeros a torque-reading follower would take
    for no contact; `open_ur_arms` turns it off for a follower that does not read them."""

    def __init__(
        self, name: str, params: UrArmParams, link: UrLinkParams, *, joint_torques: bool = True
    ) -> None:
        self.name = name
        self.params = params
        self.link = link
        self.joint_torques = joint_torques
        self.channel = Channel.create(name)
        self.restarts = 0
        """Workers started after the first."""
        self.exits: collections.Counter[int] = collections.Counter()
        """Worker exit codes (negative: killed by that signal)."""
        self.worker_pid: int | None = None
        self.not_ready: str | None = None
        """Why the last worker found the arm not ready (its last line); None when it did not."""
        self._last_line = ""
        self._seq = 0
        self._zero_ft = 0
        self._recover = 0
        self._command = Command(0, 0.0, (0.0,) * 6, link.stop_decel_rad_s2, 0, 0)
        self._streaming = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._worker_started = math.inf
        self._nowhere = ArmState(
            q=np.full(6, np.nan), qd=np.zeros(6), tcp_pose=np.zeros(6), wrench=np.zeros(6),
            joint_torque=np.zeros(6), safety_mode=SafetyMode.NORMAL, program_running=False,
            timestamp_s=-math.inf,
        )  # fmt: skip
        """The state before any report: unknown angles, which the guard refuses to move."""

    # -- the Arm protocol -----------------------------------------------------------------------

    def state(self) -> ArmState:
        """The worker's newest report; it stops advancing while the link is down, and has
        unknown angles while a worker starts. `joint_torque` is zeros unless the worker reads
        joint torques (`joint_torques`), and then 4 ms old (getJointTorques answers a request
        behind)."""
        r = self.report()
        if r is None or r.phase == Phase.STARTING:
            return self._nowhere
        try:
            safety = SafetyMode(r.safety_mode)
        except ValueError:
            safety = SafetyMode.FAULT
        return ArmState(
            q=np.array(r.q), qd=np.array(r.qd), tcp_pose=np.array(r.tcp_pose),
            wrench=np.array(r.tcp_force), joint_torque=np.array(r.joint_torque),
            safety_mode=safety, timestamp_s=r.timestamp_s,
            program_running=r.phase == Phase.RUNNING and bool(r.program_running),
        )  # fmt: skip

    def speed_j(self, qd: np.ndarray, accel_rad_s2: float) -> None:
        """Hand `qd` [rad/s] to the worker, which sends it in its next speedJ cycle."""
        speeds = tuple(float(v) for v in qd)
        if len(speeds) != 6 or not all(map(math.isfinite, speeds)):
            raise ValueError(f"{self.name}: qd must be 6 finite speeds, got {qd!r}")
        if not (math.isfinite(accel_rad_s2) and 0 < accel_rad_s2 <= 40):
            raise ValueError(f"{self.name}: accel must be in (0, 40] rad/s², got {accel_rad_s2}")
        self._write(speeds, accel_rad_s2)

    def stop(self, decel_rad_s2: float) -> None:
        self.speed_j(np.zeros(6), decel_rad_s2)

    def zero_ft(self) -> None:
        """Ask the worker to zero the wrist F/T sensor in its next command cycle."""
        self._zero_ft += 1
        self._write(self._command.qd, self._command.accel_rad_s2)

    async def recover(self) -> None:
        """Run UR's protective-stop recovery in the worker (it waits out the 5 s rule) and
        return when the program plays again. Raises `ArmLost` if the worker goes down meanwhile
        and `RuntimeError` if a step fails; the arm moves again only after a new pedal press."""
        restarts = self.restarts
        self._recover += 1
        wanted = self._recover
        failed_before = self._failed()
        self._write(self._command.qd, self._command.accel_rad_s2)
        while True:
            r = self.report()
            if self.restarts != restarts or (r is not None and r.phase == Phase.EXITED):
                raise ArmLost(f"{self.name}: the link went down during recovery")
            if r is not None and r.recover_done >= wanted:
                if r.recover_failed > failed_before:
                    raise RuntimeError(f"{self.name}: recovery failed (see the worker's log)")
                return
            await asyncio.sleep(WATCH_S)

    # -- the link -------------------------------------------------------------------------------

    def report(self) -> Report | None:
        r = self.channel.report.read()
        assert r is None or isinstance(r, Report)
        return r

    @property
    def streaming(self) -> bool:
        """The current worker reports, beats and streams with the program playing."""
        r, now = self.report(), time.perf_counter()
        return (
            r is not None
            and r.heartbeat >= self._worker_started
            and now - r.heartbeat < self.link.heartbeat_timeout_s
            and r.phase == Phase.RUNNING
        )

    def start(self) -> None:
        """Start the supervisor (and with it the first worker) on the running loop."""
        self._task = asyncio.create_task(self._supervise(), name=f"ur-{self.name}")

    async def ready(self, timeout_s: float) -> None:
        """Wait until the first worker streams; raises TimeoutError naming the arm."""
        try:
            await asyncio.wait_for(self._streaming.wait(), timeout_s)
        except TimeoutError:
            why = f": {self.not_ready}" if self.not_ready else ""
            at = f"{self.name} arm at {self.params.host}"
            raise TimeoutError(f"{at}: no link after {timeout_s} s{why}") from None

    async def close(self) -> None:
        """Stop the supervisor; the worker stops the arm and disconnects."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self.channel.close(unlink=True)

    async def _supervise(self) -> None:
        first, longest = self.link.restart_backoff_s
        backoff = first
        while True:
            started = time.perf_counter()
            code = await self._run_worker()
            if time.perf_counter() - started > 10 * longest:
                backoff = first  # it ran well for a while: this is a fresh failure
            self._exited(code, backoff)
            await asyncio.sleep(backoff)
            backoff = min(2 * backoff, longest)
            self.restarts += 1

    async def _run_worker(self) -> int:
        """One worker from start to exit; kills it when it stops beating."""
        process = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "drivers.ur.worker", str(self.channel.path),
            self.params.model_dump_json(), self.link.model_dump_json(),
            "1" if self.joint_torques else "0", stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        self.worker_pid = process.pid
        self._last_line = "(the worker said nothing)"
        assert process.stderr is not None
        logs = asyncio.create_task(self._relay(process.stderr))
        started = self._worker_started = time.perf_counter()
        try:
            while True:
                with contextlib.suppress(TimeoutError):
                    return await asyncio.wait_for(asyncio.shield(process.wait()), WATCH_S)
                if self._hung(started):
                    log.error("%s: link worker %d hung; killing it", self.name, process.pid)
                    process.kill()
        finally:
            if process.returncode is None:
                await self._terminate(process)
            await logs

    def _exited(self, code: int, backoff: float) -> None:
        """Count the exit and say it: a refusal only when its reason is new (an arm left in
        local control would repeat it every 8 s), any other exit each time."""
        self.exits[code] += 1
        if code != EXIT_REFUSED:
            self.not_ready = None
            log.warning("%s: link worker exited (%s); restart in %.1f s", self.name, code, backoff)
        elif self._last_line != self.not_ready:
            self.not_ready = self._last_line
            log.warning("%s arm: %s; retrying with backoff", self.name, self.not_ready)
        else:
            log.info("%s arm still not ready; retry in %.1f s", self.name, backoff)

    def _hung(self, started: float) -> bool:
        r, now = self.report(), time.perf_counter()
        if r is None or r.heartbeat < started:  # this worker has not reported yet
            return now - started > self.link.construct_timeout_s
        if r.phase == Phase.RUNNING:
            self._streaming.set()
            if self.not_ready is not None:
                log.warning("%s arm ready: the link is up", self.name)
                self.not_ready = None
        limits = {Phase.STARTING: self.link.construct_timeout_s, Phase.EXITED: TERMINATE_S}
        return now - r.heartbeat > limits.get(Phase(r.phase), self.link.heartbeat_timeout_s)

    @staticmethod
    async def _terminate(process: asyncio.subprocess.Process) -> None:
        process.terminate()
        try:
            await asyncio.wait_for(asyncio.shield(process.wait()), TERMINATE_S)
        except TimeoutError:
            process.kill()
            await process.wait()

    async def _relay(self, stream: asyncio.StreamReader) -> None:
        while line := await stream.readline():
            self._last_line = line.decode(errors="replace").rstrip()
            log.info("%s: %s", self.name, self._last_line)

    def _failed(self) -> int:
        r = self.report()
        return 0 if r is None else r.recover_failed

    def _write(self, qd: tuple[float, ...], accel_rad_s2: float) -> None:
        self._seq += 1
        self._command = Command(
            self._seq, time.perf_counter(), qd, accel_rad_s2, self._zero_ft, self._recover
        )
        self.channel.command.write(self._command)
