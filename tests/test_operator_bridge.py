"""`sparkd operator`'s bridge against the robot in a remote mode, both ends real aiortc."""

from __future__ import annotations

import asyncio
import contextlib
import os
import pty
import signal
import sys
import termios
from pathlib import Path

import aiohttp
import pytest

from controllers.guard import ArmMode
from drivers.base import LeaderArm, LeaderSample
from drivers.remote.leader import RemoteLeaders
from sim.udp_relay import Direction
from sparkd.remote.operator_bridge import LinkState, OperatorBridge
from sparkd.remote.operator_keys import OperatorKeys
from sparkd.remote.peer_session import Role
from sparkd.remote.signalling import Signalling, ViewerConfig
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.setup.remote_params import RemoteParams
from sparkd.timing.clock import RealClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.remote import remote_side
from tests.support.gloves import RecordingGlove
from tests.support.recorder import Recorder
from tests.support.remote import relayed, remote_daemon, token
from tests.support.ur import until


async def test_the_bridge_drives_the_arms_gets_haptics_and_reconnects(setup: Setup) -> None:
    async with remote_daemon(setup, "remote-fg") as (daemon, remote):
        clock = daemon.clock
        leaders, _ = make_leaders("scripted:demo", setup, clock)
        gloves = {"left": RecordingGlove(), "right": RecordingGlove()}
        bridge = OperatorBridge(
            remote.signalling.url,
            token(remote),
            leaders,
            gloves,
            clock,
            backoff_s=(0.1, 0.5),  # type: ignore[arg-type]
        )
        task = asyncio.create_task(bridge.run())
        guard = daemon.controls["left"].guard
        try:
            await until(lambda: bridge.state is LinkState.UP, 5.0, "the link is up")
            following = (ArmMode.ALIGNING, ArmMode.ENGAGED)
            await until(lambda: guard.mode in following, 5.0, "the demo engaged the arm")
            await until(lambda: bridge.haptics_received > 10, 2.0, "haptics arrive")
            assert gloves["left"].sent and remote.leaders.bad_messages == 0
            # The terminal's figures: the heartbeat's round trip gives the robot's clock (the
            # same host's, so the offset is about zero) and with it the haptics' age.
            await until(lambda: bridge.haptics_age_s is not None and bridge.arm_modes, 2.0,
                        "the link's figures")  # fmt: skip
            assert bridge.rtt_s is not None and 0 < bridge.rtt_s < 0.1
            assert bridge.robot_offset_s is not None and abs(bridge.robot_offset_s) < 0.05
            assert bridge.haptics_age_s is not None and -0.05 < bridge.haptics_age_s < 0.1
            assert bridge.leader_delay_ms is not None and bridge.leader_delay_ms < 50
            line = bridge.status_text()
            assert line.startswith("link up · rtt ") and "left " in line and "connects 1" in line
            # The robot's server restarts: the bridge notices the silence and connects afresh.
            await remote.signalling.close()
            await until(lambda: bridge.state is not LinkState.UP, 3.0, "the link is seen down")
            assert not gloves["left"].sent[-1].any()  # gloves off while down
            await remote.signalling.start()
            await until(lambda: bridge.connects == 2 and bridge.state is LinkState.UP, 10.0,
                        "reconnected")  # fmt: skip
            assert bridge.sent > 100
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def test_a_link_gone_silent_without_closing_is_redialled(setup: Setup) -> None:
    """The network drops everything while both peers keep their connection open (no close, no
    ICE failure yet): the bridge hears nothing for its link timeout, hangs up and dials again,
    and gets through once the network carries datagrams again."""
    async with (
        remote_daemon(setup, "remote-fg") as (daemon, remote),
        relayed(remote.signalling.url) as (relay, proxy),
    ):
        leaders, _ = make_leaders("scripted:demo", setup, daemon.clock)
        gloves = {"left": RecordingGlove(), "right": RecordingGlove()}
        bridge = OperatorBridge(proxy.url, token(remote), leaders, gloves, daemon.clock,
                                link_timeout_s=0.5, backoff_s=(0.2, 0.4))  # fmt: skip
        task = asyncio.create_task(bridge.run())
        try:
            await until(lambda: bridge.state is LinkState.UP, 10.0, "the link is up")
            await until(lambda: bridge.haptics_received > 10, 2.0, "haptics arrive")
            heard = bridge.haptics_received
            relay.blackout(3.0)
            await until(lambda: bridge.state is not LinkState.UP, 2.0, "the silence is noticed")
            assert "silent for 0.5 s" in bridge.last_error and bridge.connects == 1
            assert not gloves["left"].sent[-1].any()  # gloves off while down
            assert relay.counts[Direction.TO_ROBOT].blacked_out > 0
            await until(lambda: not relay.dark, 4.0, "the network is back")
            await until(lambda: bridge.connects >= 2 and bridge.state is LinkState.UP, 15.0,
                        "dialled again")  # fmt: skip
            await until(lambda: bridge.haptics_received > heard + 10, 3.0, "haptics again")
            assert remote.leaders.bad_messages == 0
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


