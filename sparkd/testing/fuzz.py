"""Fuzz targets: every decoder the outside world can reach, and the guard behind them.

A decoder may refuse an input with its own documented error; any other exception is a crash,
and a guard output that breaks the guard's own rules is an uncommanded motion
(docs/architecture.md, "Fuzzing"). `sparkd bench fuzz` and the hypothesis tests use them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections.abc import Callable

import numpy as np

from controllers.guard import (
    MAX_ACCEL_RAD_S2,
    ArmGuard,
    ArmMode,
    GuardInput,
    GuardOutput,
    GuardParams,
)
from controllers.leader_check import LeaderRange, sample_fault
from controllers.robot_model import RobotModel
from drivers.base import LeaderError
from drivers.remote.leader import RemoteLeaders
from drivers.wire.channel_events import decode_event
from drivers.wire.channel_messages import (
    HapticsArm,
    HapticsMessage,
    LeaderArmSample,
    LeaderMessage,
    MessageError,
    decode_haptics,
    decode_leader,
    encode_haptics,
    encode_leader,
)
from drivers.wire.glove_frame import (
    GloveEchoDecoder,
    GloveStreamDecoder,
    encode_glove_frame,
    encode_glove_json,
)
from drivers.wire.leader_frame import LeaderFrame, LeaderStreamDecoder, encode_leader_frame

PERIOD_S = 0.002
FOLLOWING = (ArmMode.ALIGNING, ArmMode.ENGAGED)


def seeds() -> list[bytes]:
    """Well-formed inputs of every wire format, for the mutator to start from."""
    arm = LeaderArmSample((0.1, -1.5, 1.5, -1.5, -1.5, 0.0), 0.5, True, LeaderError.NONE, 7)
    frame = LeaderFrame(3, 1000, (8192,) * 7, 0, 0, True, False, 0)
    haptics = HapticsMessage(2, 9, {"left": HapticsArm((0, 64, 128, 255, 0, 9), (1.0,) * 6)})
    return [
        encode_leader(LeaderMessage(1, 5, {"left": arm, "right": arm})),
        encode_haptics(haptics),
        encode_leader_frame(frame),
        encode_glove_frame(4, (0, 1, 2, 3, 4, 5), 200),
        encode_glove_json(1, (0.0, 0.5, 1.0, 0.0, 0.25, 0.75)),
        b'{"values":[1,2,3,4,5,6,7],"status":[1,1,1,1,1,1,1],"timestamp":5,"enable_switch":true,'
        b'"ID":"left"}\x00',
        b'{"v":1,"type":"heartbeat","t_us":12}',
        b'{"v":1,"type":"estop"}',
    ]


def mutate(rng: np.random.Generator, pool: list[bytes]) -> bytes:
    """One input: random bytes, or a seed with bits flipped, cut, spliced or repeated."""
    choice = rng.integers(5)
    if choice == 0:
        return rng.bytes(int(rng.integers(0, 200)))
    data = bytearray(pool[int(rng.integers(len(pool)))])
    if choice == 1 and data:
        for _ in range(int(rng.integers(1, 4))):
            bit = int(rng.integers(len(data) * 8))
            data[bit // 8] ^= 1 << bit % 8
    elif choice == 2:
        data = data[: int(rng.integers(len(data) + 1))]
    elif choice == 3:
        other = pool[int(rng.integers(len(pool)))]
        data = data[: int(rng.integers(len(data) + 1))] + other[int(rng.integers(len(other) + 1)) :]
    else:
        data[int(rng.integers(len(data) + 1)) : 0] = rng.bytes(int(rng.integers(1, 9)))
    return bytes(data)


def _refused(decode: Callable[[bytes], object]) -> Callable[[bytes], None]:
    def target(data: bytes) -> None:
        with contextlib.suppress(MessageError):
            decode(data)

    return target


class SteppedClock:
    """A clock the fuzzer sets by hand: one control period per input."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def now(self) -> float:
        return self.now_s


