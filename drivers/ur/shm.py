"""The fixed binary messages between the daemon and a UR link worker, in one shared-memory file.

Two one-slot mailboxes under /dev/shm, `Command` (daemon → worker) and `Report` (back), each a
seqlock: no reader blocks a writer, and neither side takes a lock the other could hold when it
dies. Fixed little-endian layout, versioned (docs/architecture.md, "The UR5e link").
"""

from __future__ import annotations

import dataclasses
import enum
import mmap
import os
import struct
import tempfile
from dataclasses import astuple, dataclass
from pathlib import Path

VERSION = 1
_HEAD = struct.Struct("<I")
_SEQ = struct.Struct("<Q")


class Phase(enum.IntEnum):
    """Where a worker is; anything but RUNNING means the daemon must not expect motion."""

    STARTING = 0
    """Started; the dashboard pre-check and the ur-rtde constructors are running."""
    RUNNING = 1
    """Streaming: the control program plays and commands reach the arm."""
    STOPPED = 2
    """Connected, the arm stopped by its controller (protective stop, program stop)."""
    RECOVERING = 3
    """Running the protective-stop recovery the daemon asked for."""
    EXITED = 4
    """The worker ended (the supervisor reads why from its exit code)."""


@dataclass(frozen=True, slots=True)
class Command:
    """Daemon → worker: the newest joint speed command and the request counters."""

    seq: int
    sent_at: float
    """`time.perf_counter()` when the daemon wrote it (the worker ages it by this)."""
    qd: tuple[float, ...]
    """Joint speeds [rad/s]. Length 6."""
    accel_rad_s2: float
    zero_ft: int
    """Zero-F/T requests so far; the worker zeroes once per increment."""
    recover: int
    """Recovery requests so far."""


@dataclass(frozen=True, slots=True)
class Report:
    """Worker → daemon: the arm's newest state and the worker's own condition."""

    heartbeat: float
    """`time.perf_counter()` of the worker's last cycle (a hung worker stops it)."""
    phase: int
    timestamp_s: float
    """Controller time of the state [s]."""
    q: tuple[float, ...]
    qd: tuple[float, ...]
    tcp_pose: tuple[float, ...]
    tcp_force: tuple[float, ...]
    joint_torque: tuple[float, ...]
    """The last getJointTorques answer [N·m]; zeros from a worker that reads no joint torques."""
    safety_mode: int
    safety_bits: int
    runtime_state: int
    robot_mode: int
    program_running: int
    zero_ft_done: int
    recover_done: int
    """Recovery requests answered (successfully or not)."""
    recover_failed: int
    """Recovery requests that failed."""
    protective_stops: int
    cycles: int
    overruns: int
    """Cycles whose period exceeded 1.5 × the nominal 2 ms."""
    stale_stops: int
    """Times the worker decelerated by itself because the daemon's commands went stale."""
    late_cycles: int
    """Controller cycles left without a command because their state package came too late."""
    close_sends: int
    """Commands sent less than `worker.GUARD_S` after the previous one: what would let one
    controller cycle see two of them (none, by the worker's design: a command answers a package
    whose cycle began at least that long after the previous one left)."""
    command_seq: int
    """The `Command.seq` last sent to the arm."""
    period_p50_us: float
    period_p99_us: float
    """Period of the worker's 500 Hz loop over its last 1000 cycles [µs]."""


_COMMAND = struct.Struct("<Qd6ddII")
_REPORT = struct.Struct("<did6d6d6d6d6diIIiIIIIIIIIIIQdd")


def _flat(message: Command | Report) -> list[object]:
    out: list[object] = []
    for value in astuple(message):
        out.extend(value if isinstance(value, tuple) else [value])
    return out


def _unflat(kind: type, values: tuple[object, ...]) -> Command | Report:
    fields, at = [], 0
    for f in dataclasses.fields(kind):
        width = 6 if str(f.type).startswith("tuple") else 1  # every vector is a 6-vector
        fields.append(values[at] if width == 1 else tuple(values[at : at + width]))
        at += width
    return kind(*fields)


READ_TRIES = 100
"""Reads of a slot before it is taken for torn: a write takes a few µs, 100 tries ~50 µs."""


class _Slot:
    """One seqlock slot at `offset` in `buf`: a sequence word, then the body."""

    def __init__(self, buf: mmap.mmap, offset: int, body: struct.Struct, kind: type) -> None:
        self._buf, self._offset, self._body, self._kind = buf, offset, body, kind
        self._seq = 0
        self._last: Command | Report | None = None
        self.size = _SEQ.size + body.size

    def write(self, message: Command | Report) -> None:
        self._seq += 1
        _SEQ.pack_into(self._buf, self._offset, 2 * self._seq - 1)
        self._body.pack_into(self._buf, self._offset + _SEQ.size, *_flat(message))
        _SEQ.pack_into(self._buf, self._offset, 2 * self._seq)

    def read(self) -> Command | Report | None:
        """The newest message, or None before the first write. A slot caught mid-write
        `READ_TRIES` times in a row (its writer was killed, or descheduled, between the two
        sequence words) gives the last message read whole: it carries its own time, so it
        ages like any message that stopped coming, and the reader never spins for ever."""
        for _ in range(READ_TRIES):
            (before,) = _SEQ.unpack_from(self._buf, self._offset)
            values = self._body.unpack_from(self._buf, self._offset + _SEQ.size)
            (after,) = _SEQ.unpack_from(self._buf, self._offset)
            if before == after and before % 2 == 0:
                if before != 0:
                    self._last = _unflat(self._kind, values)
                return self._last
        return self._last


class Channel:
    """The shared file of one arm's link, mapped by the daemon (`create`) or a worker (`open`)."""

    def __init__(self, path: Path, buf: mmap.mmap) -> None:
        self.path = path
        self._buf = buf
        self.command = _Slot(buf, _HEAD.size, _COMMAND, Command)
        self.report = _Slot(buf, _HEAD.size + self.command.size, _REPORT, Report)

    @classmethod
    def create(cls, name: str) -> Channel:
        """A new zeroed channel file in /dev/shm (or the temp folder where there is none)."""
        folder = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(tempfile.gettempdir())
        fd, path = tempfile.mkstemp(prefix=f"sparkd-{name}-", dir=folder)
        size = _HEAD.size + _SEQ.size * 2 + _COMMAND.size + _REPORT.size
        os.ftruncate(fd, size)
        buf = mmap.mmap(fd, size)
        os.close(fd)
        _HEAD.pack_into(buf, 0, VERSION)
        return cls(Path(path), buf)

    @classmethod
    def open(cls, path: Path) -> Channel:
        """Map the channel file the daemon created."""
        with path.open("r+b") as f:
            buf = mmap.mmap(f.fileno(), 0)
        (version,) = _HEAD.unpack_from(buf, 0)
        if version != VERSION:
            raise ValueError(f"{path}: channel version {version}, this worker speaks {VERSION}")
        return cls(path, buf)

    def close(self, unlink: bool = False) -> None:
        self._buf.close()
        if unlink:
            self.path.unlink(missing_ok=True)