class FreezingLeader:
    """A leader whose device goes quiet on `freeze()`: `latest()` then keeps returning its last
    sample, as a serial leader does when its cable is pulled."""

    def __init__(self, leader: LeaderArm) -> None:
        self.leader = leader
        self.frozen: LeaderSample | None = None
        self.bad_frames = 0

    def freeze(self) -> None:
        self.frozen = self.leader.latest()

    def latest(self) -> LeaderSample | None:
        return self.frozen if self.frozen is not None else self.leader.latest()


async def test_an_arm_whose_leader_went_quiet_is_stopped_not_kept_fresh(setup: Setup) -> None:
    async with remote_daemon(setup) as (daemon, remote):
        clock = daemon.clock
        leaders, _ = make_leaders("scripted:demo", setup, clock)
        right_leader = FreezingLeader(leaders["right"])
        leaders["right"] = right_leader  # type: ignore[assignment]
        bridge = OperatorBridge(remote.signalling.url, token(remote), leaders, {}, clock)
        task = asyncio.create_task(bridge.run())
        left, right = daemon.controls["left"].guard, daemon.controls["right"].guard
        following = (ArmMode.ALIGNING, ArmMode.ENGAGED)
        rec = Recorder(daemon)
        try:
            await until(lambda: left.mode in following and right.mode in following, 10.0,
                        "both arms follow")  # fmt: skip
            right_leader.freeze()  # its device goes quiet, the bridge and the link stay up
            frozen_at = len(rec.out["right"])
            await until(lambda: right.mode is ArmMode.STOPPED, 2.0, "the right stops")
            # By the daemon's own records: the first stopped tick came within the guard's
            # leader timeout (plus a few ticks of jitter) of the robot's last new right sample.
            stop_s = next(t for t, o in rec.out["right"][frozen_at:] if o.mode is ArmMode.STOPPED)
            last = remote.leaders.arms["right"].latest()
            assert last is not None
            period = daemon.control_loop.period_s
            assert stop_s - last.host_time_s <= setup.guard.leader_timeout_s + 10 * period
            assert "leader stale" in daemon.controls["right"].telemetry.last.reason  # type: ignore[union-attr]
            assert left.mode in following  # the other arm goes on
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def test_the_operators_keys_on_a_terminal_run_a_trial_on_the_robot(setup: Setup) -> None:
    async with remote_daemon(setup) as (daemon, remote):
        clock = daemon.clock
        leaders, _ = make_leaders("scripted:demo", setup, clock)
        bridge = OperatorBridge(remote.signalling.url, token(remote), leaders, {}, clock)
        keys = OperatorKeys(bridge, "chess", "ada")
        keys.press("t")
        assert keys.said == "start NOT sent: the link is down"
        task = asyncio.create_task(bridge.run())
        terminal, tty_fd = pty.openpty()  # the operator's terminal: a real pty
        try:
            await until(lambda: bridge.state is LinkState.UP, 5.0, "the link is up")
            with keys.reading(tty_fd):
                assert not termios.tcgetattr(tty_fd)[3] & termios.ICANON  # keys without Enter
                os.write(terminal, b"t")
                await until(lambda: remote.trials.current is not None, 2.0, "started")  # type: ignore[union-attr]
                await until(lambda: bridge.trial is not None, 2.0, "the status shows it")
                assert "trial chess" in bridge.status_text() and keys.said == "start sent"
                os.write(terminal, b"r")  # nothing to recover: the robot says so
                await until(lambda: "no arm" in bridge.robot_said, 2.0, "the robot's answer")
                os.write(terminal, b"xS")  # an unbound key does nothing; S is s
                await until(lambda: remote.trials.finished, 2.0, "the trial ended")  # type: ignore[union-attr]
            assert termios.tcgetattr(tty_fd)[3] & termios.ICANON  # the terminal as it was
            assert remote.trials.finished[0].outcome == "success"  # type: ignore[union-attr]
        finally:
            os.close(terminal)
            os.close(tty_fd)
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


