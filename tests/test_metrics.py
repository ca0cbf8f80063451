"""The Prometheus endpoint: its text as Prometheus' own checker reads it, its counters
moving with a scripted protective stop on the simulated bench and with an operator peer of
`sparkd run`, and who may reach it: requests under its own names only, and off loopback only
where the setup says so."""

from __future__ import annotations

import asyncio
import http.client
import logging
import math
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from drivers.base import LeaderError
from drivers.camera.test_pattern import TestPatternCamera
from drivers.wire.channel_events import TrialCommand, encode_event
from drivers.wire.channel_messages import LeaderArmSample, LeaderMessage, encode_leader
from sparkd.cli.main import main
from sparkd.remote.peer_session import Role
from sparkd.service import metrics
from sparkd.service.metrics import DaemonMetrics, PeerLabels
from sparkd.service.metrics_endpoint import MetricsEndpoint
from sparkd.setup.config import ConfigError, Setup
from sparkd.setup.modes import Mode
from sparkd.setup.remote_params import RemoteParams
from sparkd.setup.service_params import MetricsParams
from sparkd.testing.simulated_robot import simulated_robot
from sparkd.timing.clock import RealClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from sparkd.wiring.trials import attach_trials
from tests.support.configs import copy_configs
from tests.support.peers import connect
from tests.support.remote import token
from tests.support.ur import until

SPARKD = str(Path(sys.executable).parent / "sparkd")
Samples = dict[tuple[str, tuple[tuple[str, str], ...]], float]
OPERATOR_TOKEN = "operator-token-of-the-metrics-test"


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


async def printed(stderr: asyncio.StreamReader, markers: tuple[str, ...]) -> dict[str, str]:
    """What follows each of `markers` on the first line of `stderr` holding it."""
    found: dict[str, str] = {}
    while len(found) < len(markers):
        line = (await asyncio.wait_for(stderr.readline(), 60.0)).decode()
        assert line, f"the daemon ended before printing all of {markers}"
        found |= {m: line.split(m, 1)[1].strip() for m in markers if m in line}
    return found


def leader_message(seq: int) -> bytes:
    """A leader message of both arms, pedals up (nothing moves)."""
    arm = LeaderArmSample((0.0,) * 6, 0.0, False, LeaderError.NONE, seq)
    sent_us = time.monotonic_ns() // 1000
    return encode_leader(LeaderMessage(seq, sent_us, {"left": arm, "right": arm}))


def promtool(text: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["promtool", "check", "metrics"], input=text, capture_output=True,
                          text=True, check=False)  # fmt: skip


