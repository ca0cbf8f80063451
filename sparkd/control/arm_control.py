"""The control path of one arm: leader sample and arm state in, guarded command out.

`ArmControl.command` is the only code that moves an arm: whatever the follower requests, the
guard's output is what is sent, and what is sent is what telemetry records and the tick's
`ArmSnapshot` publishes. `ArmControl.halt` is the only other command: it brings the arm to rest.
`ArmControl.lead` is the only way to change what the arm follows, and a change always waits for a
fresh press of the arm's pedal.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from controllers.gripper_map import GripperMap
from controllers.guard import ArmGuard, ArmMode, GuardInput, GuardOutput, SafetyStop
from controllers.leader_check import LeaderRange, sample_fault
from drivers.base import Arm, ArmState, Gripper, LeaderArm, LeaderSample, SafetyMode
from sparkd.control.followers import FollowInput
from sparkd.control.homing import HomingLeader
from sparkd.control.snapshot import ArmSnapshot
from sparkd.control.telemetry import STOPS, ArmTelemetry
from sparkd.timing.clock import Clock

log = logging.getLogger(__name__)

SAFETY_STOPS = {
    SafetyMode.PROTECTIVE_STOP: SafetyStop.PROTECTIVE_STOP,
    SafetyMode.RECOVERY: SafetyStop.RECOVERY,
    SafetyMode.SAFEGUARD_STOP: SafetyStop.SAFEGUARD_STOP,
    SafetyMode.SYSTEM_EMERGENCY_STOP: SafetyStop.SYSTEM_EMERGENCY_STOP,
    SafetyMode.ROBOT_EMERGENCY_STOP: SafetyStop.ROBOT_EMERGENCY_STOP,
    SafetyMode.VIOLATION: SafetyStop.VIOLATION,
    SafetyMode.FAULT: SafetyStop.FAULT,
}
"""The guard's stop for each UR safety status; normal and reduced have none (the arm moves)."""


@dataclass(frozen=True, slots=True)
class Reading:
    """What one arm's control path read at the start of a tick."""

    sample: LeaderSample | None
    state: ArmState
    age_s: float
    """Age of the leader sample [s]; infinite without one."""
    began: float
    """`time.perf_counter()` when the tick read it, for the sample-to-command time."""

    def follow_input(self) -> FollowInput:
        """The follower's input of this arm."""
        s, state = self.sample, self.state
        target, at = (None, 0.0) if s is None else (s.q, s.device_time_s)
        return FollowInput(target, at, self.age_s, state.q, state.joint_torque, state.wrench)


