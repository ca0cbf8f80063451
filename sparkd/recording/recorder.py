"""Teleoperation episodes recorded as a LeRobot dataset: frames sampled from the control ticks'
snapshots at the dataset's rate, one episode per trial (an aborted one is discarded) or, without
trials, per stretch with an arm engaged; each finished episode is written by a thread of its
own, so the control loop never waits on the disk. Rules: docs/recording.md."""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sparkd.control.arm_control import ArmControl
from sparkd.recording.features import frame
from sparkd.recording.lerobot_dataset import DatasetWriter
from sparkd.trials.service import Trials

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Episode:
    frames: list[dict[str, np.ndarray]]
    """One dict per frame, as sampled; the writer thread stacks them into columns."""
    task: str


class Recorder:
    """Records the arms `controls` into `writer`; `tick` at `writer.fps` on the daemon's loop.
    `trials`: episodes are its trials; None: stretches with an arm engaged, of task `task`."""

    def __init__(
        self,
        controls: dict[str, ArmControl],
        writer: DatasetWriter,
        task: str,
        trials: Trials | None = None,
        glove_levels: Callable[[], dict[str, np.ndarray]] = dict,
    ) -> None:
        self.controls, self.writer, self.task, self.trials = controls, writer, task, trials
        self.glove_levels = glove_levels
        self.period_s = 1.0 / writer.fps
        self.written = 0
        """Episodes on disk."""
        self.discarded = 0
        self.failure: BaseException | None = None
        """Why recording ended early (the disk, the writer); the arms go on regardless."""
        self.failed = threading.Event()
        """Set once `failure` is."""
        self._frames: list[dict[str, np.ndarray]] = []
        self._episode: tuple[str, str] | None = None
        """What the episode being recorded is (a trial's id, or "engaged") and its task."""
        self._queue: queue.Queue[Episode | None] = queue.Queue()
        self._thread = threading.Thread(target=self._write, name="recorder", daemon=True)
        self._thread.start()

    def tick(self, now_s: float) -> None:
        if self.failure is not None:
            return
        episode = self._now()
        if self._episode is not None and episode != self._episode:
            self._end_episode()
        self._episode = episode
        if episode is not None:
            grippers = {n: c.gripper.state().width for n, c in self.controls.items()}
            snaps = {n: c.snapshot for n, c in self.controls.items()}
            self._frames.append(frame(snaps, grippers, self.glove_levels()))

    def close(self) -> None:
        """At the daemon's end: the episode being recorded is kept, every episode written."""
        if self._episode is not None and self.failure is None:
            self._end_episode()
        self._queue.put(None)
        self._thread.join()

    def report(self) -> dict[str, object]:
        """For the run report: episodes written and discarded, and why recording stopped."""
        failure = self.failure
        cause = None if failure is None else f"{type(failure).__name__}: {failure}"
        return {"episodes": self.written, "discarded": self.discarded,
                "frames": self.writer.total_frames, "failure": cause}  # fmt: skip

    def _now(self) -> tuple[str, str] | None:
        """The episode the arms are in now, if any."""
        if self.trials is None:
            engaged = any(c.snapshot.engaged for c in self.controls.values())
            return ("engaged", self.task) if engaged else None
        trial = self.trials.current
        return None if trial is None else (trial.id, trial.task)

    def _end_episode(self) -> None:
        frames, self._frames = self._frames, []
        assert self._episode is not None
        key, task = self._episode
        finished = [] if self.trials is None else self.trials.finished
        record = next((t for t in reversed(finished) if t.id == key), None)
        if record is not None and record.outcome == "abort":
            self.discarded += 1
            log.warning("recording: trial %s aborted, its episode discarded", key)
        elif frames:
            self._queue.put(Episode(frames, task))

    def _write(self) -> None:
        while (episode := self._queue.get()) is not None:
            if self.failure is not None:
                continue
            frames = episode.frames
            columns = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
            try:
                index = self.writer.add_episode(columns, episode.task)
            except Exception as e:  # any failure ends the recording, never the arms
                self.failure = e
                self.failed.set()
                log.error("recording stopped: episode %d could not be written (%s: %s); the "
                          "dataset holds the %d episodes before it", len(self.writer.episodes),
                          type(e).__name__, e, len(self.writer.episodes))  # fmt: skip
                continue
            self.written += 1
            log.info("recording: episode %d (%s), %d frames", index, episode.task, len(frames))
