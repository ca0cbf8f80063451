"""Log records shaped for systemd's journal when the daemon runs under it: no timestamps of
sparkd's own (the journal keeps them), a priority per level, one line per event, and the arm as
a field of its own (`ARM=left`) where a record names one.

Under the journal (`$JOURNAL_STREAM` names stderr) each record is one datagram of the journal's
native protocol; where that socket cannot be reached, one line on stderr with the `<N>`
priority prefix that journald reads. Formats and sources: docs/service.md, "Logs"."""

from __future__ import annotations

import logging
import os
import socket
import struct
import sys
from typing import TextIO

JOURNAL_SOCKET = "/run/systemd/journal/socket"
"""Where journald takes native-protocol datagrams (systemd.journal-fields(7), sd_journal_send)."""
IDENTIFIER = "sparkd"

_PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6}
"""syslog priorities (crit, err, warning, info); anything lower is debug (7)."""


def priority(levelno: int) -> int:
    """The syslog priority of a logging level."""
    for level, value in _PRIORITY.items():
        if levelno >= level:
            return value
    return 7


def one_line(record: logging.LogRecord) -> str:
    """The record's message, with an exception's type and text, on one line."""
    text = record.getMessage()
    if record.exc_info and record.exc_info[1] is not None:
        e = record.exc_info[1]
        text += f" ({type(e).__name__}: {e})"
    return " ⏎ ".join(text.splitlines()) if "\n" in text else text


def fields(record: logging.LogRecord) -> dict[str, str]:
    """The journal fields of `record`."""
    out = {
        "MESSAGE": one_line(record),
        "PRIORITY": str(priority(record.levelno)),
        "SYSLOG_IDENTIFIER": IDENTIFIER,
        "LOGGER": record.name,
        "CODE_FILE": record.pathname,
        "CODE_LINE": str(record.lineno),
        "CODE_FUNC": record.funcName,
    }
    arm = getattr(record, "arm", None)
    if arm is not None:
        out["ARM"] = str(arm)
    if record.exc_info and record.exc_info[1] is not None:
        out["TRACEBACK"] = logging.Formatter().formatException(record.exc_info)
    return out


def encode(values: dict[str, str]) -> bytes:
    """One native-protocol datagram: `KEY=value` lines, or for a value holding a newline the
    key, a newline, its length as a little-endian 64-bit integer, the value and a newline."""
    parts = []
    for key, value in values.items():
        data = value.encode()
        if b"\n" in data:
            parts.append(key.encode() + b"\n" + struct.pack("<Q", len(data)) + data + b"\n")
        else:
            parts.append(key.encode() + b"=" + data + b"\n")
    return b"".join(parts)


class JournalHandler(logging.Handler):
    """Sends each record to journald's native socket at `address`, never waiting; a record the
    socket refuses (its queue full, journald gone) goes to `fallback` (stderr's prefixed line)
    instead of being lost."""

    def __init__(self, address: str = JOURNAL_SOCKET, fallback: logging.Handler | None = None):
        super().__init__()
        self.address = address
        self.fallback = fallback
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        # Records are logged from the control tick (an arm's change of mode): a journal slow to
        # take them must not hold it up.
        self._socket.setblocking(False)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._socket.sendto(encode(fields(record)), self.address)
        except OSError:
            if self.fallback is not None:
                self.fallback.emit(record)

    def close(self) -> None:
        self._socket.close()
        super().close()


class PrefixFormatter(logging.Formatter):
    """`<N>message`: the priority prefix journald reads from a service's stderr."""

    def format(self, record: logging.LogRecord) -> str:
        return f"<{priority(record.levelno)}>{one_line(record)}"


def under_journal(stream: TextIO) -> bool:
    """Whether `stream` is the journal's: `$JOURNAL_STREAM` holds its device and inode."""
    expected = os.environ.get("JOURNAL_STREAM", "")
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError):
        return False
    return expected == f"{st.st_dev}:{st.st_ino}"


def configure_logging(level: str, stream: TextIO = sys.stderr,
                      journal_socket: str = JOURNAL_SOCKET) -> str:  # fmt: skip
    """Route the process's log records at `level` and above: to the journal (see the module),
    else to `stream` as `sparkd: message`. Returns where: "journal", "journal stream" or
    "stream"."""
    root = logging.getLogger()
    for handler in root.handlers[:]:  # ours and basicConfig's; another's (a test's) stays
        if type(handler) is logging.StreamHandler or isinstance(handler, JournalHandler):
            root.removeHandler(handler)
            handler.close()
    plain = logging.StreamHandler(stream)
    where = "stream"
    if under_journal(stream):
        plain.setFormatter(PrefixFormatter())
        reachable = os.path.exists(journal_socket)
        root.addHandler(JournalHandler(journal_socket, plain) if reachable else plain)
        where = "journal" if reachable else "journal stream"
    else:
        plain.setFormatter(logging.Formatter(f"{IDENTIFIER}: %(message)s"))
        root.addHandler(plain)
    set_level(level)
    return where


PROJECT = ("sparkd", "drivers", "controllers", "sim")
"""The packages whose records `set_level` sets the level of; every other library's (aiortc's
ICE checks at info, say) stays at warning."""


def set_level(level: str) -> None:
    """The lowest level sparkd logs from now on ("debug" … "error"); other libraries log their
    warnings and above, or above `level` where that is higher."""
    value = logging.getLevelName(level.upper())
    for name in PROJECT:
        logging.getLogger(name).setLevel(value)
    logging.getLogger().setLevel(max(value, logging.WARNING))
