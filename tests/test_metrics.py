"""The Prometheus endpoint: its text as Prometheus' own checker reads it, its counters
moving with a scripted protective stop on the simulated bench, and who may reach it: requests
under its own names only, and off loopback only where the setup says so."""

from __future__ import annotations

import asyncio
import http.client
import logging
import math
import signal
import socket
import subprocess
import sys
import urllib.request
from collections.abc import Callable
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from drivers.camera.test_pattern import TestPatternCamera
from sparkd.cli.main import main
from sparkd.service import metrics
from sparkd.service.metrics import DaemonMetrics
from sparkd.service.metrics_endpoint import MetricsEndpoint
from sparkd.setup.config import ConfigError, Setup
from sparkd.setup.modes import Mode
from sparkd.setup.remote_params import RemoteParams
from sparkd.setup.service_params import MetricsParams
from sparkd.testing.simulated_robot import simulated_robot
from sparkd.timing.clock import RealClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from tests.support.configs import copy_configs
from tests.support.peers import connect
from tests.support.remote import token
from tests.support.ur import until

SPARKD = str(Path(sys.executable).parent / "sparkd")
Samples = dict[tuple[str, tuple[tuple[str, str], ...]], float]


async def scrape(port: int) -> str:
    url = f"http://127.0.0.1:{port}/metrics"

    def get() -> str:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.read().decode()

    return await asyncio.to_thread(get)


async def scrape_until(
    port: int, holds: Callable[[Samples], bool], what: str, timeout_s: float = 30.0
) -> tuple[str, Samples]:
    """Scrape until the samples are such that `holds`; the last scrape's text and samples."""
    last: list[tuple[str, Samples]] = []

    async def check() -> bool:
        text = await scrape(port)
        last[:] = [(text, samples(text))]
        return holds(last[-1][1])

    await until(check, timeout_s, what)
    return last[-1]


def samples(text: str) -> Samples:
    """Every sample by name and labels."""
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for family in text_string_to_metric_families(text) for s in family.samples}  # fmt: skip


def promtool(text: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["promtool", "check", "metrics"], input=text, capture_output=True,
                          text=True, check=False)  # fmt: skip


@pytest.mark.promtool
async def test_the_metrics_pass_promtool_and_count_a_scripted_protective_stop(
    setup: Setup,
) -> None:
    clock = RealClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    endpoint = MetricsEndpoint(DaemonMetrics(daemon), MetricsParams(port=0, refresh_s=0.1))
    await endpoint.start()
    assert endpoint.port is not None
    daemon.add_service(endpoint.run)
    left = daemon.controls["left"]
    pstops = ("sparkd_arm_protective_stops_total", (("arm", "left"),))
    stops = ("sparkd_arm_stops_total", (("arm", "left"), ("cause", "protective stop")))
    engaged = ("sparkd_arm_mode", (("arm", "left"), ("sparkd_arm_mode", "engaged")))
    daemon.start()
    try:
        await until(lambda: left.snapshot.engaged, 30.0, "the left arm engaged")
        text, before = await scrape_until(endpoint.port, lambda s: s.get(engaged) == 1.0,
                                          "a scrape showing the arm engaged")  # fmt: skip
        checked = promtool(text)
        assert checked.returncode == 0 and checked.stdout + checked.stderr == "", checked.stderr
        assert before[pstops] == 0 and stops not in before
        assert before[("sparkd_control_ticks_total", ())] > 0
        left.arm.protective_stop()  # the scripted e-stop
        await until(lambda: left.snapshot.protective_stop, 5.0, "the guard saw the stop")
        _, after = await scrape_until(endpoint.port, lambda s: s.get(pstops) == 1.0,
                                      "a scrape counting the protective stop")  # fmt: skip
    finally:
        await daemon.shutdown()
    assert after[stops] == 1.0 and after[engaged] == 0.0
    assert after[("sparkd_arm_mode", (("arm", "left"), ("sparkd_arm_mode", "protective_stop")))]
    ticks = ("sparkd_control_ticks_total", ())
    assert after[ticks] > before[ticks]
    period = ("sparkd_control_tick_period_seconds_count", ())
    assert after[period] > before[period] > 0
    seconds = ("sparkd_arm_engaged_seconds_total", (("arm", "left"),))
    assert after[seconds] >= before[seconds] > 0


@pytest.mark.promtool
def test_promtool_reports_a_badly_named_counter() -> None:
    """The check above can fail: a counter without `_total` is reported."""
    bad = "# HELP sparkd_stops Stops.\n# TYPE sparkd_stops counter\nsparkd_stops 1\n"
    checked = promtool(bad)
    assert 'counter metrics should have "_total" suffix' in checked.stdout + checked.stderr


async def test_a_port_in_use_is_refused_naming_the_setting(setup: Setup) -> None:
    clock = RealClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    endpoint = MetricsEndpoint(DaemonMetrics(daemon), MetricsParams(port=port))
    with pytest.raises(ConfigError, match=rf"service.metrics: cannot listen on 127.0.0.1:{port}"):
        await endpoint.start()
    taken.close()


