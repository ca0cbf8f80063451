"""sparkd under systemd: the unit file as systemd's own checker reads it, the notifications on a
real `AF_UNIX` datagram socket (ready, watchdog, status, stopping), the stall exit, and the
reload on SIGHUP."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sim.fault_port import ask
from sparkd.service.journal import set_level
from sparkd.service.notify import Notifier
from sparkd.service.readiness import announce
from sparkd.service.reload import Reloader, changed
from sparkd.service.watchdog import EXIT_STALLED
from sparkd.setup.config import Setup, load_setup
from sparkd.timing.clock import SimClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from tests.support import realtime
from tests.support.configs import copy_configs
from tests.support.gloves import RecordingGlove
from tests.support.notify import NotifySocket

SPARKD = str(Path(sys.executable).parent / "sparkd")
RUNTIME_PLAYING = 2
"""RTDE's `runtime_state` while the controller plays a program."""


def _install(tmp_path: Path, *args: str) -> Path:
    setup = copy_configs(tmp_path)
    done = subprocess.run(
        [SPARKD, "service", "install", "--config", str(setup), "--unit-dir", str(tmp_path),
         "--user", "root", *args],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return tmp_path / "sparkd.service"


def _verify(unit: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True,
                          text=True, check=False)  # fmt: skip


@pytest.mark.systemd
def test_the_installed_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    unit = _install(tmp_path, "--mode", "remote-fgc", "--record", str(tmp_path / "data"))
    text = unit.read_text()
    for line in ("Type=notify", "WatchdogSec=2s", "Restart=on-failure", "KillSignal=SIGTERM",
                 "ExecReload=/bin/kill -HUP $MAINPID", "User=root"):  # fmt: skip
        assert f"\n{line}\n" in text
    assert f"{SPARKD} run --config {tmp_path / 'sim.toml'} --mode remote-fgc" in text
    assert re.search(r"@[A-Z]+@", text) is None  # every field filled in
    done = _verify(unit)
    # systemd-analyze exits 0 even for options it ignores: anything it says is a finding.
    assert done.returncode == 0 and done.stdout + done.stderr == "", done.stderr


@pytest.mark.systemd
@pytest.mark.parametrize(
    ("settings", "args"),
    [(["MODE=remote-fgc"], "--mode remote-fgc --backend ur"),
     (["MODE=local", "LEADER=serial"], "--mode local --backend ur --leader serial")],
)  # fmt: skip
def test_make_install_service_writes_a_unit_for_the_lab_setup(
    tmp_path: Path, settings: list[str], args: str
) -> None:
    root = Path(__file__).resolve().parent.parent
    venv = Path(sys.executable).parent.parent
    # `-o install`: the environment is set up already (the test runs in it).
    done = subprocess.run(
        ["make", "-s", "-o", "install", "install-service", f"VENV={venv}",
         f"UNIT_DIR={tmp_path}", *settings],
        cwd=root, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    unit = tmp_path / "sparkd.service"
    assert f"--config {root / 'sparkd/configs/lab.example.toml'} {args}\n" in unit.read_text()
    verified = _verify(unit)
    assert verified.returncode == 0 and verified.stdout + verified.stderr == "", verified.stderr


@pytest.mark.systemd
def test_systemd_analyze_verify_reports_a_bad_option(tmp_path: Path) -> None:
    """The check above can fail: a watchdog timeout systemd cannot read is reported."""
    unit = _install(tmp_path, "--leader", "serial")
    unit.write_text(unit.read_text().replace("WatchdogSec=2s", "WatchdogSec=soon"))
    assert "Failed to parse sec value, ignoring: soon" in _verify(unit).stderr


def test_service_install_refuses_a_setup_that_does_not_load(tmp_path: Path) -> None:
    setup = copy_configs(tmp_path, "[service]\nstall_s = 0\n")
    done = subprocess.run(
        [SPARKD, "service", "install", "--config", str(setup), "--unit-dir", str(tmp_path),
         "--leader", "serial"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 2 and "service.stall_s" in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "sparkd.service").exists()


def test_a_local_service_follows_only_a_persons_leader_named_in_its_unit(tmp_path: Path) -> None:
    """The service is never unattended: no default leader, no scripted one, on either backend;
    the remote modes take the operator's."""
    setup = copy_configs(tmp_path)
    unit = tmp_path / "sparkd.service"

    def install(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [SPARKD, "service", "install", "--config", str(setup), "--unit-dir", str(tmp_path),
             "--user", "root", *args],
            capture_output=True, text=True, check=False,
        )  # fmt: skip

    for args, said in [
        ((), "--mode local needs --leader: the arms the service moves follow a person's leader "
             "(--leader serial[:PORTS])"),
        (("--leader", "scripted:demo"), "--leader scripted:demo in a service moves the arms "
         "with no person's pedal: give a person's leader (--leader serial[:PORTS])"),
        (("--leader", "scripted:demo", "--backend", "sim"), "--leader scripted:demo in a "
         "service moves the arms with no person's pedal"),
        (("--mode", "remote-fg", "--leader", "serial"),
         "--mode remote-fg takes leaders and gloves from the operator"),
    ]:  # fmt: skip
        done = install(*args)
        assert done.returncode == 2 and done.stdout == "", (args, done.stderr)
        (line,) = done.stderr.splitlines()
        assert line.startswith(f"sparkd: error: {said}"), (args, line)
        assert not unit.exists()
    done = install("--leader", "serial:left=/dev/ttyUSB0,right=/dev/ttyUSB1")
    assert done.returncode == 0, done.stderr
    (exec_start,) = [
        line for line in unit.read_text().splitlines() if line.startswith("ExecStart=")
    ]
    assert exec_start.endswith(
        f"run --config {setup} --mode local --backend ur "
        "--leader serial:left=/dev/ttyUSB0,right=/dev/ttyUSB1"
    )


async def test_ready_waits_for_every_link_and_stopping_comes_with_the_shutdown(
    setup: Setup, tmp_path: Path
) -> None:
    manager = NotifySocket(tmp_path / "notify")
    clock = SimClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    links = {"up": False}
    notifier = Notifier(str(manager.path))
    announce(daemon, notifier, lambda: links["up"])
    daemon.start()
    await clock.run_until(0.5)
    assert daemon.control_loop.ticks > 200 and notifier.sent == 0  # ticking, a link down
    links["up"] = True
    await clock.run_until(0.6)
    ready = manager.until("READY", 5.0)
    assert ready["READY"] == "1" and "left, right" in ready["STATUS"] and notifier.sent == 1
    await daemon.shutdown()
    assert manager.until("STOPPING", 5.0)["STOPPING"] == "1"
    manager.close()


class _Lines:
    """A subprocess's stderr, line by line, read by a thread."""

    def __init__(self, stream) -> None:  # type: ignore[no-untyped-def]
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:  # type: ignore[no-untyped-def]
        for line in stream:
            self.lines.put(line)

    def until(self, text: str, timeout_s: float) -> str:
        while True:
            line = self.lines.get(timeout=timeout_s)
            self.seen.append(line)
            if text in line:
                return line


def _environment(manager: NotifySocket, watchdog_s: float) -> dict[str, str]:
    return {**os.environ, "NOTIFY_SOCKET": str(manager.path),
            "WATCHDOG_USEC": str(int(watchdog_s * 1e6))}  # fmt: skip


@pytest.mark.realtime  # the watchdog's rate on the real clock
def test_the_daemon_notifies_ready_watchdog_status_and_stopping_and_reloads_on_sighup(
    tmp_path: Path,
) -> None:
    config = copy_configs(tmp_path)
    manager = NotifySocket(tmp_path / "notify")
    watchdog_s = 0.4
    report = tmp_path / "r.json"
    proc = subprocess.Popen(
        [SPARKD, "run", "--config", str(config), "--report", str(report)],
        env=_environment(manager, watchdog_s), stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        log = _Lines(proc.stderr)
        ready = manager.until("READY", 60.0)
        assert "control loop ticking" in ready["STATUS"]
        status = manager.until("STATUS", 5.0)["STATUS"]
        assert " Hz | left " in status and "e-stops" in status
        for _ in range(10):
            manager.until("WATCHDOG", 5.0)
        # A change that can be applied, one that cannot: the reload says which is which.
        config.write_text(config.read_text() + "\n[glove.map]\ndeadband_n = 4.0\n"
                          "[control]\nrate_hz = 250.0\n")  # fmt: skip
        proc.send_signal(signal.SIGHUP)
        line = log.until("reload of", 10.0)
        assert "applied glove.map.deadband_n" in line
        assert "not applied, needs a restart: control.rate_hz" in line
        manager.until("WATCHDOG", 5.0)  # still running, still pinging
        proc.send_signal(signal.SIGTERM)
        assert manager.until("STOPPING", 10.0)["STOPPING"] == "1"
        assert proc.wait(30) == 0, "".join(log.seen)
    finally:
        proc.kill()
        manager.close()
    result = json.loads(report.read_text())
    realtime.record(result["overruns"] / (result["ticks"] + result["overruns"]))
    pings = np.diff(manager.times("WATCHDOG"))
    # Two pings per watchdog timeout: systemd never waits a whole timeout for one.
    assert pings.size >= 10 and np.median(pings) == pytest.approx(watchdog_s / 2, rel=0.25)
    assert pings.max() < watchdog_s


@pytest.mark.realtime
def test_a_stalled_control_loop_stops_the_pings_and_the_daemon_exits_3(tmp_path: Path) -> None:
    manager = NotifySocket(tmp_path / "notify")
    stall_s = 1.0  # half the 2 s of ticks before the stall: a loaded host's pause is shorter
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.support.stalling_daemon", "1000", str(stall_s)],
        env=_environment(manager, 0.2), stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        manager.until("READY", 60.0)
        _out, err = proc.communicate(timeout=60)
        exited = time.monotonic()
    finally:
        proc.kill()
        manager.close()
    assert proc.returncode == EXIT_STALLED, err
    assert "stalling at tick 1000" in err and "has not ticked for" in err
    assert "Traceback" not in err
    pings = manager.times("WATCHDOG")
    assert len(pings) >= 5  # it pinged while it ticked (2 s of ticks)
    # Silence from the stall to the exit: the last ping came at least `stall_s` before it.
    assert exited - pings[-1] >= stall_s


def test_a_reload_applies_the_glove_map_and_log_level_and_refuses_the_rest(
    setup: Setup, tmp_path: Path
) -> None:
    config = copy_configs(tmp_path)
    loaded = load_setup(config)
    clock = SimClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0],
                       {"left": RecordingGlove()})  # fmt: skip
    assert daemon.haptics is not None
    reload = Reloader(daemon, config, loaded, load_setup)
    assert reload() == "nothing to apply"
    config.write_text(
        config.read_text() + "\n[glove.map]\nsaturation_n = 20.0\nrate_hz = 25.0\n"
        '[service]\nlog_level = "debug"\n[guard]\nstop_decel_rad_s2 = 5.0\n'
    )
    outcome = reload()
    assert outcome == ("applied glove.map.saturation_n, service.log_level; not applied, needs "
                       "a restart: glove.map.rate_hz, guard.stop_decel_rad_s2")  # fmt: skip
    assert daemon.haptics.maps["left"].params.saturation_n == 20.0
    assert daemon.haptics.maps["left"].params.rate_hz == setup.glove.map.rate_hz
    assert logging.getLogger("sparkd").level == logging.DEBUG
    set_level("info")
    # Asked again, the refused changes are refused again; nothing is applied twice.
    assert reload().startswith("nothing to apply; not applied, needs a restart: glove.map.rate")
    config.write_text("this is not TOML [")
    assert reload().startswith("refused: ") and daemon.haptics.maps["left"].params.saturation_n \
        == 20.0  # fmt: skip


def test_changed_names_every_differing_setting() -> None:
    old = {"a": 1, "b": {"c": 2, "d": [1, 2]}, "e": 0}
    new = {"a": 1, "b": {"c": 3, "d": [1, 2, 3]}, "f": 0}
    assert changed(old, new) == ["b.c", "b.d", "e", "f"]


@pytest.mark.ur
@pytest.mark.realtime  # the link workers at 500 Hz on the real clock
async def test_on_the_ur_backend_ready_comes_once_both_links_stream(tmp_path: Path) -> None:
    emulator = subprocess.Popen([SPARKD, "sim", "ur", "--duration", "60"],
                                stdout=subprocess.PIPE, text=True)  # fmt: skip
    manager = NotifySocket(tmp_path / "notify")
    report = tmp_path / "r.json"
    try:
        assert emulator.stdout is not None
        line = emulator.stdout.readline()
        assert line.startswith("UR controllers on "), line
        hosts = line.removeprefix("UR controllers on ").strip().split(", ")
        proc = subprocess.Popen(
            [SPARKD, "run", "--backend", "ur", "--leader", "scripted:demo", "--unattended",
             "--report", str(report)],
            env=_environment(manager, 2.0), stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            ready = await asyncio.to_thread(manager.until, "READY", 60.0)
            assert "left, right linked" in ready["STATUS"]
            for host in hosts:  # both controllers play the control script and take commands
                stats = await ask(host, "stats")
                assert stats["runtime_state"] == RUNTIME_PLAYING, stats
                assert sum(stats["commands"].values()) > 0, stats
            proc.send_signal(signal.SIGTERM)
            await asyncio.to_thread(manager.until, "STOPPING", 10.0)
            _, err = await asyncio.to_thread(proc.communicate, None, 60)
        finally:
            proc.kill()
        assert proc.returncode == 0, err
    finally:
        emulator.send_signal(signal.SIGINT)
        emulator.wait(timeout=10)
        manager.close()
    result = json.loads(report.read_text())
    realtime.record(result["overruns"] / (result["ticks"] + result["overruns"]))
