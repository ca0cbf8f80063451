"""The viewer page in a real headless Chromium against the real daemon in remote-fgc (simulated
arms, the test-pattern camera, real aiortc): it watches, times frames by their stamps, and an
operator's virtual leader drives an arm. Also the page's codecs against the Python ones."""

from __future__ import annotations

import contextlib
import json
from collections.abc import AsyncIterator
from pathlib import Path

import aiohttp
import mujoco
import numpy as np
import pytest
import yarl

from controllers.guard import ArmMode
from drivers.base import LeaderError
from drivers.camera.test_pattern import TestPatternCamera
from drivers.remote.leader import RemoteLeaders
from drivers.wire import frame_stamp
from drivers.wire.channel_messages import (
    HapticsArm,
    HapticsMessage,
    LeaderArmSample,
    LeaderMessage,
    encode_haptics,
    encode_leader,
)
from sparkd.control.daemon import Daemon
from sparkd.remote.peer_session import Role
from sparkd.remote.service import RemoteSide
from sparkd.remote.signalling import Signalling, ViewerConfig
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.setup.remote_params import RemoteParams
from sparkd.testing.chromium import Chromium
from sparkd.testing.simulated_robot import simulated_robot
from sparkd.timing.clock import RealClock
from tests.support.chromium import summary, viewer_page
from tests.support.ur import until

MODULE = "import('/viewer/viewer.js')"
PRESS_N = 30.0
"""A load pressed on the left gripper [N]."""


@contextlib.asynccontextmanager
async def viewer_daemon(
    setup: Setup, wrist: bool = False
) -> AsyncIterator[tuple[Daemon, RemoteSide]]:
    """The daemon as `sparkd run --mode remote-fgc --backend sim` wires it, with the 640×480
    test-pattern camera (far cheaper than rendering the scene) and, with `wrist`, a 320×240
    one named `left_wrist`, serving on a free port. The
    page, Chromium and the daemon share two cores here: the leader's delay allowances are
    widened (0.25 s late, 0.3 s stale), so a starved renderer is not taken for a bad link; the
    allowances themselves are the remote daemon's and the impairment tests' to judge."""
    remote = RemoteParams(port=0, max_leader_delay_s=0.25)
    guard = setup.guard.model_copy(update={"leader_timeout_s": 0.3})
    cameras = {"front": TestPatternCamera(640, 480, 30.0)}
    if wrist:
        cameras["left_wrist"] = TestPatternCamera(320, 240, 30.0)
    loaded = setup.model_copy(update={"remote": remote, "guard": guard})
    robot = simulated_robot(loaded, Mode.REMOTE_FGC, cameras)
    async with robot as r:
        yield r


