"""The daemon's trials, wired: read on a loop of their own, closed last at shutdown."""

from __future__ import annotations

from sparkd.control.daemon import Daemon
from sparkd.setup.modes import Mode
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
