"""The setup's cameras (`[cameras.<name>]`) as `Camera` drivers: the simulated bench's views,
test patterns and V4L2 devices, each run as one of the daemon's services."""

from __future__ import annotations

from drivers.base import Camera
from drivers.camera.av_camera import AvCamera, CameraError
from drivers.camera.test_pattern import TestPatternCamera
from sparkd.control.daemon import Daemon
from sparkd.setup.camera_params import CameraParams
from sparkd.setup.config import ConfigError, Setup


def make_cameras(setup: Setup, daemon: Daemon) -> dict[str, Camera]:
    """Every camera of `setup`, by name, each added to `daemon`'s services."""
    cameras = {name: _camera(name, params, setup, daemon) for name, params in setup.cameras.items()}
    for camera in cameras.values():
        daemon.add_service(camera.run)
    return cameras


def _camera(name: str, params: CameraParams, setup: Setup, daemon: Daemon) -> Camera:
    width, height = params.size
    if params.source == "test-pattern":
        return TestPatternCamera(width, height, params.fps)
    if params.source == "v4l2":
        options = {"video_size": f"{width}x{height}", "framerate": f"{params.fps:g}",
                   "input_format": params.input_format}  # fmt: skip
        try:
            return AvCamera(params.device, "v4l2", options, (width, height))
        except CameraError as e:
            raise ConfigError(f"cameras.{name}.device: {e}") from None
    if daemon.world is None:
        raise ConfigError(f'cameras.{name}: source = "scene" needs --backend sim; use '
                          '"test-pattern" or "v4l2"')  # fmt: skip
    from sim.scene_camera import RenderSettings, SceneCamera  # MuJoCo's renderer: the sim only

    render = RenderSettings(params.shadows, params.reflections, params.multisample)
    return SceneCamera(setup.robot, setup.scene, daemon.world.data, params.view, params.size,
                       params.fps, render)  # fmt: skip
