"""A daemon on the simulated bench with a trial running, for a test to kill: `python -m
tests.support.trial_runner FILE` starts a trial of the push (which trips a protective stop),
says "noted" once the trial's running note holds that e-stop, then waits to be killed."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

from sparkd.setup.config import DEFAULT_SETUP, load_setup
from sparkd.setup.modes import Mode
from sparkd.timing.clock import SimClock
from sparkd.trials.trials_file import TrialsFile
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from sparkd.wiring.trials import attach_trials


async def main(path: Path) -> None:
    setup, clock = load_setup(DEFAULT_SETUP), SimClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:push", setup, clock)[0])
    trials = attach_trials(daemon, Mode.LOCAL, TrialsFile(path))
    daemon.start()
    trial = trials.start("press", "ada")
    while not trial.estops:
        await clock.run_until(clock.now() + 0.1)
    await clock.run_until(clock.now() + 1.5)  # a renewed note, after the e-stop's own
    await trials.flushed()
    print("noted", flush=True)
    await asyncio.Event().wait()


if __name__ == "__main__":
    asyncio.run(main(Path(sys.argv[1])))
