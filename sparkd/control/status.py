"""The live one-line status of a running daemon: tick rate, each arm's mode and why it does not
move, tracking error, stops. The terminal shows it (`--status`), and so does systemd (`STATUS=`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TextIO

from sparkd.control.daemon import Daemon

Sink = Callable[[str], None]
"""Where the status line goes: a terminal, the service manager."""


class StatusLine:
    """Makes one line per call and hands it to each of `sinks`."""

    def __init__(self, daemon: Daemon, sinks: Sequence[Sink]) -> None:
        self.daemon = daemon
        self.sinks = sinks
        self._ticks = 0
        self._start = self._time = daemon.clock.now()

    def text(self, now_s: float) -> str:
        loop = self.daemon.control_loop
        rate = (loop.ticks - self._ticks) / max(now_s - self._time, 1e-9)
        self._ticks, self._time = loop.ticks, now_s
        errors, stops = [], 0
        for name, c in self.daemon.controls.items():
            snap = c.snapshot
            bad = c.leader.bad_frames
            bad_text = f" ({bad} bad frames)" if bad else ""
            m_text = "" if snap.blend_ratio is None else f" M {snap.blend_ratio:.2f}"
            err = c.telemetry.take_window_error()
            why = f" ({snap.reason})" if snap.reason else ""
            errors.append(f"{name} {snap.mode.value}{why} err {err:.3f} rad{m_text}{bad_text}")
            stops += snap.protective_stops
        return (
            f"{now_s - self._start:7.1f} s | {rate:5.0f} Hz | "
            + " | ".join(errors)
            + f" | e-stops {stops}"
        )

    def __call__(self, now_s: float) -> None:
        text = self.text(now_s)
        for sink in self.sinks:
            sink(text)


def terminal(out: TextIO) -> Sink:
    """A sink writing each line over the last on a terminal, as a new line elsewhere."""
    return lambda text: write_line(out, text)


def write_line(out: TextIO, text: str) -> None:
    """`text` over the previous line on a terminal, as a new line elsewhere (a log)."""
    out.write(text.ljust(100) + ("\r" if out.isatty() else "\n"))
    out.flush()
