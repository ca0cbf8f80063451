"""The setup's cameras: each named one (`[cameras.front]`, `[cameras.left_wrist]` …) is a video
source the viewer can show and a recording stores as a video stream of its own."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict

from controllers.bounds import bounded

CAMERA_NAME = r"^[a-z][a-z0-9_]{0,31}$"
"""A camera's name: the dataset's `observation.images.<name>` and the viewer's label."""

Pixels = Annotated[int, bounded(16, 4096, "px")]
"""A picture's width or height: 4K at most."""


class CameraParams(BaseModel):
    """One camera: where its pictures come from, their size and rate, and (scene cameras) how
    they are drawn. Render costs on a CPU: docs/recording.md, "Cameras"."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    source: Literal["scene", "test-pattern", "v4l2"] = "scene"
    """The simulated bench's camera `view` (MuJoCo, sim backend), a test pattern, or a V4L2
    (USB) camera at `device` on the robot PC."""
    view: str = "front"
    """The bench camera of a `scene` source: `front`, or `<arm>/wrist` (on each gripper)."""
    device: str = "/dev/video0"
    """The V4L2 device of a `v4l2` source."""
    input_format: str = "mjpeg"
    """What the V4L2 camera sends (FFmpeg's `input_format`): most USB cameras reach 720p30
    only as MJPEG; `yuyv422` for raw."""
    size: tuple[Pixels, Pixels] = (640, 480)
    """Width and height of the pictures [px]."""
    fps: Annotated[float, bounded(1.0, 60.0, "fps")] = 30.0
    shadows: bool = False
    """Scene cameras: draw shadows. Off by default: in software OpenGL they cost ~8× the rest
    of the picture."""
    reflections: bool = True
    """Scene cameras: draw the floor's reflections."""
    multisample: Annotated[int, bounded(0, 16)] = 4
    """Scene cameras: samples per pixel of the off-screen buffer (0 = no anti-aliasing)."""


def default_cameras() -> dict[str, CameraParams]:
    """The setup's cameras where it names none: the bench's front view."""
    return {"front": CameraParams()}
