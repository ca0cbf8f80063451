"""LeRobot's own dataset class reading a dataset sparkd wrote, run as a program in a process of
its own (`python -m tests.support.lerobot_reader ROOT FRAME…`): it prints, as JSON, what the
loader says the dataset is and, for each asked frame, its action, task, timestamp and each
camera's picture's test-pattern number. LeRobot 0.4.4, installed by `make install` without its
training extras (docs/recording.md, "Checked with LeRobot's loader")."""

from __future__ import annotations

import json
import sys

import torch

_SCHEMAS: list[torch.library.Library] = []
"""Kept alive: a library's definitions go with it."""


def _import_torchvision() -> None:
    """torchvision 0.28's compiled operators do not load beside torch's CPU build, and its
    import then fails on their schemas; declaring the two it checks first lets the pure-Python
    part (all LeRobot's dataset code uses) import."""
    library = torch.library.Library("torchvision", "DEF")
    library.define("nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    library.define("qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    _SCHEMAS.append(library)
    import torchvision  # noqa: F401


def main(root: str, frames: list[int]) -> dict[str, object]:
    _import_torchvision()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from tests.support.video import frame_number

    dataset = LeRobotDataset("sparkd/test", root=root, video_backend="torchcodec")
    cameras = list(dataset.meta.video_keys)
    out: dict[str, object] = {
        "episodes": dataset.num_episodes, "frames": dataset.num_frames, "fps": dataset.fps,
        "cameras": cameras, "features": sorted(dataset.features), "samples": [],
    }  # fmt: skip
    for index in frames:
        item = dataset[index]
        pictures = {k: (item[k].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
                    for k in cameras}  # fmt: skip
        out["samples"].append({  # type: ignore[attr-defined]
            "index": index, "episode": int(item["episode_index"]),
            "timestamp": float(item["timestamp"]), "task": item["task"],
            "action": item["action"].tolist(),
            "shapes": {k: list(item[k].shape) for k in cameras},
            "numbers": {k: frame_number(p) for k, p in pictures.items()},
        })  # fmt: skip
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], [int(a) for a in sys.argv[2:]])))
