"""The motion guard of one follower arm: the single gate between any controller and the arm.

Every tick it takes what the controller asks for and returns what may be sent: per-arm pedal,
soft start with a per-joint refusal table, speed and acceleration limits, joint-limit margins,
the TCP floor, stale-input watchdogs, non-finite rejection and the arm controller's own safety
stops. Any loss of trust (pedal up, stale or bad input, a safety stop, a new leader)
decelerates the arm to rest, and motion resumes only after the pedal has been released and
pressed again.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from controllers.bounds import bounded, positive
from controllers.joint_map import wrap_angle
from controllers.kinematics import DHChain
from controllers.limits import joint_envelope, rate_limit, scale_to_speed, tcp_floor
from controllers.robot_model import RobotModel

MAX_ACCEL_RAD_S2 = 40.0
"""The most acceleration a command may carry: ur-rtde refuses more."""
MAX_STOP_STEP_S = 0.1
"""The longest gap between ticks a stop decelerates over in one step [s]."""
MIN_EASE_RAD_S2 = 0.01
"""The gentlest easing off a late leader [rad/s²]; a command's acceleration must be > 0."""

Speeds = Annotated[
    list[Annotated[float, positive(2 * math.pi, "rad/s")]], Field(min_length=6, max_length=6)
]
Gaps = Annotated[
    list[Annotated[float, positive(math.pi, "rad")]], Field(min_length=6, max_length=6)
]


class GuardParams(BaseModel):
    """Limits and timeouts of the guard, the same for both arms. Every field is finite and
    bounded (`controllers.bounds`); `docs/architecture.md` gives the reason for each ceiling."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    speed_limit_rad_s: Speeds = [math.pi] * 6
    """Joint speed limit [rad/s]; at most the robot model's (checked against it on load)."""
    accel_limit_rad_s2: Annotated[float, positive(40.0, "rad/s²")] = 5.0
    """Joint acceleration limit while following [rad/s²]; ur-rtde refuses more than 40 (UR
    advice: stay under ~300°/s²)."""
    stop_decel_rad_s2: Annotated[float, bounded(1.0, 40.0, "rad/s²")] = 10.0
    """Deceleration of every stop [rad/s²] (ur-rtde's speedStop default); at least 1 rad/s²
    so that a stop from the top speed is over within π s."""
    align_speed_rad_s: Annotated[float, positive(1.0, "rad/s")] = 0.3
    """Speed cap of the soft start, until the arm has reached the leader [rad/s]."""
    home_speed_rad_s: Annotated[float, positive(1.0, "rad/s")] = 0.3
    """The fastest joint's speed on the way `home` [rad/s] (hold-to-run, below the align
    speed's ceiling)."""
    align_tolerance_rad: Annotated[float, positive(0.2, "rad")] = 0.05
    """Every joint this close to the leader ends the soft start [rad]."""
    engage_max_gap_rad: Gaps = [0.8, 0.8, 0.8, 1.2, 1.2, 1.5]
    """Per-joint gap above which engaging is refused and an engaged arm stops [rad]."""
    joint_margin_rad: Annotated[float, bounded(0.0, 0.5, "rad")] = 0.05
    """Distance kept from each joint's position limits [rad]."""
    tcp_floor_below_table_m: Annotated[float, bounded(-0.3, 0.2, "m")] = 0.05
    """The floor plane the TCP must stay above, this far below the table top [m]. Below the top
    so that fingertips can reach pieces on the table; contact forces are the protective stop's
    and the force controller's business. Negative puts the floor above the table."""
    floor_decel_m_s2: Annotated[float, bounded(0.1, 10.0, "m/s²")] = 2.0
    """Deceleration the floor allows the TCP for stopping above it [m/s²]."""
    leader_timeout_s: Annotated[float, positive(0.5, "s")] = 0.1
    """A leader sample older than this is stale and stops the arm [s]: three frame periods of
    the published 30 Hz firmware. From half of it on the arm already eases off (a late sample
    costs speed, not a stop), so a 1 kHz leader that goes silent has the arm at rest soon
    after the timeout."""
    state_timeout_s: Annotated[float, positive(0.1, "s")] = 0.02
    """An arm state whose controller time has not advanced for this long is stale [s]."""


