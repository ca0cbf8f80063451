"""`sparkd trials report FILE… --out DIR`: the table and the figure of the trials in FILEs."""

from __future__ import annotations

from pathlib import Path

from sparkd.setup.config import ConfigError
from sparkd.trials.record import load_trials
from sparkd.trials.report import cells, markdown, plot


def write_report(files: list[Path], out: Path) -> str:
    """Write `out`/trials.md and `out`/trials.png; the table, for the terminal."""
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise ConfigError(f"trials report: no such file: {', '.join(missing)}")
    trials = load_trials(files)
    if not trials:
        raise ConfigError(f"trials report: no trial in {', '.join(map(str, files))}")
    out.mkdir(parents=True, exist_ok=True)
    table = cells(trials)
    text = markdown(table)
    (out / "trials.md").write_text(text, encoding="utf-8")
    plot(table, out / "trials.png")
    return text + f"wrote {out / 'trials.md'} and {out / 'trials.png'}\n"
