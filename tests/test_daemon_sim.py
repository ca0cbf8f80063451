"""The whole daemon against the simulated bench, on the simulated clock."""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from controllers.guard import ArmMode
from drivers.base import Arm, ArmState, SafetyMode
from drivers.scripted_leader import ScriptedLeader
from sparkd.control.daemon import Daemon, ServiceFailed
from sparkd.control.report import report
from sparkd.control.signals import recover_on_signal
from sparkd.control.status import StatusLine
from sparkd.control.telemetry import reason_cause
from sparkd.setup.config import ConfigError, Setup
from sparkd.timing.clock import RealClock, SimClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from tests.support.gloves import RecordingGlove
from tests.support.leaders import FootLeader
from tests.support.recorder import Recorder
from tests.support.ur import until

# Tracking bound while engaged. A pure P follower would lag the demo's peak 1.125 rad/s by
# v/k_p = 0.056 rad. With the leader velocity fed forward, what is left is the lag of the 10 ms
# velocity filter and of the servo (a few ms) at the peak acceleration of 2.8 rad/s²:
# (τ_f + τ_s)·a/k_p ≈ 0.015 · 2.8 / 20 ≈ 0.002 rad. The bound is five times that, a fifth of the
# 0.05 rad the issue allows; the first ticks after alignment (≤ 0.05 rad, decaying at k_p) are
# well under 1 % of a 20 s run.
TRACKING_P99_BOUND_RAD = 0.01


def sim_daemon(setup: Setup, leader: str = "scripted:demo") -> tuple[Daemon, SimClock, Recorder]:
    clock = SimClock()
    daemon = build_sim(setup, clock, make_leaders(leader, setup, clock)[0])
    return daemon, clock, Recorder(daemon)


def arm_speed(daemon: Daemon, arm: str) -> float:
    return float(np.max(np.abs(daemon.controls[arm].arm.state().qd)))


@pytest.mark.slow
async def test_demo_engages_through_soft_start_and_tracks(setup: Setup) -> None:
    daemon, _clock, rec = sim_daemon(setup)
    await daemon.run(20.0)
    result = report(daemon, "local", "sim", "sim", 20.0)
    assert result["ticks"] == 10_000
    align_cap = setup.guard.align_speed_rad_s
    for arm in ("left", "right"):
        modes = rec.modes(arm)
        first_align = modes.index(ArmMode.ALIGNING)
        first_engaged = modes.index(ArmMode.ENGAGED)
        assert first_align < first_engaged
        # The soft start closes the 0.5 rad gap at the alignment speed, never faster.
        aligning = [o for _, o in rec.out[arm][first_align:first_engaged]]
        assert max(np.max(np.abs(o.qd)) for o in aligning) <= align_cap + 1e-12
        assert 0.45 / align_cap < len(aligning) * 0.002 < 0.5 / align_cap + 0.5
        # Once engaged it stays engaged for the rest of the run.
        assert set(modes[first_engaged:10_000]) == {ArmMode.ENGAGED}
        figures = result["arms"][arm]
        assert figures["tracking_error_rad"]["p99"] < TRACKING_P99_BOUND_RAD
        assert figures["estops"] == 0
        assert figures["max_speed_rad_s"] <= math.pi
        assert figures["engaged_s"] > 15.0
    assert max(result["arms"][a]["max_speed_rad_s"] for a in ("left", "right")) >= 1.0


def _with_script(daemon: Daemon, arm: str, **changes: object) -> None:
    leader = daemon.controls[arm].leader
    assert isinstance(leader, ScriptedLeader)
    leader.script = replace(leader.script, **changes)


async def test_pedal_release_brings_the_arm_to_rest_within_the_deceleration_time(
    setup: Setup,
) -> None:
    daemon, clock, rec = sim_daemon(setup)
    _with_script(daemon, "left", pedal=((0.5, 8.0),))
    daemon.start()
    await clock.run_until(7.99)
    assert daemon.controls["left"].guard.mode is ArmMode.ENGAGED
    moving = arm_speed(daemon, "left")
    assert moving > 0.3
    stop_s = moving / setup.guard.stop_decel_rad_s2
    await clock.run_until(8.0 + stop_s + 0.02)
    after = [(t, o) for t, o in rec.out["left"] if t > 8.0]
    assert all(o.mode is ArmMode.IDLE for _, o in after)
    assert not np.any(after[-1][1].qd)
    assert arm_speed(daemon, "left") < 0.01
    # The other arm is not affected: the pedal is per arm.
    assert daemon.controls["right"].guard.mode is ArmMode.ENGAGED
    await daemon.shutdown()


