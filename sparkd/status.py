"""The live one-line status of a running daemon: tick rate, tracking error, engaged arms, stops."""

from __future__ import annotations

import sys
from typing import TextIO

from sparkd.daemon import Daemon
from sparkd.followers import ForceFollower


class StatusLine:
    """Prints one line per call, over itself on a terminal and as a new line elsewhere."""

    def __init__(self, daemon: Daemon, out: TextIO = sys.stderr) -> None:
        self.daemon = daemon
        self.out = out
        self._ticks = 0
        self._start = self._time = daemon.clock.now()

    def text(self, now_s: float) -> str:
        loop = self.daemon.control_loop
        rate = (loop.ticks - self._ticks) / max(now_s - self._time, 1e-9)
        self._ticks, self._time = loop.ticks, now_s
        errors, stops = [], 0
        force = self.daemon.follower if isinstance(self.daemon.follower, ForceFollower) else None
        for name, c in self.daemon.controls.items():
            mode = c.guard.mode.value
            bad = c.leader.bad_frames
            bad_text = f" ({bad} bad frames)" if bad else ""
            m_text = ""
            if force is not None and force.last is not None:
                m_text = f" M {force.last.m[force.arms.index(name)]:.2f}"
            err = c.telemetry.take_window_error()
            errors.append(f"{name} {mode} err {err:.3f} rad{m_text}{bad_text}")
            stops += c.guard.protective_stops
        return (
            f"{now_s - self._start:7.1f} s | {rate:5.0f} Hz | "
            + " | ".join(errors)
            + f" | e-stops {stops}"
        )

    def __call__(self, now_s: float) -> None:
        write_line(self.out, self.text(now_s))


def write_line(out: TextIO, text: str) -> None:
    """`text` over the previous line on a terminal, as a new line elsewhere (a log)."""
    out.write(text.ljust(100) + ("\r" if out.isatty() else "\n"))
    out.flush()
