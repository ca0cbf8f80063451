"""`sparkd service install`: the systemd unit of `sparkd/configs/sparkd.service` with this
installation's command, the setup's path and the user filled in (docs/service.md)."""

from __future__ import annotations

import argparse
import getpass
import os
import shlex
import sys
from pathlib import Path

from sparkd.setup.config import CONFIGS, ConfigError, load_setup
from sparkd.setup.modes import Mode
from sparkd.wiring.leaders import PERSONS_LEADER, check_attended, from_operator

UNIT = "sparkd.service"


def unit_text(args: argparse.Namespace) -> str:
    """The unit file for `args`; the setup must load, and a local mode's leader be a person's."""
    config = args.config.resolve()
    load_setup(config)  # a setup that does not load would fail every start
    executable = Path(sys.executable).parent / "sparkd"
    writable = [config.parent, *([] if args.record is None else [args.record.resolve()])]
    extra = ["--mode", args.mode, "--backend", args.backend, *_leader(args)]
    if args.record is not None:
        extra += ["--record", str(args.record.resolve())]
    fields = {
        "@EXEC@": shlex.quote(str(executable)),
        "@CONFIG@": shlex.quote(str(config)),
        "@ARGS@": shlex.join(extra),
        "@USER@": args.user,
        "@WRITABLE@": " ".join(shlex.quote(str(p)) for p in writable),
    }
    text = (CONFIGS / UNIT).read_text(encoding="utf-8")
    for key, value in fields.items():
        text = text.replace(key, value)
    return text


def _leader(args: argparse.Namespace) -> list[str]:
    """The service's `--leader` option: in the local mode a person's leader, required (a
    service is never unattended, whatever its backend); in a remote mode none (the
    operator's)."""
    mode = Mode(args.mode)
    if mode.remote:
        if args.leader is not None:
            raise from_operator(mode)
        return []
    if args.leader is None:
        raise ConfigError(
            f"--mode local needs --leader: the arms the service moves follow a person's leader "
            f"(--leader {PERSONS_LEADER})"
        )
    check_attended(args.leader, "in a service moves the arms", None)
    return ["--leader", args.leader]


def install_unit(args: argparse.Namespace) -> str:
    """Write the unit into `args.unit_dir`; what to run next."""
    if args.record is not None:
        args.record.mkdir(parents=True, exist_ok=True)
    text = unit_text(args)
    path = args.unit_dir / UNIT
    try:
        args.unit_dir.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"--unit-dir {args.unit_dir}: {e.strerror} (run it as root?)") from None
    return (f"wrote {path}\nnext: systemctl daemon-reload && systemctl enable --now sparkd\n"
            "logs: journalctl -u sparkd -f")  # fmt: skip


def default_user() -> str:
    """The user who ran sudo, else the current one."""
    return os.environ.get("SUDO_USER") or getpass.getuser()
