"""Another user's end of a Unix socket, for the tests of who may use the control socket: a
forked child gives up root for uid 65534 (nobody) before it listens or connects, so the kernel
records that user for its end (SO_PEERCRED). Only root may become another user: the tests
that need one are marked `needs_root`. The other user reaches only folders under
`shared_folder`."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

OTHER_UID = 65534
"""nobody: the other user."""
needs_root = pytest.mark.skipif(os.getuid() != 0, reason="only root may act as another user")


@contextlib.contextmanager
def shared_folder() -> Iterator[Path]:
    """A fresh folder in the system's temporary directory that the other user may pass through
    (mode 0711; pytest's own folders are closed to it), removed at the end."""
    folder = Path(tempfile.mkdtemp(prefix="sparkd-test-"))
    folder.chmod(0o711)
    try:
        yield folder
    finally:
        shutil.rmtree(folder)


def _fork_as_other_user(work: Callable[[int], None]) -> tuple[int, int]:
    """Fork a child that becomes the other user and runs `work(fd)` with the write end of a
    pipe (its report to the parent), then exits; the child's pid and the pipe's read end."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: nothing but system calls, then out without Python's cleanup
        os.close(read)
        code = 0
        try:
            os.setgid(OTHER_UID)
            os.setuid(OTHER_UID)
            work(write)
        except BaseException as e:  # the parent reads why
            os.write(write, f"E {type(e).__name__}: {e}\n".encode())
            code = 1
        finally:
            os._exit(code)
    os.close(write)
    return pid, read


def _read_all(fd: int) -> bytes:
    chunks = []
    while chunk := os.read(fd, 65536):
        chunks.append(chunk)
    os.close(fd)
    return b"".join(chunks)


@contextlib.contextmanager
def planted_listener(path: Path, answer: bytes) -> Iterator[int]:
    """A listener of the other user's at `path` (its folder must let that user in), which
    sends `answer` to every connection without reading it; the listener's pid. It is killed at
    the end and its socket left where it is."""

    def listen(report: int) -> None:
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        server.bind(str(path))
        server.listen()
        os.write(report, b"L")
        os.close(report)
        while True:
            connection, _ = server.accept()
            with contextlib.suppress(OSError):  # a client that left without reading
                connection.sendall(answer)
            connection.close()

    pid, report = _fork_as_other_user(listen)
    try:
        ready = os.read(report, 1)
        if ready != b"L":
            raise RuntimeError(f"the other user's listener failed: {(ready + _read_all(report))!r}")
        os.close(report)
        yield pid
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)


def ask_as_other_user(path: Path, line: bytes, timeout_s: float = 10.0) -> bytes:
    """What the socket at `path` answers the other user's `line`: everything it sends until it
    closes, which must be within `timeout_s` (blocking: from a thread where an event loop
    serves the socket)."""

    def ask(report: int) -> None:
        client = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        client.settimeout(timeout_s)
        client.connect(str(path))
        # A socket that refuses may close before it reads our line, or with it unread.
        with contextlib.suppress(BrokenPipeError):
            client.sendall(line)
        with contextlib.suppress(ConnectionResetError):
            while chunk := client.recv(65536):
                os.write(report, chunk)

    pid, report = _fork_as_other_user(ask)
    answer = _read_all(report)
    _, status = os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"the other user's client failed: {answer!r}")
    return answer
