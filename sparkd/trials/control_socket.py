"""The robot PC's own control of a running daemon: trials and recovery over a Unix socket that
only the daemon's user may open (`sparkd trial …` is its client). It lives in the daemon's
private runtime directory, and each end checks the other's user (SO_PEERCRED): neither a
listener nor a client of another user is ever answered.

One JSON line in, one JSON line out: a request is the events channel's `trial`, `recover` or
`home` event (docs/protocol.md, "Events"), or `{"type": "status"}`; the answer is
`{"ok": true, …}` or `{"ok": false, "error": "…"}`. The rules: docs/trials.md, "On the robot
PC".
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import socket
import stat
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from drivers.wire.channel_events import Discard, Home, Recover, TrialCommand
from drivers.wire.validation import first_error
from sparkd.control.daemon import Daemon
from sparkd.setup.config import ConfigError
from sparkd.setup.runtime_dir import private_directory, runtime_dir
from sparkd.trials.requests import carry_out
from sparkd.trials.service import TrialError, Trials

log = logging.getLogger(__name__)

LINE_LIMIT = 4096
"""The longest request line [bytes]; a longer one is refused and the connection closed."""
PEERCRED = struct.Struct("3i")
"""SO_PEERCRED's `struct ucred`: pid, uid, gid (unix(7))."""


class StatusRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    type: Literal["status"] = "status"


SocketRequest = Annotated[
    TrialCommand | Recover | Home | Discard | StatusRequest, Field(discriminator="type")
]
_REQUEST: TypeAdapter[SocketRequest] = TypeAdapter(SocketRequest)


def default_path() -> Path:
    """Where the daemon listens unless told: `control.sock` in its private runtime directory."""
    return runtime_dir() / "control.sock"


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """The pid, uid and gid of the process at the other end of the Unix socket `sock`, as the
    kernel recorded them when it connected or listened (SO_PEERCRED)."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, PEERCRED.size)
    pid, uid, gid = PEERCRED.unpack(raw)
    return pid, uid, gid


def trusted(uid: int) -> bool:
    """`uid` is this process's user, or root: the only users either end talks to."""
    return uid in (os.getuid(), 0)


class ControlSocket:
    """Answers requests on `path` for `trials` and `daemon`; `run()` is its daemon service,
    which calls `on_listening` once it listens. A setting error at once, before the daemon
    starts: a folder that is not private (made if missing), or anything at `path` but a socket
    of this user's (left as it is). Nobody else can change either later."""

    def __init__(
        self,
        path: Path,
        trials: Trials,
        daemon: Daemon,
        on_listening: Callable[[Path], None] = lambda _: None,
    ) -> None:
        private_directory(path.parent, f"--control-socket {path}")
        _check_ours(path)
        self.path, self.trials, self.daemon = path, trials, daemon
        self.on_listening = on_listening
        self.listening = asyncio.Event()

    async def run(self) -> None:
        """Serve until cancelled; a socket another daemon still answers on is a setting error,
        a stale one (its daemon died) is replaced."""
        if await _answers(self.path):
            raise ConfigError(f"--control-socket {self.path}: another daemon listens there "
                              "(give this one another path, or off)")  # fmt: skip
        self.path.unlink(missing_ok=True)
        old = os.umask(0o177)  # the socket is born 0600: no moment another user may connect
        try:
            server = await asyncio.start_unix_server(self._serve, self.path, limit=LINE_LIMIT)
        except OSError as e:
            raise ConfigError(f"--control-socket {self.path}: {e.strerror}") from None
        finally:
            os.umask(old)
        self.listening.set()
        self.on_listening(self.path)
        try:
            async with server:
                await server.serve_forever()
        finally:
            self.path.unlink(missing_ok=True)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        pid, uid, _ = peer_credentials(writer.get_extra_info("socket"))
        if not trusted(uid):
            log.warning("control socket: refused a client of uid %d (pid %d): only the "
                        "daemon's user (uid %d) and root may use it",
                        uid, pid, os.getuid())  # fmt: skip
            refusal = {"ok": False, "error": f"uid {uid} may not use this daemon's socket"}
            writer.write((json.dumps(refusal) + "\n").encode())
            writer.close()
            return
        try:
            while line := await reader.readline():
                writer.write((json.dumps(self.answer(line)) + "\n").encode())
                await writer.drain()
        except (ValueError, ConnectionError):  # a line over the limit, or the client left
            pass
        finally:
            writer.close()

    def answer(self, line: bytes) -> dict[str, object]:
        """The answer to one request line."""
        try:
            request = _REQUEST.validate_json(line)
        except ValidationError as e:
            return {"ok": False, "error": f"bad request: {first_error(e, 'request')}"}
        if isinstance(request, StatusRequest):
            return {"ok": True, "status": self.status()}
        try:
            return {"ok": True} | carry_out(request, self.trials, self.daemon)
        except TrialError as e:
            return {"ok": False, "error": str(e)}

    def status(self) -> dict[str, object]:
        """Each arm's guard mode, and the trial in progress."""
        arms = {name: c.snapshot.mode.value for name, c in self.daemon.controls.items()}
        trial = self.trials.status()
        return {"arms": arms, "trial": None if trial is None else trial.model_dump()}


def _check_ours(path: Path) -> None:
    """Nothing at `path`, or a socket of this user's (a stale one is replaced); anything else is
    never removed: a setting error."""
    try:
        info = path.lstat()
    except FileNotFoundError:
        return
    where = f"--control-socket {path}"
    if info.st_uid != os.getuid():
        raise ConfigError(f"{where}: owned by uid {info.st_uid}, not this user (uid "
                          f"{os.getuid()}): refused, left as it is")  # fmt: skip
    if not stat.S_ISSOCK(info.st_mode):
        raise ConfigError(f"{where}: not a socket: refused, left as it is")


async def _answers(path: Path) -> bool:
    if not path.exists():
        return False
    try:
        _, writer = await asyncio.open_unix_connection(path)
    except OSError:
        return False
    writer.close()
    with contextlib.suppress(OSError):
        await writer.wait_closed()
    return True


async def ask(path: Path, request: dict[str, object]) -> dict[str, object]:
    """`sparkd trial`'s side: one request to the daemon at `path`, its answer."""
    try:
        reader, writer = await asyncio.open_unix_connection(path)
    except OSError as e:
        raise ConfigError(f"no daemon at {path} ({e.strerror}): is sparkd running?") from None
    pid, uid, _ = peer_credentials(writer.get_extra_info("socket"))
    if not trusted(uid):
        writer.close()
        raise ConfigError(f"{path}: the listener there runs as uid {uid} (pid {pid}), not "
                          f"as this user (uid {os.getuid()}) or root: refused")  # fmt: skip
    try:
        writer.write((json.dumps(request) + "\n").encode())
        await writer.drain()
        line = await reader.readline()
    finally:
        writer.close()
    if not line:
        raise ConfigError(f"the daemon at {path} closed the connection without an answer")
    return json.loads(line)
