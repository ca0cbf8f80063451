"""Recording (`sparkd.recording`): the LeRobotDataset v3.0 files (read back with pyarrow against
the format in docs/recording.md, and with LeRobot's own loader), and episodes recorded through
the daemon on the simulated clock, per engaged stretch and per trial, with a video per camera
of one picture per frame, an aborted trial's discarded, a failing disk or a killed video writer
ending the recording while the arms go on."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from drivers.wire.channel_events import Discard
from sparkd.recording.dataset_view import DatasetView
from sparkd.recording.features import feature_info
from sparkd.recording.lerobot_dataset import DatasetError, DatasetWriter
from sparkd.setup.config import Setup
from sparkd.timing.clock import SimClock
from sparkd.trials.requests import carry_out
from sparkd.trials.service import TrialError
from tests.support.recorder import Recorder as TickRecorder
from tests.support.recording import record_sim
from tests.support.video import frame_number

REPO = Path(__file__).resolve().parent.parent
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": [3], "names": ["a", "b", "c"]},
    "observation.time_s": {"dtype": "float64", "shape": [1], "names": ["time_s"]},
}


def _episode(n: int, offset: float) -> dict[str, np.ndarray]:
    k = np.arange(n, dtype=np.float64)
    return {"observation.state": np.column_stack([k, -k, np.full(n, offset)]) + offset,
            "observation.time_s": (1000.0 + k / 10)[:, None]}  # fmt: skip


def _data(root: Path) -> dict[str, list]:  # type: ignore[type-arg]
    files = sorted((root / "data").glob("*/*.parquet"))
    tables = [pq.read_table(f).to_pydict() for f in files]
    return {k: [v for t in tables for v in t[k]] for k in tables[0]}


def test_episodes_are_written_as_lerobot_v3(tmp_path: Path) -> None:
    writer = DatasetWriter(tmp_path, 10, FEATURES, "test_robot")
    assert writer.add_episode(_episode(5, 0.0), "pick") == 0
    assert writer.add_episode(_episode(3, 7.0), "place") == 1
    info = json.loads((tmp_path / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, 8, 2)
    assert info["splits"] == {"train": "0:2"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["features"]["index"] == {"dtype": "int64", "shape": [1], "names": None}
    # The data: exactly the features as columns, vectors as fixed-size float32 lists, shape
    # [1] as scalars; one global index, each episode's frames and time from 0.
    schema = pq.read_schema(tmp_path / "data/chunk-000/file-001.parquet")
    assert schema.names == [*FEATURES, "timestamp", "frame_index", "episode_index", "index",
                            "task_index"]  # fmt: skip
    assert str(schema.field("observation.state").type) == "fixed_size_list<element: float>[3]"
    assert str(schema.field("observation.time_s").type) == "double"
    assert str(schema.field("timestamp").type) == "float"
    data = _data(tmp_path)
    assert data["index"] == list(range(8))
    assert data["frame_index"] == [0, 1, 2, 3, 4, 0, 1, 2]
    assert data["episode_index"] == [0] * 5 + [1] * 3 and data["task_index"] == [0] * 5 + [1] * 3
    assert np.allclose(data["timestamp"], np.array(data["frame_index"]) / 10)
    assert data["observation.state"][6] == [8.0, 6.0, 14.0]
    # Tasks: looked up by index through pandas' metadata, as LeRobot's reader does.
    tasks = pq.read_table(tmp_path / "meta/tasks.parquet")
    assert tasks.to_pydict() == {"task_index": [0, 1], "task": ["pick", "place"]}
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    rows = pq.read_table(tmp_path / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(r["episode_index"], r["length"], r["tasks"]) for r in rows] == [
        (0, 5, ["pick"]),
        (1, 3, ["place"]),
    ]
    assert [(r["dataset_from_index"], r["dataset_to_index"]) for r in rows] == [(0, 5), (5, 8)]
    assert [(r["data/chunk_index"], r["data/file_index"]) for r in rows] == [(0, 0), (0, 1)]
    # The dataset's statistics are those of all its frames (mean and std pooled exactly).
    stats = json.loads((tmp_path / "meta/stats.json").read_text())["observation.state"]
    every = np.array(data["observation.state"], dtype=np.float64)
    assert stats["count"] == [8]
    assert np.allclose(stats["mean"], every.mean(0)) and np.allclose(stats["std"], every.std(0))
    assert stats["min"] == every.min(0).tolist() and stats["max"] == every.max(0).tolist()
    assert set(stats) == {"count", "min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"}


def test_a_folder_is_carried_on_only_with_its_own_settings_and_past_a_crash(
    tmp_path: Path,
) -> None:
    DatasetWriter(tmp_path, 10, FEATURES, "r").add_episode(_episode(4, 0.0), "pick")
    # A crash left the next episode's data file, but no metadata for it.
    (tmp_path / "data/chunk-000/file-001.parquet").write_bytes(b"cut short")
    again = DatasetWriter(tmp_path, 10, FEATURES, "r")
    assert again.add_episode(_episode(2, 1.0), "pick") == 1
    assert _data(tmp_path)["index"] == list(range(6))
    assert json.loads((tmp_path / "meta/info.json").read_text())["total_tasks"] == 1
    with pytest.raises(DatasetError, match="other fps"):
        DatasetWriter(tmp_path, 30, FEATURES, "r")


async def test_an_engaged_stretch_is_an_episode_of_the_control_ticks(
    setup: Setup, tmp_path: Path
) -> None:
    daemon, recorder = await record_sim(setup, tmp_path, by_trials=False, until_s=5.0)
    assert recorder.report() | {"frames": 0} == {"episodes": 1, "discarded": 0, "frames": 0,
                                                  "frames_dropped": 0, "failure": None}  # fmt: skip
    data = _data(tmp_path)
    names = feature_info(("left", "right"), {}, 30)
    assert json.loads((tmp_path / "meta/info.json").read_text())["features"]["action"] == (
        names["action"] | {"dtype": "float32"}
    )
    state = np.array(data["observation.state"])
    assert state.shape[1] == 14 and np.all(np.array(data["observation.engaged"]).max(1) == 1)
    # From the first engaged tick to the end of the run, at 30 frames a second.
    engaged = daemon.controls["left"].telemetry.engaged_s
    assert abs(len(state) - 30 * engaged) <= 2
    # The frames are the control ticks' own snapshots (on the 2 ms ticks), 1/30 s apart.
    times = np.array(data["observation.time_s"])
    assert np.allclose(times / 0.002, np.round(times / 0.002), atol=1e-6)
    assert np.allclose(np.diff(times), 1 / 30, atol=0.002)
    # The action is the leader's target, in follower joint space; the sent speed the guard's.
    action = np.array(data["action"])
    assert np.abs(action[:, :6] - state[:, :6]).max() < 0.2
    assert np.abs(np.array(data["action.speed"])).max() > 0.1
    # `sparkd dataset show`'s summary and figure read the same episode back.
    view = DatasetView(tmp_path)
    summary = view.summary(0)
    assert (summary.frames, summary.engaged_share, summary.estop_frames) == (len(state), 1.0, 0)
    assert summary.peak_speed_rad_s == pytest.approx(np.abs(data["observation.velocity"]).max())
    assert "      0  follow the demo" in view.text()
    view.plot(0, tmp_path / "episode.png")
    assert (tmp_path / "episode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(IndexError, match="episodes 0 … 0"):
        view.frames(1)


async def test_each_trial_is_an_episode_and_an_aborted_one_is_discarded(
    setup: Setup, tmp_path: Path
) -> None:
    async def trials_of(clock: SimClock, trials, recorder, _daemon) -> None:  # type: ignore[no-untyped-def]
        for task, outcome, at_s in (("a", "success", 2.0), ("b", "abort", 3.0),
                                    ("c", "fail", 4.0), ("d", None, 5.0)):  # fmt: skip
            trials.start(task, "ada")
            await clock.run_until(at_s)
            if outcome is not None:
                trials.finish(outcome)

    _, recorder = await record_sim(setup, tmp_path, True, 6.0, trials_of)
    # "d" was running at the end: written as incomplete, its episode kept.
    assert recorder.report()["episodes"] == 3 and recorder.report()["discarded"] == 1
    tasks = pq.read_table(tmp_path / "meta/tasks.parquet").to_pydict()["task"]
    rows = pq.read_table(tmp_path / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert tasks == ["a", "c", "d"] and [r["tasks"] for r in rows] == [["a"], ["c"], ["d"]]
    assert [r["length"] for r in rows][:2] == [60, 30]  # 0 → 2 s and 3 → 4 s at 30 fps


async def test_a_failing_disk_ends_the_recording_and_the_arms_go_on(
    setup: Setup, tmp_path: Path
) -> None:
    async def blocked(clock: SimClock, trials, recorder, daemon) -> None:  # type: ignore[no-untyped-def]
        trials.start("a")
        await clock.run_until(1.5)
        trials.finish("success")
        await clock.run_until(1.6)
        # The second episode's data file cannot be written: its place is taken.
        (tmp_path / "data/chunk-000/file-001.parquet").mkdir()
        trials.start("b")
        await clock.run_until(3.0)
        trials.finish("success")
        await clock.run_until(3.1)  # the recorder's next frame ends the episode
        assert await asyncio.to_thread(recorder.failed.wait, 30.0)
        engaged = [c.telemetry.engaged_ticks for c in daemon.controls.values()]
        await clock.run_until(4.0)
        # The arms went on: engaged in every tick from then (3.1 s) to 4 s.
        after = [c.telemetry.engaged_ticks for c in daemon.controls.values()]
        assert [b - a for a, b in zip(engaged, after, strict=True)] == [450, 450]

    _, recorder = await record_sim(setup, tmp_path, True, 5.0, blocked)
    report = recorder.report()
    assert report["episodes"] == 1 and "IsADirectoryError" in str(report["failure"])
    info = json.loads((tmp_path / "meta/info.json").read_text())
    assert info["total_episodes"] == 1  # the dataset up to the last whole episode


async def test_each_camera_is_a_video_of_one_picture_per_frame(
    setup: Setup, tmp_path: Path
) -> None:
    cameras = {"front": (640, 480), "left_wrist": (320, 240)}

    async def trials_of(clock: SimClock, trials, recorder, _daemon) -> None:  # type: ignore[no-untyped-def]
        for task, outcome, at_s in (("a", "success", 1.0), ("b", "abort", 1.5),
                                    ("c", "success", 2.5)):  # fmt: skip
            trials.start(task)
            await clock.run_until(at_s)
            trials.finish(outcome)

    _, recorder = await record_sim(setup, tmp_path, True, 3.0, trials_of, cameras)
    assert recorder.report()["frames_dropped"] == 0
    info = json.loads((tmp_path / "meta/info.json").read_text())
    assert info["video_path"] == (
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    )
    front = info["features"]["observation.images.front"]
    assert front["dtype"] == "video" and front["shape"] == [480, 640, 3]
    assert front["info"]["video.fps"] == 30 and front["info"]["video.codec"] == "h264"
    rows = pq.read_table(tmp_path / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["length"] for r in rows] == [30, 30]  # "b" was aborted: no episode, no video
    taken = 0  # pictures each camera gave: one per frame of every episode, the aborted one's too
    for episode, length in zip((0, 1), (30, 30), strict=True):
        for name, (width, height) in cameras.items():
            key = f"observation.images.{name}"
            row = rows[episode]
            assert (row[f"videos/{key}/from_timestamp"], row[f"videos/{key}/to_timestamp"]) == (
                0.0, length / 30)  # fmt: skip
            path = tmp_path / f"videos/{key}/chunk-000/file-{episode:03d}.mp4"
            with av.open(str(path)) as video:
                stream = video.streams.video[0]
                frames = list(video.decode(stream))
                assert stream.average_rate == 30 and stream.codec_context.name == "h264"
                times = [float(f.pts * stream.time_base) for f in frames]
            assert (frames[0].width, frames[0].height) == (width, height)
            assert np.allclose(times, np.arange(length) / 30)  # frame i at i / fps
            # Each frame is the picture taken for it, none repeated, none skipped.
            first = taken + (15 if episode == 1 else 0)  # after the 15 frames of "b"
            numbers = [frame_number(f.to_ndarray(format="rgb24")) for f in frames]
            assert numbers == list(range(first, first + length)), numbers
        taken = first + length
    stats = json.loads((tmp_path / "meta/stats.json").read_text())["observation.images.front"]
    assert np.array(stats["mean"]).shape == (3, 1, 1) and np.min(stats["min"]) >= 0
    assert np.max(stats["max"]) <= 1 and stats["count"][0] > 0
    # No temporary video is left behind: the aborted episode's went with it.
    assert sorted(p.name for p in (tmp_path / "videos").rglob("*.mp4")) == [
        "file-000.mp4", "file-000.mp4", "file-001.mp4", "file-001.mp4"]  # fmt: skip


def _read_with_lerobot(root: Path, frames: list[int], tmp_path: Path) -> dict:  # type: ignore[type-arg]
    """What LeRobot's own `LeRobotDataset` reads of `root` (`tests.support.lerobot_reader`, in
    a process of its own, its Hugging Face cache in `tmp_path` and off the network)."""
    env = os.environ | {"HF_HOME": str(tmp_path / "hf"), "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "tests.support.lerobot_reader", str(root), *map(str, frames)],
        capture_output=True, text=True, env=env, cwd=REPO, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


@pytest.mark.lerobot
async def test_lerobots_own_loader_reads_the_episodes_videos_and_the_leaders_actions(
    setup: Setup, tmp_path: Path
) -> None:
    root = tmp_path / "dataset"
    ticks: list[TickRecorder] = []

    async def two_trials(clock: SimClock, trials, recorder, daemon) -> None:  # type: ignore[no-untyped-def]
        ticks.append(TickRecorder(daemon))
        for task, at_s in (("pick-king", 1.0), ("place-rook", 2.0)):
            trials.start(task)
            await clock.run_until(at_s)
            trials.finish("success")

    await record_sim(setup, root, True, 2.5, two_trials, {"front": (320, 240)})
    read = _read_with_lerobot(root, [0, 29, 30, 59], tmp_path)
    assert (read["episodes"], read["frames"], read["fps"]) == (2, 60, 30)
    assert read["cameras"] == ["observation.images.front"]
    assert {"action", "action.speed", "observation.state", "observation.wrench"} <= set(
        read["features"])  # fmt: skip
    data = _data(root)
    for sample in read["samples"]:
        index = sample["index"]
        assert sample["episode"] == index // 30 and sample["timestamp"] == pytest.approx(
            (index % 30) / 30)  # fmt: skip
        assert sample["task"] == ("pick-king", "place-rook")[index // 30]
        # The picture LeRobot decodes for a frame is the one the recording took for it.
        assert sample["shapes"] == {"observation.images.front": [3, 240, 320]}
        assert sample["numbers"] == {"observation.images.front": index}
        # Its action is the leader's target that frame's control tick took, per arm.
        tick_s = data["observation.time_s"][index]
        sent = np.concatenate([ticks[0].targets[arm][tick_s] for arm in ("left", "right")])
        assert np.allclose(sample["action"], sent, atol=1e-6)


@pytest.mark.lerobot
async def test_a_writer_killed_mid_episode_leaves_the_episodes_before_it_to_lerobot(
    setup: Setup, tmp_path: Path
) -> None:
    root = tmp_path / "dataset"

    async def killed(clock: SimClock, trials, recorder, daemon) -> None:  # type: ignore[no-untyped-def]
        trials.start("first")
        await clock.run_until(1.0)
        trials.finish("success")
        trials.start("second")
        await clock.run_until(1.5)
        # The simulated clock outruns the encoder: the first episode is on disk only later.
        assert await asyncio.to_thread(recorder.wait_written, 1, 30.0)
        _, stream = recorder.cameras["front"]
        stream._process.kill()  # the video writer dies mid-episode
        await clock.run_until(2.0)
        trials.finish("success")
        await clock.run_until(2.1)  # the recorder's next frame ends the episode
        assert await asyncio.to_thread(recorder.failed.wait, 30.0)

    _, recorder = await record_sim(setup, root, True, 2.5, killed, {"front": (320, 240)})
    report = recorder.report()
    assert report["episodes"] == 1 and "video encoder went away" in str(report["failure"])
    read = _read_with_lerobot(root, [0, 29], tmp_path)
    assert (read["episodes"], read["frames"]) == (1, 30)
    assert [s["numbers"]["observation.images.front"] for s in read["samples"]] == [0, 29]


async def test_the_operators_discard_drops_the_episode_being_recorded_or_else_the_last(
    setup: Setup, tmp_path: Path
) -> None:
    said: list[dict] = []  # type: ignore[type-arg]

    async def discards(clock: SimClock, trials, recorder, daemon) -> None:  # type: ignore[no-untyped-def]
        with pytest.raises(TrialError, match="no episode recorded yet"):
            carry_out(Discard(), trials, daemon)
        for task, at_s, discard_at_s in (("a", 1.0, None), ("b", 2.0, 1.5), ("c", 3.0, None)):
            trials.start(task)
            if discard_at_s is not None:
                await clock.run_until(discard_at_s)
                said.append(carry_out(Discard(), trials, daemon))  # mid-trial
            await clock.run_until(at_s)
            trials.finish("success")
        await clock.run_until(3.1)
        said.append(carry_out(Discard(), trials, daemon))  # between episodes: "c" goes

    _, recorder = await record_sim(setup, tmp_path, True, 3.5, discards, {"front": (320, 240)})
    assert said == [{"discarded": "the episode being recorded"}, {"discarded": "episode 1"}]
    report = recorder.report()
    assert (report["episodes"], report["discarded"]) == (1, 2)
    info = json.loads((tmp_path / "meta/info.json").read_text())
    assert (info["total_episodes"], info["total_frames"]) == (1, 30)
    rows = pq.read_table(tmp_path / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["tasks"] for r in rows] == [["a"]]
    # "b" (discarded while it ran) left nothing; "c"'s files went with it.
    assert [p.name for p in (tmp_path / "data").rglob("*.parquet")] == ["file-000.parquet"]
    assert [p.name for p in (tmp_path / "videos").rglob("*.mp4")] == ["file-000.mp4"]
    # A new recording carries on after "a".
    writer = DatasetWriter(tmp_path, 30, info["features"], "r")
    assert len(writer.episodes) == 1


async def test_a_stretch_discarded_while_it_runs_is_not_recorded_for_the_rest_of_it(
    setup: Setup, tmp_path: Path
) -> None:
    async def discard_early(clock: SimClock, trials, recorder, daemon) -> None:  # type: ignore[no-untyped-def]
        await clock.run_until(3.0)  # the demo leader engages both arms at about 2.4 s
        assert carry_out(Discard(), trials, daemon) == {"discarded": "the episode being recorded"}
        # The stretch goes on unrecorded until the arms disengage (the next engagement is a
        # new episode); the demo leader holds them engaged to the end.
        await clock.run_until(4.9)
        assert daemon.controls["left"].snapshot.engaged

    _, recorder = await record_sim(setup, tmp_path, False, 5.0, discard_early)
    assert recorder.report()["episodes"] == 0 and recorder.report()["discarded"] == 1
    assert not (tmp_path / "meta/info.json").exists()