@pytest.mark.parametrize(
    ("backend", "flags", "drives"),
    [("ur", (), False), (None, (), False), ("sim", (), True), ("ur", ("--unattended",), True)],
)
async def test_sparkd_operator_drives_a_real_robot_with_a_script_only_when_told_unattended(
    setup: Setup, tmp_path: Path, backend: str | None, flags: tuple[str, ...], drives: bool
) -> None:
    """`sparkd operator --leader scripted:demo` asks the robot what it drives before it offers:
    toward real arms ("ur", or a robot that does not say) it refuses in one line unless the
    run is declared unattended; toward a simulated robot it drives."""
    leaders = RemoteLeaders(RealClock())
    viewer = None if backend is None else ViewerConfig.of(setup, backend)  # type: ignore[arg-type]
    signalling = Signalling(RemoteParams(port=0), leaders.clock, leaders, viewer=viewer)
    await signalling.start()
    token_file = tmp_path / "operator.token"
    token_file.write_text(signalling.tokens[Role.OPERATOR])
    token_file.chmod(0o600)
    # Refused, the operator has no token: any offer it made would show as a refusal (401).
    token = ["--token-file", str(token_file)] if drives else []
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sparkd.cli", "operator", "--robot", signalling.url,
        "--leader", "scripted:demo", *token, *flags,
        stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    try:
        if drives:
            await until(lambda: leaders.received > 0 or proc.returncode is not None, 60.0,
                        "the demo's samples arrive")  # fmt: skip
            proc.send_signal(signal.SIGTERM)
        out, err = await asyncio.wait_for(proc.communicate(), 60.0)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await signalling.close()
    if drives:
        assert proc.returncode == 0 and leaders.received > 0, err.decode()
        return
    said = "backend ur" if backend else "backend not said"
    assert proc.returncode == 2 and out == b"" and not signalling.refused, err.decode()
    assert err.decode().splitlines() == [
        f"sparkd: error: --leader scripted:demo toward {signalling.url} ({said}) moves real arms "
        "with no person's pedal: give a person's leader (--leader serial[:PORTS]) or declare the "
        "run unattended (--unattended)"
    ]
    assert leaders.received == 0


async def test_the_robot_serves_its_backend_as_sparkd_run_wires_it(setup: Setup) -> None:
    """What the bridge reads: `sparkd run --backend B`'s remote side says B, and only the
    simulated bench offers the virtual leader's arms."""
    setup = setup.model_copy(update={"remote": RemoteParams(port=0)})
    for backend, arms in (("sim", ["left", "right"]), ("ur", [])):
        remote = remote_side(setup, Mode.REMOTE_BASIC, RealClock(), backend)
        await remote.signalling.start()
        try:
            async with aiohttp.ClientSession() as http, http.get(
                remote.signalling.url + "/viewer/config.json"
            ) as r:  # fmt: skip
                served = await r.json()
        finally:
            await remote.signalling.close()
        assert served["backend"] == backend and [a["name"] for a in served["arms"]] == arms
        assert remote.virtual_leader is (backend == "sim")
