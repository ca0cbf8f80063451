"""A trial as the trials file holds it: one JSON line per trial, versioned; and the reader of
such files. The fields: docs/trials.md."""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from drivers.wire.validation import first_error

log = logging.getLogger(__name__)

TRIALS_VERSION = 1

Outcome = Literal["success", "fail", "abort", "incomplete"]
"""How a trial ended; `incomplete`: the daemon stopped (or died) while it ran."""
EStopCause = Literal["protective_stop", "operator_estop", "viewer_estop"]
"""The arm's controller stopped it (a UR protective stop), or a person pressed an e-stop."""


class _Line(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TrialEStop(_Line):
    """One e-stop during a trial."""

    arm: str
    cause: EStopCause
    at_s: float = Field(ge=0)
    """On the trial's wall time: since its start [s]."""
    force_n: float = Field(ge=0)
    """The arm's largest TCP force over the moments before it [N]."""


class TrialRecord(_Line):
    """One trial, from its start to its outcome."""

    v: Literal[1] = TRIALS_VERSION
    id: str = Field(min_length=1, max_length=64)
    task: str = Field(min_length=1, max_length=64)
    mode: str
    operator: str = Field(default="", max_length=64)
    started_at: str
    """When it started, UTC, ISO 8601 (the PC's clock, for the record only)."""
    outcome: Outcome
    time_s: float = Field(ge=0)
    """The task timer: the wall time less the time paused from each e-stop until the arm was
    engaged again (the seed's rule) [s]."""
    wall_s: float = Field(ge=0)
    """From start to outcome [s]."""
    estops: list[TrialEStop] = []
    peak_force_n: dict[str, float] = {}
    """Each arm's largest TCP force during the trial [N]."""


def load_trials(paths: Iterable[Path]) -> list[TrialRecord]:
    """Every trial of the files `paths`, in order. A line that is not a trial (a crash's half
    line, a hand edit) is skipped with a warning naming the file and line."""
    trials = []
    for path in paths:
        with path.open(encoding="utf-8") as f:
            for number, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    trials.append(TrialRecord.model_validate_json(line))
                except ValidationError as e:
                    why = first_error(e, "line")
                    log.warning("%s:%d: not a trial (%s), skipped", path, number, why)
    return trials