@pytest.mark.promtool
@pytest.mark.slow  # three software-rendered scene cameras start
async def test_sparkd_run_serves_the_remote_link_camera_and_recording_metrics(
    tmp_path: Path,
) -> None:
    endpoint = "[service.metrics]\nenabled = true\nport = 0\nrefresh_s = 0.2\n"
    config = copy_configs(tmp_path, "[remote]\nport = 0\n" + endpoint)
    proc = await asyncio.create_subprocess_exec(
        SPARKD, "run", "--config", str(config), "--mode", "remote-basic",
        "--record", str(tmp_path / "data"), "--duration", "120",
        stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    assert proc.stderr is not None
    try:
        url = ""
        while not url:
            line = (await asyncio.wait_for(proc.stderr.readline(), 60.0)).decode()
            assert line, "the daemon ended before its metrics endpoint listened"
            url = line.split("metrics at ", 1)[1].strip() if "metrics at " in line else ""
        port = int(url.rsplit(":", 1)[1].split("/")[0])
        front = ("sparkd_camera_frames_total", (("camera", "front"),))
        text, seen = await scrape_until(port, lambda s: s.get(front, 0) > 0,
                                        "the front camera's frames counted", 90.0)  # fmt: skip
        checked = promtool(text)
        assert checked.returncode == 0 and checked.stdout + checked.stderr == "", checked.stderr
        assert seen[("sparkd_remote_operator_connected", ())] == 0
        assert math.isnan(seen[("sparkd_remote_leader_delay_seconds", ())])
        assert seen[("sparkd_recording_active", ())] == 0  # no arm engaged: no episode
        assert seen[("sparkd_recording_episodes_total", ())] == 0
        assert ("sparkd_camera_fps", (("camera", "left_wrist"),)) in seen
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
        stderr = (await asyncio.wait_for(proc.stderr.read(), 60.0)).decode()
        await proc.wait()
    assert proc.returncode == 0, stderr


def get_status(port: int, host: str) -> int:
    """The status of `GET /metrics` on 127.0.0.1:`port` sent with the `Host` header `host`."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        connection.putrequest("GET", "/metrics", skip_host=True)
        connection.putheader("Host", host)
        connection.endheaders()
        return connection.getresponse().status
    finally:
        connection.close()


async def statuses(params: MetricsParams, setup: Setup, hosts: list[str]) -> dict[str, int]:
    """The endpoint of `params` started; each `Host` (`{port}` in it the bound port) with the
    status a scrape sent with it gets."""
    clock = RealClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    endpoint = MetricsEndpoint(DaemonMetrics(daemon), params)
    await endpoint.start()
    try:
        named = [host.format(port=endpoint.port) for host in hosts]
        return {host: await asyncio.to_thread(get_status, endpoint.port, host) for host in named}
    finally:
        endpoint.close()


async def test_a_scrape_under_a_name_not_the_endpoints_is_refused(setup: Setup) -> None:
    """A page on a rebound DNS name sends its own name: refused, as the signalling does."""
    params = MetricsParams(port=0, allowed_hosts=["robot-pc"])
    hosts = ["127.0.0.1:{port}", "localhost:{port}", "[::1]:{port}", "Robot-PC:{port}",
             "rebound.example:{port}", "robot-pc", "127.0.0.1:1", ""]  # fmt: skip
    got = await statuses(params, setup, hosts)
    assert list(got.values()) == [200, 200, 200, 200, 403, 403, 403, 403], got


async def test_a_bind_off_loopback_needs_allow_remote_and_is_warned(
    setup: Setup, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
) -> None:  # fmt: skip
    config = copy_configs(tmp_path, '[service.metrics]\nenabled = true\nhost = "0.0.0.0"\n')
    assert main(["check", str(config)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert f"{config}: service.metrics: host '0.0.0.0' is not loopback" in line
    assert "set allow_remote = true" in line
    with pytest.raises(ValueError, match=r"host '192\.0\.2\.10' is not loopback"):
        MetricsParams(host="192.0.2.10")
    with pytest.raises(ValueError, match="needs allowed_hosts"):
        MetricsParams(host="0.0.0.0", allow_remote=True)
    params = MetricsParams(host="0.0.0.0", port=0, allow_remote=True, allowed_hosts=["robot-pc"])
    with caplog.at_level(logging.WARNING, "sparkd.service.metrics_endpoint"):
        got = await statuses(params, setup, ["robot-pc:{port}", "127.0.0.1:{port}"])
    assert list(got.values()) == [200, 403], got  # every address: only the names it was given
    port = int(next(iter(got)).rsplit(":", 1)[1])
    assert [r.getMessage() for r in caplog.records] == [
        f"service.metrics: serving 0.0.0.0:{port} beyond this machine (allow_remote): anyone "
        "who reaches it reads the daemon's figures"
    ]


async def test_the_round_trip_is_the_operator_links_from_its_rtcp_reports(setup: Setup) -> None:
    camera = TestPatternCamera(320, 240, 30.0)
    setup = setup.model_copy(update={"remote": RemoteParams(port=0)})
    async with simulated_robot(setup, Mode.REMOTE_BASIC, {"front": camera}) as (_, remote):
        await remote.measure_round_trip()
        assert remote.round_trip_s is None  # no operator
        tracks: list = []
        status, pc, _ = await connect(remote.signalling.url, "operator", token(remote),
                                      video=tracks)  # fmt: skip
        assert status == 200 and pc is not None
        try:
            await until(lambda: tracks, 10.0, "the video track")

            async def measured() -> bool:
                await asyncio.wait_for(tracks[0].recv(), 10.0)  # a receiver reports as it plays
                await remote.measure_round_trip()
                return remote.round_trip_s is not None

            await until(measured, 30.0, "a round trip from the receiver's reports")
            (*_, served) = (f for f in metrics.remote_link(remote)()
                            if f.name == "sparkd_remote_round_trip_seconds")  # fmt: skip
        finally:
            await pc.close()
    assert 0 < remote.round_trip_s < 0.5  # loopback
    assert served.samples[0].value == remote.round_trip_s