PRESS_AGAIN = "release the pedal, then press it to engage"
"""The reason while an arm waits for a fresh press."""
NEW_LEADER = "new leader: release the pedal, then press it"
"""The reason while an arm waits for a fresh press after what leads it changed."""


class SafetyStop(enum.Enum):
    """A stop by the arm controller's own safety system: every UR safety status but normal and
    reduced (`drivers.base.SafetyMode`; reduced is normal operation under tighter limits, and
    the arm keeps moving). The value is the guard's reason, its cause before the colon."""

    PROTECTIVE_STOP = "protective stop: recover, then press the pedal"
    SAFEGUARD_STOP = "safeguard stop: reset the safeguard, then press the pedal"
    SYSTEM_EMERGENCY_STOP = "system emergency stop: release and reset it, then press the pedal"
    ROBOT_EMERGENCY_STOP = "robot emergency stop: release and reset it, then press the pedal"
    VIOLATION = "safety violation: clear it at the pendant, then press the pedal"
    FAULT = "safety fault: clear it at the pendant, then press the pedal"
    RECOVERY = "recovery mode: move the arm within its limits, then press the pedal"


class ArmMode(enum.Enum):
    """What the guard lets an arm do."""

    IDLE = "idle"
    """Not engaged: at rest or decelerating to rest."""
    REFUSED = "refused"
    """The pedal was pressed with the leader too far away; release it and move closer."""
    ALIGNING = "aligning"
    """Soft start: following at the alignment speed until every joint is within tolerance."""
    ENGAGED = "engaged"
    """Following the controller within the limits."""
    STOPPED = "stopped"
    """An input could not be trusted, or the arm's controller stopped it for safety (other
    than a protective stop): decelerating to rest, until the pedal is pressed again."""
    PROTECTIVE_STOP = "protective_stop"
    """The controller stopped the arm; it resumes after recovery and a new pedal press."""


@dataclass(frozen=True, slots=True)
class GuardInput:
    """Everything the guard looks at in one tick."""

    q: np.ndarray
    """Arm joint angles [rad]. Shape (6,)."""
    state_time_s: float
    """The arm controller's timestamp of `q` [s]."""
    safety_stop: SafetyStop | None
    """The arm's controller has stopped it for safety, and how; None in normal or reduced
    safety."""
    q_target: np.ndarray | None
    """The leader's angles in follower joint space [rad], None before any sample. Shape (6,)."""
    leader_age_s: float
    """Age of the leader sample [s]."""
    leader_ok: bool
    """The leader sample carries no error flag."""
    pedal: bool
    """The arm's enable pedal is pressed."""
    qd_request: np.ndarray | None
    """The controller's joint speed command [rad/s], None without a leader. Shape (6,)."""
    enabled: bool = True
    """The daemon allows motion; False while it shuts down."""
    program_running: bool = True
    """The arm's controller runs the program that executes speed commands; a program that
    stopped (watchdog, pendant, lost link) makes the arm wait for a new pedal press."""
    speed_cap_rad_s: float | None = None
    """A tighter cap on every joint's speed while following this tick [rad/s] (`home`)."""


@dataclass(frozen=True, slots=True)
class GuardOutput:
    """What the guard sends, and why."""

    qd: np.ndarray
    """Joint speeds to send [rad/s]. Shape (6,)."""
    accel_rad_s2: float
    """Acceleration to send with them: the largest joint change to `qd` over one tick, at
    least the following limit (or the stop's deceleration while stopping) and at most
    `MAX_ACCEL_RAD_S2`. Above the following limit only for a brake (a hard limit shrank a
    joint's speed); a brake steeper than the ceiling takes the arm more than a tick."""
    mode: ArmMode
    reason: str
    """Why the arm is not simply following (empty while engaged and unconstrained)."""
    gap_rad: float = 0.0
    """Largest joint gap between leader and arm while following [rad]; 0 otherwise."""


