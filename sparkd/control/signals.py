"""The signals a running daemon answers: Ctrl-C on a terminal or SIGTERM from systemd end the
run; SIGUSR1 (`systemctl kill -s USR1 sparkd`) asks every arm in a protective stop to recover."""

from __future__ import annotations

import asyncio
import signal
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sparkd.control.daemon import Daemon


def stop_on_signals() -> asyncio.Event:
    """An event set by SIGINT (Ctrl-C) or SIGTERM (systemd stopping the service)."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    return stop


def recover_on_signal(daemon: Daemon) -> None:
    """On SIGUSR1, recover each arm whose guard is in a protective stop. The arm moves again
    only after its pedal is released and pressed."""
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGUSR1, daemon.recover_protective_stops)
