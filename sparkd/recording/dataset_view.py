"""A recorded dataset looked at: its episodes with a summary of each, and the traces of one as a
figure (`sparkd dataset show`). Reads the LeRobotDataset files only (docs/recording.md)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sparkd.recording.lerobot_dataset import DATA_PATH, EPISODES_FILE
from sparkd.setup.config import ConfigError

FPS_RANGE = (1, 100)
"""The frame rates a dataset may have, as `sparkd run --fps` records them."""


@dataclass(frozen=True, slots=True)
class EpisodeSummary:
    index: int
    task: str
    frames: int
    seconds: float
    engaged_share: float
    """Share of the frames with any arm engaged."""
    peak_force_n: float
    """Largest TCP force on either arm [N]."""
    peak_speed_rad_s: float
    """Largest measured joint speed on either arm [rad/s]."""
    estop_frames: int
    """Frames with an arm in a protective stop."""


class DatasetView:
    """The dataset at `root`, as written (its info.json and episodes)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        info = root / "meta" / "info.json"
        self.info = json.loads(info.read_text())
        fps, (low, high) = self.info.get("fps"), FPS_RANGE
        if type(fps) is not int or not low <= fps <= high:
            raise ConfigError(f"{info}: fps: must be a whole number of frames per second in "
                              f"[{low}, {high}] (got {fps!r})")  # fmt: skip
        rows = pq.read_table(root / EPISODES_FILE).to_pylist()
        self.episodes = rows[: self.info["total_episodes"]]

    def frames(self, episode: int) -> dict[str, np.ndarray]:
        """Episode `episode`'s features, each (frames, size), a scalar's of size 1."""
        if not 0 <= episode < len(self.episodes):
            raise IndexError(f"episode {episode}: the dataset has episodes 0 … "
                             f"{len(self.episodes) - 1}")  # fmt: skip
        row = self.episodes[episode]
        path = self.root / DATA_PATH.format(chunk_index=row["data/chunk_index"],
                                            file_index=row["data/file_index"])  # fmt: skip
        table = pq.read_table(path)
        table = table.filter(pc.equal(table["episode_index"], episode))
        return {name: np.asarray(table.column(name).to_pylist()).reshape(table.num_rows, -1)
                for name in table.column_names}  # fmt: skip

    def summary(self, episode: int) -> EpisodeSummary:
        f, row = self.frames(episode), self.episodes[episode]
        force = np.linalg.norm(f["observation.wrench"].reshape(len(f["index"]), -1, 6)[:, :, :3],
                               axis=2)  # fmt: skip
        return EpisodeSummary(
            index=episode, task=row["tasks"][0], frames=int(row["length"]),
            seconds=int(row["length"]) / self.info["fps"],
            engaged_share=float(f["observation.engaged"].max(axis=1).mean()),
            peak_force_n=float(force.max()),
            peak_speed_rad_s=float(np.abs(f["observation.velocity"]).max()),
            estop_frames=int(f["observation.estop"].max(axis=1).sum()),
        )  # fmt: skip

    def text(self) -> str:
        """The dataset and a line per episode, for the terminal."""
        i = self.info
        lines = [
            f"{self.root}: LeRobotDataset {i['codebase_version']}, {i['robot_type']}, "
            f"{i['total_episodes']} episodes, {i['total_frames']} frames at {i['fps']} fps"
        ]
        lines.append("episode  task                  frames  time s  engaged  peak N  "
                     "peak rad/s  e-stop frames")  # fmt: skip
        for k in range(len(self.episodes)):
            s = self.summary(k)
            lines.append(f"{s.index:>7}  {s.task[:20]:<20}  {s.frames:>6}  {s.seconds:>6.1f}  "
                         f"{s.engaged_share:>7.0%}  {s.peak_force_n:>6.1f}  "
                         f"{s.peak_speed_rad_s:>10.2f}  {s.estop_frames:>13}")  # fmt: skip
        return "\n".join(lines) + "\n"

    def plot(self, episode: int, path: Path) -> None:
        """Episode `episode`'s joint angles, TCP force and M against time, as a PNG."""
        import matplotlib  # only the figure draws

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        f = self.frames(episode)
        t = f["timestamp"][:, 0]
        names = self.info["features"]["observation.state"]["names"]
        arms = sorted({n.split(".")[0] for n in names}, key=[n.split(".")[0] for n in names].index)
        fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        state = f["observation.state"]
        for k, name in enumerate(names):
            if not name.endswith("gripper"):
                axes[0].plot(t, state[:, k], lw=0.8, label=name)
        force = f["observation.wrench"].reshape(len(t), len(arms), 6)[:, :, :3]
        for a, arm in enumerate(arms):
            axes[1].plot(t, np.linalg.norm(force[:, a], axis=1), label=arm)
            axes[2].plot(t, f["observation.force_blend"][:, a], label=arm)
        axes[0].set_ylabel("joint angle [rad]")
        axes[1].set_ylabel("TCP force [N]")
        axes[2].set_ylabel("M")
        axes[2].set_xlabel("time in the episode [s]")
        axes[0].legend(fontsize=6, ncol=4)
        axes[1].legend()
        axes[0].set_title(f"episode {episode}: {self.episodes[episode]['tasks'][0]}")
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
