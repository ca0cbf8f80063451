"""Replay (`sparkd replay`): a recorded episode played back through the guard reproduces its
joint path on the simulated clock; the way to its start pose and the episode itself move only
while the pedal is held; a replay that cannot be done is refused with the reason."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from drivers.base import LeaderSample
from sparkd.cli.replay import prepare_replay
from sparkd.control.replay import ReplayLeader
from sparkd.recording.dataset_view import DatasetView
from sparkd.setup.config import CONFIGS, ConfigError, Setup
from sparkd.timing.clock import SimClock
from tests.support.held_pedal import following_under_a_held_pedal, held_after_a_new_leader
from tests.support.recording import record_sim


def _args(root: Path, **changes: object) -> argparse.Namespace:
    """`sparkd replay ROOT --clock sim` as the command line gives it."""
    args = {"root": root, "episode": 0, "speed": 1.0, "config": CONFIGS / "sim.toml",
            "backend": "sim", "clock": "sim", "pedal": "held", "calibration": None,
            "duration": None}  # fmt: skip
    return argparse.Namespace(**(args | changes))


async def test_a_replayed_episode_follows_its_recorded_joint_path(
    setup: Setup, tmp_path: Path
) -> None:
    # Both arms engaged at rest from 0.5 s, then moved through every joint and the gripper.
    trajectory = tmp_path / "moves.toml"
    offsets = np.array([[0.0] * 6, [0.0] * 6, [0.4, -0.2, 0.3, 0.3, -0.4, 0.6],
                        [-0.2, 0.1, -0.2, 0.0, 0.3, 0.0]])  # fmt: skip
    arms = {m.name: {"t_s": [0.0, 1.5, 3.5, 5.5], "gripper": [0.0, 0.0, 0.8, 0.2],
                     "q_rad": (np.array(m.start_q_rad) + offsets).tolist(),
                     "pedal_s": [[0.5, 100.0]]} for m in setup.scene.arms}  # fmt: skip
    trajectory.write_text(tomli_w.dumps(arms))

    async def one_trial(clock: SimClock, trials, recorder, daemon) -> None:  # type: ignore[no-untyped-def]
        await clock.run_until(1.0)  # engaged at the start pose, at rest
        trials.start("follow")
        await clock.run_until(6.5)
        trials.finish("success")

    root = tmp_path / "dataset"
    await record_sim(setup, root, True, 7.0, one_trial, leader=f"scripted:{trajectory}")
    recorded = DatasetView(root).frames(0)
    replay = await prepare_replay(_args(root))
    # Each tick's measured joints against how far the episode had been played.
    path: dict[str, list[tuple[float, np.ndarray]]] = {n: [] for n in replay.leaders}
    for name, leader in replay.leaders.items():
        control = replay.daemon.controls[name]
        command = control.command

        def traced(now_s, reading, request, enabled=True, blend=None, *, name=name,  # type: ignore[no-untyped-def]
                   leader=leader, command=command):  # fmt: skip
            path[name].append((leader.played_s, reading.state.q.copy()))
            return command(now_s, reading, request, enabled, blend)

        control.command = traced  # type: ignore[method-assign]
    result = await replay.run(_args(root))
    assert result["replay"]["complete"] and result["arms"]["left"]["estops"] == 0
    fps, frames = 30, len(recorded["index"])
    for i, name in enumerate(("left", "right")):
        played = np.array([t for t, _ in path[name]])
        q = np.array([q for _, q in path[name]])
        # The replayed joints when the episode was at each recorded frame's time.
        at = [np.searchsorted(played, k / fps, side="left") for k in range(1, frames)]
        replayed = q[at]
        wanted = recorded["observation.state"][1:, 7 * i : 7 * i + 6]
        moved = np.abs(np.diff(wanted, axis=0)).sum()
        assert moved > 1.0  # a path worth comparing: the joints travelled over a radian
        assert np.abs(replayed - wanted).max() < 0.01, np.abs(replayed - wanted).max()


class _Pedal:
    """A pedal the test presses and releases (a leader whose joints are not used)."""

    def __init__(self, clock: SimClock) -> None:
        self.clock, self.down = clock, True

    bad_frames = 0

    def latest(self) -> LeaderSample:
        now = self.clock.now()
        return LeaderSample(np.zeros(6), 0.0, self.down, now, now, 0)


async def test_the_way_to_the_start_and_the_episode_advance_only_while_the_pedal_is_held() -> None:
    clock = SimClock()
    pedal = _Pedal(clock)
    targets = np.column_stack([np.linspace(0.2, 0.5, 31)[:, None].repeat(6, 1),
                               np.linspace(0.0, 1.0, 31)])  # fmt: skip
    leader = ReplayLeader(pedal, np.zeros(6), np.full(6, 0.2), targets, 30, 0.5, 0.1, clock,
                          lambda: True)  # fmt: skip

    async def step(seconds: float) -> LeaderSample:
        await clock.run_until(clock.now() + seconds)
        sample = leader.latest()
        assert sample is not None
        return sample

    # The way to the start pose at 0.1 rad/s: 1 s for 0.1 rad.
    assert np.allclose((await step(1.0)).q, 0.1)
    pedal.down = False
    assert np.allclose((await step(1.0)).q, 0.1)  # released: it waits
    pedal.down = True
    sample = await step(1.0)
    assert np.allclose(sample.q, 0.2) and sample.gripper == 0.0  # at the start
    # The episode at half its pace: 1 s of it in 2 s, between frames a straight line.
    assert leader.played_s == 0.0
    sample = await step(0.5)
    assert leader.played_s == pytest.approx(0.25)
    assert np.allclose(sample.q, 0.2 + 0.3 * 0.25) and sample.gripper == pytest.approx(0.25)
    pedal.down = False
    await step(1.0)
    assert leader.played_s == pytest.approx(0.25)  # released: the episode waits too
    pedal.down = True
    for _ in range(4):
        sample = await step(0.5)
    assert leader.done and np.allclose(sample.q, 0.5) and sample.gripper == pytest.approx(1.0)


async def test_a_replay_that_cannot_be_done_says_why(setup: Setup, tmp_path: Path) -> None:
    await record_sim(setup, tmp_path, False, 3.0)
    with pytest.raises(ConfigError, match=r"--episode 1: .* episodes 0 … 0"):
        await prepare_replay(_args(tmp_path, episode=1))
    with pytest.raises(ConfigError, match="no dataset sparkd can replay"):
        await prepare_replay(_args(tmp_path / "elsewhere"))
    for pedal in ("held", "scripted:demo"):  # the UR arms move only under a SPARK pedal
        said = (
            rf"^--pedal {pedal} on --backend ur moves real arms with no person's pedal: "
            r"give a person's leader \(--pedal serial\[:PORTS\]\)$"
        )  # a replay on real arms has no --unattended
        with pytest.raises(ConfigError, match=said):
            await prepare_replay(_args(tmp_path, backend="ur", pedal=pedal))


async def test_a_replay_that_takes_over_a_held_pedal_waits_for_a_release_and_a_press(
    setup: Setup,
) -> None:
    """A replay handed to an arm that follows its operator under a held pedal: the arm stops
    where it is; the way to the episode's start and the episode begin only after that pedal
    has been released and pressed again."""
    start = {m.name: np.array(m.start_q_rad) for m in setup.scene.arms}
    bench = await following_under_a_held_pedal(setup, start, np.array([0.3, 0, 0, 0, 0, 0]))
    clock, daemon, left, foot = bench.clock, bench.daemon, bench.left, bench.foot
    # One second of episode from the start pose: the shoulder 0.2 rad on, the gripper closing.
    path = start["left"] + np.linspace(0.0, 1.0, 31)[:, None] * np.array([0, 0.2, 0, 0, 0, 0])
    targets = np.column_stack([path, np.linspace(0.0, 1.0, 31)])
    replay = ReplayLeader(foot, left.arm.state().q, start["left"], targets, 30, 1.0,
                          setup.guard.home_speed_rad_s, clock, left.following)  # fmt: skip
    left.lead(replay)
    await held_after_a_new_leader(bench, setup.guard.stop_decel_rad_s2)
    assert replay.played_s == 0.0
    foot.pedal = False
    await clock.run_until(5.1)
    foot.pedal = True  # a fresh press: the way to the start, then the episode
    await clock.run_until(9.0)
    assert replay.done
    assert np.abs(left.arm.state().q - path[-1]).max() < 0.01
    await daemon.shutdown()
