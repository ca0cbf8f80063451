"""The `events` data channel: reliable, ordered JSON, one object per message, versioned.

Peer → robot `heartbeat`, `estop` and (the operator's) `trial`, `recover`, `home` and `discard`;
robot → peer
`hello`, `status` (2 Hz, with the trial in progress), `heartbeat` (the answer, with `echo_us`)
and `error`.
Anything else, or a malformed object, raises `MessageError` (from
`drivers.wire.channel_messages`). The fields: docs/protocol.md, "Events".
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from drivers.wire.channel_messages import MessageError
from drivers.wire.validation import first_error

EVENTS_VERSION = 1


class _Event(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    v: Literal[1] = EVENTS_VERSION


class Heartbeat(_Event):
    type: Literal["heartbeat"] = "heartbeat"
    t_us: int = Field(ge=0)
    """The sender's clock [µs]; the robot's is its `time.monotonic()`."""
    echo_us: int | None = Field(default=None, ge=0)
    """In the robot's answer: the `t_us` of the heartbeat it answers."""


class EStop(_Event):
    type: Literal["estop"] = "estop"


class Recover(_Event):
    """Recover every arm in a protective stop, as SIGUSR1 does on the robot PC."""

    type: Literal["recover"] = "recover"


class Home(_Event):
    """Every arm not in a protective stop returns to its home pose, while its pedal is held."""

    type: Literal["home"] = "home"


class Discard(_Event):
    """Drop the recording's episode being recorded (the next engaged stretch or trial is
    recorded anew), or, between episodes, the last one written."""

    type: Literal["discard"] = "discard"


class TrialCommand(_Event):
    """Start a trial of `task`, or end the one running with its outcome."""

    type: Literal["trial"] = "trial"
    action: Literal["start", "success", "fail", "abort"]
    task: str | None = Field(default=None, max_length=64)
    """The task of a trial to start."""
    operator: str = Field(default="", max_length=64)
    """Who operates, for the record."""


class Hello(_Event):
    type: Literal["hello"] = "hello"
    mode: str
    arms: list[str]
    role: Literal["operator", "viewer"]
    virtual_leader: bool = False
    """The robot is simulated: the viewer page may offer its virtual leader to an operator."""
    task: str | None = None
    """The robot's own task (a simulated bench run with `--task`), which trials are of."""


class ArmStatus(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    mode: str
    reason: str
    estops: int = Field(ge=0)
    q_rad: list[float] = Field(min_length=6, max_length=6)
    """The arm's measured joint angles [rad]: where the viewer's virtual leader starts."""


class TrialStatus(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    id: str
    task: str
    time_s: float = Field(ge=0)
    """The task timer [s]."""
    paused: bool
    """The timer waits for the arms an e-stop stopped to be engaged again."""
    estops: int = Field(ge=0)


class Status(_Event):
    type: Literal["status"] = "status"
    arms: dict[str, ArmStatus]
    trial: TrialStatus | None = None
    """The trial in progress, if any."""
    leader_delay_ms: float | None = None
    """How much later than the fastest recent delivery the operator's newest leader message
    arrived [ms]; None without an operator, or before its first."""


class Error(_Event):
    type: Literal["error"] = "error"
    text: str = Field(max_length=500)


Event = Annotated[
    Heartbeat | EStop | Recover | Home | Discard | TrialCommand | Hello | Status | Error,
    Field(discriminator="type"),
]
_EVENT: TypeAdapter[Event] = TypeAdapter(Event)


def decode_event(data: bytes | str) -> Event:
    """One event from the wire, or MessageError naming what is wrong."""
    try:
        return _EVENT.validate_json(data)
    except ValidationError as e:
        raise MessageError(f"bad event: {first_error(e, 'event')}") from None


def encode_event(event: Event) -> str:
    return event.model_dump_json()
