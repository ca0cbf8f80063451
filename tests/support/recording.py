"""A recording made on the simulated clock: the daemon with a scripted leader recording into a
folder, for the recording and replay tests."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from pathlib import Path

from sparkd.control.daemon import Daemon
from sparkd.recording.recorder import Recorder
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.timing.clock import SimClock
from sparkd.trials.service import Trials
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.recording import attach_recorder
from sparkd.wiring.robot import build_sim
from sparkd.wiring.trials import attach_trials
from tests.support.cameras import CountingCamera

Script = Callable[[SimClock, Trials, Recorder, Daemon], Awaitable[None]]


async def record_sim(
    setup: Setup,
    root: Path,
    by_trials: bool,
    until_s: float,
    script: Script | None = None,
    cameras: dict[str, tuple[int, int]] | None = None,
    leader: str = "scripted:demo",
) -> tuple[Daemon, Recorder]:
    """The daemon on the simulated clock with `leader` (`--leader`'s form), recording into
    `root` (an episode per trial, `by_trials`, else per engaged stretch) with a
    `CountingCamera` of each of `cameras`' sizes, until `until_s`; `script` drives it first."""
    clock = SimClock()
    daemon = build_sim(setup, clock, make_leaders(leader, setup, clock)[0])
    trials = attach_trials(daemon, Mode.LOCAL, None)
    sizes = cameras or {}
    counting = {n: CountingCamera(*s) for n, s in sizes.items()}
    recorder = attach_recorder(daemon, root, 30, "follow the demo", trials, by_trials, counting,
                               sizes)  # fmt: skip
    daemon.start()
    if script is not None:
        await script(clock, trials, recorder, daemon)
    await clock.run_until(until_s)
    await daemon.shutdown()
    return daemon, recorder
