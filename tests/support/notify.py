"""A service manager's end of sd_notify(3) for the tests: a real `AF_UNIX` datagram socket the
daemon under test is pointed at (`NOTIFY_SOCKET`), read by a thread that keeps each datagram
with its arrival time."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path


class NotifySocket:
    """Bound at `path`; `until` waits for the next notification carrying a key."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.bind(str(path))
        self.received: list[tuple[float, dict[str, str]]] = []
        """Each notification's `time.monotonic()` arrival and its `KEY=value` fields."""
        self._changed = threading.Condition()
        self._read = 0
        self._closed = threading.Event()
        self._socket.settimeout(0.1)  # for the reader to see `close`
        self._reader = threading.Thread(target=self._receive, daemon=True)
        self._reader.start()

    def _receive(self) -> None:
        while not self._closed.is_set():
            try:
                data = self._socket.recv(65536)
            except TimeoutError:
                continue
            fields = dict(line.split("=", 1) for line in data.decode().splitlines() if line)
            with self._changed:
                self.received.append((time.monotonic(), fields))
                self._changed.notify_all()

    def until(self, key: str, timeout_s: float) -> dict[str, str]:
        """The next notification not yet taken that carries `key` (those before it are passed
        over); fails after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for i in range(self._read, len(self.received)):
                    if key in self.received[i][1]:
                        self._read = i + 1
                        return self.received[i][1]
                self._read = len(self.received)
                left = deadline - time.monotonic()
                if left <= 0 or not self._changed.wait(left):
                    raise AssertionError(f"no {key} notification within {timeout_s} s")

    def pending(self) -> list[dict[str, str]]:
        """The notifications received and not yet passed by `until`."""
        with self._changed:
            return [fields for _, fields in self.received[self._read :]]

    def times(self, key: str) -> list[float]:
        """Arrival times of the notifications that carried `key`."""
        with self._changed:
            return [t for t, fields in self.received if key in fields]

    def close(self) -> None:
        self._closed.set()
        self._reader.join()
        self._socket.close()
