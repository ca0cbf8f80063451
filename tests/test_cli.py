"""The `sparkd` command as a user runs it: a subprocess, its exit code, its output and report."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from sparkd.setup.config import CONFIGS


def sparkd(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sparkd.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        check=False,
    )


@pytest.mark.slow
def test_the_20s_demo_run_writes_its_report(tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    done = sparkd(
        "run",
        "--mode",
        "local",
        "--backend",
        "sim",
        "--clock",
        "sim",
        "--duration",
        "20",
        "--leader",
        "scripted:demo",
        "--report",
        str(report),
    )
    assert done.returncode == 0, done.stderr
    r = json.loads(report.read_text())
    assert (r["mode"], r["backend"], r["clock"], r["duration_s"]) == ("local", "sim", "sim", 20.0)
    assert r["ticks"] == 10_000
    assert r["tick_period_us"]["p50"] == pytest.approx(2000.0)
    assert r["tick_period_us"]["p99"] == pytest.approx(2000.0)
    assert r["tick_work_us"]["p50"] > 0 and r["overruns"] == 0
    for arm in ("left", "right"):
        a = r["arms"][arm]
        assert set(a) == {
            "tracking_error_rad",
            "max_speed_rad_s",
            "peak_tcp_force_n",
            "estops",
            "engaged_s",
            "leader_bad_samples",
            "mode",
            "reason",
            "still_s",
            "stops",
        }
        assert a["leader_bad_samples"] == 0
        assert (a["mode"], a["reason"]) == ("engaged", "")  # still following at the end
        assert a["tracking_error_rad"]["p99"] < 0.05
        assert a["max_speed_rad_s"] <= math.pi
        assert a["estops"] == 0
    assert max(r["arms"][a]["max_speed_rad_s"] for a in ("left", "right")) >= 1.0
    assert "10000 ticks" in done.stdout


def test_run_is_the_default_command_and_a_push_reports_its_stop(tmp_path: Path) -> None:
    report = tmp_path / "push.json"
    done = sparkd(
        "--clock", "sim", "--duration", "8", "--leader", "scripted:push", "--report", str(report)
    )
    assert done.returncode == 0, done.stderr
    arms = json.loads(report.read_text())["arms"]
    assert arms["left"]["estops"] == 1 and arms["left"]["peak_tcp_force_n"] > 150
    assert arms["right"]["estops"] == 0


def test_check_accepts_the_shipped_setup() -> None:
    done = sparkd("check", str(CONFIGS / "sim.toml"))
    assert done.returncode == 0
    assert "ok — UR5e with Robotiq 2F-85; arms left, right; control 500 Hz" in done.stdout


def test_a_bad_setup_is_one_clear_error_not_a_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "sim.toml"
    bad.write_text(
        (CONFIGS / "sim.toml").read_text().replace("timestep_s = 0.002", "timestep_s = -1")
    )
    for name in ("ur5e.toml", "spark.toml"):
        (tmp_path / name).write_text((CONFIGS / name).read_text())
    for args in (
        ("check", str(bad)),
        ("run", "--config", str(bad), "--clock", "sim", "--duration", "1"),
    ):
        done = sparkd(*args)
        assert done.returncode == 2
        assert "Traceback" not in done.stderr
        assert f"sparkd: error: {bad}: scene.timestep_s: must be a finite number in" in done.stderr
        assert "(got -1)" in done.stderr


def test_bad_options_are_refused_with_a_reason() -> None:
    done = sparkd("run", "--clock", "sim")
    assert done.returncode == 2 and "--clock sim needs --duration" in done.stderr
    done = sparkd("run", "--clock", "sim", "--duration", "1", "--leader", "joystick")
    assert done.returncode == 2 and "expected scripted:NAME" in done.stderr
    done = sparkd("run", "--clock", "sim", "--duration", "1", "--leader", "scripted:nope.toml")
    assert done.returncode == 2 and "nope.toml: no such file" in done.stderr
    done = sparkd("run", "--clock", "sim", "--duration", "1", "--record", "x", "--fps", "0")
    assert (
        done.returncode == 2 and "'0': a whole number of frames per second, 1 … 100" in done.stderr
    )


def test_a_recording_goes_on_only_in_a_dataset_of_its_own_settings(tmp_path: Path) -> None:
    run = ("run", "--clock", "sim", "--duration", "3", "--control-socket", "off",
           "--record", str(tmp_path))  # fmt: skip
    assert sparkd(*run).returncode == 0
    done = sparkd(*run, "--fps", "10")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert f"--record {tmp_path}: {tmp_path} holds a dataset with other fps" in done.stderr
    shown = sparkd("dataset", "show", str(tmp_path))
    assert shown.returncode == 0 and "1 episodes" in shown.stdout, shown.stderr
    done = sparkd("dataset", "show", str(tmp_path / "nothing"))
    assert done.returncode == 2 and "no dataset (no meta/info.json)" in done.stderr


def test_a_daemon_killed_mid_trial_leaves_it_for_the_next_to_append_as_incomplete(
    tmp_path: Path,
) -> None:
    trials, report = tmp_path / "trials.jsonl", tmp_path / "r.json"
    runner = subprocess.Popen(
        [sys.executable, "-m", "tests.support.trial_runner", str(trials)],
        stdout=subprocess.PIPE, text=True, cwd=Path(__file__).parent.parent,
    )  # fmt: skip
    try:
        assert runner.stdout is not None and runner.stdout.readline() == "noted\n"
    finally:
        runner.kill()  # SIGKILL: nothing of the daemon's runs after this
        runner.wait()
    assert not trials.exists()  # no trial finished, only the running note
    done = sparkd("--clock", "sim", "--duration", "1", "--trials", str(trials),
                  "--report", str(report))  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "did not finish: appended as incomplete" in done.stderr
    (line,) = trials.read_text().splitlines()
    trial = json.loads(line)
    assert (trial["task"], trial["operator"], trial["outcome"]) == ("press", "ada", "incomplete")
    assert [e["cause"] for e in trial["estops"]] == ["protective_stop"]
    assert trial["wall_s"] > trial["time_s"] > 0  # paused since the e-stop
    assert json.loads(report.read_text())["trials"] == []  # none ran in this run
    done = sparkd("--clock", "sim", "--duration", "1", "--trials", str(tmp_path / "no/t.jsonl"))
    assert done.returncode == 2 and "--trials" in done.stderr and "No such file" in done.stderr


def test_an_unknown_command_is_refused_naming_the_commands() -> None:
    done = sparkd("juggle", "--help")
    assert done.returncode == 2 and done.stdout == ""
    assert "invalid choice: 'juggle'" in done.stderr
    for command in ("run", "operator", "check", "calibrate", "bench", "sim"):
        assert f"'{command}'" in done.stderr


def test_options_without_a_command_run_the_daemon(tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    done = sparkd("--clock", "sim", "--duration", "1", "--report", str(report))
    assert done.returncode == 0, done.stderr
    assert json.loads(report.read_text())["mode"] == "local"


def test_real_arms_follow_no_default_and_no_script_unless_the_run_is_declared_unattended() -> None:
    """`--backend ur` is refused before anything starts without a person's leader: one line that
    names the choices (the emulated arms' side, and a run declared unattended that moves them:
    tests/test_ur_daemon.py)."""
    for args, said in [
        (("--mode", "local", "--backend", "ur"),
         "--backend ur has no default leader: give a person's leader (--leader serial[:PORTS]) "
         "or declare the run unattended (--leader scripted:NAME --unattended)"),
        (("--backend", "ur", "--leader", "scripted:push"),
         "--leader scripted:push on --backend ur moves real arms with no person's pedal: give a "
         "person's leader (--leader serial[:PORTS]) or declare the run unattended (--unattended)"),
    ]:  # fmt: skip
        done = sparkd("run", *args, "--duration", "30")
        assert done.returncode == 2 and done.stdout == "", (args, done.stderr)
        assert done.stderr.splitlines() == [f"sparkd: error: {said}"], args
