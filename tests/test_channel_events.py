"""The events channel's JSON: every event round-trips, anything else is refused by name."""

from __future__ import annotations

import pytest

from drivers.wire.channel_events import (
    ArmStatus,
    EStop,
    Heartbeat,
    Hello,
    Status,
    TrialCommand,
    TrialStatus,
    decode_event,
    encode_event,
)
from drivers.wire.channel_messages import MessageError


@pytest.mark.parametrize(
    "event",
    [
        Heartbeat(t_us=12),
        Heartbeat(t_us=30, echo_us=12),
        EStop(),
        Hello(mode="remote-fgc", arms=["left", "right"], role="viewer", virtual_leader=True),
        Status(
            arms={"left": ArmStatus(mode="engaged", reason="", estops=2, q_rad=[0.1] * 6)},
            leader_delay_ms=1.5,
        ),
        TrialCommand(action="start", task="chess", operator="ada"),
        TrialCommand(action="abort"),
        Status(
            arms={}, trial=TrialStatus(id="ab12", task="chess", time_s=3.5, paused=True, estops=1)
        ),
    ],
)
def test_events_round_trip(event: object) -> None:
    assert decode_event(encode_event(event)) == event  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ("{", "bad event"),
        ('{"type": "launch"}', "does not match"),
        ('{"type": "estop", "v": 2}', "v"),
        ('{"type": "heartbeat", "t_us": -1}', "t_us"),
        ('{"type": "estop", "extra": 1}', "extra"),
        (b"\xff\xfe", "bad event"),
        ('{"type": "trial", "action": "win"}', "action"),
        ('{"type": "trial", "action": "start", "task": "' + "x" * 65 + '"}', "task"),
    ],
)
def test_bad_events_are_refused_by_name(data: str | bytes, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode_event(data)