async def test_a_stale_leader_stops_the_arm_and_it_stays_stopped(setup: Setup) -> None:
    daemon, clock, rec = sim_daemon(setup)
    _with_script(daemon, "right", silent=((8.0, 9.0),))
    daemon.start()
    await clock.run_until(8.0)
    moving = arm_speed(daemon, "right")
    timeout = setup.guard.leader_timeout_s
    await clock.run_until(8.0 + timeout + moving / setup.guard.stop_decel_rad_s2 + 0.02)
    guard = daemon.controls["right"].guard
    assert guard.mode is ArmMode.STOPPED
    assert arm_speed(daemon, "right") < 0.01
    # Samples flow again from 9 s with the pedal still held: the arm waits for a new press.
    await clock.run_until(10.0)
    assert guard.mode is ArmMode.STOPPED
    assert not any(np.any(o.qd) for t, o in rec.out["right"] if t > 9.0)
    assert "release the pedal" in rec.out["right"][-1][1].reason
    await daemon.shutdown()


async def test_a_push_into_the_table_trips_the_protective_stop_and_holds(setup: Setup) -> None:
    daemon, clock, rec = sim_daemon(setup, "scripted:push")
    daemon.start()
    left = daemon.controls["left"]
    while left.arm.state().safety_mode is not SafetyMode.PROTECTIVE_STOP:
        assert clock.now() < 10.0, "the push never tripped a protective stop"
        await clock.run_until(clock.now() + 0.1)
    assert left.telemetry.peak_tcp_force_n > setup.scene.protective_stop.tool_force_n
    await clock.run_until(clock.now() + 0.01)
    held = left.arm.state().q
    await clock.run_until(clock.now() + 2.0)
    assert np.max(np.abs(left.arm.state().q - held)) < 1e-3
    assert left.guard.mode is ArmMode.PROTECTIVE_STOP
    assert left.guard.protective_stops == 1
    # Recovery only on request (SIGUSR1, as `systemctl kill -s USR1` sends it); the pedal is
    # still held, so the arm does not move by itself.
    recover_on_signal(daemon)
    os.kill(os.getpid(), signal.SIGUSR1)
    await clock.run_until(clock.now() + 0.5)
    assert left.arm.state().safety_mode is SafetyMode.NORMAL
    assert left.guard.mode is ArmMode.IDLE
    assert left.guard.protective_stops == 1
    assert not any(np.any(o.qd) for _, o in rec.out["left"][-200:])
    await daemon.shutdown()


@pytest.mark.parametrize("arm", ["left", "right"])
async def test_shutdown_decelerates_through_the_guard(setup: Setup, arm: str) -> None:
    daemon, clock, rec = sim_daemon(setup)
    daemon.start()
    await clock.run_until(9.0)
    assert arm_speed(daemon, arm) > 0.1
    await daemon.shutdown()
    outs = [o for t, o in rec.out[arm] if t > 9.0]
    assert outs and all(o.mode is not ArmMode.ENGAGED for o in outs)
    assert not np.any(outs[-1].qd)


async def test_a_trajectory_file_leads_its_arm_and_leaves_the_other_idle(
    setup: Setup, tmp_path
) -> None:
    start = np.array(setup.scene.arms[0].start_q_rad)
    end = start + np.array([0.3, -0.2, 0.2, 0.0, 0.4, -0.5])
    path = tmp_path / "wave.toml"
    path.write_text(
        "[left]\n"
        "t_s = [0.0, 1.0, 3.0]\n"
        f"q_rad = [{start.tolist()}, {start.tolist()}, {end.tolist()}]\n"
        "gripper = [0.0, 0.0, 1.0]\n"
        "pedal_s = [[0.2, 86400.0]]\n"
    )
    daemon, _clock, rec = sim_daemon(setup, f"scripted:{path}")
    await daemon.run(4.0)
    left, right = daemon.controls["left"], daemon.controls["right"]
    assert np.max(np.abs(left.arm.state().q - end)) < 0.01
    assert left.gripper.state().width < 0.1  # trigger squeezed: closed
    assert set(rec.modes("right")) == {ArmMode.IDLE}
    assert np.max(np.abs(right.arm.state().q - start)) < 1e-3


