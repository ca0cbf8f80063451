"""`sparkd bench` for the viewer page: capture → presented latency in a real browser.

The daemon serves 720p VP8 from the simulated bench to its viewer page in a headless Chromium
(`sparkd.testing.chromium`): `video.browser_latency_ms.720p`, `video.browser_fps.720p`
(docs/architecture.md, "The bench"). Without a Chromium on PATH it logs why and returns nothing.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import numpy as np

from drivers.camera.test_pattern import TestPatternCamera
from sparkd.remote.peer_session import Role
from sparkd.setup.config import DEFAULT_SETUP, Setup, load_setup
from sparkd.setup.modes import Mode
from sparkd.testing.chromium import EXECUTABLES, Chromium, find_chromium
from sparkd.testing.simulated_robot import simulated_robot

log = logging.getLogger(__name__)

WARM_UP_S = 3.0
START_TIMEOUT_S = 20.0


async def bench_browser_latency(
    out_dir: Path, setup: Setup | None = None, duration_s: float = 10.0
) -> dict[str, dict[str, object]]:
    """The browser's figures (docs/architecture.md, "The bench"); a screenshot of the playing
    page in `out_dir/browser_720p.png`. `{}` without Chromium."""
    if find_chromium() is None:
        log.warning("browser bench skipped: no Chromium on PATH (looked for %s)",
                    ", ".join(EXECUTABLES))  # fmt: skip
        return {}
    setup = setup or load_setup(DEFAULT_SETUP)
    remote = setup.remote.model_copy(update={"port": 0, "codec": "VP8"})
    setup = setup.model_copy(update={"remote": remote})
    camera = TestPatternCamera(1280, 720, 30.0)
    robot = simulated_robot(setup, Mode.REMOTE_BASIC, {"front": camera})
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
        out_dir.mkdir(parents=True, exist_ok=True)
        await page.screenshot(out_dir / "browser_720p.png")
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
        "video.browser_latency_ms.720p": {
            "unit": "ms", "p50": float(p50), "p99": float(p99), "n": int(ages.size),
        },
        "video.browser_fps.720p": {"unit": "fps", "value": float(fps)},
    }  # fmt: skip
