"""SIGHUP: read the setup file again and apply what can change safely while the arms move (the
log level, the glove mapping but its rate); any other change is refused with a message naming
it, and waits for a restart (docs/service.md, "Reload")."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from sparkd.control.daemon import Daemon
from sparkd.service.journal import set_level
from sparkd.setup.config import ConfigError, Setup

log = logging.getLogger(__name__)

RELOADABLE = ("service.log_level", "glove.map.")
"""Settings a reload applies: a name, or a table's prefix (`glove.map.rate_hz` excepted: the
glove loop's period is fixed when it starts)."""
FIXED = ("glove.map.rate_hz",)


def changed(old: object, new: object, at: str = "") -> list[str]:
    """The dotted names of the settings that differ between two dumped setups."""
    if isinstance(old, dict) and isinstance(new, dict):
        names = sorted(set(old) | set(new))
        return [n for k in names for n in changed(old.get(k), new.get(k), f"{at}{k}.")]
    return [] if old == new else [at.rstrip(".")]


def reloadable(name: str) -> bool:
    return name not in FIXED and any(name == r or name.startswith(r) for r in RELOADABLE)


class Reloader:
    """Reloads the setup at `path` into `daemon` on request; `loaded`: the setup as read from
    that file at the start (before the mode and the task shaped it)."""

    def __init__(self, daemon: Daemon, path: Path, loaded: Setup,
                 load: Callable[[Path], Setup]) -> None:  # fmt: skip
        self.daemon, self.path, self.load = daemon, path, load
        self._applied = loaded.model_dump(mode="json")

    def __call__(self) -> str:
        """Reload once; the outcome, also logged."""
        try:
            new = self.load(self.path)
        except ConfigError as e:
            log.error("reload: %s: nothing applied", e)
            return f"refused: {e}"
        names = changed(self._applied, new.model_dump(mode="json"))
        applied = [n for n in names if reloadable(n)]
        refused = [n for n in names if not reloadable(n)]
        if any(n == "service.log_level" for n in applied):
            set_level(new.service.log_level)
            self._applied["service"]["log_level"] = new.service.log_level
        if any(n.startswith("glove.map.") for n in applied):
            glove_map = new.glove.map.model_copy(
                update={"rate_hz": self._applied["glove"]["map"]["rate_hz"]}
            )
            if self.daemon.haptics is not None:
                self.daemon.haptics.set_params(glove_map)
            self._applied["glove"]["map"] = glove_map.model_dump(mode="json")
        parts = [f"applied {', '.join(applied)}" if applied else "nothing to apply"]
        if refused:
            parts.append(f"not applied, needs a restart: {', '.join(refused)}")
        outcome = "; ".join(parts)
        (log.warning if refused else log.info)("reload of %s: %s", self.path, outcome)
        return outcome
