"""The daemon's recording, wired: the recorder on a loop of its own at the dataset's rate, a
video stream per camera, its writer closed at shutdown once the arms are at rest."""

from __future__ import annotations

import asyncio
from pathlib import Path

from drivers.base import Camera
from sparkd.control.daemon import Daemon
from sparkd.recording.features import feature_info
from sparkd.recording.lerobot_dataset import DatasetError, DatasetWriter
from sparkd.recording.recorder import Recorder
from sparkd.recording.video_stream import VideoStream
from sparkd.setup.config import ConfigError
from sparkd.timing.clock import SimClock
from sparkd.trials.service import Trials

BACKLOG_S = 1.0
"""Pictures a camera's encoder may fall behind by [s] before one is dropped (and its frame
repeats the last): what a busy second on the PC costs, without holding more than a second of
raw pictures in memory."""
ROBOT_TYPE = "sparkd_ur5e"
"""The dataset's `robot_type`: UR5e arms with 2F-85 grippers, as sparkd drives them."""


def attach_recorder(
    daemon: Daemon,
    root: Path,
    fps: int,
    task: str,
    trials: Trials,
    by_trials: bool,
    cameras: dict[str, Camera],
    sizes: dict[str, tuple[int, int]],
) -> Recorder:
    """Record `daemon`'s arms and `cameras` (their pictures `sizes`: width, height) into the
    dataset at `root`, before it starts: an episode per trial of `trials` (`by_trials`), or
    per stretch with an arm engaged, of `task`. The operator's discard reaches it through
    `trials`."""
    features = feature_info(tuple(daemon.controls), {n: sizes[n] for n in cameras}, fps)
    try:
        writer = DatasetWriter(root, fps, features, ROBOT_TYPE)
    except (DatasetError, OSError, ValueError) as e:  # ValueError: a file not JSON or Parquet
        raise ConfigError(f"--record {root}: {e}") from None
    haptics = daemon.haptics
    # On the simulated clock nothing waits on the real one: every picture is kept.
    backlog_s = None if isinstance(daemon.clock, SimClock) else BACKLOG_S
    streams = {n: (c, VideoStream(n, sizes[n], fps, backlog_s)) for n, c in cameras.items()}
    recorder = Recorder(daemon.controls, writer, task, trials if by_trials else None,
                        dict if haptics is None else lambda: haptics.levels, streams)  # fmt: skip
    trials.episodes = recorder
    daemon.add_loop("record", recorder.period_s, recorder.tick)

    async def close() -> None:
        await asyncio.to_thread(recorder.close)

    daemon.add_closer(close)
    return recorder
