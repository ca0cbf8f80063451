"""The `--leader` and `--glove` options: which device leads each arm and which glove it drives.

`scripted:NAME` plays a built-in motion or a trajectory file; `serial[:PORTS]` opens SPARK arms
(or gloves) on serial ports, PORTS being `left=PATH,right=PATH`, or bare paths taken as left
then right, or nothing to use the setup's `[ports]`. A hardware leader runs only with a
calibration file. Only a SPARK arm is a person's hand: any other leader moves real arms only in
a run declared unattended (docs/architecture.md, "Unattended motion").
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from controllers.kinematics import DHChain
from controllers.leader_calibration import LeaderCalibration
from drivers.base import Glove, LeaderArm
from drivers.scripted_leader import (
    LeaderScript,
    ScriptedLeader,
    demo_script,
    keyframe_script,
    push_script,
)
from drivers.spark.glove import SerialGlove
from drivers.spark.leader import SerialLeader
from sparkd.control.daemon import Service
from sparkd.setup.config import ConfigError, Setup, load_calibration, load_trajectory
from sparkd.setup.modes import Mode
from sparkd.timing.clock import Clock

PERSONS_LEADER = "serial[:PORTS]"
"""The leader spec of a person's hand, as the refusals name it."""
BUILT_IN = ("demo", "push")
"""`scripted:demo` — both arms engage from 0.5 rad away and then move every joint;
`scripted:push` — the left arm presses its gripper 3 cm into the table, the right one holds."""

# How far the demo's leader pan joints start from the followers, outward for each arm [rad].
_DEMO_PAN_OFFSET = {"left": 0.5, "right": -0.5}
_DEMO_PHASE = {"left": 0.0, "right": math.pi / 2}
_PUSH_DEPTH_M = 0.03


def _hold(start_q: np.ndarray, pedal: bool) -> LeaderScript:
    q = np.array(start_q, dtype=np.float64)
    return LeaderScript(
        q=lambda t: q.copy(), gripper=lambda t: 0.0, pedal=((0.5, math.inf),) if pedal else ()
    )


def is_persons_hand(spec: str) -> bool:
    """Whether the leader (or pedal) `spec` moves the arms only while a person holds it: a SPARK
    arm on serial, its pedal under a foot. A script, a replay's held pedal, or any other
    source moves them by itself."""
    return spec.partition(":")[0] == "serial"


def check_attended(
    spec: str, where: str, unattended: bool | None, option: str = "--leader"
) -> None:
    """A ConfigError naming the choices unless `spec` is a person's hand or the run is declared
    `unattended`. `where` says what `spec` would move ("on --backend ur moves real arms"): the
    caller calls this only where the arms are not simulated. `unattended`: the command's
    `--unattended`; None where the command has none (a service, a replay)."""
    if is_persons_hand(spec) or unattended:
        return
    declare = "" if unattended is None else " or declare the run unattended (--unattended)"
    raise ConfigError(
        f"{option} {spec} {where} with no person's pedal: give a person's leader "
        f"({option} {PERSONS_LEADER}){declare}"
    )


def from_operator(mode: Mode) -> ConfigError:
    """The refusal of a local leader or glove in the remote `mode`, where the operator's lead."""
    return ConfigError(f"--mode {mode.value} takes leaders and gloves from the operator")


def local_leader(spec: str | None, backend: str, unattended: bool) -> str:
    """The leader of a local run on `backend` (`--leader`, `--unattended`): the simulated bench
    defaults to `scripted:demo`; real arms have no default and follow an automatic leader only
    in a run declared unattended."""
    if backend == "sim":
        return spec or "scripted:demo"
    if spec is None:
        raise ConfigError(
            f"--backend {backend} has no default leader: give a person's leader (--leader "
            f"{PERSONS_LEADER}) or declare the run unattended (--leader scripted:NAME --unattended)"
        )
    check_attended(spec, f"on --backend {backend} moves real arms", unattended)
    return spec


def held_pedals(setup: Setup, clock: Clock) -> dict[str, LeaderArm]:
    """Each arm's pedal pressed from 0.5 s on and held (its joints unused): the simulated
    bench's stand-in for an operator's hold, in `sparkd replay --pedal held`."""
    return {m.name: ScriptedLeader(_hold(np.array(m.start_q_rad), pedal=True), clock)
            for m in setup.scene.arms}  # fmt: skip


