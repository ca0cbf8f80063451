"""Tells the service manager what the daemon is doing: ready once every arm's link is up and
the control loop ticks, the live status line meanwhile, and stopping when the shutdown begins."""

from __future__ import annotations

from collections.abc import Callable

from sparkd.control.daemon import Daemon
from sparkd.service.notify import Notifier


def announce(daemon: Daemon, notifier: Notifier, links_up: Callable[[], bool]) -> None:
    """READY=1 from the first control tick at which `links_up()` holds, STOPPING=1 when
    `daemon` begins its shutdown."""
    ready = False

    def tick(_now_s: float) -> None:
        nonlocal ready
        if not ready and links_up():
            ready = True
            arms = ", ".join(daemon.controls)
            notifier.ready(f"ready: {arms} linked, control loop ticking")

    daemon.on_tick(tick)
    daemon.on_stop(notifier.stopping)
