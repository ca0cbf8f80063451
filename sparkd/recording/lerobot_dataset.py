"""A LeRobotDataset v3.0 on disk, written one whole episode at a time: each episode's frames go
to a data file of its own, then the metadata is rewritten, every file written beside its place
and renamed into it. A crash therefore leaves a dataset that LeRobot opens, up to the last whole
episode. The format, as this writer lays it out: docs/recording.md."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

CODEBASE_VERSION = "v3.0"
CHUNK_SIZE = 1000
"""Files per chunk folder (LeRobot's default)."""
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_FILE = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
INDEX_FEATURES = {
    "timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64",
    "task_index": "int64",
}  # fmt: skip
"""The features every LeRobot dataset has besides its own, and their dtypes."""


class DatasetError(Exception):
    """The folder holds a dataset this recording cannot add to, or writing failed."""


@dataclass(frozen=True, slots=True)
class EpisodeVideo:
    """One camera's video of an episode, written beside the dataset: its file (renamed into
    place with the episode), its frame count and its image statistics."""

    path: Path
    frames: int
    stats: dict[str, list]  # type: ignore[type-arg]


class DatasetWriter:
    """Episodes into the LeRobotDataset v3.0 at `root` with `features` (name → LeRobot's
    feature dict: float vectors, and videos of dtype "video") at `fps`: a new one, or the one
    there if it matches."""

    def __init__(self, root: Path, fps: int, features: dict[str, dict[str, object]],
                 robot_type: str) -> None:  # fmt: skip
        self.root, self.fps, self.robot_type = root, fps, robot_type
        index = {k: {"dtype": d, "shape": [1], "names": None} for k, d in INDEX_FEATURES.items()}
        self.features = features | index
        self.videos = [k for k, f in features.items() if f["dtype"] == "video"]
        """The video features, each a camera's stream."""
        self.episodes: list[dict[str, object]] = []
        self.tasks: list[str] = []
        info_path = root / "meta" / "info.json"
        if info_path.exists():
            self._reopen(json.loads(info_path.read_text()))

    @property
    def total_frames(self) -> int:
        return sum(int(e["length"]) for e in self.episodes)  # type: ignore[call-overload]

    def add_episode(self, frames: dict[str, np.ndarray], task: str,
                    videos: dict[str, EpisodeVideo] | None = None) -> int:  # fmt: skip
        """Write one episode of `task`: each vector feature's values (shape (n, size)) and
        each video feature's video, one frame per dataset frame; its index."""
        n = len(next(iter(frames.values())))
        if n == 0:
            raise DatasetError("an episode needs at least one frame")
        videos = videos or {}
        for key in self.videos:
            if key not in videos or videos[key].frames != n:
                got = videos[key].frames if key in videos else "no"
                raise DatasetError(f"{key}: {got} video frames for an episode of {n}")
        episode, start = len(self.episodes), self.total_frames
        if task not in self.tasks:
            self.tasks.append(task)
        columns = dict(frames) | {
            "timestamp": np.arange(n) / self.fps,
            "frame_index": np.arange(n),
            "episode_index": np.full(n, episode),
            "index": np.arange(start, start + n),
            "task_index": np.full(n, self.tasks.index(task)),
        }
        chunk, file = divmod(episode, CHUNK_SIZE)
        path = self.root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        table = pa.table({name: self._column(name, np.asarray(columns[name]))
                          for name in self.features if name not in self.videos})  # fmt: skip
        _replace(path, lambda tmp: pq.write_table(table, tmp))
        for key in self.videos:
            place = self.root / VIDEO_PATH.format(video_key=key, chunk_index=chunk,
                                                  file_index=file)  # fmt: skip
            place.parent.mkdir(parents=True, exist_ok=True)
            os.replace(videos[key].path, place)
        row: dict[str, object] = {
            "episode_index": episode, "tasks": [task], "length": n,
            "data/chunk_index": chunk, "data/file_index": file,
            "dataset_from_index": start, "dataset_to_index": start + n,
        }  # fmt: skip
        for key in self.videos:
            row |= {f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": file,
                    f"videos/{key}/from_timestamp": 0.0,
                    f"videos/{key}/to_timestamp": n / self.fps}  # fmt: skip
        for name in self.features:
            stats = videos[name].stats if name in self.videos else _stats(
                np.asarray(columns[name], dtype=np.float64))  # fmt: skip
            for stat, value in stats.items():
                row[f"stats/{name}/{stat}"] = value
        row |= {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
        self.episodes.append(row)
        self._write_meta()
        return episode

    def remove_last(self) -> int:
        """Drop the last episode; its index. The metadata goes first, then its files: a crash
        between them leaves files beyond the episodes, which nothing reads."""
        if not self.episodes:
            raise DatasetError("the dataset has no episode to drop")
        row = self.episodes.pop()
        self._write_meta()
        chunk, file = int(row["data/chunk_index"]), int(row["data/file_index"])  # type: ignore[call-overload]
        paths = [DATA_PATH.format(chunk_index=chunk, file_index=file)]
        paths += [VIDEO_PATH.format(video_key=k, chunk_index=chunk, file_index=file)
                  for k in self.videos]  # fmt: skip
        for path in paths:
            (self.root / path).unlink(missing_ok=True)
        return int(row["episode_index"])  # type: ignore[call-overload]

    def _column(self, name: str, values: np.ndarray) -> pa.Array:
        """LeRobot's column of a feature: a scalar for shape [1], else a fixed-size list."""
        dtype = np.dtype(str(self.features[name]["dtype"]))
        size = self.features[name]["shape"][0]  # type: ignore[index]
        flat = pa.array(values.astype(dtype).reshape(-1))
        return flat if size == 1 else pa.FixedSizeListArray.from_arrays(flat, size)

    def _write_meta(self) -> None:
        meta = self.root / "meta"
        _replace(meta / "tasks.parquet", lambda tmp: pq.write_table(_tasks_table(self.tasks), tmp))
        table = pa.Table.from_pylist(self.episodes)
        _replace(self.root / EPISODES_FILE, lambda tmp: pq.write_table(table, tmp))
        stats = {name: _aggregate([{s: e[f"stats/{name}/{s}"] for s in ("count", "min", "max",
                                   "mean", "std", *QUANTILES)} for e in self.episodes])
                 for name in self.features}  # fmt: skip
        _replace(meta / "stats.json", lambda tmp: tmp.write_text(json.dumps(stats, indent=2)))
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": self.robot_type,
            "total_episodes": len(self.episodes), "total_frames": self.total_frames,
            "total_tasks": len(self.tasks), "chunks_size": CHUNK_SIZE,
            "data_files_size_in_mb": 100, "video_files_size_in_mb": 200, "fps": self.fps,
            "splits": {"train": f"0:{len(self.episodes)}"}, "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if self.videos else None, "features": self.features,
        }  # fmt: skip
        # info.json last: until it is renamed, the dataset is the one before this episode.
        _replace(meta / "info.json", lambda tmp: tmp.write_text(json.dumps(info, indent=2)))

    def _reopen(self, info: dict[str, object]) -> None:
        """Carry on the dataset already at `root`, if it was recorded with these settings."""
        for key, want in (("fps", self.fps), ("features", self.features)):
            if info.get(key) != want:
                raise DatasetError(f"{self.root} holds a dataset with other {key}: record into "
                                   "a new folder")  # fmt: skip
        tasks = pq.read_table(self.root / "meta" / "tasks.parquet").to_pydict()
        self.tasks = [t for _, t in sorted(zip(tasks["task_index"], tasks["task"], strict=True))]
        rows = pq.read_table(self.root / EPISODES_FILE).to_pylist()
        # Only the episodes info.json counts: a data file beyond them is one a crash cut short.
        self.episodes = rows[: int(info["total_episodes"])]  # type: ignore[call-overload]


def _replace(path: Path, write: object) -> None:
    """Write `path` through `write(tmp)` beside it, fsync it and rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)  # type: ignore[operator]
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _tasks_table(tasks: list[str]) -> pa.Table:
    """meta/tasks.parquet: `task_index` and `task`, with the pandas metadata that makes `task`
    the index, as LeRobot's reader looks a task up by it."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      "task": pa.array(tasks, pa.string())})  # fmt: skip
    pandas = {
        "index_columns": ["task"], "column_indexes": [], "attributes": {},
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0",
    }  # fmt: skip
    return table.replace_schema_metadata({"pandas": json.dumps(pandas)})


def _stats(values: np.ndarray) -> dict[str, list[float] | list[int]]:
    """One episode's statistics of a feature, per entry."""
    x = values.reshape(len(values), -1)
    out: dict[str, list[float] | list[int]] = {
        "count": [len(x)], "min": x.min(0).tolist(), "max": x.max(0).tolist(),
        "mean": x.mean(0).tolist(), "std": x.std(0).tolist(),
    }  # fmt: skip
    for key, q in QUANTILES.items():
        out[key] = np.quantile(x, q, axis=0).tolist()
    return out


def _aggregate(episodes: list[dict[str, list]]) -> dict[str, list]:  # type: ignore[type-arg]
    """The dataset's statistics from its episodes': counts summed, means weighted by count,
    the pooled standard deviation, the extremes, and quantiles weighted by count (an estimate:
    docs/recording.md)."""
    n = np.array([e["count"][0] for e in episodes], dtype=np.float64)
    # Each episode's weight, shaped to multiply its statistics (a vector's, or an image's
    # (3, 1, 1) per channel).
    w = (n / n.sum()).reshape(-1, *np.ndim(episodes[0]["mean"]) * [1])

    def column(key: str) -> np.ndarray:
        return np.array([e[key] for e in episodes], dtype=np.float64)

    mean = (w * column("mean")).sum(0)
    var = (w * (column("std") ** 2 + (column("mean") - mean) ** 2)).sum(0)
    out = {"count": [int(n.sum())], "min": column("min").min(0).tolist(),
           "max": column("max").max(0).tolist(), "mean": mean.tolist(),
           "std": np.sqrt(var).tolist()}  # fmt: skip
    for key in QUANTILES:
        out[key] = (w * column(key)).sum(0).tolist()
    return out
