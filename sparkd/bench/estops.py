"""`sparkd bench estops`: does the force controller prevent protective stops? Each follower
pushes the gripper into the table at several depths and speeds, drags it along the table
while pressed, and closes the two grippers on each other as for a handover, at UR's default
150 N stop limit and a stricter 25 N; and follows the demo in free space, for the tracking
error away from contact. All on the simulated clock, deterministically (seeded). The method:
docs/architecture.md, "The e-stop bench".
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from controllers.force.kinematics import base_transform
from controllers.kinematics import DHChain
from drivers.scripted_leader import (
    SCRIPT_END_S,
    ArmTrajectory,
    ScriptedLeader,
    keyframe_script,
    push_path,
    straight_down_path,
    straight_path,
)
from sparkd.setup.config import Setup, with_follower, with_stop_limit
from sparkd.timing.clock import SimClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim

FOLLOWERS = {
    "mirror": None,
    "force paper": "paper",
    "force sparkd-torque": "sparkd-torque",
    "force sparkd": "sparkd",
}
"""Follower label → force-controller preset (None: the mirror follower)."""
DEPTHS_M = (0.01, 0.02, 0.04)
SPEEDS_M_S = (0.1, 0.3)
STOP_LIMITS_N = (150.0, 25.0)
ABOVE_TABLE_M = 0.05
"""The TCP starts this far above the table top."""
CONTACT_N = 5.0
"""A TCP force above this counts as contact (well above the simulated sensor's noise)."""
PUSH_AT_S = 1.0
HOLD_S = 1.0
SETTLED_S = 0.5
"""The settled contact force is the median over the hold's last this many seconds."""
SLIDE_M = (0.10, 0.0, 0.0)
"""The sliding case drags the TCP this far along the table (base axes), pressed 1 cm in."""
SLIDE_DEPTH_M = 0.01
HANDOVER_SPEED_M_S = 0.1
"""The handover case's approach: both TCPs in straight lines to points 2 cm apart at this."""
FREE_SPACE_S = 8.0
"""The free-space tracking run: the demo leaders for this long, no contact."""


@dataclass(frozen=True)
class Trial:
    follower: str
    stop_limit_n: float
    depth_m: float
    speed_m_s: float
    seed: int
    estops: int
    peak_force_n: float
    contact_s: float
    settled_force_n: float
    """Median TCP force over the last `SETTLED_S` of the run [N] (after a stop: the hold's)."""
    case: str = "press"
    """press (the grid), slide, or handover (both arms; forces the larger arm's)."""


def _with(setup: Setup, follower: str, stop_limit_n: float) -> Setup:
    """`setup` with `follower` (a `FOLLOWERS` label) and the given protective-stop limit."""
    preset = FOLLOWERS[follower]
    spec = "mirror" if preset is None else f"force:{preset}"
    return with_follower(with_stop_limit(setup, stop_limit_n), spec)


def _bench(setup: Setup, follower: str, stop_limit_n: float, start_q: np.ndarray) -> Setup:
    """One arm (the left) starting at `start_q`, the given stop limit and follower."""
    scene = setup.scene
    left = next(m for m in scene.arms if m.name == "left")
    mount = left.model_copy(update={"start_q_rad": start_q.tolist()})
    one_arm = setup.model_copy(update={"scene": scene.model_copy(update={"arms": [mount]})})
    return _with(one_arm, follower, stop_limit_n)


def start_pose(setup: Setup, rng: np.random.Generator) -> np.ndarray:
    """The left arm's home pose lowered to `ABOVE_TABLE_M` over the table, then perturbed by a
    few centiradians on the joints that leave the TCP height alone (pan, the last two wrists)."""
    left = next(m for m in setup.scene.arms if m.name == "left")
    chain = DHChain(setup.robot)
    home = np.array(left.start_q_rad)
    table = setup.scene.table.top_z_m - left.base_pos_m[2]
    drop = chain.tcp_position(home)[2] - table - ABOVE_TABLE_M
    q = straight_down_path(chain, home, drop, steps=30)[-1]
    return q + rng.uniform(-0.05, 0.05, 6) * np.array([1, 0, 0, 0, 1, 1])


def press_path(
    chain: DHChain, start_q: np.ndarray, drop_m: float, speed_m_s: float, slide: bool
) -> ArmTrajectory:
    """The TCP lowered by `drop_m` at `speed_m_s` from `PUSH_AT_S`, then held `HOLD_S`
    (`push_path`); with `slide`, dragged `SLIDE_M` at the same speed after half the hold,
    then held `HOLD_S`."""
    down = push_path(chain, start_q, drop_m, PUSH_AT_S, speed_m_s)
    if not slide:
        return down
    along = straight_path(chain, np.array(down.q_rad[-1]), np.array(SLIDE_M), steps=50)[1:]
    begin = down.t_s[-1] + HOLD_S / 2
    ends = np.linspace(0.0, float(np.linalg.norm(SLIDE_M)) / speed_m_s, len(along) + 1)[1:]
    return down.model_copy(update={
        "t_s": [*down.t_s, *(begin + ends).tolist()], "q_rad": [*down.q_rad, *along.tolist()],
    })  # fmt: skip


class _Watch:
    """Counts ticks in contact and keeps each tick's TCP force, over the arms watched."""

    def __init__(self, arms: list) -> None:
        self.arms = arms
        self.forces: list[float] = []
        self.contact_ticks = 0

    def __call__(self, _: float) -> None:
        force = max(float(np.linalg.norm(a.arm.state().wrench[:3])) for a in self.arms)
        self.forces.append(force)
        self.contact_ticks += force > CONTACT_N

    def trial(self, follower: str, limit: float, depth: float, speed: float, seed: int,
              case: str, period_s: float) -> Trial:  # fmt: skip
        settled = self.forces[-round(SETTLED_S / period_s) :]
        return Trial(
            follower, limit, depth, speed, seed,
            estops=sum(a.snapshot.protective_stops for a in self.arms),
            peak_force_n=max(a.telemetry.peak_tcp_force_n for a in self.arms),
            contact_s=self.contact_ticks * period_s,
            settled_force_n=float(np.median(settled)), case=case,
        )  # fmt: skip


async def _run(
    setup: Setup, leaders: dict[str, ScriptedLeader], clock: SimClock, until_s: float
) -> tuple[_Watch, float]:
    """The daemon on `setup` led by `leaders` until `until_s`, watched."""
    daemon = build_sim(setup, clock, leaders)  # type: ignore[arg-type]
    watch = _Watch(list(daemon.controls.values()))
    period = daemon.control_loop.period_s
    daemon.add_loop("watch", period, watch)
    daemon.start()
    await clock.run_until(until_s)
    await daemon.shutdown()
    return watch, period


async def run_trial(
    setup: Setup, follower: str, stop_limit_n: float, depth_m: float, speed_m_s: float,
    seed: int, case: str = "press",
) -> Trial:  # fmt: skip
    """One press (or, with `case="slide"`, a press and a drag) of the left gripper."""
    start_q = start_pose(setup, np.random.default_rng(seed))
    bench = _bench(setup, follower, stop_limit_n, start_q)
    chain = DHChain(bench.robot)
    clock = SimClock()
    traj = press_path(chain, start_q, ABOVE_TABLE_M + depth_m, speed_m_s, case == "slide")
    leaders = {"left": ScriptedLeader(keyframe_script(traj), clock)}
    watch, period = await _run(bench, leaders, clock, traj.t_s[-1] + HOLD_S)
    return watch.trial(follower, stop_limit_n, depth_m, speed_m_s, seed, case, period)


HANDOVER_MIDDLE = (-0.10, 0.45, 1.0)
"""Between the two arms of the default bench, over the table (world) [m]."""


def handover_paths(
    setup: Setup, middle: Sequence[float], speed_m_s: float
) -> dict[str, ArmTrajectory]:
    """Each arm's TCP driven in a straight line at `speed_m_s` to a point 1 cm from `middle`
    (world), the two 2 cm apart along x, as for passing an object; from `PUSH_AT_S`."""
    chain = DHChain(setup.robot)
    paths = {}
    for mount, side in zip(setup.scene.arms, (-1.0, 1.0), strict=True):
        meeting = np.asarray(middle) + np.array([side * 0.01, 0.0, 0.0])
        start = np.array(mount.start_q_rad)
        to_world = base_transform(mount.base_pos_m, mount.base_yaw_rad)
        goal = to_world[:3, :3].T @ (meeting - to_world[:3, 3])
        delta = goal - chain.tcp_position(start)
        path = straight_path(chain, start, delta, steps=40)
        times = PUSH_AT_S + np.linspace(0.0, float(np.linalg.norm(delta)) / speed_m_s, len(path))
        paths[mount.name] = ArmTrajectory(
            t_s=times.tolist(), q_rad=path.tolist(), pedal_s=[[0.5, SCRIPT_END_S]]
        )
    return paths


async def run_handover(setup: Setup, follower: str, stop_limit_n: float, seed: int) -> Trial:
    """Both grippers closing on each other (`handover_paths`, their middle moved by up to
    2 cm per seed), then held."""
    bench = _with(setup, follower, stop_limit_n)
    middle = np.array(HANDOVER_MIDDLE) + np.random.default_rng(seed).uniform(-0.02, 0.02, 3)
    paths = handover_paths(bench, middle, HANDOVER_SPEED_M_S)
    clock = SimClock()
    leaders = {name: ScriptedLeader(keyframe_script(p), clock) for name, p in paths.items()}
    end = max(p.t_s[-1] for p in paths.values()) + HOLD_S
    watch, period = await _run(bench, leaders, clock, end)
    return watch.trial(follower, stop_limit_n, 0.0, HANDOVER_SPEED_M_S, seed, "handover",
                       period)  # fmt: skip


async def free_space_tracking(setup: Setup, follower: str) -> float:
    """p99 of the tracking error [rad] over both arms following the demo leaders for
    `FREE_SPACE_S`, away from any contact."""
    bench = _with(setup, follower, setup.scene.protective_stop.tool_force_n)
    clock = SimClock()
    daemon = build_sim(bench, clock, make_leaders("scripted:demo", bench, clock)[0])
    await daemon.run(FREE_SPACE_S)
    return max(c.telemetry.tracking_error.summary()["p99"] for c in daemon.controls.values())


CASES = ("press", "slide", "handover")


def summarise(trials: list[Trial]) -> list[dict[str, object]]:
    """One row per condition: stops over trials, median and max peak force, median settled
    force and time in contact."""
    rows = []

    def condition(t: Trial) -> tuple[str, float, str, float, float]:
        return t.case, t.stop_limit_n, t.follower, t.depth_m, t.speed_m_s

    keys = sorted({condition(t) for t in trials},
                  key=lambda k: (CASES.index(k[0]), -k[1], list(FOLLOWERS).index(k[2]), k[3],
                                 k[4]))  # fmt: skip
    for key in keys:
        group = [t for t in trials if condition(t) == key]
        case, limit, follower, depth, speed = key
        peaks = [t.peak_force_n for t in group]
        rows.append({
            "case": case, "stop_limit_n": limit, "follower": follower, "depth_cm": depth * 100,
            "speed_m_s": speed, "trials": len(group),
            "trials_with_estop": sum(t.estops > 0 for t in group),
            "peak_force_n_median": float(np.median(peaks)), "peak_force_n_max": max(peaks),
            "settled_force_n_median": float(np.median([t.settled_force_n for t in group])),
            "contact_s_median": float(np.median([t.contact_s for t in group])),
        })  # fmt: skip
    return rows


def markdown(rows: list[dict[str, object]], tracking: dict[str, float] | None = None) -> str:
    """The conditions' table, and with `tracking` (follower → free-space p99 [rad]) a
    second table of the tracking error away from contact."""
    lines = [
        "| case | stop limit | follower | depth | speed | trials with e-stop "
        "| peak force median / max | settled force (median) | contact (median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        depth = "—" if r["case"] == "handover" else f"{r['depth_cm']:.0f} cm"
        lines.append(
            f"| {r['case']} | {r['stop_limit_n']:.0f} N | {r['follower']} | {depth} | "
            f"{r['speed_m_s']} m/s | {r['trials_with_estop']}/{r['trials']} | "
            f"{r['peak_force_n_median']:.0f} / {r['peak_force_n_max']:.0f} N | "
            f"{r['settled_force_n_median']:.1f} N | {r['contact_s_median']:.2f} s |"
        )
    if tracking:
        mirror = tracking.get("mirror")
        lines += [
            "",
            "| follower | free-space tracking error p99 | vs the mirror |",
            "|---|---|---|",
        ]
        for follower, p99 in tracking.items():
            ratio = "—" if not mirror else f"{p99 / mirror:.2f}×"
            lines.append(f"| {follower} | {p99:.4f} rad | {ratio} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, object]], path: Path) -> None:
    """Bars of the e-stop rate per condition, one panel per stop limit, followers side by
    side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r["case"] == "press"]
    limits = sorted({float(r["stop_limit_n"]) for r in rows}, reverse=True)  # type: ignore[arg-type]
    fig, axes = plt.subplots(1, len(limits), figsize=(11, 4.2), sharey=True, squeeze=False)
    conditions = [(d, s) for d in DEPTHS_M for s in SPEEDS_M_S]
    by_condition: dict[tuple, dict] = {
        (r["stop_limit_n"], r["follower"], r["depth_cm"], r["speed_m_s"]): r for r in rows
    }
    width = 0.8 / len(FOLLOWERS)
    for ax, limit in zip(axes[0], limits, strict=True):
        for k, follower in enumerate(FOLLOWERS):
            rates = []  # a condition that did not run has no bar
            for depth, speed in conditions:
                key = (limit, follower, depth * 100, speed)
                r = by_condition.get(key)
                rates.append(math.nan if r is None else 100 * r["trials_with_estop"] / r["trials"])
            x = np.arange(len(conditions)) + (k - (len(FOLLOWERS) - 1) / 2) * width
            ax.bar(x, rates, width, label=follower)
        ax.set_xticks(range(len(conditions)))
        ax.set_xticklabels([f"{d * 100:.0f} cm\n{s} m/s" for d, s in conditions])
        ax.set_title(f"stop limit {limit:.0f} N")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("trials with a protective stop [%]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(FOLLOWERS), frameon=False)
    fig.suptitle("Pushing the gripper into the table: protective stops by follower")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


async def run_estops(setup: Setup, trials: int) -> list[Trial]:
    """The press grid, then the slide and the handover, at each stop limit, `trials` each."""
    out = []
    for limit in STOP_LIMITS_N:
        for follower in FOLLOWERS:
            for depth in DEPTHS_M:
                for speed in SPEEDS_M_S:
                    for seed in range(trials):
                        out.append(await run_trial(setup, follower, limit, depth, speed, seed))
            for seed in range(trials):
                out.append(await run_trial(setup, follower, limit, SLIDE_DEPTH_M,
                                           SPEEDS_M_S[0], seed, case="slide"))  # fmt: skip
                out.append(await run_handover(setup, follower, limit, seed))
    return out


async def _everything(setup: Setup, trials: int) -> tuple[list[Trial], dict[str, float]]:
    tracking = {f: await free_space_tracking(setup, f) for f in FOLLOWERS}
    return await run_estops(setup, trials), tracking


def bench_estops(setup: Setup, trials: int, out_dir: Path) -> str:
    """Run every condition, write estops.json, estops.md and estops.png into `out_dir`."""
    results, tracking = asyncio.run(_everything(setup, trials))
    rows = summarise(results)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"trials": [asdict(t) for t in results], "summary": rows,
           "free_space_tracking_p99_rad": tracking}  # fmt: skip
    (out_dir / "estops.json").write_text(json.dumps(doc, indent=1) + "\n")
    table = markdown(rows, tracking)
    (out_dir / "estops.md").write_text(table)
    plot(rows, out_dir / "estops.png")
    return table
