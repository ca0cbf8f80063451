"""The operator's keys in `sparkd operator`'s terminal: trials, recovery and the e-stop as
events to the robot, one key each, read without Enter. Which key does what: docs/trials.md."""

from __future__ import annotations

import asyncio
import contextlib
import os
import termios
import tty
from collections.abc import Iterator

from drivers.wire.channel_events import Discard, EStop, Event, Home, Recover, TrialCommand
from sparkd.remote.operator_bridge import OperatorBridge

KEYS = {"t": "start", "s": "success", "f": "fail", "a": "abort", "r": "recover", "h": "home",
        "d": "discard", "e": "estop", " ": "estop"}  # fmt: skip
"""Key → what it asks the robot."""
_PLAIN = {"recover": Recover, "home": Home, "discard": Discard, "estop": EStop}
"""The requests that carry nothing but their type."""


class OperatorKeys:
    """Keys for `bridge`: `t` starts a trial of `task` (None: the robot's own) by `operator`."""

    def __init__(self, bridge: OperatorBridge, task: str | None, operator: str) -> None:
        self.bridge, self.task, self.operator = bridge, task, operator
        self.said = ""
        """What the last key did, for the status line."""

    def press(self, key: str) -> None:
        """One key: its event sent (or why not, in `said`); other keys do nothing."""
        action = KEYS.get(key.lower())
        if action is None:
            return
        event: Event
        if action in _PLAIN:
            event = _PLAIN[action]()
        elif action == "start":  # without --task, of the robot's own task (a simulated one)
            event = TrialCommand(action="start", task=self.task, operator=self.operator)
        else:
            event = TrialCommand(action=action)  # type: ignore[arg-type]
        sent = self.bridge.send_event(event)
        self.said = f"{action} {'sent' if sent else 'NOT sent: the link is down'}"

    @contextlib.contextmanager
    def reading(self, fd: int) -> Iterator[None]:
        """Take keys from the terminal `fd` (one at a time, no echo) until the block ends; the
        terminal's settings come back however it ends."""
        saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        loop = asyncio.get_running_loop()
        loop.add_reader(fd, lambda: self._read(fd))
        try:
            yield
        finally:
            loop.remove_reader(fd)
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)

    def _read(self, fd: int) -> None:
        for key in os.read(fd, 64).decode(errors="replace"):
            self.press(key)