async def test_status_line_shows_rate_modes_reasons_errors_and_stops(setup: Setup) -> None:
    daemon, clock, _ = sim_daemon(setup)
    line = StatusLine(daemon, [])
    daemon.start()
    await clock.run_until(0.1)  # the demo presses its pedals at 0.5 s
    assert "| left idle (pedal up) err 0.000 rad | right idle (pedal up) err" in line.text(0.1)
    await clock.run_until(1.0)
    assert line.text(clock.now()).startswith("    1.0 s |   500 Hz | left aligning err 0.000 rad")
    await clock.run_until(6.0)
    text = line.text(clock.now())
    assert "left engaged err 0.0" in text and "right engaged" in text and "e-stops 0" in text
    await daemon.shutdown()


def test_a_reason_s_cause_leaves_out_its_details_and_figures() -> None:
    assert reason_cause("leader late by 0.031 s") == "leader late by … s"
    assert reason_cause("refused: gap too large: shoulder_pan 0.52 rad") == "refused"
    assert reason_cause("release the pedal, then press it to engage") == (
        "release the pedal, then press it to engage"
    )
    assert reason_cause("") == ""


async def test_each_change_of_mode_or_cause_is_one_log_line_and_the_report_sums_them(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="sparkd.control.arm_control")
    daemon, _clock, _ = sim_daemon(setup)
    await daemon.run(3.0)
    said = [r.getMessage() for r in caplog.records if getattr(r, "arm", None) == "left"]
    assert said == ["left: idle: pedal up", "left: aligning", "left: engaged",
                    "left: stopped: motion disabled by the daemon"]  # fmt: skip
    left = report(daemon, "local", "sim", "sim", 3.0)["arms"]["left"]
    assert left["mode"] == "engaged" and left["reason"] == ""  # at the run's end
    # The demo presses its pedals at 0.5 s; the shutdown's ramp to rest is the arm's last.
    assert left["still_s"] == {
        "pedal up": pytest.approx(0.5, abs=0.01),
        "motion disabled by the daemon": pytest.approx(0.1, abs=0.05),
    }
    assert left["stops"] == {"motion disabled by the daemon": 1}


async def test_glove_buzzes_on_contact_while_engaged_and_stops_on_disengage(setup: Setup) -> None:
    clock = SimClock()
    glove = RecordingGlove()
    daemon = build_sim(
        setup, clock, make_leaders("scripted:push", setup, clock)[0], {"left": glove}
    )
    left = daemon.controls["left"]
    daemon.start()
    await clock.run_until(2.5)
    assert glove.sent and not any(v.any() for v in glove.sent)  # engaged, touching nothing
    while left.arm.state().safety_mode is not SafetyMode.PROTECTIVE_STOP:
        await clock.run_until(clock.now() + 0.1)
    # Pressing down: the table pushes the tool up, which in the tool-down frame is tool −z.
    touching = [v for v in glove.sent if v.any()]
    assert touching and all(v[5] == v.max() and v[4] == 0 for v in touching)
    assert touching[-1][5] == 1.0  # well past saturation before the stop
    await clock.run_until(clock.now() + 0.1)
    assert not glove.sent[-1].any()  # the protective stop disengaged the arm: motors off
    await daemon.shutdown()
    assert not glove.sent[-1].any()


