"""The robot PC's control socket: trials and recovery of a running daemon, for its own user
only, one JSON line each way; and `sparkd trial` against a real `sparkd run`."""

from __future__ import annotations

import asyncio
import json
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.base import SafetyMode
from sparkd.setup.config import ConfigError, Setup
from sparkd.setup.modes import Mode
from sparkd.timing.clock import SimClock
from sparkd.trials.control_socket import ControlSocket, ask
from sparkd.trials.record import load_trials
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from sparkd.wiring.trials import attach_control_socket, attach_trials


async def test_the_socket_starts_and_ends_trials_and_recovers_a_stopped_arm(
    setup: Setup, tmp_path: Path
) -> None:
    clock = SimClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:push", setup, clock)[0])
    trials = attach_trials(daemon, Mode.LOCAL, None)
    path = tmp_path / "control.sock"
    heard: list[Path] = []
    socket = attach_control_socket(daemon, trials, path, heard.append)
    daemon.start()
    await asyncio.wait_for(socket.listening.wait(), 5.0)
    assert heard == [path]
    assert stat.S_IMODE(path.stat().st_mode) == 0o600  # its user's only
    answer = await ask(path, {"type": "trial", "action": "start", "task": "press"})
    assert answer["ok"] and answer["trial"] == trials.current.id  # type: ignore[union-attr]
    again = await ask(path, {"type": "trial", "action": "start", "task": "press"})
    assert again == {"ok": False, "error": f"trial {answer['trial']} (press) is running"}
    bad = await ask(path, {"type": "trial", "action": "win"})
    assert not bad["ok"] and "bad request: trial.action" in str(bad["error"])
    nothing = await ask(path, {"type": "recover"})
    assert nothing == {"ok": False, "error": "no arm is in a protective stop"}
    unrecorded = await ask(path, {"type": "discard"})
    assert unrecorded == {
        "ok": False,
        "error": "this run records nothing (sparkd run --record DIR)",
    }
    left = daemon.controls["left"]
    while left.arm.state().safety_mode is not SafetyMode.PROTECTIVE_STOP:
        assert clock.now() < 10.0, "the push never tripped a protective stop"
        await clock.run_until(clock.now() + 0.1)
    await clock.run_until(clock.now() + 0.05)
    status = (await ask(path, {"type": "status"}))["status"]
    assert status["arms"]["left"] == "protective_stop"  # type: ignore[index]
    assert status["trial"]["paused"] and status["trial"]["estops"] == 1  # type: ignore[index]
    assert (await ask(path, {"type": "recover"})) == {"ok": True, "recovering": ["left"]}
    await clock.run_until(clock.now() + 0.1)
    assert left.arm.state().safety_mode is SafetyMode.NORMAL
    homing = await ask(path, {"type": "home"})
    assert homing == {"ok": True, "homing": ["left", "right"]}
    done = await ask(path, {"type": "trial", "action": "fail"})
    assert done["ok"] and done["record"]["outcome"] == "fail"  # type: ignore[index]
    # A second daemon on the same socket is refused; the first's socket stays.
    with pytest.raises(ConfigError, match="another daemon listens there"):
        await ControlSocket(path, trials, daemon).run()
    # A line past the limit ends that connection, nothing else.
    reader, writer = await asyncio.open_unix_connection(path)
    writer.write(b"x" * 10_000 + b"\n")
    assert await reader.read() == b""
    writer.close()
    assert (await ask(path, {"type": "status"}))["ok"]
    await daemon.shutdown()
    assert not path.exists()
    with pytest.raises(ConfigError, match="is sparkd running"):
        await ask(path, {"type": "status"})


@pytest.mark.slow
def test_sparkd_trial_drives_the_trials_of_a_running_sparkd(tmp_path: Path) -> None:
    path, trials = tmp_path / "c.sock", tmp_path / "trials.jsonl"
    cli = [sys.executable, "-m", "sparkd.cli"]
    daemon = subprocess.Popen(
        [*cli, "run", "--duration", "60", "--control-socket", str(path), "--trials", str(trials)],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip

    def trial(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*cli, "trial", *args, "--control-socket", str(path)],
                              capture_output=True, text=True, timeout=60, check=False)  # fmt: skip

    try:
        assert daemon.stderr is not None
        while "sparkd trial" not in (line := daemon.stderr.readline()):
            assert line, "the daemon ended before it listened"
        started = trial("start", "chess", "--operator", "ada")
        assert started.returncode == 0, started.stderr
        refused = trial("start", "chess")
        assert refused.returncode == 1 and "is running" in refused.stderr
        status = json.loads(trial("status").stdout)["status"]
        assert status["trial"]["task"] == "chess" and status["arms"]["left"]
        assert trial("success").returncode == 0
        assert trial("start").returncode == 2  # no task named: a usage error
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(timeout=60) == 0
    finally:
        daemon.kill()
        daemon.wait()
    (record,) = load_trials([trials])
    assert (record.task, record.operator, record.outcome) == ("chess", "ada", "success")
    gone = trial("status")
    assert gone.returncode == 2 and "is sparkd running" in gone.stderr