@pytest.mark.promtool
async def test_the_metrics_pass_promtool_and_count_a_scripted_protective_stop(
    setup: Setup,
) -> None:
    clock = RealClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    trials = attach_trials(daemon, Mode.LOCAL, None)
    endpoint = MetricsEndpoint(DaemonMetrics(daemon, [metrics.trials(trials)]),
                               MetricsParams(port=0, refresh_s=0.1))  # fmt: skip
    await endpoint.start()
    assert endpoint.port is not None
    daemon.add_service(endpoint.run)
    left = daemon.controls["left"]
    pstops = ("sparkd_arm_protective_stops_total", (("arm", "left"),))
    stops = ("sparkd_arm_stops_total", (("arm", "left"), ("cause", "protective stop")))
    engaged = ("sparkd_arm_mode", (("arm", "left"), ("sparkd_arm_mode", "engaged")))
    running, paused = (("sparkd_trial_state", (("sparkd_trial_state", state),))
                       for state in ("running", "paused"))  # fmt: skip
    trial_stops = ("sparkd_trial_estops_total", (("arm", "left"), ("cause", "protective_stop")))
    daemon.start()
    try:
        await until(lambda: left.snapshot.engaged, 30.0, "the left arm engaged")
        trials.start("chess")
        text, before = await scrape_until(
            endpoint.port, lambda s: s.get(engaged) == 1.0 and s.get(running) == 1.0,
            "a scrape showing the arm engaged in a running trial",
        )  # fmt: skip
        checked = promtool(text)
        assert checked.returncode == 0 and checked.stdout + checked.stderr == "", checked.stderr
        assert before[pstops] == 0 and stops not in before
        assert before[trial_stops] == 0 and before[paused] == 0
        assert before[("sparkd_control_ticks_total", ())] > 0
        left.arm.protective_stop()  # the scripted e-stop
        await until(lambda: left.snapshot.protective_stop, 5.0, "the guard saw the stop")
        _, after = await scrape_until(
            endpoint.port, lambda s: s.get(pstops) == 1.0 and s.get(trial_stops) == 1.0,
            "a scrape counting the protective stop, in the trial too",
        )  # fmt: skip
    finally:
        await daemon.shutdown()
    assert after[stops] == 1.0 and after[engaged] == 0.0
    assert after[paused] == 1.0 and after[running] == 0.0  # the timer waits for the arm
    right_stops = ("sparkd_trial_estops_total", (("arm", "right"), ("cause", "protective_stop")))
    assert after[right_stops] == 0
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
async def test_sparkd_run_serves_the_remote_link_camera_recording_and_trial_metrics(
    tmp_path: Path,
) -> None:
    tokens = tmp_path / "operator.token"
    tokens.write_text(OPERATOR_TOKEN + "\n")
    tokens.chmod(0o600)
    remote = f'[remote]\nport = 0\noperator_token_file = "{tokens}"\n'
    endpoint = "[service.metrics]\nenabled = true\nport = 0\nrefresh_s = 0.2\n"
    config = copy_configs(tmp_path, remote + endpoint)
    proc = await asyncio.create_subprocess_exec(
        SPARKD, "run", "--config", str(config), "--mode", "remote-basic",
        "--record", str(tmp_path / "data"), "--duration", "120",
        stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    assert proc.stderr is not None
    try:
        urls = await printed(proc.stderr, ("metrics at ", "open the viewer at "))
        port = int(urls["metrics at "].rsplit(":", 1)[1].split("/")[0])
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
        assert seen[("sparkd_trial_state", (("sparkd_trial_state", "idle"),))] == 1
        assert not any(name.startswith("sparkd_remote_video_") for name, _ in seen)
        text, seen = await operated(urls["open the viewer at "].split("/#", 1)[0], port)
        checked = promtool(text)
        assert checked.returncode == 0 and checked.stdout + checked.stderr == "", checked.stderr
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
        stderr = (await asyncio.wait_for(proc.stderr.read(), 60.0)).decode()
        await proc.wait()
    assert proc.returncode == 0, stderr


async def operated(robot_url: str, port: int) -> tuple[str, Samples]:
    """An operator peer of the robot at `robot_url` sends a malformed leader message and event,
    leader messages and a trial's start, and watches the video; the scrape of the metrics on
    `port` that counts them: its text and samples."""
    status, pc, channels = await connect(robot_url, "operator", OPERATOR_TOKEN, video=[])
    assert status == 200 and pc is not None
    bad_leader = ("sparkd_remote_leader_messages_dropped_total", (("reason", "bad"),))
    bad_event = ("sparkd_remote_events_dropped_total", (("reason", "bad"),))
    taken = ("sparkd_remote_leader_messages_total", ())
    sent = ("sparkd_remote_haptics_messages_total", (("result", "sent"),))
    running = ("sparkd_trial_state", (("sparkd_trial_state", "running"),))
    video = (("camera", "front"), ("peer", "operator-0"))
    frames = ("sparkd_remote_video_frames_total", video)
    moved = (bad_leader, bad_event, taken, sent, running, frames)
    try:
        channels["leader"].send(b"\x00")
        channels["events"].send("{")
        for seq in range(1, 51):
            channels["leader"].send(leader_message(seq))
        channels["events"].send(encode_event(TrialCommand(action="start", task="chess")))
        text, seen = await scrape_until(port, lambda s: all(s.get(k, 0) > 0 for k in moved),
                                        "the operator's messages, video and trial counted",
                                        60.0)  # fmt: skip
    finally:
        await pc.close()
    assert seen[bad_leader] == seen[bad_event] == 1 and 0 < seen[taken] <= 50
    assert seen[("sparkd_remote_operator_connected", ())] == 1
    assert 0 <= seen[("sparkd_remote_video_fps", video)] < 100
    assert seen[("sparkd_remote_events_dropped_total", (("reason", "over_limit"),))] == 0
    assert seen[("sparkd_trial_state", (("sparkd_trial_state", "idle"),))] == 0
    trial_stops = ("sparkd_trial_estops_total", (("arm", "left"), ("cause", "operator_estop")))
    assert seen[trial_stops] == 0
    assert {labels for name, labels in seen if name == "sparkd_remote_video_frames_total"} == {
        video
    }  # the one peer, of the one camera it asked for
    return text, seen


@dataclass(eq=False)
class Peer:
    """What `PeerLabels` reads of a peer session."""

    role: Role
    closed: bool = False


def test_a_peer_label_is_its_role_and_the_smallest_index_free_while_it_lasts() -> None:
    labels = PeerLabels()
    operator, *viewers = [Peer(Role.OPERATOR)] + [Peer(Role.VIEWER) for _ in range(3)]
    first = labels.of([operator, *viewers])
    assert first[operator] == "operator-0"
    assert sorted(first[v] for v in viewers) == ["viewer-0", "viewer-1", "viewer-2"]
    kept = {v: first[v] for v in viewers}
    gone, newcomer, successor = kept.popitem()[0], Peer(Role.VIEWER), Peer(Role.OPERATOR)
    gone.closed = operator.closed = True
    again = labels.of([operator, successor, *viewers, newcomer])
    assert again == {successor: "operator-0", **kept, newcomer: first[gone]}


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
