"""The robot PC's control socket: trials and recovery of a running daemon, for its own user
only, one JSON line each way; and `sparkd trial` against a real `sparkd run`. Neither end talks
to another user's, whose listener and folders (`tests.support.other_user`) stay untouched."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from drivers.base import SafetyMode
from sparkd.setup.config import ConfigError, Setup
from sparkd.setup.modes import Mode
from sparkd.setup.runtime_dir import private_directory
from sparkd.timing.clock import SimClock
from sparkd.trials.control_socket import ControlSocket, ask, default_path
from sparkd.trials.record import load_trials
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from sparkd.wiring.trials import attach_control_socket, attach_trials
from tests.support.other_user import (
    OTHER_UID,
    ask_as_other_user,
    needs_root,
    planted_listener,
    shared_folder,
)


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


SQUATTER = b'{"ok": true, "status": "the squatter\'s"}\n'
"""What a planted listener answers: nothing of it may reach a user."""


def _sparkd(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sparkd.cli", *args], capture_output=True,
                          text=True, timeout=120, env=env, check=False)  # fmt: skip


def _heard(path: Path) -> bytes:
    """What the listener at `path` says to a connection (our own client, no checks)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as client:
        client.connect(str(path))
        return client.makefile("rb").readline()


@needs_root
def test_a_runtime_directory_another_user_made_first_is_refused_with_its_listener_left(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Without a runtime directory of the user's the default is `sparkd-UID/` in the temporary
    directory, where another user can be first: neither the daemon nor `sparkd trial` uses
    theirs, and their socket stays."""
    with shared_folder() as temporary:
        squatted = temporary / f"sparkd-{os.getuid()}"
        squatted.mkdir()
        os.chown(squatted, OTHER_UID, OTHER_UID)
        planted = squatted / "control.sock"
        env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}
        env["TMPDIR"] = str(temporary)  # conftest has removed RUNTIME_DIRECTORY
        with planted_listener(planted, SQUATTER):
            run = _sparkd("run", "--clock", "sim", "--duration", "1", env=env)
            trial = _sparkd("trial", "status", env=env)
            assert _heard(planted) == SQUATTER  # the squatter's listener is untouched
    owner = f"{squatted} is owned by uid {OTHER_UID}, not this user (uid {os.getuid()})"
    assert run.returncode == 2, run.stderr
    assert run.stderr.splitlines() == [
        f"sparkd: error: --control-socket {planted}: {owner}: refused"
    ]
    assert trial.returncode == 2 and "squatter" not in trial.stdout + trial.stderr
    (line,) = trial.stderr.splitlines()
    assert f"{planted}: the listener there runs as uid {OTHER_UID}" in line and "refused" in line


@needs_root
async def test_a_socket_of_another_user_is_refused_and_never_removed(
    setup: Setup, tmp_path: Path
) -> None:
    clock = SimClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    trials = attach_trials(daemon, Mode.LOCAL, None)
    with shared_folder() as folder:
        path = folder / "control.sock"
        folder.chmod(0o777)  # opened for the other user to plant its socket, then closed
        with planted_listener(path, SQUATTER):
            folder.chmod(0o700)
            with pytest.raises(ConfigError) as refused:
                ControlSocket(path, trials, daemon)
            assert str(refused.value) == (
                f"--control-socket {path}: owned by uid {OTHER_UID}, not this user (uid "
                f"{os.getuid()}): refused, left as it is"
            )
            assert path.lstat().st_uid == OTHER_UID and _heard(path) == SQUATTER
            with pytest.raises(ConfigError, match=rf"{path}: the listener there runs as uid "
                               rf"{OTHER_UID} \(pid \d+\), not as this user"):  # fmt: skip
                await ask(path, {"type": "status"})
    # Nor is anything but a socket replaced: a file the path names by mistake stays.
    mistaken = tmp_path / "notes.txt"
    mistaken.write_text("kept\n")
    with pytest.raises(ConfigError, match=rf"{mistaken}: not a socket: refused, left as it is"):
        ControlSocket(mistaken, trials, daemon)
    assert mistaken.read_text() == "kept\n"


@needs_root
async def test_the_daemon_answers_no_other_user_even_through_open_permissions(
    setup: Setup,
) -> None:
    clock = SimClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    trials = attach_trials(daemon, Mode.LOCAL, None)
    with shared_folder() as folder:
        path = folder / "run" / "control.sock"
        socket_ = attach_control_socket(daemon, trials, path, lambda _: None)
        daemon.start()
        try:
            await asyncio.wait_for(socket_.listening.wait(), 5.0)
            # A mistake once it listens lets the other user connect: still refused.
            path.parent.chmod(0o711)
            path.chmod(0o666)
            line = json.dumps({"type": "trial", "action": "start", "task": "press"}) + "\n"
            answer = await asyncio.to_thread(ask_as_other_user, path, line.encode())
            assert json.loads(answer) == {
                "ok": False,
                "error": f"uid {OTHER_UID} may not use this daemon's socket",
            }
            assert trials.current is None
            assert (await ask(path, {"type": "status"}))["ok"]  # its own user still is
        finally:
            await daemon.shutdown()


@pytest.mark.parametrize(
    "fault",
    ["open to others", pytest.param("another user's", marks=needs_root), "a symlink", "a file"],
)
def test_a_runtime_directory_not_private_is_refused(fault: str, tmp_path: Path) -> None:
    folder, target = tmp_path / "run", tmp_path / "elsewhere"
    target.mkdir(mode=0o700)
    if fault == "open to others":
        folder.mkdir(mode=0o700)
        folder.chmod(0o755)
        expected = f"{folder} has mode 0755, open to group or others: refused (chmod 700 it)"
    elif fault == "another user's":
        folder.mkdir(mode=0o700)
        os.chown(folder, OTHER_UID, OTHER_UID)
        expected = f"{folder} is owned by uid {OTHER_UID}, not this user (uid {os.getuid()})"
    elif fault == "a symlink":
        folder.symlink_to(target)  # to a private folder of the user's, even
        expected = f"{folder} is not a directory (a symlink or a file): refused"
    else:
        folder.write_text("")
        expected = f"{folder} is not a directory (a symlink or a file): refused"
    with pytest.raises(ConfigError) as refused:
        private_directory(folder, "--control-socket X")
    assert str(refused.value).startswith(f"--control-socket X: {expected}")
    assert list(target.iterdir()) == []


def test_the_runtime_directory_is_private_and_made_where_the_environment_says(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RUNTIME_DIRECTORY", f"{tmp_path / 'service'}:{tmp_path / 'other'}")
    assert default_path() == tmp_path / "service" / "control.sock"
    monkeypatch.delenv("RUNTIME_DIRECTORY")
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "user"))
    assert default_path() == tmp_path / "user" / "sparkd" / "control.sock"
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)  # read $TMPDIR again
    folder = default_path().parent
    assert folder == tmp_path / f"sparkd-{os.getuid()}" and not folder.exists()
    assert private_directory(folder, "--control-socket X") == folder
    made = folder.lstat()
    assert stat.S_ISDIR(made.st_mode) and stat.S_IMODE(made.st_mode) == 0o700
    assert made.st_uid == os.getuid()
    assert private_directory(folder, "--control-socket X") == folder  # as it is, it will do