@pytest.mark.browser
async def test_a_viewer_watches_the_video_with_its_age_and_the_arms(setup: Setup) -> None:
    async with viewer_daemon(setup) as (daemon, remote):
        url = remote.signalling.url
        async with viewer_page(remote.signalling) as (_, page):
            # The page took its token from the address and took it out of the address bar.
            assert await page.evaluate("location.hash") == ""
            assert await page.evaluate("location.href") == url + "/"
            first = await page.until(
                "(s => s.totalVideoFrames >= 10 && s)(window.sparkViewer.summary())",
                10.0, "frames decoded",
            )  # fmt: skip
            # Frames keep coming: the player's count and the page's own presented count rise.
            later = await page.until(
                f"(s => s.totalVideoFrames >= {first['totalVideoFrames'] + 15} && "
                f"s.presented >= {first['presented'] + 15} && s)(window.sparkViewer.summary())",
                5.0, "more frames presented",
            )  # fmt: skip
            assert later["videoSize"] == [640, 480]
            # Every presented frame's stamp is read, and its age on the robot's clock (through
            # the heartbeat echo) is that of a loopback stream: positive, well under 0.5 s.
            frames = await page.evaluate("window.sparkViewer.frames")
            timed = [f["ageMs"] for f in frames if f["ageMs"] is not None]
            assert later["stamped"] >= later["presented"] - 2 and later["unreadable"] <= 2
            assert len(timed) >= 10 and 0 < np.median(timed) < 500, timed
            assert later["clockKnown"] and 0 < later["rttMs"] < 100
            shown = await page.until(
                "document.getElementById('video-age').textContent.endsWith(' ms') && "
                "document.getElementById('video-age').textContent", 2.0, "the video age shown",
            )  # fmt: skip
            assert 0 < float(shown.removesuffix(" ms")) < 500
            # The haptics decode to what the daemon sends: both arms, the wrench in N. A known
            # 30 N load pressed down on the left gripper shows on the page as 30 N down.
            world = daemon.world
            gripper = world.arms["left"].names.gripper_body
            body = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, gripper)
            world.data.xfrc_applied[body, :3] = (0.0, 0.0, -PRESS_N)
            pressed = await page.until(
                "(s => s.haptics && Math.abs(s.haptics.arms.left.wrench[2] + "
                f"{PRESS_N}) < {0.1 * PRESS_N} && s)(window.sparkViewer.summary())", 5.0,
                "the load shown once the arm has settled under it",
            )  # fmt: skip
            world.data.xfrc_applied[body, :3] = 0.0
            assert pressed["hapticsReceived"] > 0 and pressed["badMessages"] == 0
            wrench = np.array(pressed["haptics"]["arms"]["left"]["wrench"])
            assert len(pressed["haptics"]["arms"]["right"]["levels"]) == 6
            np.testing.assert_allclose(wrench[:3], [0.0, 0.0, -PRESS_N], atol=0.1 * PRESS_N)
            # Each arm's card shows its guard mode and protective stops from `status`.
            modes = await page.until(
                "(m => m.length === 2 && m.every(t => t) && m)([...document"
                ".querySelectorAll('.arm .mode')].map(e => e.textContent))", 3.0, "arm modes",
            )  # fmt: skip
            assert modes == ["idle", "idle"]
            stops = await page.evaluate(
                "[...document.querySelectorAll('.arm .estops')].map(e => e.textContent)"
            )
            assert stops == ["0", "0"]
            # Only this server's assets were fetched (no CDN), and a viewer gets no controls
            # but the e-stop (`viewer_estop`, on by default).
            assert page.requests and all(r.startswith(url + "/") for r in page.requests)
            hidden = await page.evaluate(
                "['estop', 'leader'].map(id => document.getElementById(id).hidden)"
            )
            assert hidden == [False, True]
            (session,) = remote.signalling.sessions
            assert session.role.value == "viewer" and session.refused_control == 0
            assert remote.leaders.received == 0
            # The viewer's e-stop reaches the robot, which stops every arm.
            await page.evaluate("document.getElementById('estop').click()")
            await until(lambda: remote.estops[Role.VIEWER] == 1, 2.0, "the viewer's e-stop")
            assert remote.leaders.estops == 1 and session.refused_control == 0
            # So does Esc, pressed as a key (the browser's own input path, not a DOM event).
            for kind in ("keyDown", "keyUp"):
                await page.send("Input.dispatchKeyEvent", type=kind, key="Escape",
                                code="Escape", windowsVirtualKeyCode=27)  # fmt: skip
            await until(lambda: remote.estops[Role.VIEWER] == 2, 2.0, "the Esc e-stop")
            assert remote.leaders.estops == 2


