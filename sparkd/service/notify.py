"""The service manager's notification socket (sd_notify(3)): READY=1, WATCHDOG=1, STATUS=,
STOPPING=1, each one datagram to `$NOTIFY_SOCKET`.

The protocol's few lines, not a library: the one on PyPI (sdnotify) has had no release since
2017 and drops errors unseen. docs/service.md, "Notifications"."""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


class Notifier:
    """Sends notifications to the service manager over an `AF_UNIX` datagram socket at
    `address` (a path, or "@name" in the abstract namespace); never blocks."""

    def __init__(self, address: str, watchdog_s: float | None = None) -> None:
        """`watchdog_s`: the manager's watchdog timeout, None if it keeps none."""
        self.watchdog_s = watchdog_s
        self.sent = 0
        self.dropped = 0
        """Notifications the socket could not take (its queue full, the manager gone)."""
        target = "\0" + address[1:] if address.startswith("@") else address
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self._socket.setblocking(False)
        self._target = target

    @classmethod
    def from_environment(cls) -> Notifier | None:
        """The notifier the service manager asked for in the environment, None outside one.
        The variables are removed, so the daemon's own subprocesses never notify in its name."""
        address = os.environ.pop("NOTIFY_SOCKET", None)
        usec = os.environ.pop("WATCHDOG_USEC", None)
        pid = os.environ.pop("WATCHDOG_PID", None)
        if not address:
            return None
        ours = pid is None or pid == str(os.getpid())
        watchdog_s = int(usec) / 1e6 if usec and ours and int(usec) > 0 else None
        return cls(address, watchdog_s)

    def send(self, text: str) -> None:
        """One notification, such as "READY=1"; a refused one is counted, never raised."""
        try:
            self._socket.sendto(text.encode(), self._target)
            self.sent += 1
        except OSError as e:
            if not self.dropped:
                log.warning("service manager notification refused: %s", e)
            self.dropped += 1

    def ready(self, status: str) -> None:
        self.send(f"READY=1\nSTATUS={status}")

    def status(self, text: str) -> None:
        self.send(f"STATUS={text}")

    def watchdog(self) -> None:
        self.send("WATCHDOG=1")

    def stopping(self) -> None:
        self.send("STOPPING=1\nSTATUS=stopping: bringing the arms to rest")

    def close(self) -> None:
        self._socket.close()