class ArmControl:
    """One follower arm with its leader, guard, gripper and telemetry.

    A tick is `read` (leader sample and arm state), then the daemon's follower turns every
    arm's reading into speed requests, then `command` (guard, send, gripper, telemetry).
    """

    def __init__(
        self,
        name: str,
        leader: LeaderArm,
        guard: ArmGuard,
        arm: Arm,
        gripper: Gripper,
        gripper_map: GripperMap,
        telemetry: ArmTelemetry,
        leader_range: LeaderRange,
    ) -> None:
        """`leader_range`: what a plausible sample of `leader` is (`controllers.leader_check`)."""
        self.name = name
        self._leader = leader
        self.guard = guard
        self.arm = arm
        self.gripper = gripper
        self.gripper_map = gripper_map
        self.telemetry = telemetry
        self.leader_range = leader_range
        self.bad_samples = 0
        """Leader samples dropped as implausible (out of range, bad times)."""
        self.good_samples = 0
        """Leader samples taken (each new one a tick saw, plausible)."""
        self._good: LeaderSample | None = None
        self._bad: LeaderSample | None = None
        self._bad_logged_s = -math.inf
        state = arm.state()
        self.snapshot = ArmSnapshot(
            mode=guard.mode, reason="", protective_stops=0, q_rad=state.q,
            tcp_pose=state.tcp_pose, wrench=state.wrench, blend_ratio=None, leader_bad_samples=0,
        )  # fmt: skip
        """The latest tick's outcome, for every reader off the control path."""

    def read(self, now_s: float) -> Reading:
        """The newest plausible leader sample and the arm state at host time `now_s` [s]; an
        implausible sample is counted and dropped, and the last good one ages instead."""
        began = time.perf_counter()
        sample = self._checked(self._leader.latest(), now_s)
        age_s = np.inf if sample is None else now_s - sample.host_time_s
        return Reading(sample, self.arm.state(), age_s, began)

    def _checked(self, sample: LeaderSample | None, now_s: float) -> LeaderSample | None:
        if sample is None or sample is self._good:
            return self._good
        if sample is self._bad:  # already counted; a source repeats its newest sample
            return self._good
        fault = sample_fault(self.leader_range, sample.q, sample.gripper, sample.host_time_s,
                             now_s)  # fmt: skip
        if not fault:
            self._good = sample
            self.good_samples += 1
            return sample
        self._bad = sample
        self.bad_samples += 1
        if now_s - self._bad_logged_s >= 1.0:  # at most a line a second for a flood
            log.warning("%s: dropped a leader sample (%d so far): %s", self.name,
                        self.bad_samples, fault)  # fmt: skip
            self._bad_logged_s = now_s
        return self._good

    def command(
        self,
        now_s: float,
        reading: Reading,
        qd_request: np.ndarray | None,
        enabled: bool = True,
        blend_ratio: float | None = None,
    ) -> GuardOutput:
        """Guard the follower's request, send what the guard allows, record it and publish the
        tick's snapshot (`blend_ratio`: the follower's M for this arm, where it has one)."""
        sample, state = reading.sample, reading.state
        homing = self._leader if isinstance(self._leader, HomingLeader) else None
        was = self.guard.mode
        out = self.guard.step(
            now_s,
            GuardInput(
                q=state.q,
                state_time_s=state.timestamp_s,
                safety_stop=SAFETY_STOPS.get(state.safety_mode),
                q_target=None if sample is None else sample.q,
                leader_age_s=reading.age_s,
                leader_ok=sample is not None and not sample.errors,
                pedal=sample is not None and sample.pedal,
                qd_request=qd_request,
                enabled=enabled,
                program_running=state.program_running,
                speed_cap_rad_s=None if homing is None else homing.speed_rad_s,
            ),
        )
        if out.mode is ArmMode.ALIGNING and was is not ArmMode.ALIGNING:
            self.arm.zero_ft()
        self.arm.speed_j(out.qd, out.accel_rad_s2)
        sent_age_s = reading.age_s + (time.perf_counter() - reading.began)
        if out.mode is ArmMode.ENGAGED and sample is not None:
            width = self.gripper_map.step(sample.gripper, now_s)
            if width is not None:
                p = self.gripper_map.params
                self.gripper.command(width, p.speed, p.force)
        changed = self.telemetry.record(state, sent_age_s, out)
        if homing is not None and homing.arrived and not (sample is not None and sample.pedal):
            # Home, pedal up: the operator's leader drives again after the next press.
            self.lead(homing.leader)
            homing = None
            log.warning("%s: home; the leader drives again once the pedal is pressed", self.name)
        if changed:
            self._log_change(out, enabled)
        self.snapshot = ArmSnapshot(
            mode=out.mode, reason=out.reason, protective_stops=self.guard.protective_stops,
            q_rad=state.q, tcp_pose=state.tcp_pose, wrench=state.wrench,
            blend_ratio=blend_ratio, leader_bad_samples=self.bad_samples,
            homing=homing is not None, time_s=now_s, qd_rad_s=state.qd, qd_sent_rad_s=out.qd,
            leader_q_rad=None if sample is None else sample.q,
            leader_gripper=None if sample is None else sample.gripper,
            pedal=sample is not None and sample.pedal,
        )  # fmt: skip
        return out

    def _log_change(self, out: GuardOutput, enabled: bool) -> None:
        """The log line of a change of the arm's mode or of the cause of its reason (a changed
        figure is none); a warning for a stop, but for the daemon's own (`enabled` false: a
        shutdown, say)."""
        level = logging.WARNING if out.mode in STOPS and enabled else logging.INFO
        why = f": {out.reason}" if out.reason else ""
        log.log(level, "%s: %s%s", self.name, out.mode.value, why, extra={"arm": self.name})

    @property
    def leader(self) -> LeaderArm:
        """What the arm follows; only `lead` changes it."""
        return self._leader

    def lead(self, leader: LeaderArm) -> None:
        """Make `leader` what the arm follows from the next tick. The arm holds until its pedal
        has been released and pressed again (`ArmGuard.new_leader`), whoever asks and whatever
        the pedal does meanwhile: a new leader never takes over a hold."""
        self._leader = leader
        self._good = self._bad = None
        self.guard.new_leader()

    def following(self) -> bool:
        """The arm follows its leader (the guard is engaged): what a stand-in leader advances on."""
        return self.guard.mode is ArmMode.ENGAGED

    def home(self, home_q: np.ndarray, speed_rad_s: float, clock: Clock) -> bool:
        """Take the way from where the arm is to `home_q` as the leader, hold-to-run: a fresh
        press of the operator's pedal (`lead`) engages it, and it moves only while the pedal
        is held; the operator's leader takes over again once the arm is home and the pedal is
        up. False if the arm is homing already."""
        if isinstance(self._leader, HomingLeader):
            return False
        self.lead(HomingLeader(self._leader, self.arm.state().q, home_q, speed_rad_s, clock,
                               self.following))  # fmt: skip
        log.warning("%s: homing: release the pedal, then hold it to move home", self.name)
        return True

    def halt(self, decel_rad_s2: float) -> None:
        """Command the arm to rest at `decel_rad_s2` by its own ramp, past the guard: the last
        command of a shutdown, and the only one left once the control loop has died."""
        self.arm.stop(decel_rad_s2)

    @property
    def at_rest(self) -> bool:
        """The last command sent was zero speed."""
        last = self.telemetry.last
        return last is None or not last.qd.any()