@pytest.mark.browser
async def test_an_operators_virtual_leader_moves_the_arm(setup: Setup, tmp_path: Path) -> None:
    async with viewer_daemon(setup) as (daemon, remote):
        left, right = daemon.controls["left"], daemon.controls["right"]
        start = np.array(next(m.start_q_rad for m in setup.scene.arms if m.name == "left"))
        async with viewer_page(remote.signalling, Role.OPERATOR) as (_, page):
            s = await summary(page)
            assert s["role"] == "operator" and s["leaderArms"] == ["left", "right"]
            assert not await page.evaluate("document.getElementById('estop').hidden")
            # The page streams the sliders' pose at 100 Hz or more, pedal up, from the start.
            await until(lambda: remote.leaders.received > 20, 10.0, "leader samples arrive")
            counted = remote.leaders.received
            # They keep coming (how fast is `make bench`'s business, not a test's).
            await until(lambda: remote.leaders.received >= counted + 100, 10.0,
                        "100 more leader messages")  # fmt: skip
            assert left.guard.mode is ArmMode.IDLE
            # The pedal, seen up, now down: the arm engages at its start pose.
            await page.evaluate(
                "document.querySelector('.leader-arm[data-arm=left] .pedal-toggle').click()"
            )
            await until(lambda: left.guard.mode is ArmMode.ENGAGED, 5.0, "the left arm engaged")
            # A slider moved: the simulated arm's joint follows it.
            await page.evaluate(f"""(() => {{
                const s = document.querySelector('.leader-arm[data-arm=left] .joint-0');
                s.value = String({start[0] + 0.3});
                s.dispatchEvent(new Event('input'));
            }})()""")
            await until(lambda: left.arm.state().q[0] - start[0] > 0.2, 15.0, "the joint moved")
            assert right.guard.mode is ArmMode.IDLE  # its pedal stayed up: it never moved
            assert np.abs(right.arm.state().q - start).max() < 0.01
            await page.until(
                "document.querySelector('.arm[data-arm=left] .mode').textContent "
                "=== 'engaged'", 2.0, "the page shows the arm engaged",
            )  # fmt: skip
            shot = await page.screenshot(tmp_path / "viewer-operator.png")
            assert shot.read_bytes().startswith(b"\x89PNG") and shot.stat().st_size > 10_000
            # The e-stop button stops every arm and releases the page's pedal.
            await page.evaluate("document.getElementById('estop').click()")
            await until(lambda: remote.leaders.estops == 1, 2.0, "the e-stop arrived")
            await until(lambda: left.guard.mode is ArmMode.IDLE, 1.0, "the arm disengaged")
            assert not await page.evaluate(
                "document.querySelector('.leader-arm[data-arm=left] .pedal-toggle').checked"
            )
            assert remote.leaders.bad_messages == 0


@pytest.mark.browser
async def test_the_operator_runs_a_trial_from_the_page_and_a_viewer_only_watches_it(
    setup: Setup,
) -> None:
    async with viewer_daemon(setup) as (_, remote):
        trials = remote.trials
        assert trials is not None
        trials.default_task = "chess"  # as a simulated bench run with --task chess has it
        async with viewer_page(remote.signalling, Role.OPERATOR) as (browser, page):
            assert not await page.evaluate("document.getElementById('trial').hidden")
            # The robot's own task is offered to start.
            assert await page.evaluate("document.getElementById('trial-task-input').value") == (
                "chess"
            )
            await page.evaluate("""(() => {
                document.getElementById('trial-operator').value = 'ada';
                document.getElementById('trial-start').click();
            })()""")
            await until(lambda: trials.current is not None, 5.0, "the trial started")
            assert (trials.current.task, trials.current.operator) == ("chess", "ada")  # type: ignore[union-attr]
            await page.until("document.getElementById('trial-state').dataset.state "
                             "=== 'running'", 5.0, "the page shows it running")  # fmt: skip
            # Nothing is in a protective stop: the robot says so, and the page shows it.
            await page.evaluate("document.getElementById('recover').click()")
            await page.until("document.getElementById('message').textContent.includes("
                             "'no arm is in a protective stop')", 5.0, "the answer")  # fmt: skip
            # This run records nothing: the discard key is answered so.
            await page.send("Input.dispatchKeyEvent", type="keyDown", key="d", text="d")
            await page.until("document.getElementById('message').textContent.includes("
                             "'this run records nothing')", 5.0, "the answer")  # fmt: skip
            watcher = await browser.open(remote.signalling.page_url(Role.VIEWER))
            await watcher.until("window.sparkViewer?.hello", 10.0, "the viewer's hello")
            await watcher.until("document.getElementById('trial-task').textContent "
                                "=== 'chess'", 5.0, "the viewer sees the trial")  # fmt: skip
            # Hidden as shown, not only as marked (a `display` rule would override `hidden`).
            assert await watcher.evaluate(
                "getComputedStyle(document.getElementById('trial-form')).display === 'none'"
            )
            # A viewer's keys send nothing (the page has no trial of its own to run).
            await watcher.send("Input.dispatchKeyEvent", type="keyDown", key="s", text="s")
            # The operator's key ends it.
            await page.send("Input.dispatchKeyEvent", type="keyDown", key="s", text="s")
            await until(lambda: trials.finished, 5.0, "the trial ended")
            assert trials.finished[0].outcome == "success"
            await page.until("document.getElementById('trial-state').dataset.state "
                             "=== 'none'", 5.0, "the page shows no trial")  # fmt: skip
            viewers = [x for x in remote.signalling.sessions if x.role is Role.VIEWER]
            assert viewers and all(x.refused_control == 0 for x in viewers)


