"""`sparkd trial start TASK | success | fail | abort | recover | home | discard | status`: the
daemon here asked over its control socket; the answer printed, exit 0 if it did it, 1 if it
refused."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys

from sparkd.setup.config import ConfigError
from sparkd.trials.control_socket import ask, default_path


def run_trial(args: argparse.Namespace) -> int:
    if args.action == "start" and not args.task:
        raise ConfigError("sparkd trial start needs the task: sparkd trial start TASK")
    if args.action in ("recover", "home", "discard", "status"):
        request: dict[str, object] = {"type": args.action}
    else:
        request = {"type": "trial", "action": args.action}
        if args.action == "start":
            request |= {"task": args.task, "operator": args.operator}
    path = args.control_socket or default_path()
    answer = asyncio.run(ask(path, request))
    if not answer.get("ok"):
        print(f"sparkd: refused: {answer.get('error')}", file=sys.stderr)
        return 1
    print(json.dumps({k: v for k, v in answer.items() if k != "ok"}, indent=2))
    return 0
