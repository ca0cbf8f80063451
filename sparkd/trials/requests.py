"""An operator's request to the robot (`trial`, `recover`, `home`, `discard`), carried out the
same way whoever sends it: the operator's peer over the events channel, or the robot PC's control
socket. The requests: docs/protocol.md, "Events"; the rules: docs/trials.md."""

from __future__ import annotations

from drivers.wire.channel_events import Discard, Home, Recover, TrialCommand
from sparkd.control.daemon import Daemon
from sparkd.trials.service import TrialError, Trials

Request = TrialCommand | Recover | Home | Discard


def carry_out(request: Request, trials: Trials, daemon: Daemon) -> dict[str, object]:
    """Do `request`; what came of it (the trial's id, a finished trial's record, the arms
    recovering or homing), or TrialError saying why it cannot be done now."""
    if isinstance(request, TrialCommand) and request.action == "start":
        return {"trial": trials.start(request.task, request.operator).id}
    if isinstance(request, TrialCommand):
        return {"record": trials.finish(request.action).model_dump()}
    if isinstance(request, Discard):
        if trials.episodes is None:
            raise TrialError("this run records nothing (sparkd run --record DIR)")
        return {"discarded": trials.episodes.discard()}
    if isinstance(request, Recover):
        if not (arms := daemon.recover_protective_stops()):
            raise TrialError("no arm is in a protective stop")
        return {"recovering": arms}
    if not (arms := daemon.home()):
        raise TrialError("no arm can go home (each is homing already or in a protective stop)")
    return {"homing": arms}


def what(request: Request) -> str:
    """The request's name for a message: "recover", "home", "trial start" …"""
    return f"trial {request.action}" if isinstance(request, TrialCommand) else request.type
