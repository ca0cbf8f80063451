"""The daemon's trials, wired: read on a loop of their own, closed last at shutdown, and the
robot PC's control socket."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from sparkd.control.daemon import Daemon
from sparkd.setup.modes import Mode
from sparkd.trials.control_socket import ControlSocket
from sparkd.trials.service import PERIOD_S, Trials
from sparkd.trials.trials_file import TrialsFile


def attach_trials(daemon: Daemon, mode: Mode, file: TrialsFile | None) -> Trials:
    """`daemon`'s trials in `mode`, written to `file` (None: in memory only), before it
    starts: a trial the last daemon left running in `file` is appended as incomplete first,
    and one running at the end is written as incomplete once the arms are at rest."""
    trials = Trials(daemon.controls, mode.value, daemon.clock, file)
    trials.open()
    daemon.add_loop("trials", PERIOD_S, trials.tick)
    daemon.add_closer(trials.close)
    return trials


def attach_control_socket(
    daemon: Daemon, trials: Trials, path: Path, on_listening: Callable[[Path], None]
) -> ControlSocket:
    """The control socket at `path` as one of `daemon`'s services, before it starts."""
    socket = ControlSocket(path, trials, daemon, on_listening)
    daemon.add_service(socket.run)
    return socket