@pytest.mark.browser
async def test_the_page_shows_each_camera_and_switches_the_main_view(setup: Setup) -> None:
    async with (
        viewer_daemon(setup, wrist=True) as (_, remote),
        viewer_page(remote.signalling) as (_, page),
    ):
        size = "window.sparkViewer.summary().videoSize.join('x')"
        await page.until(f"{size} === '640x480'", 10.0, "the front camera shown large")
        views = await summary(page)
        assert (views["views"], views["mainView"]) == (["front", "left_wrist"], "front")
        # The other camera is a small view beside it, playing.
        await page.until("(v => v && v.videoWidth === 320)(document.querySelector("
                         "'#views figure[data-camera=left_wrist] video'))", 10.0,
                         "the wrist camera's small view")  # fmt: skip
        # A click on it makes it the main view, and the front camera the small one.
        await page.evaluate("document.querySelector('#views figure').click()")
        await page.until(f"{size} === '320x240'", 10.0, "the wrist camera shown large")
        assert (await summary(page))["mainView"] == "left_wrist"
        assert await page.evaluate("document.querySelector('#views figure')"
                                   ".dataset.camera") == "front"  # fmt: skip
        # V cycles back.
        await page.send("Input.dispatchKeyEvent", type="keyDown", key="v", text="v")
        await page.until(f"{size} === '640x480'", 10.0, "the front camera large again")


@pytest.mark.browser
async def test_the_page_reconnects_by_itself_with_its_pedals_up(setup: Setup) -> None:
    async with viewer_daemon(setup) as (daemon, remote):
        left = daemon.controls["left"]
        async with viewer_page(remote.signalling, Role.OPERATOR) as (_, page):
            pedal = "document.querySelector('.leader-arm[data-arm=left] .pedal-toggle')"
            await until(lambda: remote.leaders.received > 20, 10.0, "leader samples arrive")
            await page.evaluate(f"{pedal}.click()")
            await until(lambda: left.guard.mode is ArmMode.ENGAGED, 15.0, "engaged")
            # The robot's server goes away (a restart, or the link dies): the arm stops, and
            # the page says so and hides its controls.
            await remote.signalling.close()
            await until(lambda: left.guard.mode is ArmMode.STOPPED, 1.0, "the arm stopped")
            await page.until("window.sparkViewer.linkState === 'lost'", 10.0, "link lost")
            assert await page.evaluate("document.getElementById('estop').hidden")
            await remote.signalling.start()
            # It dials again by itself, as the operator, with every pedal up.
            await page.until("window.sparkViewer.hello?.role === 'operator'", 15.0,
                             "the page connected again")  # fmt: skip
            assert not await page.evaluate(f"{pedal}.checked")
            received = remote.leaders.received
            await until(lambda: remote.leaders.received > received + 20, 10.0, "samples again")
            # The pedal is seen up (stopped, then idle): nothing moves before a new press.
            assert left.guard.mode in (ArmMode.STOPPED, ArmMode.IDLE)
            await page.evaluate(f"{pedal}.click()")
            await until(lambda: left.guard.mode is ArmMode.ENGAGED, 15.0, "engaged again")


def read_stamp(strip: np.ndarray) -> str:
    """The page's stamp reader on `strip` (RGB, the stamp's size) as the canvas hands it over:
    RGBA, row by row."""
    rgba = np.dstack([strip, np.full(strip.shape[:2], 255, np.uint8)]).ravel()
    return f"{MODULE}.then(m => m.readStamp(new Uint8Array({rgba.tolist()})))"