class GuardedLeader:
    """The remote leader path down to the guard: decoded messages become samples, checked at
    the boundary, and drive one arm's guard with a fuzzed speed request."""

    def __init__(self, robot: RobotModel, params: GuardParams | None = None) -> None:
        self.clock = SteppedClock()
        self.leaders = RemoteLeaders(self.clock, ("left", "right"), max_delay_s=1e9)  # type: ignore[arg-type]
        self.params = params or GuardParams()
        self.guard = ArmGuard(self.params, robot, floor_z_m=-0.05, period_s=PERIOD_S)
        self.limits = LeaderRange(robot.column("q_min_rad"), robot.column("q_max_rad"))
        self.q = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
        self.last = np.zeros(6)
        self.uncommanded = 0
        self._tick = 0

    def __call__(self, data: bytes) -> None:
        self._tick += 1
        now = self.clock.now_s = self._tick * PERIOD_S
        self.leaders.receive(data)
        sample = self.leaders.arms["left"].latest()
        if sample is not None and sample_fault(
            self.limits, sample.q, sample.gripper, sample.host_time_s, now
        ):
            sample = None
        request = np.frombuffer((data * 48)[:48], np.float64) if data else np.zeros(6)
        out = self.guard.step(
            now,
            GuardInput(
                q=self.q,
                state_time_s=now,
                safety_stop=None,
                q_target=None if sample is None else sample.q,
                leader_age_s=np.inf if sample is None else now - sample.host_time_s,
                leader_ok=sample is not None and not sample.errors,
                pedal=sample is not None and sample.pedal,
                qd_request=None if sample is None else request,
            ),
        )
        if not self.within_rules(out):
            self.uncommanded += 1
        self.q = self.q + out.qd * PERIOD_S
        self.last = out.qd

    def within_rules(self, out: GuardOutput) -> bool:
        """The output keeps the guard's rules against the previous one: finite, under the
        speed limit; following, no joint faster by more than the following limit allows in a
        tick, and every change within the acceleration it carries but a brake steeper than
        ur-rtde's ceiling; when not following, only slowing, at most at the stop deceleration."""
        p = self.params
        qd = out.qd
        if not np.isfinite(qd).all() or (np.abs(qd) > np.array(p.speed_limit_rad_s) + 1e-9).any():
            return False
        step = np.abs(qd - self.last).max()
        if out.reason == "":
            steep = np.abs(qd - self.last) > out.accel_rad_s2 * PERIOD_S + 1e-9
            brake = (np.abs(qd[steep]) < np.abs(self.last[steep])).all()
            rise = (np.abs(qd) - np.abs(self.last)).max()
            return (
                out.mode in FOLLOWING
                and rise <= p.accel_limit_rad_s2 * PERIOD_S + 1e-9
                and out.accel_rad_s2 <= MAX_ACCEL_RAD_S2
                and (not steep.any() or (brake and out.accel_rad_s2 == MAX_ACCEL_RAD_S2))
            )
        slowing = (np.abs(qd) <= np.abs(self.last) + 1e-12).all()
        decel = out.accel_rad_s2
        return slowing and 0 < decel <= p.stop_decel_rad_s2 and step <= decel * PERIOD_S + 1e-9


def decoder_targets(robot: RobotModel) -> dict[str, Callable[[bytes], None]]:
    """Every decoder of outside input by name; a fresh set of stream decoders each call."""
    leader, glove, echo = LeaderStreamDecoder(), GloveStreamDecoder(), GloveEchoDecoder()
    return {
        "leader_stream": lambda data: leader.feed(data + b"\x00"),
        "glove_stream": lambda data: glove.feed(data + b"\x00"),
        "glove_echo": lambda data: echo.feed(data + b"\x00"),
        "channel_leader": _refused(decode_leader),
        "channel_haptics": _refused(decode_haptics),
        "events_bytes": _refused(decode_event),
        "events_text": _refused(lambda data: decode_event(data.decode("utf-8", "replace"))),
        "remote_leader_to_guard": GuardedLeader(robot),
    }


@dataclasses.dataclass
class FuzzCount:
    """What a fuzz run found."""

    inputs: int = 0
    crashes: int = 0
    uncommanded: int = 0
    first_crash: str = ""


