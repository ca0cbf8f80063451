"""`sparkd operator`: the operator's bridge, the local SPARK arms and gloves to a remote robot."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
from asyncio import FIRST_COMPLETED
from collections.abc import Callable

from sparkd.cli.main import calibration_path
from sparkd.control.daemon import ServiceFailed
from sparkd.control.signals import stop_on_signals
from sparkd.control.status import write_line
from sparkd.remote.operator_bridge import OperatorBridge
from sparkd.remote.operator_keys import OperatorKeys
from sparkd.remote.signalling import read_token
from sparkd.setup.config import ConfigError, load_setup
from sparkd.timing.clock import RealClock
from sparkd.timing.loop import Loop
from sparkd.wiring.leaders import check_attended, is_persons_hand, make_gloves, make_leaders


def _vetting(args: argparse.Namespace) -> Callable[[str], None] | None:
    """What the bridge asks of the robot before it drives, for a leader that is not a person's
    hand (None for one that is: it may drive any robot): a robot that is not simulated (or does
    not say) takes it only in a run declared unattended."""
    if is_persons_hand(args.leader):
        return None

    def vet(backend: str) -> None:
        if backend != "sim":
            real = f"toward {args.robot} (backend {backend or 'not said'}) moves real arms"
            check_attended(args.leader, real, args.unattended)

    return vet


async def run_operator(args: argparse.Namespace) -> None:
    """`sparkd operator`: until Ctrl-C or `--duration`."""
    setup = load_setup(args.config)
    clock = RealClock()
    leaders, services = make_leaders(args.leader, setup, clock, calibration_path(args))
    gloves, glove_services = make_gloves(args.glove, setup, clock)
    bridge = OperatorBridge(args.robot, read_token(args.token_file), leaders, gloves, clock,
                            params=setup.remote, vet_robot=_vetting(args))  # fmt: skip
    keys = OperatorKeys(bridge, args.task, args.name)
    jobs = [*services, *glove_services, bridge.run]
    if args.status:

        def status(_: float) -> None:
            write_line(sys.stderr, f"{bridge.status_text()} · {keys.said}")

        jobs.append(Loop("status", 0.5, status, clock).run)
    tasks = [asyncio.create_task(s()) for s in jobs]
    stop = asyncio.create_task(stop_on_signals().wait())
    # On a terminal the operator's keys run trials and recovery (docs/trials.md).
    keyboard = keys.reading(sys.stdin.fileno()) if sys.stdin.isatty() else contextlib.nullcontext()
    with keyboard:
        await asyncio.wait([stop, *tasks], timeout=args.duration, return_when=FIRST_COMPLETED)
    for task in (stop, *tasks):
        task.cancel()
    await asyncio.gather(stop, *tasks, return_exceptions=True)
    failed = next((t.exception() for t in tasks if not t.cancelled() and t.exception()), None)
    if isinstance(failed, ConfigError):  # the robot is not one the leaders may drive
        raise failed
    if failed is not None:  # a device link or the bridge itself gave up
        raise ServiceFailed(failed, "the gloves were switched off") from failed
    error = bridge.last_error or "none"
    print(f"sparkd operator: {bridge.sent} samples sent, {bridge.haptics_received} haptics, "
          f"{bridge.connects} connection(s), last error: {error}")  # fmt: skip
