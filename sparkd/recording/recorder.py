"""Teleoperation episodes recorded as a LeRobot dataset: frames sampled from the control ticks'
snapshots at the dataset's rate, with each camera's newest picture, one episode per trial (an
aborted one is discarded) or, without trials, per stretch with an arm engaged; each finished
episode is written by a thread of its own and the videos by encoder processes, so the control
loop never waits on the disk. Rules: docs/recording.md."""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np

from drivers.base import Camera, CameraFrame
from sparkd.control.arm_control import ArmControl
from sparkd.recording.features import IMAGES, frame
from sparkd.recording.lerobot_dataset import DatasetWriter, EpisodeVideo
from sparkd.recording.video_stream import VideoStream
from sparkd.trials.service import TrialError, Trials

log = logging.getLogger(__name__)

_DROP_LAST = "drop the last episode"
"""The writer thread's order to remove the last episode written."""


@dataclass(frozen=True, slots=True)
class Episode:
    frames: list[dict[str, np.ndarray]]
    """One dict per frame, as sampled; the writer thread stacks them into columns."""
    task: str
    videos: dict[str, Future[EpisodeVideo]]
    """Each video feature's file, once its encoder has finished it."""


class Recorder:
    """Records the arms `controls` and `cameras` (name → the camera and its video stream) into
    `writer`; `tick` at `writer.fps` on the daemon's loop. `trials`: episodes are its trials;
    None: stretches with an arm engaged, of task `task`."""

    def __init__(
        self,
        controls: dict[str, ArmControl],
        writer: DatasetWriter,
        task: str,
        trials: Trials | None = None,
        glove_levels: Callable[[], dict[str, np.ndarray]] = dict,
        cameras: dict[str, tuple[Camera, VideoStream]] | None = None,
    ) -> None:
        self.controls, self.writer, self.task, self.trials = controls, writer, task, trials
        self.glove_levels = glove_levels
        self.cameras = cameras or {}
        self._pictures: dict[str, CameraFrame | None] = {}
        """Each camera's picture last handed to its stream in this episode."""
        self._started = 0
        """Episodes whose videos were started (the videos' temporary file names)."""
        self.period_s = 1.0 / writer.fps
        self.written = 0
        """Episodes on disk."""
        self.discarded = 0
        self.failure: BaseException | None = None
        """Why recording ended early (the disk, the writer); the arms go on regardless."""
        self.failed = threading.Event()
        """Set once `failure` is."""
        self._progress = threading.Condition()
        self._frames: list[dict[str, np.ndarray]] = []
        self._episode: tuple[str, str] | None = None
        """What the episode being recorded is (a trial's id, or "engaged") and its task."""
        self._skipped: tuple[str, str] | None = None
        """An episode the operator discarded while it ran: not recorded until it ends."""
        self._queued = len(writer.episodes)
        """Episodes written or on their way: the next one's index."""
        self._queue: queue.Queue[Episode | str | None] = queue.Queue()
        """Episodes to write, and `_DROP_LAST`, in order."""
        self._thread = threading.Thread(target=self._write, name="recorder", daemon=True)
        self._thread.start()

    def tick(self, now_s: float) -> None:
        if self.failure is not None:
            return
        # Asked at every frame, in an episode or not: a scene camera nobody asks rests, and the
        # first picture of the next episode would then be one drawn before it.
        pictures = {name: camera.latest() for name, (camera, _) in self.cameras.items()}
        now = self._now()
        if now is None or now != self._skipped:
            self._skipped = None
        episode = None if now == self._skipped else now
        if episode != self._episode:
            if self._episode is not None:
                self._end_episode()
            if episode is not None:
                self._start_videos()
        self._episode = episode
        if episode is not None:
            grippers = {n: c.gripper.state().width for n, c in self.controls.items()}
            snaps = {n: c.snapshot for n, c in self.controls.items()}
            self._frames.append(frame(snaps, grippers, self.glove_levels()))
            for name, (_, stream) in self.cameras.items():
                picture = pictures[name]
                new = picture is not None and picture is not self._pictures.get(name)
                stream.add(picture.image if new else None)  # type: ignore[union-attr]
                self._pictures[name] = picture

    def close(self) -> None:
        """At the daemon's end: the episode being recorded is kept, every episode written."""
        if self._episode is not None and self.failure is None:
            self._end_episode()
        self._queue.put(None)
        self._thread.join()
        for _, stream in self.cameras.values():
            stream.close()

    def discard(self) -> str:
        """The operator's discard: the episode being recorded is dropped (and the stretch or
        trial it belongs to is not recorded), or, between episodes, the last one written."""
        if self.failure is not None:
            raise TrialError(f"the recording stopped ({self.failure})")
        if self._episode is not None:
            self._drop_current()
            self._skipped, self._episode = self._episode, None
            return "the episode being recorded"
        if self._queued == 0:
            raise TrialError("no episode recorded yet")
        self._queued -= 1
        self.discarded += 1
        self._queue.put(_DROP_LAST)
        log.warning("recording: episode %d discarded by the operator", self._queued)
        return f"episode {self._queued}"

    def wait_written(self, episodes: int, timeout_s: float) -> bool:
        """Wait (in a thread) until `episodes` episodes are on disk; False on timeout."""
        with self._progress:
            return self._progress.wait_for(lambda: self.written >= episodes, timeout_s)

    def report(self) -> dict[str, object]:
        """For the run report: episodes written and discarded, and why recording stopped."""
        failure = self.failure
        cause = None if failure is None else f"{type(failure).__name__}: {failure}"
        return {"episodes": self.written, "discarded": self.discarded,
                "frames": self.writer.total_frames, "frames_dropped": self.frames_dropped,
                "failure": cause}  # fmt: skip

    @property
    def in_episode(self) -> bool:
        """An episode is being recorded now."""
        return self._episode is not None and self.failure is None

    @property
    def frames_dropped(self) -> int:
        """Camera pictures the encoders were too far behind to take (each repeats the last)."""
        return sum(stream.dropped for _, stream in self.cameras.values())

    def _now(self) -> tuple[str, str] | None:
        """The episode the arms are in now, if any."""
        if self.trials is None:
            engaged = any(c.snapshot.engaged for c in self.controls.values())
            return ("engaged", self.task) if engaged else None
        trial = self.trials.current
        return None if trial is None else (trial.id, trial.task)

    def _start_videos(self) -> None:
        self._pictures = {}
        self._started += 1
        for name, (_, stream) in self.cameras.items():
            folder = self.writer.root / "videos" / (IMAGES + name)
            stream.start(folder / f".recording-{self._started}.mp4")

    def _end_episode(self) -> None:
        frames, self._frames = self._frames, []
        assert self._episode is not None
        key, task = self._episode
        finished = [] if self.trials is None else self.trials.finished
        record = next((t for t in reversed(finished) if t.id == key), None)
        if record is not None and record.outcome == "abort":
            self._drop_current()
            log.warning("recording: trial %s aborted, its episode discarded", key)
        else:
            videos = {IMAGES + name: stream.end() for name, (_, stream) in self.cameras.items()}
            self._queue.put(Episode(frames, task, videos))
            self._queued += 1

    def _drop_current(self) -> None:
        self._frames = []
        self.discarded += 1
        for _, stream in self.cameras.values():
            stream.discard()

    def _drop_last(self) -> None:
        if self.failure is not None:
            return
        try:
            index = self.writer.remove_last()
        except Exception as e:  # the disk: the recording ends, as for a write
            self._fail(e, "the last episode could not be dropped")
            return
        with self._progress:
            self.written -= 1
            self._progress.notify_all()
        log.info("recording: episode %d dropped", index)

    def _fail(self, error: Exception, what: str) -> None:
        self.failure = error
        self.failed.set()
        log.error("recording stopped: %s (%s: %s); the dataset holds the %d episodes before it",
                  what, type(error).__name__, error, len(self.writer.episodes))  # fmt: skip

    def _write(self) -> None:
        while (episode := self._queue.get()) is not None:
            if episode == _DROP_LAST:
                self._drop_last()
                continue
            assert isinstance(episode, Episode)
            if self.failure is not None:
                _drop_videos(episode)
                continue
            frames = episode.frames
            columns = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
            try:
                videos = {key: done.result() for key, done in episode.videos.items()}
                index = self.writer.add_episode(columns, episode.task, videos)
            except Exception as e:  # any failure ends the recording, never the arms
                _drop_videos(episode)
                self._fail(e, f"episode {len(self.writer.episodes)} could not be written")
                continue
            with self._progress:
                self.written += 1
                self._progress.notify_all()
            log.info("recording: episode %d (%s), %d frames", index, episode.task, len(frames))


def _drop_videos(episode: Episode) -> None:
    """Remove the video files of an episode that will not be written."""
    for done in episode.videos.values():
        if done.exception() is None:
            done.result().path.unlink(missing_ok=True)
