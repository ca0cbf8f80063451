"""The simulated bench's front camera behind the `Camera` protocol, rendered in its own process.

The event loop only snapshots the joint positions; a render process (MuJoCo's renderer holds
the GIL, and software OpenGL is slow) poses its own copy of the bench and sends the picture
back into a one-slot mailbox. Figures and scheduling: docs/architecture.md, "Remote operation".
"""

from __future__ import annotations

import asyncio
import importlib
import multiprocessing
import os
import struct
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

import mujoco
import numpy as np

from controllers.robot_model import RobotModel
from drivers.base import CameraFrame
from drivers.camera.mailbox import MailboxCamera
from sim.scene import build_scene
from sim.scene_spec import SceneSpec
from sparkd.timing.idle_process import start_idle

BACKENDS = ("egl", "osmesa")
IDLE_AFTER_S = 1.0
"""A camera nobody has asked a picture of for this long stops drawing until asked [s]: the
default setup's three would take about half a core drawing for nobody (docs/recording.md)."""
_STAMP = struct.Struct("<d")


@dataclass(frozen=True, slots=True)
class RenderSettings:
    """How a scene camera draws: its costs on a CPU are in docs/recording.md, "Cameras"."""

    shadows: bool = False
    reflections: bool = True
    multisample: int = 4
    """Samples per pixel of the off-screen buffer."""


class SceneCamera(MailboxCamera):
    """Camera `name` of the bench (`robot`, `scene`) showing `data`, at `width`×`height`, at
    most `fps` frames per second, drawn with `render`; `run()` is its service coroutine."""

    def __init__(
        self,
        robot: RobotModel,
        scene: SceneSpec,
        data: mujoco.MjData,
        name: str,
        size: tuple[int, int],
        fps: float,
        render: RenderSettings = RenderSettings(),
    ) -> None:
        self.robot, self.scene, self.data = robot, scene, data
        self.name, self.size, self.fps, self.render = name, size, fps, render
        self.rested = 0
        """Frame periods passed without drawing, nobody having asked for a picture."""
        self.backend = ""
        super().__init__()

    async def run(self) -> None:
        context = multiprocessing.get_context("spawn")
        here, there = context.Pipe()
        args = (there, self.robot.model_dump_json(), self.scene.model_dump_json(), self.name,
                self.size, self.render)  # fmt: skip
        process = context.Process(target=render_process, args=args, daemon=True)
        # On a PC with no idle CPU the picture stops, never the arms.
        start_idle(process)
        there.close()  # the child's end: only the child may hold it, or its death goes unseen
        try:
            hello = await asyncio.to_thread(here.recv)
            if not hello.startswith("ok "):
                raise RuntimeError(f"scene camera: {hello}")
            self.backend = hello[3:]
            width, height = self.size
            period, next_at = 1.0 / self.fps, time.monotonic()
            while True:
                await asyncio.sleep(max(0.0, next_at - time.monotonic()))
                next_at = max(next_at + period, time.monotonic())
                if not self.asked_within(IDLE_AFTER_S):
                    self.rested += 1  # nobody watches or records: no picture to draw
                    continue
                captured_s = time.monotonic()
                here.send_bytes(_STAMP.pack(captured_s) + self.data.qpos.tobytes())
                pixels = await asyncio.to_thread(here.recv_bytes)  # off the event loop
                image = np.frombuffer(pixels, dtype=np.uint8).reshape(height, width, 3)
                self._mailbox.put(CameraFrame(image, captured_s))
        finally:
            process.kill()  # its end of the pipe closes: a read waiting in a thread ends too
            await asyncio.to_thread(process.join)
            here.close()


def render_process(
    conn: Connection,
    robot_json: str,
    scene_json: str,
    name: str,
    size: tuple[int, int],
    render: RenderSettings,
) -> None:
    """The render process: rebuilds the bench, then renders each pose it is sent."""
    # Mesa's software rasteriser spreads over every core by default; one leaves the others to
    # the daemon's loops. (A GPU ignores it.)
    os.environ.setdefault("LP_NUM_THREADS", "1")
    try:
        robot, scene = (
            RobotModel.model_validate_json(robot_json),
            SceneSpec.model_validate_json(scene_json),
        )
        renderer = Renderer(robot, scene, name, size, render)
    except RuntimeError as e:
        conn.send(f"no OpenGL ({e})")
        return
    conn.send(f"ok {renderer.backend}")
    try:
        while True:
            message = conn.recv_bytes()
            qpos = np.frombuffer(message, dtype=np.float64, offset=_STAMP.size)
            conn.send_bytes(renderer.render(qpos).tobytes())
    except (EOFError, OSError):
        pass  # the daemon went away
    finally:
        renderer.close()


class Renderer:
    """Camera `name` of the bench drawn off-screen at `size` with `render`, one pose at a time
    (the render process's, and the benchmark's)."""

    def __init__(self, robot: RobotModel, scene: SceneSpec, name: str, size: tuple[int, int],
                 render: RenderSettings) -> None:  # fmt: skip
        width, height = size
        self._context, self.backend = _gl_context(width, height)
        self.model = build_scene(robot, scene)
        # The off-screen buffer's samples are the model's setting, read when the GL context is.
        self.model.vis.quality.offsamples = render.multisample
        self.data = mujoco.MjData(self.model)
        self._scene = mujoco.MjvScene(self.model, maxgeom=10_000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = render.shadows
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = render.reflections
        self._gl = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._gl)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = self.model.camera(name).id
        self._option, self._viewport = mujoco.MjvOption(), mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    def render(self, qpos: np.ndarray) -> np.ndarray:
        """The picture of the bench at joint positions `qpos`, top row first."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)  # the cameras on the arms move with them
        mujoco.mjv_updateScene(self.model, self.data, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)  # fmt: skip
        mujoco.mjr_render(self._viewport, self._scene, self._gl)
        mujoco.mjr_readPixels(self._pixels, None, self._viewport, self._gl)
        return np.flipud(self._pixels)

    def close(self) -> None:
        self._gl.free()
        self._context.free()  # type: ignore[attr-defined]


def _gl_context(width: int, height: int) -> tuple[object, str]:
    errors = []
    for backend in BACKENDS:
        try:
            module = importlib.import_module(f"mujoco.{backend}")
            context = module.GLContext(width, height)
            context.make_current()
        except Exception as e:  # the next backend may work
            errors.append(f"{backend}: {e}")
            continue
        return context, backend
    raise RuntimeError("; ".join(errors))
