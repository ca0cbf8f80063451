"""The daemon's recording, wired: the recorder on a loop of its own at the dataset's rate, its
writer closed at shutdown once the arms are at rest."""

from __future__ import annotations

import asyncio
from pathlib import Path

from sparkd.control.daemon import Daemon
from sparkd.recording.features import feature_info
from sparkd.recording.lerobot_dataset import DatasetError, DatasetWriter
from sparkd.recording.recorder import Recorder
from sparkd.setup.config import ConfigError
from sparkd.trials.service import Trials

ROBOT_TYPE = "sparkd_ur5e"
"""The dataset's `robot_type`: UR5e arms with 2F-85 grippers, as sparkd drives them."""


def attach_recorder(
    daemon: Daemon, root: Path, fps: int, task: str, trials: Trials | None
) -> Recorder:
    """Record `daemon`'s arms into the dataset at `root`, before it starts: an episode per
    trial of `trials`, or (None) per stretch with an arm engaged, of `task`."""
    try:
        writer = DatasetWriter(root, fps, feature_info(tuple(daemon.controls)), ROBOT_TYPE)
    except (DatasetError, OSError, ValueError) as e:  # ValueError: a file not JSON or Parquet
        raise ConfigError(f"--record {root}: {e}") from None
    haptics = daemon.haptics
    recorder = Recorder(daemon.controls, writer, task, trials,
                        dict if haptics is None else lambda: haptics.levels)  # fmt: skip
    daemon.add_loop("record", recorder.period_s, recorder.tick)

    async def close() -> None:
        await asyncio.to_thread(recorder.close)

    daemon.add_closer(close)
    return recorder
