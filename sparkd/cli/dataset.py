"""`sparkd dataset show DIR [--episode N] [--plot PNG]`: a recorded dataset's episodes, and the
traces of one."""

from __future__ import annotations

from pathlib import Path

from sparkd.recording.dataset_view import DatasetView
from sparkd.setup.config import ConfigError


def show_dataset(root: Path, episode: int, plot: Path | None) -> str:
    """The episodes' table; with `plot`, episode `episode`'s figure written there too."""
    if not (root / "meta" / "info.json").is_file():
        raise ConfigError(f"dataset show: {root}: no dataset (no meta/info.json)")
    view = DatasetView(root)
    text = view.text()
    if plot is not None:
        try:
            view.plot(episode, plot)
        except IndexError as e:
            raise ConfigError(f"dataset show --episode: {e}") from None
        text += f"wrote {plot}\n"
    return text
