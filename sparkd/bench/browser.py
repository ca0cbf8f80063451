"""`sparkd bench` for the viewer page: capture → presented latency in a real browser.

The daemon serves VP8 from the simulated bench to its viewer page in a headless Chromium
(`sparkd.testing.chromium`): the 720p test pattern (`video.browser_latency_ms.720p`,
`video.browser_fps.720p`) and the setup's scene cameras as `make demo` serves them (`.scene`:
the front camera's 640×480 rendered in software; docs/architecture.md, "The bench"). Without
a Chromium on PATH it logs why and returns nothing.
"""

from __future__ import annotations

import asyncio
import logging
from contextlib import AbstractAsyncContextManager
from pathlib import Path

import numpy as np

from drivers.camera.test_pattern import TestPatternCamera
from sparkd.control.daemon import Daemon
from sparkd.remote.peer_session import Role
from sparkd.remote.service import RemoteSide
from sparkd.setup.config import DEFAULT_SETUP, Setup, load_setup
from sparkd.setup.modes import Mode
from sparkd.testing.chromium import EXECUTABLES, Chromium, find_chromium
from sparkd.testing.simulated_robot import simulated_robot

log = logging.getLogger(__name__)

Robot = AbstractAsyncContextManager[tuple[Daemon, RemoteSide]]

WARM_UP_S = 3.0
START_TIMEOUT_S = 60.0
"""The first picture may take this long: with Chromium on the same 2 cores, the scene's three
render and encoder processes, on idle CPU time, took 12–16 s to start."""


async def bench_browser_latency(
    out_dir: Path, setup: Setup | None = None, duration_s: float = 10.0
) -> dict[str, dict[str, object]]:
    """The browser's figures (docs/architecture.md, "The bench"): the 720p test pattern, and
    the default setup's scene cameras as `make demo` serves them; a screenshot of each playing
    page in `out_dir` (`browser_720p.png`, `browser_scene.png`). `{}` without Chromium."""
    if find_chromium() is None:
        log.warning("browser bench skipped: no Chromium on PATH (looked for %s)",
                    ", ".join(EXECUTABLES))  # fmt: skip
        return {}
    setup = setup or load_setup(DEFAULT_SETUP)
    remote = setup.remote.model_copy(update={"port": 0, "codec": "VP8"})
    setup = setup.model_copy(update={"remote": remote})
    out_dir.mkdir(parents=True, exist_ok=True)
    pattern = simulated_robot(
        setup, Mode.REMOTE_BASIC, {"front": TestPatternCamera(1280, 720, 30.0)}
    )
    results = await _watched(pattern, "720p", duration_s, out_dir / "browser_720p.png")
    scene = simulated_robot(setup, Mode.REMOTE_BASIC, scene_cameras=True)
    results |= await _watched(scene, "scene", duration_s, out_dir / "browser_scene.png")
    return results


async def _watched(robot: Robot, key: str, duration_s: float,
                   shot: Path) -> dict[str, dict[str, object]]:  # fmt: skip
    """`robot`'s main view in the page: each frame's age on the robot's clock when Chromium
    presented it, and the presented rate, as `video.browser_latency_ms.<key>` and
    `video.browser_fps.<key>`."""
    async with robot as (_, side), Chromium.launch() as browser:
        page = await browser.open(side.signalling.page_url(Role.VIEWER))
        viewer = "window.sparkViewer"
        ready = f"{viewer}?.hello && {viewer}.clock.offsetUs !== null"
        await page.until(ready, START_TIMEOUT_S, "a connection with the robot's clock")
        await page.until(f"{viewer}.frames.length > 0", START_TIMEOUT_S, "a stamped frame")
        await asyncio.sleep(WARM_UP_S)
        start_ms = await page.evaluate("performance.now()")
        await asyncio.sleep(duration_s)
        frames = await page.evaluate(f"{viewer}.frames.filter(f => f.shownMs >= {start_ms})")
        await page.screenshot(shot)
    ages = np.array([f["ageMs"] for f in frames if f["ageMs"] is not None])
    if len(frames) < 2 or ages.size == 0:
        raise RuntimeError(f"browser bench: {len(frames)} stamped frames in {duration_s} s")
    first, last = frames[0], frames[-1]
    fps = (
        (last["presentedFrames"] - first["presentedFrames"])
        * 1e3
        / (last["shownMs"] - first["shownMs"])
    )
    p50, p99 = np.percentile(ages, [50, 99])
    return {
        f"video.browser_latency_ms.{key}": {
            "unit": "ms", "p50": float(p50), "p99": float(p99), "n": int(ages.size),
        },
        f"video.browser_fps.{key}": {"unit": "fps", "value": float(fps)},
    }  # fmt: skip