@pytest.mark.slow
async def test_a_failing_follower_stops_the_arms_instead_of_the_loop(setup: Setup) -> None:
    daemon, clock, rec = sim_daemon(setup)
    daemon.start()
    await clock.run_until(9.0)
    assert arm_speed(daemon, "left") > 0.1

    def broken(inputs, dt_s):
        raise RuntimeError("solver diverged")

    daemon.follower.step = broken  # type: ignore[method-assign]
    await clock.run_until(9.5)
    assert daemon.control_loop.ticks > 4_700  # the loop kept ticking
    for arm in ("left", "right"):
        assert rec.out[arm][-1][1].mode is ArmMode.STOPPED
        assert "not finite" in rec.out[arm][-1][1].reason
        assert arm_speed(daemon, arm) < 0.01
    await daemon.shutdown()


@pytest.mark.realtime  # the real clock: a loaded host's stale world never lets the arm engage
async def test_a_failing_service_stops_the_arms_and_the_daemon_says_why(setup: Setup) -> None:
    clock = RealClock()
    leaders, _ = make_leaders("scripted:demo", setup, clock)
    engaged = asyncio.Event()

    async def server() -> None:  # a service that cannot start once the arms are moving
        await until(lambda: daemon.controls["left"].guard.mode is ArmMode.ENGAGED, 10.0, "engaged")
        engaged.set()
        raise ConfigError("[remote] tls_cert_file: no such file")

    daemon = build_sim(setup, clock, leaders, services=[server])
    began = clock.now()
    with pytest.raises(ServiceFailed, match="tls_cert_file") as failed:
        await daemon.run(30.0)
    assert engaged.is_set() and isinstance(failed.value.cause, ConfigError)
    assert all(c.at_rest for c in daemon.controls.values())  # brought to rest before raising
    assert clock.now() - began < 20.0  # not the run's 30 s


async def test_the_simulated_clock_runs_the_same_bench_the_same_way_twice(setup: Setup) -> None:
    """Deterministic: two runs of the demo give the same commands and the same arm states,
    bit for bit (what a regression check on one machine relies on; other CPUs' floating
    point differs in the last bits: docs/study.md, "Results")."""
    runs = []
    for _ in range(2):
        daemon, _clock, rec = sim_daemon(setup)
        await daemon.run(4.0)
        final = {n: c.arm.state() for n, c in daemon.controls.items()}
        runs.append((rec, final))
    (first, first_state), (second, second_state) = runs
    for arm in ("left", "right"):
        assert len(first.out[arm]) == len(second.out[arm]) >= 2000
        assert ArmMode.ENGAGED in first.modes(arm)
        for (t1, o1), (t2, o2) in zip(first.out[arm], second.out[arm], strict=True):
            assert t1 == t2 and o1.mode is o2.mode and np.array_equal(o1.qd, o2.qd)
        assert np.array_equal(first_state[arm].q, second_state[arm].q)
        assert np.array_equal(first_state[arm].wrench, second_state[arm].wrench)


async def test_the_wrist_sensor_is_zeroed_when_an_arm_engages(setup: Setup) -> None:
    """A load already on the gripper when the pedal goes down reads as zero from then on: the
    wrench the guard, the glove and the force controller see is what the arm meets after."""
    daemon, clock, rec = sim_daemon(setup)
    world = daemon.world
    assert world is not None
    names = world.arms["left"].names
    body = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, names.gripper_body)
    world.data.xfrc_applied[body, :3] = (0.0, 0.0, -20.0)
    daemon.start()
    left = daemon.controls["left"]
    await clock.run_until(0.45)  # the demo's pedal goes down at 0.5 s
    assert left.snapshot.mode is ArmMode.IDLE
    assert left.snapshot.wrench[2] == pytest.approx(-20.0, abs=2.0)
    await clock.run_until(3.0)
    assert ArmMode.ALIGNING in rec.modes("left")
    assert abs(left.snapshot.wrench[2]) < 2.0  # the same 20 N, zeroed on engage
    daemon.enabled = False
    await daemon.shutdown()


class ReportedStatus:
    """A simulated arm whose controller reports the safety status the test sets (the
    simulated arm itself knows only normal and the protective stop)."""

    def __init__(self, arm: Arm) -> None:
        self.arm, self.status = arm, SafetyMode.NORMAL

    def state(self) -> ArmState:
        return replace(self.arm.state(), safety_mode=self.status)

    def __getattr__(self, name: str) -> object:
        return getattr(self.arm, name)