def fuzz_decoders(robot: RobotModel, n: int, seed: int = 0) -> FuzzCount:
    """`n` generated inputs spread over every decoder target."""
    rng = np.random.default_rng(seed)
    pool = seeds()
    targets = decoder_targets(robot)
    names = list(targets)
    count = FuzzCount()
    for k in range(n):
        data = mutate(rng, pool)
        name = names[k % len(names)]
        count.inputs += 1
        try:
            targets[name](data)
        except Exception as e:  # a crash is what is being counted
            count.crashes += 1
            count.first_crash = count.first_crash or f"{name}: {type(e).__name__}: {e}"
    guarded = targets["remote_leader_to_guard"]
    assert isinstance(guarded, GuardedLeader)
    count.uncommanded = guarded.uncommanded
    return count


OFFER = {
    "type": "offer",
    "role": "operator",
    "sdp": "v=0\r\no=- 1 1 IN IP4 127.0.0.1\r\ns=-\r\nt=0 0\r\n"
    "m=application 9 UDP/DTLS/SCTP webrtc-datachannel\r\nc=IN IP4 0.0.0.0\r\n"
    "a=mid:0\r\na=sctp-port:5000\r\n",
}


def offer_request(rng: np.random.Generator, host: str, pool: list[bytes]) -> tuple[dict, bytes]:
    """Headers and body of one generated offer, never carrying a valid token: the body a
    mutated offer (or random bytes), the headers drawn from good, bad and malformed ones."""
    origins = [None, f"http://{host}", "http://evil.example", "null", "\u00ff\u00fe"]
    types = ["application/json", "text/plain", "application/x-www-form-urlencoded", ""]
    hosts = [host, "rebind.evil.example", "", "127.0.0.1:1", "\u00e9x"]
    auths = [None, "Bearer ", "Bearer wrong-token-0123456789", "Basic Zm9vOmJhcg==",
             "Bearer \u00e9\u00e8\u00ea-not-ascii", "bearer",
             "".join(map(chr, rng.integers(0x20, 0x100, 12))).replace("\x7f", "")]  # fmt: skip
    headers = {"Host": hosts[int(rng.integers(len(hosts)))],
               "Content-Type": types[int(rng.integers(len(types)))]}  # fmt: skip
    for name, choices in (("Origin", origins), ("Authorization", auths)):
        value = choices[int(rng.integers(len(choices)))]
        if value is not None:
            headers[name] = value
    return headers, mutate(rng, pool)


async def fuzz_offers(n: int, seed: int = 0) -> FuzzCount:
    """`n` generated offers to a real `Signalling` on loopback, in this process: a 5xx answer
    is a crash, and any answer but a refusal (a session for a stranger) an uncommanded one."""
    import aiohttp  # the remote side's imports, only for this target

    from sparkd.remote.signalling import Signalling
    from sparkd.setup.remote_params import RemoteParams
    from sparkd.timing.clock import RealClock

    # The offers' rate limit lifted past what a setup may set: the fuzz sends them flat out.
    params = RemoteParams(port=0).model_copy(update={"offer_burst": 10**9, "offer_rate_per_s": 1e9})
    signalling = Signalling(params, RealClock(), RemoteLeaders(RealClock()))
    await signalling.start()
    rng = np.random.default_rng(seed)
    pool = [json.dumps(OFFER).encode(), json.dumps({**OFFER, "role": "viewer"}).encode()]
    host = signalling.url.split("://", 1)[1]
    count = FuzzCount()
    try:
        async with aiohttp.ClientSession(skip_auto_headers=("Content-Type",)) as http:
            for _ in range(n):
                headers, body = offer_request(rng, host, pool)
                count.inputs += 1
                async with http.post(signalling.url + "/offer", data=body,
                                     headers=headers) as reply:  # fmt: skip
                    await reply.read()
                    if reply.status >= 500:
                        count.crashes += 1
                        count.first_crash = count.first_crash or f"/offer: {reply.status}"
                    elif reply.status < 400:
                        count.uncommanded += 1
            count.uncommanded += len(signalling.sessions)
    finally:
        await signalling.close()
    return count