class ArmGuard:
    """The guard of one arm. `step` is called once per control tick of `period_s`."""

    def __init__(
        self,
        params: GuardParams,
        model: RobotModel,
        floor_z_m: float,
        period_s: float,
        chain: DHChain | None = None,
    ) -> None:
        """`chain`: the kinematics to use, shared with the follower to walk each arm once a
        tick (a new one when None)."""
        speed = np.array(params.speed_limit_rad_s)
        names = [j.name for j in model.joints]
        over = speed > model.column("speed_max_rad_s")
        if over.any():
            bad = ", ".join(n for n, o in zip(names, over, strict=True) if o)
            raise ValueError(f"guard speed_limit_rad_s exceeds the robot's limit for: {bad}")
        if not (math.isfinite(floor_z_m) and math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"guard floor {floor_z_m} m / period {period_s} s: not finite")
        self.params = params
        self.chain = DHChain(model) if chain is None else chain
        self.names = names
        self.floor_z_m = floor_z_m
        self.period_s = period_s
        self.speed_limit = speed
        self.align_cap = np.minimum(speed, params.align_speed_rad_s)
        self.max_gap = np.array(params.engage_max_gap_rad)
        self.lower = model.column("q_min_rad") + params.joint_margin_rad
        self.upper = model.column("q_max_rad") - params.joint_margin_rad
        self.mode = ArmMode.IDLE
        self.protective_stops = 0
        self._armed = False
        self._held = ""
        """Why the arm waits for a fresh press beyond the usual ("" for the usual)."""
        self._last_qd = np.zeros(6)
        self._last_state_time = -math.inf
        self._state_seen_at = -math.inf
        self._last_step_s = -math.inf
        self._dt = period_s
        """Time since the previous step [s], which a stop decelerates over."""

    def step(self, now_s: float, inp: GuardInput) -> GuardOutput:
        """The command to send this tick at host time `now_s` [s]."""
        # A loaded loop skips deadlines; a stop spread over the ticks that did come would be
        # slower than `stop_decel` in real time, so it decelerates over the time that passed.
        elapsed = now_s - self._last_step_s
        self._dt = min(max(elapsed, self.period_s / 2), MAX_STOP_STEP_S)
        self._last_step_s = now_s
        if inp.state_time_s != self._last_state_time:
            self._last_state_time, self._state_seen_at = inp.state_time_s, now_s
        if inp.safety_stop is SafetyStop.PROTECTIVE_STOP:
            if self.mode is not ArmMode.PROTECTIVE_STOP:
                self.protective_stops += 1
            return self._stop(ArmMode.PROTECTIVE_STOP, inp.safety_stop.value)
        if self.mode is ArmMode.PROTECTIVE_STOP:
            self.mode = ArmMode.IDLE
        if inp.safety_stop is not None:
            return self._stop(ArmMode.STOPPED, inp.safety_stop.value)
        fault = self._fault(now_s, inp)
        if fault:
            self._armed = False
            active = self.mode in (ArmMode.ALIGNING, ArmMode.ENGAGED, ArmMode.STOPPED)
            return self._stop(ArmMode.STOPPED if active else self.mode, fault)
        if not inp.pedal:
            self._armed, self._held = True, ""
            return self._stop(ArmMode.IDLE, "pedal up")
        if not self._armed:
            return self._stop(self.mode, self._held or PRESS_AGAIN)
        assert inp.q_target is not None and inp.qd_request is not None
        gap = np.abs(wrap_angle(inp.q_target - inp.q))
        too_far = gap > self.max_gap
        if self.mode not in (ArmMode.ALIGNING, ArmMode.ENGAGED):
            if too_far.any():
                return self._stop(ArmMode.REFUSED, "refused: " + self._gap_text(gap, too_far))
            self.mode = ArmMode.ALIGNING
        elif too_far.any():
            return self._stop(ArmMode.STOPPED, "leader jumped: " + self._gap_text(gap, too_far))
        if self.mode is ArmMode.ALIGNING and (gap <= self.params.align_tolerance_rad).all():
            self.mode = ArmMode.ENGAGED
        half = self.params.leader_timeout_s / 2
        if inp.leader_age_s > half:  # easing off: harder the later, in full from 3/5 of it
            share = min((inp.leader_age_s - half) / (half / 5), 1.0)
            reason = f"leader late by {inp.leader_age_s:.3f} s"
            return self._decelerate(self.mode, reason, share * self.params.stop_decel_rad_s2)
        cap = self.align_cap if self.mode is ArmMode.ALIGNING else self.speed_limit
        if inp.speed_cap_rad_s is not None:
            cap = np.minimum(cap, inp.speed_cap_rad_s)
        return self._follow(inp, cap, float(gap.max()))

    def new_leader(self) -> None:
        """What leads the arm changed (the operator, the way home, a replay): it holds, an
        engaged or aligning arm decelerating to rest in IDLE, until the pedal has been released
        and pressed again. Hold-to-run is a fresh press on what the arm will follow."""
        self._armed, self._held = False, NEW_LEADER
        if self.mode in (ArmMode.ALIGNING, ArmMode.ENGAGED):
            self.mode = ArmMode.IDLE

    def _fault(self, now_s: float, inp: GuardInput) -> str:
        if not inp.enabled:
            return "motion disabled by the daemon"
        if not np.isfinite(inp.q).all():
            return "arm state is not finite"
        if not inp.program_running:
            return "arm program not running"
        if now_s - self._state_seen_at > self.params.state_timeout_s:
            return f"arm state stale for {now_s - self._state_seen_at:.3f} s"
        if inp.q_target is None or inp.qd_request is None:
            return "no leader sample"
        if inp.leader_age_s > self.params.leader_timeout_s:
            return f"leader stale for {inp.leader_age_s:.3f} s"
        if not inp.leader_ok:
            return "leader reports an encoder error"
        if not (np.isfinite(inp.q_target).all() and np.isfinite(inp.qd_request).all()):
            return "leader or controller output is not finite"
        return ""

    def _gap_text(self, gap: np.ndarray, too_far: np.ndarray) -> str:
        parts = [
            f"{self.names[i]} {gap[i]:.2f} > {self.max_gap[i]:.2f} rad"
            for i in np.flatnonzero(too_far)
        ]
        return "gap too large: " + ", ".join(parts)

    def _follow(self, inp: GuardInput, cap: np.ndarray, gap_rad: float) -> GuardOutput:
        p = self.params
        assert inp.qd_request is not None
        qd = rate_limit(scale_to_speed(inp.qd_request, cap), self._last_qd,
                        p.accel_limit_rad_s2 * self.period_s)  # fmt: skip
        # The hard limits bind what is sent, after the ramp: applied before it, a ramp that
        # lagged a changing request carried the arm through the floor (0.2 m under it, found
        # by the closed-loop property test). Each only shrinks joint speeds, so what one
        # ensured the next keeps, and nothing rises by more than the ramp's step. Braking for
        # them may take more than the following acceleration; the arm is told.
        qd = joint_envelope(qd, inp.q, self.lower, self.upper, p.accel_limit_rad_s2)
        tcp, jac = self.chain.tcp_jacobian(inp.q)
        qd = tcp_floor(qd, float(tcp[2]), jac[2], self.floor_z_m, p.floor_decel_m_s2)
        qd = scale_to_speed(qd, cap)  # a cap under the last command (a soft start while moving)
        if not np.isfinite(qd).all():  # defence in depth: the inputs were checked already
            return self._stop(ArmMode.STOPPED, "guard output not finite")
        step = float(np.abs(qd - self._last_qd).max())
        accel = min(max(p.accel_limit_rad_s2, step / self.period_s), MAX_ACCEL_RAD_S2)
        self._last_qd = qd
        return GuardOutput(qd.copy(), accel, self.mode, "", gap_rad)

    def _stop(self, mode: ArmMode, reason: str) -> GuardOutput:
        if mode is not ArmMode.IDLE:
            self._armed = False
        return self._decelerate(mode, reason)

    def _decelerate(
        self, mode: ArmMode, reason: str, decel_rad_s2: float | None = None
    ) -> GuardOutput:
        """One tick of slowing to rest in `mode` at `decel_rad_s2` (None: the stop
        deceleration): a stop, or easing off while engaged (the arm follows again as soon as
        the leader is fresh)."""
        self.mode = mode
        stop = self.params.stop_decel_rad_s2
        decel = stop if decel_rad_s2 is None else min(max(decel_rad_s2, MIN_EASE_RAD_S2), stop)
        qd = rate_limit(np.zeros(6), self._last_qd, decel * self._dt)
        self._last_qd = qd
        return GuardOutput(qd.copy(), decel, mode, reason)
