"""What one recorded frame holds, as LeRobotDataset features: float vectors over both arms in
mount order, sampled from the control ticks' snapshots, and a video per camera. Names, units
and sources: docs/recording.md."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparkd.control.snapshot import ArmSnapshot
from sparkd.recording.video_stream import CODEC, PIX_FMT

JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
AXES = ("fx", "fy", "fz", "tx", "ty", "tz")
MOTORS = ("+x", "-x", "+y", "-y", "+z", "-z")


@dataclass(frozen=True, slots=True)
class Feature:
    """One feature: its LeRobot name, the names of its entries per arm (or, `shared`, once
    for the bench), and its dtype."""

    name: str
    entries: tuple[str, ...]
    dtype: str = "float32"
    shared: bool = False


FEATURES = (
    Feature("observation.state", (*JOINTS, "gripper")),
    Feature("observation.velocity", JOINTS),
    Feature("observation.wrench", AXES),
    Feature("observation.force_blend", ("m",)),
    Feature("observation.glove", MOTORS),
    Feature("observation.engaged", ("engaged",)),
    Feature("observation.pedal", ("pedal",)),
    Feature("observation.estop", ("protective_stop",)),
    Feature("observation.time_s", ("time_s",), "float64", shared=True),  # one clock
    Feature("action", (*JOINTS, "gripper")),
    Feature("action.speed", JOINTS),
)
"""Every frame's features, in the order the dataset lists them."""


IMAGES = "observation.images."
"""The prefix of a camera's video feature: `observation.images.<camera>`."""


def feature_info(
    arms: tuple[str, ...], cameras: dict[str, tuple[int, int]], fps: int
) -> dict[str, dict[str, object]]:
    """The features as LeRobot's info.json lists them, for `arms` in mount order, and a video
    for each of `cameras` (name → width, height) at `fps`."""
    out: dict[str, dict[str, object]] = {}
    for f in FEATURES:
        names = list(f.entries) if f.shared else [f"{a}.{e}" for a in arms for e in f.entries]
        out[f.name] = {"dtype": f.dtype, "shape": [len(names)], "names": names}
    for camera, (width, height) in cameras.items():
        out[IMAGES + camera] = {
            "dtype": "video", "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": {"video.height": height, "video.width": width, "video.codec": CODEC,
                     "video.pix_fmt": PIX_FMT, "video.is_depth_map": False, "video.fps": fps,
                     "video.channels": 3, "has_audio": False},
        }  # fmt: skip
    return out


def frame(
    snapshots: dict[str, ArmSnapshot], grippers: dict[str, float], glove: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """One frame from each arm's latest snapshot, its gripper's opening (0 closed … 1 open)
    and its glove's levels (zeros where it has none)."""
    arms = list(snapshots.values())
    return {
        "observation.state": _joined(
            [np.append(a.q_rad, grippers[n]) for n, a in snapshots.items()]
        ),
        "observation.velocity": _joined([_or_zero(a.qd_rad_s) for a in arms]),
        "observation.wrench": _joined([a.wrench for a in arms]),
        "observation.force_blend": _joined([[a.blend_ratio or 0.0] for a in arms]),
        "observation.glove": _joined([glove.get(n, np.zeros(6)) for n in snapshots]),
        "observation.engaged": _joined([[float(a.engaged)] for a in arms]),
        "observation.pedal": _joined([[float(a.pedal)] for a in arms]),
        "observation.estop": _joined([[float(a.protective_stop)] for a in arms]),
        "observation.time_s": np.array([max(a.time_s for a in arms)]),
        # Without a plausible leader sample the guard holds the arm: the target is where it is.
        "action": _joined([_target(a) for a in arms]),
        "action.speed": _joined([_or_zero(a.qd_sent_rad_s) for a in arms]),
    }


def _target(a: ArmSnapshot) -> np.ndarray:
    q = a.q_rad if a.leader_q_rad is None else a.leader_q_rad
    return np.append(q, a.leader_gripper or 0.0)


def _joined(parts: list) -> np.ndarray:  # type: ignore[type-arg]
    return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])


def _or_zero(v: np.ndarray | None) -> np.ndarray:
    return np.zeros(6) if v is None else v