@pytest.mark.browser
async def test_the_pages_codecs_match_the_daemons() -> None:
    """viewer.js's leader encoder, haptics decoder and stamp reader against drivers/."""
    params = RemoteParams(port=0)
    signalling = Signalling(params, RealClock(), RemoteLeaders(RealClock()))
    await signalling.start()
    try:
        async with Chromium.launch() as browser:
            page = await browser.open(signalling.url + "/viewer/viewer.css")
            arm = {"q": [0.0, -1.5, 1.5, -1.5, -1.5, 0.25], "gripper": 0.5, "pedal": True,
                   "sampleUs": 987654}  # fmt: skip
            wire = await page.evaluate(f"""{MODULE}.then(m => Array.from(new Uint8Array(
                m.encodeLeader(1234, 5000123, {{right: {json.dumps(arm)}}}))))""")
            sample = LeaderArmSample(tuple(arm["q"]), 0.5, True, LeaderError.NONE, 987654)
            assert bytes(wire) == encode_leader(LeaderMessage(1234, 5000123, {"right": sample}))
            haptics = HapticsMessage(7, 42, {
                "left": HapticsArm((1, 2, 3, 4, 5, 250), (0.5, -1.0, 9.81, 0.0, 0.125, -2.0)),
                "right": HapticsArm((0, 255, 128, 0, 64, 0), (1.5, -2.0, 30.0, 0.0, 0.25, -0.5)),
            })  # fmt: skip
            decoded = await page.evaluate(f"""{MODULE}.then(m => m.decodeHaptics(
                new Uint8Array({list(encode_haptics(haptics))}).buffer))""")
            assert decoded["seq"] == 7 and decoded["sentUs"] == 42
            for name, a in haptics.arms.items():
                assert tuple(decoded["arms"][name]["levels"]) == a.levels
                assert decoded["arms"][name]["wrench"] == np.float32(a.wrench).tolist()
            bad = await page.evaluate(f"""{MODULE}.then(m => {{
                try {{ m.decodeHaptics(new Uint8Array({list(encode_haptics(haptics))[:-1]})
                    .buffer); return 'accepted'; }} catch (e) {{ return e.message; }} }})""")
            assert "bytes for 2 arm(s)" in bad
            # The stamp as drivers/wire/frame_stamp.py draws it, read by the page's reader.
            for captured_s in (1.0, 4294.967295, 123456.789012):
                strip = np.zeros((frame_stamp.HEIGHT, frame_stamp.WIDTH, 3), np.uint8)
                frame_stamp.draw(strip, captured_s)
                read = await page.evaluate(read_stamp(strip))
                assert read == frame_stamp.read(strip) == frame_stamp.stamp_us(captured_s)
            strip[frame_stamp.BLOCK :, :] = 0  # the complement row gone: unreadable
            assert await page.evaluate(read_stamp(strip)) is None
            # Ages across the stamp's wrap stay small and signed.
            ages = await page.evaluate(
                f"{MODULE}.then(m => [m.wrapDiff(5, 2 ** 32 - 5), m.wrapDiff(2 ** 32 - 5, 5)])"
            )
            assert ages == [10, -10]
    finally:
        await signalling.close()


async def test_the_server_serves_the_page_its_assets_and_the_leaders_arms(setup: Setup) -> None:
    leaders = RemoteLeaders(RealClock())
    bare = Signalling(RemoteParams(port=0, viewer_estop=False), leaders.clock, leaders)
    configured = Signalling(
        RemoteParams(port=0), leaders.clock, leaders, viewer=ViewerConfig.of(setup)
    )
    for signalling in (bare, configured):
        await signalling.start()
    try:
        async with aiohttp.ClientSession() as http:
            async with http.get(bare.url + "/") as r:
                assert r.status == 200 and '<video id="video"' in await r.text()
                assert "default-src 'self'" in r.headers["Content-Security-Policy"]
            async with http.get(bare.url + "/viewer/viewer.js") as r:
                assert r.status == 200 and "javascript" in r.headers["Content-Type"]
            escape = yarl.URL(bare.url + "/viewer/%2e%2e/signalling.py", encoded=True)
            async with http.get(escape) as r:
                assert r.status in (403, 404)
            async with http.get(bare.url + "/viewer/config.json") as r:
                # No arms given: the page offers no virtual leader (nor a viewer's e-stop).
                assert await r.json() == {"arms": [], "viewer_estop": False}
            async with http.get(configured.url + "/viewer/config.json") as r:
                arms = (await r.json())["arms"]
        assert [a["name"] for a in arms] == [m.name for m in setup.scene.arms]
        assert arms[0]["start_q_rad"] == list(setup.scene.arms[0].start_q_rad)
        assert arms[0]["q_max_rad"] == [j.q_max_rad for j in setup.robot.joints]
    finally:
        for signalling in (bare, configured):
            await signalling.close()
