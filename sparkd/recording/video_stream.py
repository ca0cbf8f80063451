"""One camera's video in a recording: an encoder process that writes each episode's frames to an
mp4 of its own, fed by a thread, so neither the pixels' trip nor the encode runs on the event
loop or holds its GIL. The recorder hands over one picture per dataset frame without waiting;
a picture the encoder is too far behind to take is counted and its frame repeats the one before,
so the video always has exactly one frame per dataset frame. Settings: docs/recording.md."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import struct
import threading
from concurrent.futures import Future
from multiprocessing.connection import Connection
from pathlib import Path

import av
import numpy as np

from sparkd.recording.lerobot_dataset import QUANTILES, EpisodeVideo
from sparkd.timing.idle_process import start_idle

CODEC = "h264"
"""What the videos are (libx264, yuv420p): LeRobot's readers decode it, and x264 encodes a
640×480 frame in a few ms on one core."""
ENCODER_OPTIONS = {"crf": "23", "preset": "superfast", "g": "2"}
"""x264's quality, speed, and a keyframe every two frames (LeRobot's own choice for its videos,
so a training loader seeks to any frame cheaply). `superfast`: 3.1 ms a 640×480 frame here,
against 4.5 ms at `veryfast` (30 % smaller files) and 1.7 ms at `ultrafast` (40 % larger);
docs/recording.md."""
PIX_FMT = "yuv420p"
STATS_EVERY = 10
"""Every how many frames the encoder samples a picture for the episode's image statistics."""
_STATS_STRIDE = 8
"""Pixel stride of those samples (every 8th row and column)."""
_COMMAND = struct.Struct("<BII")
"""A command to the process: kind (start, frame, repeat, end, discard) and two numbers (a
frame's width and height)."""
_START, _FRAME, _REPEAT, _END, _DISCARD = range(5)


class VideoStreamError(RuntimeError):
    """The encoder process failed or went away."""


class VideoStream:
    """Camera `name`'s video at `fps`, `size` (width, height): `start` an episode's file,
    `add` its pictures, `end` it (a Future of its `EpisodeVideo`) or `discard` it. Each
    call returns at once; `backlog_s` of pictures may wait for the encoder."""

    def __init__(self, name: str, size: tuple[int, int], fps: int,
                 backlog_s: float | None = 1.0) -> None:  # fmt: skip
        """`backlog_s` None: no limit (the simulated clock, which runs as fast as it can, waits
        for the encoder at the end instead)."""
        self.name, self.size, self.fps = name, size, fps
        self.dropped = 0
        """Pictures the encoder was too far behind to take (their frames repeat the last)."""
        self._backlog = None if backlog_s is None else max(1, round(backlog_s * fps))
        self._pictures = 0
        """Pictures waiting in the queue; beyond `_backlog` a picture is dropped."""
        self._lock = threading.Lock()
        self._queue: queue.Queue[tuple[int, object]] = queue.Queue()
        context = multiprocessing.get_context("spawn")
        self._conn, there = context.Pipe()
        self._process = context.Process(target=encoder_main, args=(there, size, fps),
                                        name=f"video-{name}", daemon=True)  # fmt: skip
        start_idle(self._process)  # a slow video never slows the arms
        there.close()  # only the child may hold its end, or its death goes unseen
        self._thread = threading.Thread(target=self._feed, name=f"video-{name}", daemon=True)
        self._thread.start()

    def start(self, path: Path) -> None:
        """A new episode's video, written to `path` (its folder is made)."""
        self._queue.put((_START, path))

    def add(self, image: np.ndarray | None) -> None:
        """The next frame's picture (RGB, uint8, (h, w, 3)); None repeats the last one (no
        new picture yet). Never waits."""
        with self._lock:
            full = image is not None and self._backlog is not None and (
                self._pictures >= self._backlog)  # fmt: skip
            if full:
                self.dropped += 1
            elif image is not None:
                self._pictures += 1
        self._queue.put((_REPEAT, None) if image is None or full else (_FRAME, image))

    def end(self) -> Future[EpisodeVideo]:
        """Close the episode's video: its `EpisodeVideo` once the encoder has written it."""
        done: Future[EpisodeVideo] = Future()
        self._queue.put((_END, done))
        return done

    def discard(self) -> None:
        """Drop the episode's video and its file."""
        self._queue.put((_DISCARD, None))

    def close(self) -> None:
        """Stop the encoder (an episode not ended is discarded) and its thread."""
        self._queue.put((-1, None))
        self._thread.join()
        self._conn.close()  # the process sees its pipe close, discards and exits
        self._process.join(5.0)
        if self._process.is_alive():
            self._process.kill()

    def _feed(self) -> None:
        """The feeder thread: passes commands and pictures down the pipe in order."""
        failure: VideoStreamError | None = None
        while (item := self._queue.get())[0] >= 0:
            kind, arg = item
            if kind == _FRAME:
                with self._lock:
                    self._pictures -= 1
            if failure is not None:
                if kind == _END:
                    arg.set_exception(failure)  # type: ignore[attr-defined]
                continue
            try:
                self._send(kind, arg)
            except (OSError, EOFError, VideoStreamError) as e:
                failure = e if isinstance(e, VideoStreamError) else VideoStreamError(
                    f"camera {self.name}: the video encoder went away ({e!r})")  # fmt: skip
                if kind == _END:
                    arg.set_exception(failure)  # type: ignore[attr-defined]

    def _send(self, kind: int, arg: object) -> None:
        conn = self._conn
        if kind == _START:
            conn.send_bytes(_COMMAND.pack(_START, 0, 0) + str(arg).encode())
        elif kind == _FRAME:
            image = np.ascontiguousarray(arg)
            height, width, _ = image.shape
            conn.send_bytes(_COMMAND.pack(_FRAME, width, height))
            conn.send_bytes(image.reshape(-1))  # one dimension: a pipe sends len() bytes
        elif kind in (_REPEAT, _DISCARD):
            conn.send_bytes(_COMMAND.pack(kind, 0, 0))
        elif kind == _END:
            conn.send_bytes(_COMMAND.pack(_END, 0, 0))
            reply = conn.recv()
            if isinstance(reply, str):
                raise VideoStreamError(f"camera {self.name}: {reply}")
            arg.set_result(EpisodeVideo(*reply))  # type: ignore[attr-defined]


