"""Trials: the task timer that pauses from an e-stop until the arm is engaged again, the trials
file that a crash cannot corrupt, and a trial on the simulated bench with a real protective
stop."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.base import SafetyMode
from sparkd.control.daemon import Daemon
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.timing.clock import SimClock
from sparkd.trials.record import TrialRecord, load_trials
from sparkd.trials.service import TrialError
from sparkd.trials.trial import Trial
from sparkd.trials.trials_file import TrialsFile
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from sparkd.wiring.trials import attach_trials


def test_the_timer_pauses_from_an_estop_until_every_stopped_arm_is_engaged_again() -> None:
    trial = Trial("chess", "remote-fgc", "ada", now_s=10.0)
    trial.observe("left", engaged=True, force_n=3.0, now_s=11.0)
    trial.estop({"left": 27.0}, "protective_stop", now_s=12.0)  # 2 s into the task
    assert trial.paused and trial.time_s(14.0) == pytest.approx(2.0)
    trial.observe("left", engaged=False, force_n=0.0, now_s=15.0)  # recovered, not engaged yet
    trial.observe("left", engaged=True, force_n=0.0, now_s=16.0)  # engaged: the timer runs
    assert not trial.paused and trial.time_s(17.0) == pytest.approx(3.0)
    # A person's e-stop of both arms waits for both.
    trial.estop({"left": 1.0, "right": 2.0}, "viewer_estop", now_s=18.0)
    trial.observe("left", engaged=True, force_n=0.0, now_s=19.0)
    assert trial.paused
    trial.observe("right", engaged=True, force_n=0.0, now_s=20.0)
    record = trial.record("success", now_s=21.0)
    assert (record.time_s, record.wall_s) == (pytest.approx(5.0), pytest.approx(11.0))
    assert [(e.arm, e.cause, e.at_s) for e in record.estops] == [
        ("left", "protective_stop", 2.0), ("left", "viewer_estop", 8.0),
        ("right", "viewer_estop", 8.0),
    ]  # fmt: skip
    assert record.peak_force_n == {"left": 27.0, "right": 2.0}
    assert sum(e.arm == "left" for e in record.estops) == 2


def _record(**fields: object) -> TrialRecord:
    base = dict(id="a1", task="chess", mode="local", started_at="2026-12-21T10:00:00+00:00",
                outcome="success", time_s=3.0, wall_s=4.0)  # fmt: skip
    return TrialRecord.model_validate({**base, **fields})


def test_a_trial_left_running_is_appended_as_incomplete_by_the_next_daemon(tmp_path) -> None:
    path = tmp_path / "trials.jsonl"
    first = TrialsFile(path)
    first.append(_record(id="done"))
    first.note_running(_record(id="cut", outcome="incomplete", time_s=1.5))
    assert first.running.exists()
    # The process dies here; the next one opens the same file.
    assert TrialsFile(path).recover() == _record(id="cut", outcome="incomplete", time_s=1.5)
    assert not first.running.exists()
    assert [t.id for t in load_trials([path])] == ["done", "cut"]
    assert [t.outcome for t in load_trials([path])] == ["success", "incomplete"]
    assert TrialsFile(path).recover() is None  # nothing more to append


def test_a_line_that_is_not_a_trial_is_skipped_and_named(tmp_path, caplog) -> None:
    path = tmp_path / "trials.jsonl"
    lines = [_record(id="one").model_dump_json(), '{"id": "half', json.dumps({"v": 1})]
    path.write_text("\n".join([*lines, _record(id="two").model_dump_json()]) + "\n")
    with caplog.at_level(logging.WARNING):
        trials = load_trials([path])
    assert [t.id for t in trials] == ["one", "two"]
    assert f"{path}:2: not a trial" in caplog.text and f"{path}:3: not a trial" in caplog.text


def _push_daemon(setup: Setup) -> tuple[Daemon, SimClock]:
    clock = SimClock()
    return build_sim(setup, clock, make_leaders("scripted:push", setup, clock)[0]), clock


async def test_a_trial_on_the_bench_counts_the_protective_stop_and_pauses_its_timer(
    setup: Setup, tmp_path
) -> None:
    path = tmp_path / "trials.jsonl"
    daemon, clock = _push_daemon(setup)
    trials = attach_trials(daemon, Mode.LOCAL, TrialsFile(path))
    daemon.start()
    trial = trials.start("press", "ada")
    with pytest.raises(TrialError, match="is running"):
        trials.start("press")
    left = daemon.controls["left"]
    while left.arm.state().safety_mode is not SafetyMode.PROTECTIVE_STOP:
        assert clock.now() < 10.0, "the push never tripped a protective stop"
        await clock.run_until(clock.now() + 0.1)
    stopped_s = clock.now()
    await clock.run_until(stopped_s + 0.1)  # the trials loop reads it within 20 ms
    assert trial.paused and [e.cause for e in trial.estops] == ["protective_stop"]
    await trials.flushed()
    running = TrialRecord.model_validate_json((tmp_path / "trials.jsonl.running").read_text())
    assert running.outcome == "incomplete" and len(running.estops) == 1
    # The arm is never engaged again (the push leader's pedal stays down): the timer waits.
    await clock.run_until(stopped_s + 3.0)
    record = trials.finish("fail")
    assert record.time_s == pytest.approx(record.estops[0].at_s, abs=0.03)
    assert record.wall_s == pytest.approx(stopped_s + 3.0, abs=0.01)
    assert record.estops[0].force_n > setup.scene.protective_stop.tool_force_n
    assert record.peak_force_n["left"] >= record.estops[0].force_n
    with pytest.raises(TrialError, match="no trial"):
        trials.finish("success")
    trials.start("press")  # running when the daemon stops: written as incomplete
    await daemon.shutdown()
    outcomes = [(t.task, t.outcome, t.operator) for t in load_trials([path])]
    assert outcomes == [("press", "fail", "ada"), ("press", "incomplete", "")]
    assert not (tmp_path / "trials.jsonl.running").exists()


def test_names_that_are_not_names_are_refused(setup: Setup) -> None:
    daemon, _ = _push_daemon(setup)
    trials = attach_trials(daemon, Mode.LOCAL, None)
    with pytest.raises(TrialError, match="name the task"):
        trials.start("", "ada")
    for task, operator in (("chess", "a b"), ("x" * 65, ""), ("../etc", "")):
        with pytest.raises(TrialError, match="letters, digits"):
            trials.start(task, operator)
    assert trials.current is None


def test_the_report_sums_up_each_task_and_mode_from_a_trials_file(tmp_path) -> None:
    fixture = Path(__file__).parent / "fixtures" / "trials.jsonl"
    done = subprocess.run(
        [sys.executable, "-m", "sparkd.cli", "trials", "report", str(fixture), "--out",
         str(tmp_path / "out")], capture_output=True, text=True, check=False, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    table = (tmp_path / "out" / "trials.md").read_text()
    assert done.stdout.startswith(table)
    rows = table.splitlines()[2:]
    # By task, then the modes in the seed's order; times over the successful trials only.
    assert rows == [
        "| chess | local | 1 | 1/1 (100%) | 20.0 | 0 (0.00) | 0 |",
        "| chess | remote-basic | 3 | 2/3 (67%) | 45.0 ± 7.1 | 3 (1.00) | 0 |",
        "| chess | remote-fgc | 2 | 2/2 (100%) | 32.0 ± 2.8 | 0 (0.00) | 1 |",
        "| handover | remote-fgc | 2 | 1/2 (50%) | 45.0 | 1 (0.50) | 0 |",
    ]
    png = (tmp_path / "out" / "trials.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000
    done = subprocess.run([sys.executable, "-m", "sparkd.cli", "trials", "report",
                           str(tmp_path / "none.jsonl")], capture_output=True, text=True,
                          check=False, timeout=120)  # fmt: skip
    assert done.returncode == 2 and "no such file" in done.stderr
