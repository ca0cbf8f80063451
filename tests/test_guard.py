"""The motion guard: limits hold for any input, and every stop decelerates to rest in time."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from controllers.guard import ArmGuard, ArmMode, GuardInput, GuardParams, SafetyStop
from controllers.kinematics import DHChain
from sparkd.cli import main as cli
from sparkd.setup.config import Setup
from tests.support.examples import examples

CONFIGS = Path(__file__).resolve().parent.parent / "configs"

PERIOD = 0.002
HOME = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])


def make_guard(setup: Setup, **overrides: object) -> ArmGuard:
    params = setup.guard.model_copy(update=overrides)
    return ArmGuard(params, setup.robot, floor_z_m=-0.05, period_s=PERIOD)


def inp(q=HOME, target=None, qd=None, pedal=True, age=0.0, t=0.0, **kw) -> GuardInput:
    target = q if target is None else target
    return GuardInput(
        q=np.asarray(q, float),
        state_time_s=t,
        safety_stop=kw.get("safety"),
        q_target=None if target is False else np.asarray(target, float),
        leader_age_s=age,
        leader_ok=kw.get("ok", True),
        pedal=pedal,
        qd_request=None if qd is False else np.zeros(6) if qd is None else np.asarray(qd, float),
        enabled=kw.get("enabled", True),
    )


def engage(guard: ArmGuard, q=HOME) -> float:
    """Arm the guard (pedal up), then press with the leader on the arm: engaged at once."""
    guard.step(0.0, inp(q, pedal=False))
    out = guard.step(PERIOD, inp(q, t=PERIOD))
    assert out.mode is ArmMode.ENGAGED
    return PERIOD


finite = st.floats(-1e3, 1e3, allow_nan=False)
anything = st.one_of(
    finite, st.floats(-50, 50), st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300])
)
vec = st.lists(finite, min_size=6, max_size=6)
wild_vec = st.lists(anything, min_size=6, max_size=6)
joint_q = st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6)
tick = st.fixed_dictionaries(
    {
        "q": st.one_of(joint_q, joint_q, joint_q, wild_vec),
        "target_delta": st.one_of(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6), wild_vec),
        "qd": wild_vec,
        "pedal": st.booleans(),
        "age": st.one_of(st.floats(0.0, 0.2), st.sampled_from([math.nan, math.inf])),
        "safety": st.one_of(st.none(), st.none(), st.sampled_from(SafetyStop)),
        "ok": st.booleans(),
        "frozen": st.booleans(),
    }
)


def assert_within_the_limits(params: GuardParams, out, last: np.ndarray) -> None:
    """One output against the last: finite, under the speed limit, no joint faster than the
    last by more than `accel_limit`·period, and its change bounded by the acceleration sent
    with it — following, at least `accel_limit` (more only when braking for the floor or a
    joint limit, at most 40; a brake steeper than 40 is sent at 40); slowing (a stop, or
    easing off a late leader), at most `stop_decel`, never speeding any joint up."""
    assert np.all(np.isfinite(out.qd))
    assert np.all(np.abs(out.qd) <= np.array(params.speed_limit_rad_s) + 1e-9)
    assert np.all(np.abs(out.qd) - np.abs(last) <= params.accel_limit_rad_s2 * PERIOD + 1e-9)
    step = np.abs(out.qd - last).max()
    if out.reason == "":  # following
        assert out.mode in FOLLOWING
        assert params.accel_limit_rad_s2 <= out.accel_rad_s2 <= 40.0
        steep = np.abs(out.qd - last) > out.accel_rad_s2 * PERIOD + 1e-9
        if steep.any():  # only a brake, only at the ceiling
            assert out.accel_rad_s2 == 40.0
            assert np.all(np.abs(out.qd[steep]) < np.abs(last[steep]))
    else:
        assert 0 < out.accel_rad_s2 <= params.stop_decel_rad_s2
        assert step <= out.accel_rad_s2 * PERIOD + 1e-9
        assert np.all(np.abs(out.qd) <= np.abs(last) + 1e-12)


FOLLOWING = (ArmMode.ALIGNING, ArmMode.ENGAGED)


@settings(max_examples=examples(150), deadline=None)
@given(ticks=st.lists(tick, min_size=1, max_size=80))
@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
def test_speed_and_acceleration_limits_hold_for_any_input(setup: Setup, ticks) -> None:
    guard = make_guard(setup)
    last = np.zeros(6)
    state_t = 0.0
    for k, tk in enumerate(ticks):
        q = np.array(tk["q"])
        state_t = state_t if tk["frozen"] else k * PERIOD  # a controller clock that may stall
        out = guard.step(
            k * PERIOD,
            inp(
                q,
                q + np.array(tk["target_delta"]),
                tk["qd"],
                tk["pedal"],
                tk["age"],
                t=state_t,
                safety=tk["safety"],
                ok=tk["ok"],
            ),
        )
        assert_within_the_limits(setup.guard, out, last)
        if not np.isfinite(q).all() or not np.isfinite(tk["qd"]).all():
            assert out.mode not in FOLLOWING or not out.qd.any() or out.reason
        last = out.qd


FLOOR_SLACK_M = 0.001
"""How far under the floor plane the closed loop may dip: the braking curve asks for its full
deceleration in its last micrometres, which one tick rounds off (docs/architecture.md)."""


@settings(max_examples=examples(60), deadline=None, derandomize=True)
@given(
    start=st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
    requests=st.lists(st.lists(st.floats(-4.0, 4.0), min_size=6, max_size=6), min_size=1,
                      max_size=5),
    hold_ticks=st.integers(20, 120),
)  # fmt: skip
def test_a_followed_arm_never_leaves_its_joint_envelope_nor_goes_under_the_floor(
    setup: Setup, start, requests, hold_ticks
) -> None:
    """Closed loop: the arm integrates whatever the guard sends. From any pose inside the
    margins and above the floor, no request drives a joint past its position limit or the
    TCP under the floor plane, and the brakes that keep it so never speed a joint up."""
    chain = DHChain(setup.robot)
    floor = -0.05
    q = HOME + np.array(start) * np.array([1.0, 0.3, 0.3, 1.0, 1.0, 1.0])
    assume(chain.tcp_position(q)[2] > floor + 0.01)
    guard = make_guard(setup)
    t = engage(guard, q)
    lower = setup.robot.column("q_min_rad")
    upper = setup.robot.column("q_max_rad")
    last = np.zeros(6)
    for request in requests:
        for _ in range(hold_ticks):
            t += PERIOD
            out = guard.step(t, inp(q, q, qd=request, t=t))
            assert_within_the_limits(setup.guard, out, last)  # braking included
            last = out.qd
            q = q + out.qd * PERIOD
            assert np.all(q >= lower) and np.all(q <= upper)
            assert chain.tcp_position(q)[2] >= floor - FLOOR_SLACK_M


STOPS = {
    "pedal up": {"pedal": False},
    "stale leader": {"age": 0.5},
    "no leader": {"target": False, "qd": False},
    "nan leader": {"target": [math.nan] * 6},
    "nan command": {"qd": [0.0, math.nan, 0.0, 0.0, 0.0, 0.0]},
    "encoder error": {"ok": False},
    **{stop.value.partition(":")[0]: {"safety": stop} for stop in SafetyStop},
    "disabled": {"enabled": False},
}


@pytest.mark.parametrize("cause", sorted(STOPS))
@settings(max_examples=examples(40), deadline=None)
@given(request=vec, spin_up=st.integers(1, 400))
def test_every_stop_decelerates_to_rest_in_time(setup: Setup, cause, request, spin_up) -> None:
    guard = make_guard(setup, joint_margin_rad=0.0, tcp_floor_below_table_m=10.0)
    t = engage(guard)
    for _ in range(spin_up):
        t += PERIOD
        out = guard.step(t, inp(HOME, qd=request, t=t))
    speed = np.abs(out.qd)
    decel = setup.guard.stop_decel_rad_s2
    ticks_to_rest = math.ceil(speed.max() / decel / PERIOD) + 1
    kw = dict(STOPS[cause])
    for k in range(ticks_to_rest):
        t += PERIOD
        out = guard.step(t, inp(HOME, t=t, **kw))
        assert out.mode is not ArmMode.ENGAGED
        assert np.all(np.abs(out.qd) <= speed + 1e-12), f"speed grew at tick {k}"
        speed = np.abs(out.qd)
    assert not np.any(out.qd), f"not at rest after {ticks_to_rest} ticks ({cause})"


def test_engaging_is_refused_when_the_leader_is_too_far(setup: Setup) -> None:
    guard = make_guard(setup)
    guard.step(0.0, inp(pedal=False))
    far = HOME + np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    out = guard.step(PERIOD, inp(target=far, qd=[0, 0, 5.0, 0, 0, 0], t=PERIOD))
    assert out.mode is ArmMode.REFUSED
    assert "elbow 1.00 > 0.80 rad" in out.reason
    assert not np.any(out.qd)
    # Moving the leader closer is not enough: the pedal must be pressed anew.
    out = guard.step(2 * PERIOD, inp(t=2 * PERIOD))
    assert out.mode is ArmMode.REFUSED
    guard.step(3 * PERIOD, inp(pedal=False, t=3 * PERIOD))
    assert guard.step(4 * PERIOD, inp(t=4 * PERIOD)).mode is ArmMode.ENGAGED


def test_a_pedal_held_since_start_does_not_engage(setup: Setup) -> None:
    guard = make_guard(setup)
    for k in range(10):
        out = guard.step(k * PERIOD, inp(t=k * PERIOD))
        assert out.mode is ArmMode.IDLE and "release the pedal" in out.reason


def test_soft_start_follows_at_the_alignment_speed_until_aligned(setup: Setup) -> None:
    guard = make_guard(setup)
    guard.step(0.0, inp(pedal=False))
    q = HOME.copy()
    target = HOME + np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    t = 0.0
    modes = []
    for _ in range(2000):
        t += PERIOD
        out = guard.step(t, inp(q, target, qd=20.0 * (target - q), t=t))
        modes.append(out.mode)
        if out.mode is ArmMode.ALIGNING:
            assert np.max(np.abs(out.qd)) <= setup.guard.align_speed_rad_s + 1e-12
        q = q + out.qd * PERIOD
        if out.mode is ArmMode.ENGAGED:
            break
    assert modes[0] is ArmMode.ALIGNING and modes[-1] is ArmMode.ENGAGED
    assert np.all(np.abs(target - q) <= setup.guard.align_tolerance_rad)
    # 0.45 rad at 0.3 rad/s after a ramp at 5 rad/s²: about 1.5 s.
    assert 1.4 < t < 1.7


def test_a_leader_jump_while_engaged_stops_the_arm(setup: Setup) -> None:
    guard = make_guard(setup)
    t = engage(guard)
    jump = HOME + np.array([0.0, 0.0, 0.0, 1.3, 0.0, 0.0])
    out = guard.step(t + PERIOD, inp(target=jump, qd=[0, 0, 0, 9, 0, 0], t=t + PERIOD))
    assert out.mode is ArmMode.STOPPED and "wrist_1" in out.reason


def test_joint_limit_margin_brakes_the_approach(setup: Setup) -> None:
    guard = make_guard(setup)
    q = HOME.copy()
    q[5] = setup.robot.joints[5].q_max_rad - setup.guard.joint_margin_rad - 0.001
    t = engage(guard, q)
    for _ in range(50):
        t += PERIOD
        out = guard.step(t, inp(q, qd=[0, 0, 0, 0, 0, 2.0], t=t))
    # √(2·a·d) with d = 1 mm and a = 5 rad/s²: 0.1 rad/s at most.
    assert 0.0 < out.qd[5] <= math.sqrt(2 * 5.0 * 0.001) + 1e-12
    t += PERIOD
    assert guard.step(t, inp(q, qd=[0, 0, 0, 0, 0, -2.0], t=t)).qd[5] < out.qd[5]


def test_tcp_floor_caps_the_downward_speed(setup: Setup) -> None:
    chain = DHChain(setup.robot)
    height = chain.tcp_position(HOME)[2] + 0.05
    guard = make_guard(setup)
    t = engage(guard)
    _, jac = chain.tcp_jacobian(HOME)
    down = -np.linalg.pinv(jac) @ np.array([0.0, 0.0, 1.0])
    for _ in range(400):
        t += PERIOD
        out = guard.step(t, inp(qd=down * 3.0, t=t))
    vz = jac[2] @ out.qd
    bound = -math.sqrt(2 * setup.guard.floor_decel_m_s2 * height)
    assert vz >= bound - 1e-9
    assert vz < 0.9 * bound  # it does move down, just not faster than it can stop


def test_frozen_arm_state_stops_the_arm(setup: Setup) -> None:
    guard = make_guard(setup)
    t = engage(guard)
    out = None
    for _ in range(20):
        t += PERIOD
        out = guard.step(t, inp(qd=[0.5] * 6, t=PERIOD))  # controller time stuck
    assert out is not None and out.mode is ArmMode.STOPPED and "arm state stale" in out.reason


def test_protective_stop_is_counted_once_and_needs_a_new_pedal_press(setup: Setup) -> None:
    guard = make_guard(setup)
    t = engage(guard)
    for _ in range(5):
        t += PERIOD
        out = guard.step(t, inp(t=t, safety=SafetyStop.PROTECTIVE_STOP))
        assert out.mode is ArmMode.PROTECTIVE_STOP
    assert guard.protective_stops == 1
    t += PERIOD
    out = guard.step(t, inp(t=t))  # recovered, pedal still held
    assert out.mode is ArmMode.IDLE and not np.any(out.qd)
    guard.step(t + PERIOD, inp(pedal=False, t=t + PERIOD))
    assert guard.step(t + 2 * PERIOD, inp(t=t + 2 * PERIOD)).mode is ArmMode.ENGAGED


def test_a_speed_limit_above_the_robots_is_rejected(setup: Setup) -> None:
    params = GuardParams(speed_limit_rad_s=[4.0] + [3.0] * 5)
    with pytest.raises(ValueError, match="shoulder_pan"):
        ArmGuard(params, setup.robot, 0.0, PERIOD)


def setting(low: float, high: float):
    """Values of one setting: mostly inside [low, high], sometimes anything at all."""
    return st.one_of(st.floats(low, high), st.floats(low, high), anything)


guard_settings = st.fixed_dictionaries(
    {
        "speed_limit_rad_s": st.lists(setting(0.01, math.pi), min_size=6, max_size=6),
        "accel_limit_rad_s2": setting(0.01, 40.0),
        "stop_decel_rad_s2": setting(1.0, 40.0),
        "align_speed_rad_s": setting(0.01, 1.0),
        "joint_margin_rad": setting(0.0, 0.5),
        "tcp_floor_below_table_m": setting(-0.3, 0.2),
        "floor_decel_m_s2": setting(0.1, 10.0),
        "leader_timeout_s": setting(0.001, 0.5),
        "state_timeout_s": setting(0.001, 0.1),
    }
)


@settings(max_examples=examples(60), deadline=None)
@given(values=guard_settings, ticks=st.lists(tick, min_size=1, max_size=40))
def test_any_guard_setting_that_loads_keeps_every_output_within_the_limits(
    setup: Setup, values: dict, ticks
) -> None:
    # Loaded as a setup loads it: the guard's own ranges, then the robot's joint speeds.
    try:
        params = Setup.model_validate(setup.model_dump() | {"guard": values}).guard
    except ValidationError as e:
        assert all("must be a finite number in" in err["msg"] or "joint's" in err["msg"]
                   for err in e.errors()), e  # fmt: skip
        return
    assert all(math.isfinite(v) for v in params.speed_limit_rad_s)
    guard = ArmGuard(params, setup.robot, floor_z_m=-params.tcp_floor_below_table_m,
                     period_s=PERIOD)  # fmt: skip
    physical = setup.robot.column("speed_max_rad_s")
    last = np.zeros(6)
    for k, tk in enumerate(ticks):
        q = np.array(tk["q"])
        out = guard.step(k * PERIOD, inp(q, q + np.array(tk["target_delta"]), tk["qd"],
                                         tk["pedal"], tk["age"], t=k * PERIOD))  # fmt: skip
        assert_within_the_limits(params, out, last)
        assert np.all(np.abs(out.qd) <= physical + 1e-9)
        assert 0 < out.accel_rad_s2 <= 40.0
        last = out.qd


@pytest.mark.parametrize(
    ("line", "field", "allowed"),
    [
        ("speed_limit_rad_s = [-3.0, 3, 3, 3, 3, 3]", "guard.speed_limit_rad_s[0]", "(0, 6.28319]"),
        ("speed_limit_rad_s = [nan, 3, 3, 3, 3, 3]", "guard.speed_limit_rad_s[0]", "(0, 6.28319]"),
        (
            "speed_limit_rad_s = [3, 3, 3, 3, 3, 6]",
            "guard.speed_limit_rad_s[5] = 6",
            "(0, 3.14159]",
        ),
        ("leader_timeout_s = inf", "guard.leader_timeout_s", "(0, 0.5] s"),
        ("tcp_floor_below_table_m = nan", "guard.tcp_floor_below_table_m", "[-0.3, 0.2] m"),
        ("stop_decel_rad_s2 = 0.0001", "guard.stop_decel_rad_s2", "[1, 40] rad/s²"),
        ("state_timeout_s = -1", "guard.state_timeout_s", "(0, 0.1] s"),
    ],
)
def test_sparkd_check_refuses_a_guard_setting_out_of_range_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], line: str, field: str, allowed: str
) -> None:
    for name in ("sim.toml", "ur5e.toml", "spark.toml"):
        shutil.copy(CONFIGS / name, tmp_path)
    config = tmp_path / "sim.toml"
    config.write_text(config.read_text() + f"\n[guard]\n{line}\n")
    assert cli.main(["check", str(config)]) == 2
    err = capsys.readouterr().err
    assert field in err and allowed in err, err


def test_a_late_leader_costs_speed_then_a_stop(setup: Setup) -> None:
    guard = make_guard(setup, joint_margin_rad=0.0, tcp_floor_below_table_m=10.0)
    t = engage(guard)
    for _ in range(400):  # up to speed
        t += PERIOD
        out = guard.step(t, inp(HOME, qd=[0.0, 0.0, 0.0, 0.0, 0.0, 1.0], t=t))
    assert out.qd[5] == pytest.approx(1.0)
    timeout = setup.guard.leader_timeout_s
    # Up to half the timeout nothing changes; beyond it the arm slows, harder the later.
    steps = []
    for age in (0.04, 0.052, 0.056, 0.099):
        t += PERIOD
        before = out.qd[5]
        out = guard.step(t, inp(HOME, qd=[0.0] * 5 + [1.0], age=age, t=t))
        assert out.mode is ArmMode.ENGAGED
        steps.append(before - out.qd[5])
    assert steps[0] == 0.0 and 0 < steps[1] < steps[2] < steps[3]  # full from 60 ms
    assert steps[3] <= setup.guard.stop_decel_rad_s2 * PERIOD + 1e-12
    # A fresh sample: following again at once, no pedal cycle.
    t += PERIOD
    slowed = out.qd[5]
    out = guard.step(t, inp(HOME, qd=[0.0] * 5 + [1.0], t=t))
    assert out.mode is ArmMode.ENGAGED and out.reason == "" and out.qd[5] > slowed
    # Past the timeout: a stop.
    t += PERIOD
    out = guard.step(t, inp(HOME, qd=[0.0] * 5 + [1.0], age=timeout + 0.001, t=t))
    assert out.mode is ArmMode.STOPPED and "leader stale" in out.reason


SAFETY_CAUSES = {
    SafetyStop.SAFEGUARD_STOP: "safeguard stop",
    SafetyStop.SYSTEM_EMERGENCY_STOP: "system emergency stop",
    SafetyStop.ROBOT_EMERGENCY_STOP: "robot emergency stop",
    SafetyStop.VIOLATION: "safety violation",
    SafetyStop.FAULT: "safety fault",
    SafetyStop.RECOVERY: "recovery mode",
}
"""Each safety stop of the arm's controller but the protective one, and the cause it shows."""