def scripts(name: str, setup: Setup) -> dict[str, LeaderScript]:
    """The leader script of each arm for `scripted:NAME`."""
    chain = DHChain(setup.robot)
    out: dict[str, LeaderScript] = {}
    trajectory = None if name in BUILT_IN else load_trajectory(Path(name))
    for mount in setup.scene.arms:
        start_q = np.array(mount.start_q_rad)
        if name == "demo":
            out[mount.name] = demo_script(
                start_q, _DEMO_PAN_OFFSET[mount.name], _DEMO_PHASE[mount.name]
            )
        elif name == "push":
            if mount.name != "left":
                out[mount.name] = _hold(start_q, pedal=True)
                continue
            table_in_base = setup.scene.table.top_z_m - mount.base_pos_m[2]
            height = chain.tcp_position(start_q)[2] - table_in_base
            out[mount.name] = push_script(
                chain, start_q, height + _PUSH_DEPTH_M, start_s=3.0, speed_m_s=0.1
            )
        else:
            assert trajectory is not None
            arm_traj = getattr(trajectory, mount.name)
            out[mount.name] = (
                _hold(start_q, pedal=False) if arm_traj is None else keyframe_script(arm_traj)
            )
    return out


def ports(spec: str, configured: dict[str, str], arms: list[str], option: str) -> dict[str, str]:
    """Serial paths by arm from the part of `spec` after `serial`, else from the setup."""
    _, _, rest = spec.partition(":")
    if not rest:
        if not configured:
            raise ConfigError(f"{option} serial: no ports given and none in the setup's [ports]")
        return dict(configured)
    out: dict[str, str] = {}
    for k, item in enumerate(rest.split(",")):
        arm, sep, path = item.partition("=")
        if not sep:
            arm, path = (arms[k] if k < len(arms) else f"#{k + 1}"), item
        if arm not in arms:
            raise ConfigError(f"{option} {spec!r}: no arm {arm!r} (arms: {', '.join(arms)})")
        out[arm] = path
    return out


def make_leaders(
    spec: str, setup: Setup, clock: Clock, calibration: Path | None = None
) -> tuple[dict[str, LeaderArm], list[Service]]:
    """The leaders `spec` names, and the services (serial links) they need running."""
    arms = [m.name for m in setup.scene.arms]
    kind = spec.partition(":")[0]
    if kind == "scripted" and spec.partition(":")[2]:
        played = scripts(spec.partition(":")[2], setup)
        return {arm: ScriptedLeader(script, clock) for arm, script in played.items()}, []
    if kind != "serial":
        raise ConfigError(
            f"--leader {spec!r}: expected scripted:NAME (NAME: {', '.join(BUILT_IN)} or a "
            "trajectory file) or serial[:left=PATH,right=PATH]"
        )
    paths = ports(spec, setup.ports.leader, arms, "--leader")
    if calibration is None:
        raise ConfigError("--leader serial needs a calibration file (--calibration FILE)")
    cal = load_calibration(calibration)
    missing = [arm for arm in paths if arm not in cal.arms]
    if missing:
        raise ConfigError(
            f"{calibration}: no calibration of the {', '.join(missing)} leader: run "
            "`sparkd calibrate` with that arm connected"
        )
    q_min, q_max = setup.robot.column("q_min_rad"), setup.robot.column("q_max_rad")
    bits = setup.leader.encoder_bits
    serial = {
        arm: SerialLeader(path, LeaderCalibration(cal.arms[arm], q_min, q_max, bits), clock)
        for arm, path in paths.items()
    }
    # An arm without a leader of its own gets one whose pedal is never pressed: it stays idle.
    leaders: dict[str, LeaderArm] = {
        m.name: ScriptedLeader(_hold(np.array(m.start_q_rad), pedal=False), clock)
        for m in setup.scene.arms
    }
    leaders.update(serial)
    return leaders, [leader.link.run for leader in serial.values()]


def make_gloves(
    spec: str | None, setup: Setup, clock: Clock
) -> tuple[dict[str, Glove], list[Service]]:
    """The gloves `spec` names (none for None), and their serial links."""
    if spec is None:
        return {}, []
    if spec.partition(":")[0] != "serial":
        raise ConfigError(f"--glove {spec!r}: expected serial[:left=PATH,right=PATH]")
    arms = [m.name for m in setup.scene.arms]
    g = setup.glove
    gloves = {
        arm: SerialGlove(path, clock, g.protocol, glove_id=k, timeout_ms=g.timeout_ms)
        for k, (arm, path) in enumerate(ports(spec, setup.ports.glove, arms, "--glove").items())
    }
    return dict(gloves), [glove.link.run for glove in gloves.values()]
