"""The trials file: one JSON line per finished trial, appended and fsynced, never rewritten.

The trial in progress lives beside it in `<file>.running`, replaced whole (written, fsynced,
renamed) at each of its changes, so a daemon that dies loses at most what changed since; the
next daemon to open the file appends that trial as `incomplete` and removes the note. Why this
shape: docs/trials.md.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from pydantic import ValidationError

from sparkd.trials.record import TrialRecord

log = logging.getLogger(__name__)


class TrialsFile:
    """The trials file at `path` (its folder must exist; the file is made if it does not)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.running = path.with_name(path.name + ".running")

    def recover(self) -> TrialRecord | None:
        """Append the trial a previous daemon left running, as incomplete; None if none."""
        if not self.running.exists():
            return None
        text = self.running.read_text(encoding="utf-8")
        try:
            left = TrialRecord.model_validate_json(text)
        except ValidationError as e:
            log.warning("%s: not a trial (%s), removed", self.running, e.errors()[0]["msg"])
            self.running.unlink()
            return None
        left = left.model_copy(update={"outcome": "incomplete"})
        self.append(left)
        log.warning("%s: trial %s (%s) did not finish: appended as incomplete", self.path,
                    left.id, left.task)  # fmt: skip
        return left

    def note_running(self, record: TrialRecord) -> None:
        """The trial in progress, as it stands (replacing the last note)."""
        tmp = self.running.with_name(self.running.name + ".tmp")
        with tmp.open("w", encoding="utf-8") as f:
            f.write(record.model_dump_json())
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(self.running)

    def append(self, record: TrialRecord) -> None:
        """A finished trial's line, on disk before this returns; the running note goes."""
        with self.path.open("a", encoding="utf-8") as f:
            f.write(record.model_dump_json() + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.running.unlink(missing_ok=True)
