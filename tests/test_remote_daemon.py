"""The daemon in a remote mode with real aiortc peers: the operator drives the simulated arms,
haptics come back, the arms stop when the operator goes quiet, on anyone's e-stop, and when a
new operator takes over."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from controllers.guard import ArmMode
from drivers.base import LeaderError, SafetyMode
from drivers.wire.channel_events import (
    Error,
    EStop,
    Hello,
    Home,
    Recover,
    Status,
    TrialCommand,
    encode_event,
)
from drivers.wire.channel_messages import (
    LeaderArmSample,
    LeaderMessage,
    decode_haptics,
    encode_leader,
)
from sparkd.control.daemon import Daemon
from sparkd.remote.peer_session import Role
from sparkd.remote.service import RemoteSide
from sparkd.setup.config import Setup
from sparkd.timing.loop import Loop
from tests.support.peers import connect
from tests.support.recorder import Recorder
from tests.support.remote import AT_REST_RAD_S, guard_reason, remote_daemon, token
from tests.support.ur import until

OFFSET = np.array([0.2, 0, 0, 0, 0, 0])
SPARKD = str(Path(sys.executable).parent / "sparkd")


async def test_an_operator_peer_drives_the_arms_and_silence_stops_them(setup: Setup) -> None:
    async with remote_daemon(setup) as (daemon, remote):
        clock = daemon.clock
        guard, arm = daemon.controls["left"].guard, daemon.controls["left"].arm
        status, pc, channels = await connect(remote.signalling.url, "operator", token(remote))
        assert status == 200 and channels is not None
        haptics = []
        channels["haptics"].on("message", lambda data: haptics.append(decode_haptics(data)))
        start = {m.name: np.array(m.start_q_rad) for m in setup.scene.arms}
        seq, last_sent = 0, 0.0

        def send(_: float) -> None:  # the operator bridge at 500 Hz: pedal up, then down
            nonlocal seq, last_sent
            seq += 1
            arms = {
                name: LeaderArmSample(tuple((q + OFFSET).tolist()), 0.0,
                                      seq > 25, LeaderError.NONE, seq * 2000)
                for name, q in start.items()
            }  # fmt: skip
            channels["leader"].send(
                encode_leader(LeaderMessage(seq, time.monotonic_ns() // 1000, arms))
            )
            last_sent = time.perf_counter()

        operator = asyncio.create_task(Loop("operator", 0.002, send, clock).run())
        await until(lambda: guard.mode is ArmMode.ALIGNING, 2.0, "the arm engaged")
        await until(lambda: np.abs(arm.state().qd).max() > 0.1, 1.0, "the arm moves")
        operator.cancel()  # the operator goes quiet (killed, or the link died)
        with contextlib.suppress(asyncio.CancelledError):
            await operator

        def at_rest() -> bool:
            last = daemon.controls["left"].telemetry.last
            commanded = last is not None and not last.qd.any()
            return commanded and np.abs(arm.state().qd).max() < AT_REST_RAD_S

        rest = await until(at_rest, 1.0, "at rest")
        # Easing off from 50 ms after the last sample, stopped at 100 ms, at 10 rad/s² from the
        # soft start's speed: at rest about when the leader goes stale.
        assert rest - last_sent < 0.150
        await until(lambda: guard.mode is ArmMode.STOPPED, 0.2, "the leader went stale")
        assert "leader stale" in guard_reason(daemon)
        assert haptics and set(haptics[-1].arms) == {"left", "right"}
        assert remote.leaders.bad_messages == 0 and remote.leaders.received > 25
        counts = remote.report()  # the run report's remote section
        assert counts["leader_messages"] == remote.leaders.received > 25
        assert counts["haptics_sent"] > 0 and counts["leader_bad"] == counts["bad_events"] == 0
        await pc.close()


class Stream:
    """An operator peer's leader channel at 500 Hz, as the bridge sends it: every arm at its
    start pose plus `OFFSET`, the pedal as `pedal` says; nothing once the channel is closed."""

    def __init__(self, setup: Setup, daemon: Daemon, channels: dict) -> None:
        self.start_q = {m.name: np.array(m.start_q_rad) for m in setup.scene.arms}
        self.leader = channels["leader"]
        self.pedal = False
        self.seq = 0
        self._task = asyncio.create_task(Loop("operator", 0.002, self._send, daemon.clock).run())

    def _send(self, _: float) -> None:
        if self.leader.readyState != "open":
            return
        self.seq += 1
        arms = {
            name: LeaderArmSample(tuple((q + OFFSET).tolist()), 0.0, self.pedal,
                                  LeaderError.NONE, self.seq)
            for name, q in self.start_q.items()
        }  # fmt: skip
        sent_us = time.monotonic_ns() // 1000
        self.leader.send(encode_leader(LeaderMessage(self.seq, sent_us, arms)))

    async def stop(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


async def press(remote: RemoteSide, stream: Stream) -> None:
    """The pedal up until the robot has taken some samples of it, then down."""
    stream.pedal = False
    taken = remote.leaders.received
    await until(lambda: remote.leaders.received > taken + 10, 2.0, "the pedal seen up")
    stream.pedal = True


async def test_anyones_estop_holds_the_arms_until_the_operators_pedal_comes_up(
    setup: Setup,
) -> None:
    async with remote_daemon(setup) as (daemon, remote):
        guard, arm = daemon.controls["left"].guard, daemon.controls["left"].arm
        following = (ArmMode.ALIGNING, ArmMode.ENGAGED)
        events: list[object] = []
        url = remote.signalling.url
        _, pc, channels = await connect(url, "operator", token(remote), events)
        _, viewer, vchannels = await connect(url, "viewer", token(remote, Role.VIEWER))
        assert channels is not None and vchannels is not None
        stream = Stream(setup, daemon, channels)
        await press(remote, stream)
        await until(lambda: guard.mode is ArmMode.ALIGNING, 2.0, "engaged")
        await until(lambda: np.abs(arm.state().qd).max() > 0.1, 1.0, "the arm moves")
        channels["events"].send("{not an event")  # counted and dropped, nothing else changes
        await until(lambda: remote.signalling.bad_events == 1, 1.0, "the bad event counted")
        assert guard.mode in following
        # A viewer's e-stop stops every arm (anyone watching may stop them) ...
        vchannels["events"].send(encode_event(EStop()))
        await until(lambda: guard.mode is ArmMode.IDLE, 1.0, "the viewer's e-stop took")
        await until(lambda: np.abs(arm.state().qd).max() < AT_REST_RAD_S, 1.0, "at rest")
        sent = stream.seq
        await until(lambda: remote.leaders.received > sent + 100, 2.0, "samples flow")
        assert guard.mode is ArmMode.IDLE  # the pedal is still down: nothing moves
        # ... and only the operator's pedal, released and pressed, engages them again.
        await press(remote, stream)
        await until(lambda: guard.mode in following, 1.0, "engaged again")
        # The operator's own e-stop does the same.
        channels["events"].send(encode_event(EStop()))
        await until(lambda: guard.mode is ArmMode.IDLE, 1.0, "the operator's e-stop took")
        await stream.stop()
        assert remote.leaders.estops == 2
        counts = remote.report()
        assert counts["operator_estops"] == counts["viewer_estops"] == 1
        hello = next(e for e in events if isinstance(e, Hello))
        assert hello.role == "operator" and hello.arms == ["left", "right"]

        def reported_idle() -> bool:
            status = [e for e in events if isinstance(e, Status)][-1]
            return status.arms["left"].mode == "idle"

        await until(reported_idle, 1.0, "the status event shows the arm stopped")
        for peer in (pc, viewer):
            await peer.close()


async def test_the_operator_runs_a_trial_whose_timer_waits_out_a_viewers_estop(
    setup: Setup,
) -> None:
    async with remote_daemon(setup) as (daemon, remote):
        guard = daemon.controls["left"].guard
        trials = remote.trials
        assert trials is not None
        events: list[object] = []
        url = remote.signalling.url
        _, pc, channels = await connect(url, "operator", token(remote), events)
        _, viewer, vchannels = await connect(url, "viewer", token(remote, Role.VIEWER))
        assert channels is not None and vchannels is not None
        # A viewer may not start one: refused and counted, nothing starts.
        vchannels["events"].send(encode_event(TrialCommand(action="start", task="chess")))
        session = next(s for s in remote.signalling.sessions if s.role is Role.VIEWER)
        await until(lambda: session.refused_control == 1, 1.0, "the viewer's trial refused")
        assert trials.current is None
        channels["events"].send(encode_event(TrialCommand(action="start", task="chess",
                                                          operator="ada")))  # fmt: skip
        await until(lambda: trials.current is not None, 1.0, "the trial started")
        channels["events"].send(encode_event(TrialCommand(action="start", task="chess")))
        await until(lambda: any(isinstance(e, Error) for e in events), 1.0, "an error")
        error = next(e for e in events if isinstance(e, Error))
        assert "trial start" in error.text and "is running" in error.text
        stream = Stream(setup, daemon, channels)
        await press(remote, stream)
        await until(lambda: guard.mode is ArmMode.ENGAGED, 3.0, "engaged")
        vchannels["events"].send(encode_event(EStop()))
        await until(lambda: trials.current.paused, 1.0, "the timer paused")  # type: ignore[union-attr]

        def shown_paused() -> bool:
            status = [e for e in events if isinstance(e, Status)][-1]
            return status.trial is not None and status.trial.paused and status.trial.estops >= 1

        await until(shown_paused, 1.0, "the status event shows the paused trial")
        await press(remote, stream)
        await until(lambda: not trials.current.paused, 3.0, "re-engaged: the timer runs")  # type: ignore[union-attr]
        channels["events"].send(encode_event(TrialCommand(action="success")))
        await until(lambda: trials.finished, 1.0, "the trial ended")
        await stream.stop()
        (record,) = trials.finished
        assert (record.task, record.operator, record.outcome) == ("chess", "ada", "success")
        assert {e.cause for e in record.estops} == {"viewer_estop"}
        assert (
            record.wall_s - record.time_s > 0.01
        )  # the pause (the pedal cycle at least) is not task time
        for peer in (pc, viewer):
            await peer.close()


async def test_a_trial_waits_out_a_protective_stop_the_operator_recovers_from_afar(
    setup: Setup, tmp_path: Path
) -> None:
    path = tmp_path / "trials.jsonl"
    async with remote_daemon(setup, trials=path) as (daemon, remote):
        control, trials = daemon.controls["left"], remote.trials
        assert trials is not None
        url = remote.signalling.url
        _, pc, channels = await connect(url, "operator", token(remote))
        _, viewer, vchannels = await connect(url, "viewer", token(remote, Role.VIEWER))
        assert channels is not None and vchannels is not None
        stream = Stream(setup, daemon, channels)
        channels["events"].send(encode_event(TrialCommand(action="start", task="press")))
        await until(lambda: trials.current is not None, 1.0, "the trial started")
        await press(remote, stream)
        await until(lambda: control.snapshot.engaged, 3.0, "engaged")
        control.arm.protective_stop()  # the arm's controller stops it (a client's trigger)
        await until(lambda: trials.current.paused, 1.0, "the timer paused")  # type: ignore[union-attr]
        vchannels["events"].send(encode_event(Recover()))  # a viewer may not recover
        session = next(s for s in remote.signalling.sessions if s.role is Role.VIEWER)
        await until(lambda: session.refused_control == 1, 1.0, "the viewer's recover refused")
        assert control.snapshot.protective_stop
        channels["events"].send(encode_event(Recover()))
        await until(lambda: not control.snapshot.protective_stop, 1.0, "recovered")
        assert trials.current.paused  # type: ignore[union-attr]  # not engaged yet
        await press(remote, stream)  # the pedal, released and pressed, engages it again
        await until(lambda: not trials.current.paused, 3.0, "the timer runs")  # type: ignore[union-attr]
        channels["events"].send(encode_event(TrialCommand(action="success")))
        await until(lambda: trials.finished, 1.0, "the trial ended")
        await trials.flushed()
        await stream.stop()
        for peer in (pc, viewer):
            await peer.close()
    (line,) = path.read_text().splitlines()
    record = json.loads(line)
    assert (record["task"], record["outcome"]) == ("press", "success")
    assert [(e["arm"], e["cause"]) for e in record["estops"]] == [("left", "protective_stop")]
    assert record["wall_s"] - record["time_s"] > 0.01  # the pause is in the wall time only


async def test_only_the_operator_recovers_a_protective_stop_from_afar(setup: Setup) -> None:
    async with remote_daemon(setup) as (daemon, remote):
        control = daemon.controls["left"]
        events: list[object] = []
        url = remote.signalling.url
        _, pc, channels = await connect(url, "operator", token(remote), events)
        _, viewer, vchannels = await connect(url, "viewer", token(remote, Role.VIEWER))
        assert channels is not None and vchannels is not None
        control.arm.protective_stop()  # what a client's triggerProtectiveStop does
        await until(lambda: control.snapshot.protective_stop, 1.0, "the guard saw the stop")
        vchannels["events"].send(encode_event(Recover()))
        vchannels["events"].send(encode_event(Home()))
        session = next(s for s in remote.signalling.sessions if s.role is Role.VIEWER)
        await until(lambda: session.refused_control == 2, 1.0, "the viewer's requests refused")
        assert control.arm.state().safety_mode is SafetyMode.PROTECTIVE_STOP
        daemon.controls["right"].arm.protective_stop()
        await until(lambda: daemon.controls["right"].snapshot.protective_stop, 1.0, "stopped")
        channels["events"].send(encode_event(Home()))  # no arm may go home from a stop
        await until(lambda: any(isinstance(e, Error) for e in events), 1.0, "an error")
        assert "home: no arm can go home" in next(e.text for e in events if isinstance(e, Error))
        events.clear()
        channels["events"].send(encode_event(Recover()))
        await until(lambda: not control.snapshot.protective_stop, 1.0, "recovered")
        await until(lambda: not daemon.controls["right"].snapshot.protective_stop, 1.0, "both")
        assert control.arm.state().safety_mode is SafetyMode.NORMAL
        assert control.snapshot.mode is ArmMode.IDLE  # it moves only after a new pedal press
        channels["events"].send(encode_event(Recover()))  # nothing left to recover
        await until(lambda: any(isinstance(e, Error) for e in events), 1.0, "an error")
        assert "no arm is in a protective stop" in next(
            e.text for e in events if isinstance(e, Error)
        )
        for peer in (pc, viewer):
            await peer.close()


async def test_a_new_operator_takes_over_with_every_arm_stopped(setup: Setup) -> None:
    async with remote_daemon(setup, takeover=True) as (daemon, remote):
        guard = daemon.controls["left"].guard
        following = (ArmMode.ALIGNING, ArmMode.ENGAGED)
        url = remote.signalling.url
        _, first_pc, first = await connect(url, "operator", token(remote))
        assert first is not None
        stream = Stream(setup, daemon, first)
        await press(remote, stream)
        await until(lambda: guard.mode in following, 2.0, "the first operator engaged")
        # A second operator takes over, its pedal already down: the arms stop at once ...
        status, second_pc, second = await connect(url, "operator", token(remote))
        assert status == 200 and second is not None
        takeover = Stream(setup, daemon, second)
        takeover.pedal = True
        await stream.stop()
        taken = remote.leaders.received

        def stopped_while_samples_flow() -> bool:
            assert guard.mode not in following, "the new operator drove without a pedal cycle"
            return remote.leaders.received > taken + 100

        await until(stopped_while_samples_flow, 3.0, "the new operator's samples")
        # ... until its pedal comes up and goes down again.
        await press(remote, takeover)
        await until(lambda: guard.mode in following, 2.0, "the new operator engaged")
        await takeover.stop()
        assert remote.report()["operator_changes"] == 1
        for peer in (first_pc, second_pc):
            assert peer is not None
            await peer.close()


@pytest.mark.realtime
async def test_a_killed_operator_process_leaves_the_arms_at_rest_within_120_ms(
    setup: Setup, tmp_path: Path
) -> None:
    async with remote_daemon(setup) as (daemon, remote):
        guard = daemon.controls["left"].guard
        ticks = Recorder(daemon)
        token_file = tmp_path / "operator.token"
        token_file.write_text(token(remote) + "\n")
        token_file.chmod(0o600)
        # The left leader 0.5 rad from its arm; its pedal pressed at 2 s and again at 4 s, so
        # that the robot sees it come up however long the operator takes to connect.
        pose = [q + (0.5 if j == 0 else 0.0) for j, q in enumerate(setup.scene.arms[0].start_q_rad)]
        script = tmp_path / "lead.toml"
        script.write_text(
            f"[left]\nt_s = [0.0]\nq_rad = [{pose}]\npedal_s = [[2.0, 3.0], [4.0, 600.0]]\n"
        )
        operator = await asyncio.create_subprocess_exec(
            SPARKD, "operator", "--robot", remote.signalling.url, "--leader", f"scripted:{script}",
            "--token-file", str(token_file),
            stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
        )  # fmt: skip
        try:
            # Following at the soft start's 0.3 rad/s.
            following = (ArmMode.ALIGNING, ArmMode.ENGAGED)
            await until(lambda: guard.mode in following, 30.0, "the operator engaged")
            await until(lambda: ticks.speed["left"][-1] > 0.29, 5.0, "the arm moves")
        finally:
            operator.kill()  # SIGKILL: no goodbye on any channel
            await operator.wait()
        last = remote.leaders.arms["left"].latest()
        assert last is not None
        await until(lambda: guard.mode is ArmMode.STOPPED, 1.0, "the leader went stale")
        await until(lambda: ticks.speed["left"][-1] < AT_REST_RAD_S, 1.0, "at rest")
        assert remote.leaders.arms["left"].latest() is last  # nothing came after the kill
        # On the ticks' own times: the first tick after the last sample from which the guard
        # sends zero and the arm, as read, is at rest.
        out, speed = ticks.out["left"], ticks.speed["left"]
        rest = next(
            t for k, (t, o) in enumerate(out)
            if t > last.host_time_s and not o.qd.any() and speed[k] < AT_REST_RAD_S
        )  # fmt: skip
        moving = max(s for (t, _), s in zip(out, speed, strict=True) if t <= rest)
        assert moving > 0.29  # the speed the stop began from
        assert rest - last.host_time_s < 0.120, (rest - last.host_time_s, moving)
        assert guard.mode is ArmMode.STOPPED and "leader stale" in guard_reason(daemon)
