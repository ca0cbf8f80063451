"""The daemon's trials: started and finished on request (an operator's events, the command
line), their e-stops and pauses read from each arm's snapshot, each written to the trials file.

File writes (each fsynced) run in one worker thread of their own, in order, never on the event
loop that runs the control loop. The rules: docs/trials.md.
"""

from __future__ import annotations

import asyncio
import logging
import re
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Protocol, get_args

from drivers.wire.channel_events import TrialStatus
from sparkd.control.arm_control import ArmControl
from sparkd.timing.clock import Clock
from sparkd.trials.record import EStopCause, Outcome, TrialRecord
from sparkd.trials.trial import Trial
from sparkd.trials.trials_file import TrialsFile

log = logging.getLogger(__name__)

PERIOD_S = 0.02
"""How often the arms' snapshots are read [s]: every e-stop is seen within this (the peak
force comes from every control tick)."""
NOTE_EVERY_S = 1.0
"""How often the running trial's note is renewed besides its changes [s]."""
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


class TrialError(ValueError):
    """A trial request that cannot be done now, with the reason for whoever asked."""


class Episodes(Protocol):
    """A recording's episodes, as an operator's `discard` reaches them."""

    def discard(self) -> str:
        """Drop the episode being recorded, or else the last one written; what was dropped.
        TrialError where there is nothing to drop."""
        ...


class Trials:
    """Trials of the arms `controls` in `mode` on the daemon's `clock`, written to `file`
    (None: kept in memory only)."""

    def __init__(
        self, controls: dict[str, ArmControl], mode: str, clock: Clock, file: TrialsFile | None
    ) -> None:
        self.controls, self.mode, self.clock, self.file = controls, mode, clock, file
        self.current: Trial | None = None
        self.finished: list[TrialRecord] = []
        self.default_task: str | None = None
        """The task a start that names none is of (the simulated bench's `--task`)."""
        self.episodes: Episodes | None = None
        """The recording (`sparkd run --record`), which an operator's `discard` drops from."""
        self.task_done: Callable[[], bool] | None = None
        """The simulated bench's check of `default_task` (asked every tick while a trial of
        it runs): done ends the trial as a success."""
        self.estops = {(arm, cause): 0 for arm in controls for cause in get_args(EStopCause)}
        """E-stops the trials recorded (one per arm stopped), by arm and cause."""
        self._stops = {name: c.snapshot.protective_stops for name, c in controls.items()}
        self._noted_s = 0.0
        self._writer = ThreadPoolExecutor(1, thread_name_prefix="trials-file")
        self._last_write: Future[None] | None = None

    def open(self) -> TrialRecord | None:
        """Before the daemon starts: a trial the last daemon left running, appended as
        incomplete (None if none)."""
        return None if self.file is None else self.file.recover()

    def start(self, task: str | None, operator: str = "", id: str | None = None) -> Trial:
        """A trial of `task` (None or "": the default task) by `operator`; `id` None: a
        random one (a study names its own)."""
        task = task or self.default_task or ""
        if not task:
            raise TrialError("name the task (this robot has no task of its own)")
        if self.current is not None:
            raise TrialError(f"trial {self.current.id} ({self.current.task}) is running")
        for field, value in (("task", task), ("operator", operator)):
            if (value or field == "task") and not NAME.fullmatch(value):
                raise TrialError(f"{field} {value!r}: letters, digits, '_', '.', '-', 1–64")
        now_s = self.clock.now()
        self.current = Trial(task, self.mode, operator, now_s, id)
        log.info("trial %s: %s started", self.current.id, task)
        self._note(now_s)
        return self.current

    def finish(self, outcome: Outcome) -> TrialRecord:
        if self.current is None:
            raise TrialError("no trial is running")
        record = self.current.record(outcome, self.clock.now())
        self.current = None
        self.finished.append(record)
        log.info("trial %s: %s, %.1f s, %d e-stops", record.id, outcome, record.time_s,
                 len(record.estops))  # fmt: skip
        if self.file is not None:
            self._write(self.file.append, record)
        return record

    def status(self) -> TrialStatus | None:
        """The trial in progress as peers and the command line see it; None if none."""
        trial = self.current
        if trial is None:
            return None
        return TrialStatus(id=trial.id, task=trial.task, time_s=trial.time_s(self.clock.now()),
                           paused=trial.paused, estops=len(trial.estops))  # fmt: skip

    def estop(self, cause: EStopCause) -> None:
        """A person's e-stop: every engaged arm stops, and the timer waits for them."""
        trial = self.current
        if trial is None:
            return
        engaged = {n: c.telemetry.take_window_force() for n, c in self.controls.items()
                   if c.snapshot.engaged}  # fmt: skip
        if engaged:
            self._estop(trial, engaged, cause, self.clock.now())

    def tick(self, now_s: float) -> None:
        """Read each arm's snapshot (new protective stops, engagement, peak force), and end a
        trial of the bench's task that its check finds done."""
        trial = self.current
        for name, control in self.controls.items():
            snap = control.snapshot
            stopped = snap.protective_stops > self._stops[name]
            self._stops[name] = snap.protective_stops
            if trial is None:
                continue
            force = control.telemetry.take_window_force()
            if stopped:
                self._estop(trial, {name: force}, "protective_stop", now_s)
            trial.observe(name, snap.engaged and not snap.homing, force, now_s)
        if trial is None:
            return
        done = self.task_done
        if trial.task == self.default_task and done is not None and done():
            log.warning("task %s: done", trial.task)
            self.finish("success")
        elif now_s - self._noted_s >= NOTE_EVERY_S:
            self._note(now_s)

    async def close(self) -> None:
        """At the daemon's end: a trial still running is written as incomplete, and every
        write is on disk."""
        if self.current is not None:
            self.finish("incomplete")
        await self.flushed()
        self._writer.shutdown()

    async def flushed(self) -> None:
        """Every write asked for so far is on disk."""
        if self._last_write is not None:
            await asyncio.wrap_future(self._last_write)

    def _estop(
        self, trial: Trial, forces: dict[str, float], cause: EStopCause, now_s: float
    ) -> None:
        """`trial`'s e-stop of the arms of `forces`, counted and noted."""
        trial.estop(forces, cause, now_s)
        for arm in forces:
            self.estops[(arm, cause)] += 1
        self._note(now_s)

    def _note(self, now_s: float) -> None:
        self._noted_s = now_s
        if self.file is not None and self.current is not None:
            self._write(self.file.note_running, self.current.record("incomplete", now_s))

    def _write(self, write: Callable[[TrialRecord], None], record: TrialRecord) -> None:
        self._last_write = self._writer.submit(write, record)
        self._last_write.add_done_callback(_log_failure)


def _log_failure(done: Future[None]) -> None:
    if not done.cancelled() and done.exception() is not None:
        log.error("trials file: %s", done.exception())
