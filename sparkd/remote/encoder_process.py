"""A peer's video encoder in a process of its own, so no frame's per-pixel work runs in the
daemon's process: neither its CPU time nor the GIL the encode holds in parts is taken from
the control loop.

The daemon sends each frame's pixels and settings down a pipe; the process stamps its copy with
the capture time (`drivers.wire.frame_stamp`), turns it into a video frame, encodes it with
sparkd's aiortc encoders (`video_encoders`) and answers the RTP payloads. It runs only on CPU
time nothing else wants (SCHED_IDLE), so on a busy PC the picture slows, never the arms.
Figures: docs/architecture.md, "Remote operation" (Video).
"""

from __future__ import annotations

import asyncio
import fractions
import multiprocessing
import struct
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

import numpy as np
from av import VideoFrame

from drivers.base import CameraFrame
from drivers.wire import frame_stamp
from sparkd.remote import video_encoders
from sparkd.setup.remote_params import RemoteParams
from sparkd.timing.idle_process import start_idle

CLOCK_RATE = 90_000
TIME_BASE = fractions.Fraction(1, CLOCK_RATE)
_FRAME = struct.Struct("<qdII?Q")
"""A frame's header: pts on the 90 kHz clock, capture time [s], width, height, keyframe asked,
bitrate [bit/s] (0: the encoder's own)."""


class EncoderError(RuntimeError):
    """The encoder process could not start, or went away."""


@dataclass(frozen=True, slots=True)
class Encoded:
    """One frame, encoded and packetized."""

    payloads: list[bytes]
    """The RTP payloads, in order."""
    timestamp: int
    """The RTP timestamp (90 kHz)."""
    keyframe: bool


class EncoderProcess:
    """`params`' codec at its keyframe interval and bitrate range, in a process started by
    the first `encode`."""

    def __init__(self, params: RemoteParams) -> None:
        self.codec, self.params = params.codec, params
        self._process: BaseProcess | None = None
        self._conn: Connection | None = None

    async def encode(self, frame: CameraFrame, pts: int, keyframe: bool, bitrate: int) -> Encoded:
        """`frame` at `pts` [1/90 kHz], stamped with its capture time on the encoder's copy;
        `keyframe`: a peer asked for one; `bitrate`: the receiver's estimate [bit/s], 0 if
        none yet."""
        conn = self._conn or await self._start()
        image = frame.image
        height, width, _ = image.shape
        header = _FRAME.pack(pts, frame.captured_s, width, height, keyframe, bitrate)
        pixels = image.reshape(-1)  # one dimension: a pipe sends len() bytes

        def exchange() -> tuple[list[bytes], int, bool]:
            conn.send_bytes(header)
            conn.send_bytes(pixels)
            return conn.recv()

        try:
            return Encoded(*await asyncio.to_thread(exchange))
        except (EOFError, OSError) as e:
            raise EncoderError(f"the {self.codec} encoder process went away ({e!r})") from e

    async def _start(self) -> Connection:
        context = multiprocessing.get_context("spawn")
        here, there = context.Pipe()
        args = (there, self.codec, self.params.model_dump_json())
        self._process = context.Process(target=encoder_main, args=args, daemon=True)
        self._conn = here
        await asyncio.to_thread(start_idle, self._process)
        there.close()  # the child's end: only the child may hold it, or its death goes unseen
        try:
            hello = await asyncio.to_thread(here.recv)
        except (EOFError, OSError) as e:
            raise EncoderError(f"the {self.codec} encoder process did not start ({e!r})") from e
        if hello != "ok":
            raise EncoderError(f"the {self.codec} encoder process: {hello}")
        return here

    async def close(self) -> None:
        """Stop the process (a frame being encoded is dropped)."""
        process, conn = self._process, self._conn
        self._process = self._conn = None
        if process is not None and conn is not None:
            process.kill()  # its end of the pipe closes: an exchange waiting in a thread ends
            await asyncio.to_thread(process.join)
            conn.close()


def video_frame(image: np.ndarray) -> VideoFrame:
    """`image` (RGB, uint8, shape (h, w, 3)) as an rgb24 video frame, copied by numpy (PyAV's
    `from_ndarray` holds the GIL for the whole copy)."""
    height, width, _ = image.shape
    video = VideoFrame(width, height, "rgb24")
    plane = video.planes[0]  # its rows may be padded past 3·width bytes
    rows = np.frombuffer(plane, np.uint8).reshape(height, plane.line_size)
    rows[:, : 3 * width] = image.reshape(height, 3 * width)
    return video


def encoder_main(conn: Connection, codec: str, params_json: str) -> None:
    """The encoder process: encodes each frame it is sent until the daemon goes away."""
    encoder = video_encoders.make(codec, RemoteParams.model_validate_json(params_json))
    pixels = bytearray()
    conn.send("ok")
    try:
        while True:
            pts, captured_s, width, height, keyframe, bitrate = _FRAME.unpack(conn.recv_bytes())
            if len(pixels) != 3 * width * height:
                pixels = bytearray(3 * width * height)
            conn.recv_bytes_into(pixels)
            image = np.frombuffer(pixels, np.uint8).reshape(height, width, 3)
            frame_stamp.draw(image, captured_s)
            frame = video_frame(image)
            frame.pts, frame.time_base = pts, TIME_BASE
            if bitrate:
                encoder.target_bitrate = bitrate
            payloads, timestamp = encoder.encode(frame, keyframe)
            conn.send((payloads, timestamp, encoder.keyframes.last))
    except (EOFError, OSError):
        pass  # the daemon went away