@pytest.mark.parametrize(("stop", "cause"), SAFETY_CAUSES.items(), ids=SAFETY_CAUSES.values())
def test_a_safety_stop_stops_the_arm_until_it_clears_and_the_pedal_is_pressed_anew(
    setup: Setup, stop: SafetyStop, cause: str
) -> None:
    guard = make_guard(setup, joint_margin_rad=0.0, tcp_floor_below_table_m=10.0)
    t = engage(guard)
    request = [0.0] * 5 + [1.0]
    for _ in range(400):  # up to speed
        t += PERIOD
        out = guard.step(t, inp(qd=request, t=t))
    assert out.qd[5] == pytest.approx(1.0)
    # 1 rad/s at the stop deceleration: at rest within 50 ticks.
    for _ in range(60):
        t += PERIOD
        out = guard.step(t, inp(qd=request, t=t, safety=stop))
        assert out.mode is ArmMode.STOPPED and out.reason.startswith(cause + ": ")
    assert not out.qd.any()
    # Released and pressed during the stop, then cleared with the pedal held: still nothing.
    for pedal, safety in ((False, stop), (True, stop), (True, None), (True, None)):
        t += PERIOD
        out = guard.step(t, inp(qd=request, pedal=pedal, t=t, safety=safety))
        assert out.mode is ArmMode.STOPPED and not out.qd.any()
    assert guard.protective_stops == 0  # counted only for the protective stop
    t += PERIOD
    assert guard.step(t, inp(qd=request, pedal=False, t=t)).mode is ArmMode.IDLE
    t += PERIOD
    out = guard.step(t, inp(qd=request, t=t))
    assert out.mode is ArmMode.ENGAGED and out.qd[5] > 0.0


def test_a_new_leader_holds_the_arm_until_the_pedal_is_released_and_pressed(
    setup: Setup,
) -> None:
    guard = make_guard(setup, joint_margin_rad=0.0, tcp_floor_below_table_m=10.0)
    t = engage(guard)
    request = [0.0] * 5 + [1.0]
    for _ in range(400):
        t += PERIOD
        out = guard.step(t, inp(qd=request, t=t))
    guard.new_leader()
    assert guard.mode is ArmMode.IDLE  # at once: a stand-in leader asks before the next tick
    speed = out.qd[5]
    for _ in range(200):  # the pedal held all along
        t += PERIOD
        out = guard.step(t, inp(qd=request, t=t))
        assert out.mode is ArmMode.IDLE and out.reason.startswith("new leader: ")
        assert out.qd[5] <= speed and speed - out.qd[5] <= 10.0 * PERIOD + 1e-12
        speed = out.qd[5]
    assert speed == 0.0
    t += PERIOD
    assert guard.step(t, inp(qd=request, pedal=False, t=t)).reason == "pedal up"
    t += PERIOD
    assert guard.step(t, inp(qd=request, t=t)).mode is ArmMode.ENGAGED
