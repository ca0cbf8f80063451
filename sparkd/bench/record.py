"""The recording's benchmarks: the control tick's work while the daemon records both arms and
the setup's three scene cameras (the simulated bench on the real clock, as `sparkd run --record`
runs it) beside the same daemon not recording, in turn; the pictures dropped, each camera's
delivered rate, and one scene camera frame's render time with sparkd's settings beside
MuJoCo's defaults."""

from __future__ import annotations

import asyncio
import tempfile
import time
from pathlib import Path

import mujoco

from sparkd.bench.demo_daemon import demo_daemon, run_demo_daemon
from sparkd.control.daemon import Daemon
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.timing.stats import Samples
from sparkd.wiring.cameras import make_cameras
from sparkd.wiring.recording import attach_recorder
from sparkd.wiring.trials import attach_trials

WARMUP_S = 3.0
"""The cameras' rates are counted from this long after the start (a third of a shorter run):
their render processes take a second or two to build the bench [s]."""
PAIRS = 2
"""Runs of each, in turn."""
RENDERS = 60
"""Frames timed per render setting (MuJoCo's defaults: a quarter of them, at ~0.2 s each)."""


async def bench_record(setup: Setup, duration_s: float) -> dict[str, dict[str, object]]:
    """Recording against not recording, in turn (`PAIRS` pairs of runs of the same daemon,
    `duration_s` each), so both see the same minutes of a host whose speed drifts."""
    plain, recorded = Samples(), Samples()
    out: dict[str, dict[str, object]] = {}
    overruns = {"plain": 0, "recorded": 0}
    for _ in range(PAIRS):
        daemon = await run_demo_daemon(setup, duration_s)
        plain.extend(daemon.control_loop.work_time)
        overruns["plain"] += daemon.control_loop.overruns
        daemon, figures = await _recording(setup, duration_s)
        recorded.extend(daemon.control_loop.work_time)
        overruns["recorded"] += daemon.control_loop.overruns
        for key, entry in figures.items():  # counts add up; rates are the last run's
            if key in out and entry["unit"] == "count":
                entry = entry | {"value": out[key]["value"] + entry["value"]}  # type: ignore[operator]
            out[key] = entry
    out |= {
        "record.tick_work_us": recorded.entry(),
        "record.tick_work_us.baseline": plain.entry(),
        "record.overruns": {"unit": "count", "value": overruns["recorded"]},
        "record.overruns.baseline": {"unit": "count", "value": overruns["plain"]},
    }
    out.update(_renders(setup))
    return out


async def _recording(
    setup: Setup, duration_s: float
) -> tuple[Daemon, dict[str, dict[str, object]]]:
    """The same daemon recording both arms and the setup's cameras; its figures."""
    daemon = demo_daemon(setup)
    trials = attach_trials(daemon, Mode.LOCAL, None)
    cameras = make_cameras(setup, daemon)
    sizes = {name: camera.size for name, camera in setup.cameras.items()}
    counted: dict[str, float] = {}

    async def count_from_warm() -> None:
        """Each camera's pictures from `WARMUP_S` on: its rate once its process is up."""
        await asyncio.sleep(min(WARMUP_S, duration_s / 3))
        counted.update({n: c.delivered for n, c in cameras.items()}, t=time.monotonic())  # type: ignore[attr-defined]

    with tempfile.TemporaryDirectory(prefix="sparkd-bench-record-") as root:
        recorder = attach_recorder(daemon, Path(root), 30, "bench", trials, False, cameras, sizes)
        counting = asyncio.create_task(count_from_warm())
        await daemon.run(duration_s)
        warm_s = time.monotonic() - counted["t"]
        await counting
        written = recorder.report()
    out: dict[str, dict[str, object]] = {
        "record.tick_period_us": daemon.control_loop.period.entry(),
        "record.frames_dropped": {"unit": "count", "value": written["frames_dropped"]},
        "record.frames": {"unit": "count", "value": written["frames"]},
    }
    for name, camera in cameras.items():
        rate = (camera.delivered - counted[name]) / warm_s  # type: ignore[attr-defined]
        out[f"video.camera_fps.{name}"] = {"unit": "fps", "value": rate}
    return daemon, out


def _renders(setup: Setup) -> dict[str, dict[str, object]]:
    """One frame of the setup's front camera and of its left wrist camera, drawn as the setup
    draws them, and the front camera with MuJoCo's defaults (shadows, reflections, 4 samples),
    in this process."""
    from sim.scene_camera import Renderer, RenderSettings  # MuJoCo's renderer

    def drawn(name: str) -> tuple[str, tuple[int, int], RenderSettings]:
        c = setup.cameras[name]
        return c.view, c.size, RenderSettings(c.shadows, c.reflections, c.multisample)

    front, wrist = drawn("front"), drawn("left_wrist")
    full = (front[0], front[1], RenderSettings(shadows=True, reflections=True, multisample=4))
    out = {}
    for key, (view, size, render), n in (
        ("video.scene_render_ms", front, RENDERS),
        ("video.scene_render_ms.full", full, RENDERS // 4),
        ("video.scene_render_ms.wrist", wrist, RENDERS),
    ):
        renderer = Renderer(setup.robot, setup.scene, view, size, render)
        data = mujoco.MjData(renderer.model)
        mujoco.mj_forward(renderer.model, data)
        renderer.render(data.qpos)  # the first frame builds the GL state
        times = Samples()
        for _ in range(n):
            began = time.perf_counter()
            renderer.render(data.qpos)
            times.record(time.perf_counter() - began)
        renderer.close()
        out[key] = times.entry("ms", 1e3) | {"backend": renderer.backend}
    return out
