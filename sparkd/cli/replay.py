"""`sparkd replay DIR --episode N`: a recorded episode's leader targets played back through the
guard on the simulated bench or the UR5e arms, hold-to-run on a pedal, then the run report with
how far the replay got."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparkd.cli.main import calibration_path
from sparkd.control.arm_control import ArmControl
from sparkd.control.daemon import Daemon
from sparkd.control.replay import ReplayLeader
from sparkd.control.report import report
from sparkd.control.signals import stop_on_signals
from sparkd.recording.dataset_view import DatasetView
from sparkd.setup.config import ConfigError, Setup, load_setup
from sparkd.setup.modes import Mode
from sparkd.timing.clock import Clock, RealClock, SimClock
from sparkd.wiring.leaders import check_attended, held_pedals, make_leaders
from sparkd.wiring.robot import build_sim, build_ur, for_mode, open_ur_arms
from sparkd.wiring.service import watch_stalls

CHECK_PERIOD_S = 0.05
"""How often the replay looks whether every arm has played the whole episode [s]."""
SIM_MARGIN_S = 5.0
"""On the simulated clock: time beyond the replay's own (the pedal's press, the guard's
engagement) before it is given up as stuck [s]."""


def episode_paths(root: Path, episode: int, arms: list[str]) -> tuple[dict, dict, int]:  # type: ignore[type-arg]
    """Episode `episode` of the dataset at `root`, for the setup's `arms`: each arm's targets
    ((frames, 7): the recorded action, joints and gripper) and start pose (the first frame's
    measured joints), and the dataset's fps. A ConfigError says why it cannot be replayed."""
    try:
        view = DatasetView(root)
        frames = view.frames(episode)
    except (OSError, ValueError, KeyError) as e:
        raise ConfigError(
            f"{root}: no dataset sparkd can replay ({type(e).__name__}: {e})"
        ) from None
    except IndexError as e:
        raise ConfigError(f"--episode {episode}: {e}") from None
    names = view.info["features"]["action"]["names"]
    recorded = list(dict.fromkeys(n.partition(".")[0] for n in names))
    if recorded != arms:
        raise ConfigError(f"{root}: recorded with arms {', '.join(recorded)}; this setup has "
                          f"{', '.join(arms)}")  # fmt: skip
    targets, starts = {}, {}
    for i, arm in enumerate(arms):
        targets[arm] = frames["action"][:, 7 * i : 7 * i + 7]
        starts[arm] = frames["observation.state"][0, 7 * i : 7 * i + 6]
    return targets, starts, int(view.info["fps"])


@dataclass
class Replay:
    """A replay wired and ready: the daemon with each arm's replaying leader."""

    daemon: Daemon
    leaders: dict[str, ReplayLeader]
    duration_s: float | None
    """When the run gives up (None: only at the end, a signal, or --duration on real time)."""

    async def run(self, args: argparse.Namespace) -> dict:  # type: ignore[type-arg]
        """Until the episode has been played on every arm, Ctrl-C, SIGTERM or the duration;
        the run report, with how far the replay got."""
        stop = stop_on_signals()

        def played(_now_s: float) -> None:
            if all(leader.done for leader in self.leaders.values()):
                stop.set()

        self.daemon.add_loop("replay", CHECK_PERIOD_S, played)
        await self.daemon.run(self.duration_s, stop)
        result = report(self.daemon, "replay", args.backend, args.clock, self.daemon.clock.now())
        result["replay"] = {
            "root": str(args.root), "episode": args.episode, "speed": args.speed,
            "played_s": {n: leader.played_s for n, leader in self.leaders.items()},
            "episode_s": next(iter(self.leaders.values())).end_s,
            "complete": all(leader.done for leader in self.leaders.values()),
        }  # fmt: skip
        return result


async def prepare_replay(args: argparse.Namespace) -> Replay:
    """`sparkd replay`'s daemon, on the backend and clock `args` name, not yet started."""
    setup = for_mode(load_setup(args.config), Mode.LOCAL, "mirror")
    arms = [m.name for m in setup.scene.arms]
    targets, starts, fps = episode_paths(args.root, args.episode, arms)
    if args.backend != "sim":  # a replay on real arms is never unattended: a person's pedal
        check_attended(args.pedal, f"on --backend {args.backend} moves real arms", None, "--pedal")
    clock: Clock = SimClock() if args.clock == "sim" else RealClock()
    if args.pedal == "held":
        pedals, services = held_pedals(setup, clock), []
    else:
        pedals, services = make_leaders(args.pedal, setup, clock, calibration_path(args))
    if args.backend == "ur":
        daemon = build_ur(setup, clock, pedals, await open_ur_arms(setup), None, services)
    else:
        daemon = build_sim(setup, clock, pedals, None, services)
    leaders = {
        name: _replaying(control, setup, clock, targets[name], starts[name], fps, args.speed)
        for name, control in daemon.controls.items()
    }
    watch_stalls(daemon)  # a stalled loop ends a replay on real arms as it ends `sparkd run`
    duration = args.duration
    if duration is None and isinstance(clock, SimClock):  # simulated time needs an end
        duration = _sim_bound_s(daemon.controls, starts, setup, leaders, args.speed)
    return Replay(daemon, leaders, duration)


def _sim_bound_s(controls: dict[str, ArmControl], starts: dict[str, np.ndarray], setup: Setup,
                 leaders: dict[str, ReplayLeader], speed: float) -> float:  # fmt: skip
    """Time enough on the simulated clock for the whole replay: the pedal's press, the slowest
    arm's way to the start pose, the episode at `speed`, and a margin [s]."""
    way = max(float(np.abs(starts[n] - c.arm.state().q).max()) for n, c in controls.items())
    episode_s = next(iter(leaders.values())).end_s
    return SIM_MARGIN_S + way / setup.guard.home_speed_rad_s + episode_s / speed


def _replaying(control: ArmControl, setup: Setup, clock: Clock, targets: np.ndarray,
               start_q: np.ndarray, fps: int, speed: float) -> ReplayLeader:  # fmt: skip
    """`control`'s leader from now on: the episode's, its pedal the one it had."""
    leader = ReplayLeader(control.leader, control.arm.state().q, start_q, targets, fps, speed,
                          setup.guard.home_speed_rad_s, clock, control.following)  # fmt: skip
    control.lead(leader)
    return leader
