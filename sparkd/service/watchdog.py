"""The service manager's watchdog, fed by the control loop itself, and the daemon's own check
that its control loop still ticks (docs/service.md, "Watchdog")."""

from __future__ import annotations

import logging
import os
import threading
import time

from sparkd.control.daemon import Daemon
from sparkd.service.notify import Notifier

EXIT_STALLED = 3
"""The exit status of a daemon whose control loop stalled."""

log = logging.getLogger(__name__)


class Watchdog:
    """Pings `notifier` (if the manager keeps a watchdog) from `daemon`'s control ticks, twice
    per watchdog timeout, so a stalled or dead loop stops the pings; and a thread ends the
    process with `EXIT_STALLED` once the loop has not ticked for `stall_s`. The UR link
    workers then stop the arms by themselves (stale commands, then a dead parent)."""

    def __init__(self, daemon: Daemon, notifier: Notifier | None, stall_s: float) -> None:
        self.notifier = notifier
        watchdog_s = None if notifier is None else notifier.watchdog_s
        self.ping_every_s = None if watchdog_s is None else watchdog_s / 2
        self.stall_s = stall_s
        self._last_tick: float | None = None
        self._pinged = -float("inf")
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="stall-watch", daemon=True)
        daemon.on_tick(self._tick)
        daemon.on_stop(self._stopped.set)  # a shutdown ends the ticks on purpose

    def start(self) -> None:
        self._thread.start()

    def _tick(self, now_s: float) -> None:
        # The real clock's time is `time.monotonic()`, which the thread compares it with.
        now = self._last_tick = now_s
        if self.ping_every_s is not None and now - self._pinged >= self.ping_every_s:
            assert self.notifier is not None
            self.notifier.watchdog()
            self._pinged = now

    def _watch(self) -> None:
        while not self._stopped.wait(self.stall_s / 4):
            last = self._last_tick
            if last is None:
                continue  # not ticking yet
            stalled_s = time.monotonic() - last
            if stalled_s > self.stall_s and not self._stopped.is_set():
                log.critical("the control loop has not ticked for %.1f s: stalled; exiting "
                             "(status %d)", stalled_s, EXIT_STALLED)  # fmt: skip
                logging.shutdown()
                os._exit(EXIT_STALLED)