def encoder_main(conn: Connection, size: tuple[int, int], fps: int) -> None:
    """The encoder process: one episode's mp4 at a time, until the daemon goes away. A failure
    (the disk) is answered at the episode's end, and that episode is dropped."""
    episode: _EpisodeVideo | None = None
    error: str | None = None
    try:
        while True:
            kind, width, height = _COMMAND.unpack_from(message := conn.recv_bytes())
            try:
                if kind == _START:
                    error = None
                    episode = _EpisodeVideo(Path(message[_COMMAND.size :].decode()), size, fps)
                elif kind == _FRAME:
                    pixels = conn.recv_bytes()
                    if episode is not None and error is None:
                        episode.add(np.frombuffer(pixels, np.uint8).reshape(height, width, 3))
                elif kind == _REPEAT and episode is not None and error is None:
                    episode.add(None)
                elif kind == _END:
                    conn.send(error or (episode.finish() if episode else "no episode started"))
                    episode = None
                elif kind == _DISCARD and episode is not None:
                    episode.discard()
                    episode = None
            except (av.FFmpegError, OSError, ValueError) as e:
                error = f"{type(e).__name__}: {e}"
                if episode is not None:
                    episode.discard()
                    episode = None
    except (EOFError, OSError):
        if episode is not None:
            episode.discard()


class _EpisodeVideo:
    """One episode's mp4 being written (in the encoder process)."""

    def __init__(self, path: Path, size: tuple[int, int], fps: int) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.size = path, size
        self._container = av.open(str(path), "w", format="mp4")
        stream = self._container.add_stream("libx264", rate=fps, options=ENCODER_OPTIONS)
        stream.width, stream.height = size
        stream.pix_fmt = PIX_FMT
        stream.codec_context.thread_count = 1
        self._stream = stream
        self._last: np.ndarray = np.zeros((size[1], size[0], 3), np.uint8)
        self._frames = 0
        self._samples: list[np.ndarray] = []

    def add(self, image: np.ndarray | None) -> None:
        if image is not None:
            self._last = image
        frame = av.VideoFrame.from_ndarray(self._last, format="rgb24")
        if (frame.width, frame.height) != self.size:  # a camera that sent another size
            frame = frame.reformat(*self.size)
        frame.pts = self._frames
        if self._frames % STATS_EVERY == 0:
            self._samples.append(self._last[::_STATS_STRIDE, ::_STATS_STRIDE].reshape(-1, 3))
        self._frames += 1
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def finish(self) -> tuple[Path, int, dict[str, list]]:  # type: ignore[type-arg]
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        with open(self.path, "rb") as f:
            os.fsync(f.fileno())
        return self.path, self._frames, image_stats(np.concatenate(self._samples) / 255.0)

    def discard(self) -> None:
        with contextlib.suppress(av.FFmpegError, OSError):
            self._container.close()
        self.path.unlink(missing_ok=True)


def image_stats(pixels: np.ndarray) -> dict[str, list]:  # type: ignore[type-arg]
    """LeRobot's statistics of an image feature from sampled `pixels` ((n, 3), in [0, 1]): per
    channel, each shaped (3, 1, 1) as LeRobot keeps them."""

    def per_channel(values: np.ndarray) -> list:  # type: ignore[type-arg]
        return values.reshape(3, 1, 1).tolist()

    out = {"count": [len(pixels)], "min": per_channel(pixels.min(0)),
           "max": per_channel(pixels.max(0)), "mean": per_channel(pixels.mean(0)),
           "std": per_channel(pixels.std(0))}  # fmt: skip
    for key, q in QUANTILES.items():
        out[key] = per_channel(np.quantile(pixels, q, axis=0))
    return out