SAFETY_STOPS = {
    SafetyMode.PROTECTIVE_STOP: (ArmMode.PROTECTIVE_STOP, "protective stop"),
    SafetyMode.RECOVERY: (ArmMode.STOPPED, "recovery mode"),
    SafetyMode.SAFEGUARD_STOP: (ArmMode.STOPPED, "safeguard stop"),
    SafetyMode.SYSTEM_EMERGENCY_STOP: (ArmMode.STOPPED, "system emergency stop"),
    SafetyMode.ROBOT_EMERGENCY_STOP: (ArmMode.STOPPED, "robot emergency stop"),
    SafetyMode.VIOLATION: (ArmMode.STOPPED, "safety violation"),
    SafetyMode.FAULT: (ArmMode.STOPPED, "safety fault"),
}
"""UR's safety statuses but normal and reduced, and what the arm then shows: mode and cause."""


def _moving_left(setup: Setup) -> tuple[Daemon, SimClock, FootLeader, ReportedStatus]:
    """The bench with the left arm's leader 0.6 rad from it (a soft start of 2 s) and the
    arm's safety status the test's to set."""
    clock = SimClock()
    away = np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0])  # 2 s of soft start
    feet = {m.name: FootLeader(np.array(m.start_q_rad) + away, clock) for m in setup.scene.arms}
    daemon = build_sim(setup, clock, feet)  # type: ignore[arg-type]
    left = daemon.controls["left"]
    reported = ReportedStatus(left.arm)
    left.arm = reported  # type: ignore[assignment]
    return daemon, clock, feet["left"], reported


@pytest.mark.parametrize("status", list(SAFETY_STOPS), ids=lambda status: status.name)
async def test_every_safety_status_but_normal_stops_the_arm_and_says_which(
    setup: Setup, status: SafetyMode
) -> None:
    daemon, clock, foot, reported = _moving_left(setup)
    left, line = daemon.controls["left"], StatusLine(daemon, [])
    daemon.start()
    await clock.run_until(0.1)
    foot.pedal = True
    await clock.run_until(0.6)
    assert left.snapshot.mode is ArmMode.ALIGNING and arm_speed(daemon, "left") > 0.2
    reported.status = status
    await clock.run_until(1.0)
    mode, cause = SAFETY_STOPS[status]
    assert left.snapshot.mode is mode and left.snapshot.reason.startswith(cause + ": ")
    assert left.snapshot.qd_sent_rad_s is not None and not left.snapshot.qd_sent_rad_s.any()
    assert arm_speed(daemon, "left") < 0.01
    assert f"left {mode.value} ({cause}: " in line.text(clock.now())
    held = left.arm.state().q
    foot.pedal = False  # released and pressed during the stop: nothing
    await clock.run_until(1.1)
    foot.pedal = True
    await clock.run_until(1.5)
    reported.status = SafetyMode.NORMAL  # cleared, the pedal held: still nothing
    await clock.run_until(2.0)
    assert np.abs(left.arm.state().q - held).max() < 1e-4
    foot.pedal = False
    await clock.run_until(2.1)
    foot.pedal = True  # a fresh press once it is normal: the soft start goes on
    await clock.run_until(2.6)
    assert left.snapshot.mode is ArmMode.ALIGNING
    assert np.abs(left.arm.state().q - held).max() > 0.05
    figures = report(daemon, "local", "sim", "sim", clock.now())["arms"]["left"]
    assert figures["stops"] == {cause: 1}
    assert figures["estops"] == (1 if status is SafetyMode.PROTECTIVE_STOP else 0)
    await daemon.shutdown()


async def test_reduced_safety_keeps_the_arm_moving(setup: Setup) -> None:
    daemon, clock, foot, reported = _moving_left(setup)
    left = daemon.controls["left"]
    daemon.start()
    await clock.run_until(0.1)
    foot.pedal = True
    await clock.run_until(0.6)
    reported.status = SafetyMode.REDUCED  # normal operation under the controller's limits
    await clock.run_until(3.0)
    assert left.snapshot.engaged and not left.telemetry.stops
    await daemon.shutdown()
