"""A simulated UR5e behind the `Arm` protocol: UR's speedj ramp, its F/T reading, residual joint
torques and an emulated protective stop, on one arm of the MuJoCo world.

The world steps physics; each step it calls `actuate` before the dynamics and `sense` after them
(before the next step's kinematics), so the wrench and the residual torques of a snapshot are the
forces that acted during the last step, and q, qd and the TCP pose are the state it ended in.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from controllers.robot_model import RobotModel
from controllers.vectors import XYZ
from drivers.base import ArmState, SafetyMode
from sim.mjcf import ArmNames
from sim.rotation import Quat, quat_conj, quat_mul, quat_rotate, rotvec_from_quat
from sim.scene_spec import ProtectiveStopLimits

HOLD_GAIN_1_S = 200.0
"""Position gain of the hold during a protective stop [1/s]: the servo's speed target is
gain · (q_hold − q), a joint stiffness of gain · kv (120 kN·m/rad on the shoulder), so the arm
stays where it stopped to within a milliradian against a 150 N push."""

_UP: XYZ = (0.0, 0.0, 1.0)
_NO_TORQUE = (0.0,) * 6


class MujocoArm:
    """One arm of the MuJoCo world, answering like a UR5e controller running a speedj program.

    speedj: every physics step the speed target moves toward the commanded speeds by at most
    accel · dt on the leading joint (the joint with the largest change), the others scaled so
    all joints arrive together, as UR ramps a joint move; the target is the velocity servos'
    set point and is held until the next command.

    Wrench: the flange sensor gives the force f and torque t the arm exerts on the gripper
    subtree (flange axes; hanging free, f holds up the subtree's weight w = −m·g·ẑ, ẑ the world
    z axis in flange axes). The external load at the TCP r is then F = −f − w and
    T = −t + r × f + (r − c) × w, with c the subtree's CoM (fixed in the flange frame: the
    fingers move symmetrically). The gripper's inertial forces are not compensated (nor are
    they on a real wrist sensor).

    Protective stop: after each step, a payload-compensated TCP force over the limit (before
    the `zero_ft` offset, which UR's safety system ignores too) or a residual joint torque over
    its limit stops the program, drops the speed target and holds the arm where it is until
    `recover`.
    """

    protective_stops: int
    """Protective stops since the world started; each stop counts once, however long it lasts."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        names: ArmNames,
        robot: RobotModel,
        limits: ProtectiveStopLimits,
        qfrc_contact: np.ndarray,
    ) -> None:
        """`qfrc_contact`: the world's generalised contact force [N·m or N], shape (nv,), which
        the world updates after each step's dynamics."""
        self.names = names
        self._data = data
        self._dt = model.opt.timestep
        joints = [model.joint(n).id for n in names.joints]
        dofs = _consecutive(model.jnt_dofadr[joints])
        actuators = _consecutive([model.actuator(n).id for n in names.actuators])
        # Views into MjData's buffers, made once: each attribute access costs a microsecond.
        self._q = data.qpos[_consecutive(model.jnt_qposadr[joints])]
        self._qd = data.qvel[dofs]
        self._ctrl = data.ctrl[actuators]
        self._contact_qfrc = qfrc_contact[dofs]
        force, torque = model.sensor(names.force_sensor), model.sensor(names.torque_sensor)
        if torque.adr[0] != force.adr[0] + 3:
            raise ValueError(f"{names.prefix}: torque sensor must follow the force sensor")
        self._ft = data.sensordata[force.adr[0] : force.adr[0] + 6]
        gripper = model.body(names.gripper_body).id
        self._gripper_quat = data.xquat[gripper]
        flange, tcp = model.site(names.flange_site).id, model.site(names.tcp_site).id
        self._flange_in_gripper: Quat = tuple(model.site_quat[flange].tolist())
        self._tcp_in_gripper: Quat = tuple(model.site_quat[tcp].tolist())
        self._tcp_pos = data.site_xpos[tcp]
        base = model.body(names.base_body).id
        self._base_pos: XYZ = tuple(model.body_pos[base].tolist())
        self._world_to_base: Quat = quat_conj(tuple(model.body_quat[base].tolist()))

        self._damping_ff = tuple(
            (1.0 + model.dof_damping[dofs] / model.actuator_gainprm[actuators, 0]).tolist()
        )
        """Set point per commanded speed: the servo also supplies what joint damping takes,
        so a held speed is reached without steady error, as UR's speed loop does."""
        self._weight_n, self._payload_com = _payload(model, names)
        self._tcp_offset: XYZ = (0.0, 0.0, robot.tool.tcp_offset_m)
        self._force_limit_n = limits.tool_force_n
        steps = max(1, round(limits.force_window_s / model.opt.timestep))
        self._force_window: collections.deque[float] = collections.deque(maxlen=steps)
        """The TCP force's norm in each step since the check (re)started, at most a window's
        worth [N]: a check just started averages over what it has."""
        self._force_sum = 0.0
        self._torque_limit_nm: tuple[float, ...] = tuple(
            limits.joint_torque_nm
            if limits.joint_torque_nm is not None
            else robot.column("torque_max_nm").tolist()
        )

        self.protective_stops = 0
        self._safety = SafetyMode.NORMAL
        self._speed = [0.0] * 6
        """The ramped speed target, the servos' set point [rad/s]."""
        self._target = [0.0] * 6
        """The commanded speeds the ramp heads for [rad/s]."""
        self._accel = 1.0
        self._ramping = False
        self._hold_q: np.ndarray | None = None
        self._ft_reading: Sequence[float] = (0.0,) * 6
        """The flange sensor's force and torque in the last step (flange axes)."""
        self._flange_quat: Quat = (1.0, 0.0, 0.0, 0.0)
        """The flange's orientation (world ← flange) when that reading was taken."""
        self._contact_torque: Sequence[float] = _NO_TORQUE
        """The contact part of qfrc_constraint on the arm's joints in the last step [N·m]."""
        self._ft_offset: list[float] = [0.0] * 6
        self._state: ArmState | None = None

    # -- the Arm protocol ---------------------------------------------------------------------

    def state(self) -> ArmState:
        """The snapshot of the last step (built on first request, then cached until the next)."""
        if self._state is None:
            self._state = self._snapshot()
        return self._state

    def speed_j(self, qd: np.ndarray, accel_rad_s2: float) -> None:
        """Ramp to `qd` [rad/s] at `accel_rad_s2` on the leading joint; ignored while stopped."""
        array = np.asarray(qd, dtype=np.float64)
        speeds = array.tolist()
        if array.shape != (6,) or not all(map(math.isfinite, speeds)):
            raise ValueError(f"{self.names.prefix}: qd must be 6 finite speeds, got {qd!r}")
        if not (math.isfinite(accel_rad_s2) and accel_rad_s2 > 0):
            raise ValueError(f"{self.names.prefix}: accel must be > 0 rad/s², got {accel_rad_s2}")
        if self._safety != SafetyMode.NORMAL:
            return
        self._target = speeds
        self._accel = accel_rad_s2
        self._ramping = True

    def stop(self, decel_rad_s2: float) -> None:
        """Decelerate to rest at `decel_rad_s2` (speedj to zero)."""
        self.speed_j(np.zeros(6), decel_rad_s2)

    async def recover(self) -> None:
        """Unlock a protective stop and restart the program with a zero speed target (at once:
        the 5 s UR waits before an unlock belongs to the wire-level emulator)."""
        self.release_protective_stop()

    def zero_ft(self) -> None:
        """Take the current wrench as the zero of later readings (UR's zero_ftsensor)."""
        self._ft_offset = self._base_wrench()
        self._state = None

    # -- the emulated controller's safety system ------------------------------------------------

    def protective_stop(self) -> None:
        """Stop and hold the arm as a protective stop does (the emulator's fault, or a client's
        `triggerProtectiveStop`); counted once however long it lasts."""
        if self._safety == SafetyMode.NORMAL:
            self._protective_stop()

    def release_protective_stop(self) -> None:
        """End a protective stop with a zero speed target. If the load is still over a limit,
        the next step trips again. Does nothing while running normally."""
        if self._safety == SafetyMode.NORMAL:
            return
        self._safety = SafetyMode.NORMAL
        self._hold_q = None
        self._restart_force_check()
        self._speed = [0.0] * 6
        self._target = [0.0] * 6
        self._ramping = False
        self._ctrl[:] = 0.0
        self._state = None

    # -- called by the world ------------------------------------------------------------------

    def reset(self, q: np.ndarray) -> None:
        """Put the arm at rest at `q` [rad] with no command. The caller runs mj_forward; the
        wrench and torques refresh with the next step."""
        self._restart_force_check()
        self._q[:] = q
        self._qd[:] = 0.0
        self._ctrl[:] = 0.0
        self._speed = [0.0] * 6
        self._target = [0.0] * 6
        self._ramping = False
        self._state = None

    def actuate(self) -> None:
        """Set the servos' speed targets for the coming step: the speedj ramp, or the hold."""
        if self._hold_q is not None:
            np.subtract(self._hold_q, self._q, out=self._ctrl)
            self._ctrl *= HOLD_GAIN_1_S
            return
        if not self._ramping:
            return
        # Plain floats: this runs every step while a command ramps (six numpy calls would
        # cost more than the arithmetic).
        deltas = [t - s for t, s in zip(self._target, self._speed, strict=True)]
        lead = max(map(abs, deltas))
        step = self._accel * self._dt
        if lead <= step:
            self._speed = list(self._target)
            self._ramping = False
        else:
            scale = step / lead
            self._speed = [s + d * scale for s, d in zip(self._speed, deltas, strict=True)]
        self._ctrl[:] = [s * f for s, f in zip(self._speed, self._damping_ff, strict=True)]

    def sense(self, touching: bool) -> None:
        """Take the wrist sensor's reading and the residual torques of the step just taken and
        trip a protective stop on them: the TCP force's norm averaged over the force window,
        a joint's residual torque as it is; `touching`: the world had contacts in that step
        (without, the residual torques are zero and need no work).

        Per step only the stop check runs, in plain floats (a numpy call costs microseconds
        when MuJoCo has just run through the caches); `state()` does the rest on request."""
        self._ft_reading = ft = self._ft.tolist()
        self._flange_quat = quat_mul(tuple(self._gripper_quat.tolist()), self._flange_in_gripper)
        up = quat_rotate(quat_conj(self._flange_quat), _UP)
        weight = self._weight_n
        fx, fy, fz = weight * up[0] - ft[0], weight * up[1] - ft[1], weight * up[2] - ft[2]
        window = self._force_window
        force = math.sqrt(fx * fx + fy * fy + fz * fz)
        self._force_sum += force - (window[0] if len(window) == window.maxlen else 0.0)
        window.append(force)
        tripped = self._force_sum > self._force_limit_n * len(window)
        if touching:
            self._contact_torque = torque = self._contact_qfrc.tolist()
            limits = zip(torque, self._torque_limit_nm, strict=True)
            tripped = tripped or any(abs(tau) > limit for tau, limit in limits)
        else:
            self._contact_torque = _NO_TORQUE
        self._state = None
        if tripped and self._safety == SafetyMode.NORMAL:
            self._protective_stop()

    # -- internals ----------------------------------------------------------------------------

    def _restart_force_check(self) -> None:
        """The safety system's force check starts afresh: its window forgets the past."""
        self._force_window.clear()
        self._force_sum = 0.0

    def _protective_stop(self) -> None:
        self._safety = SafetyMode.PROTECTIVE_STOP
        self.protective_stops += 1
        self._hold_q = self._q.copy()
        self._speed = [0.0] * 6
        self._target = [0.0] * 6
        self._ramping = False

    def _base_wrench(self) -> list[float]:
        """The last step's external wrench at the TCP in base axes, before the zero offset."""
        ft, weight = self._ft_reading, self._weight_n
        up = quat_rotate(quat_conj(self._flange_quat), _UP)
        load: XYZ = (-weight * up[0], -weight * up[1], -weight * up[2])
        force = (-ft[0] - load[0], -ft[1] - load[1], -ft[2] - load[2])
        lever = _sub(self._tcp_offset, self._payload_com)
        torque = _add(
            _add((-ft[3], -ft[4], -ft[5]), _cross(self._tcp_offset, ft[:3])), _cross(lever, load)
        )
        to_base = quat_mul(self._world_to_base, self._flange_quat)
        return [*quat_rotate(to_base, force), *quat_rotate(to_base, torque)]

    def _snapshot(self) -> ArmState:
        to_base = self._world_to_base
        tcp_quat = quat_mul(tuple(self._gripper_quat.tolist()), self._tcp_in_gripper)
        position = quat_rotate(to_base, _sub(tuple(self._tcp_pos.tolist()), self._base_pos))
        rotvec = rotvec_from_quat(quat_mul(to_base, tcp_quat))
        wrench = [
            w - offset for w, offset in zip(self._base_wrench(), self._ft_offset, strict=True)
        ]
        torque = [-tau for tau in self._contact_torque]
        # One read-only array, its rows the snapshot's fields: a numpy call per field would
        # cost more than all the arithmetic above.
        rows = np.array([self._q.tolist(), self._qd.tolist(), [*position, *rotvec], wrench, torque])
        rows.setflags(write=False)
        q, qd, pose, wrench_row, torque_row = rows
        return ArmState(
            q=q,
            qd=qd,
            tcp_pose=pose,
            wrench=wrench_row,
            joint_torque=torque_row,
            safety_mode=self._safety,
            program_running=self._safety == SafetyMode.NORMAL,
            timestamp_s=float(self._data.time),
        )


def _payload(model: mujoco.MjModel, names: ArmNames) -> tuple[float, XYZ]:
    """Weight [N] of the gripper subtree and its CoM in flange axes, from the flange [m]."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    body, site = model.body(names.gripper_body).id, model.site(names.flange_site).id
    rot = data.site_xmat[site].reshape(3, 3)
    com = rot.T @ (data.subtree_com[body] - data.site_xpos[site])
    weight_n = float(model.body_subtreemass[body] * np.linalg.norm(model.opt.gravity))
    return weight_n, tuple(com.tolist())


def _add(a: Sequence[float], b: Sequence[float]) -> XYZ:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a: Sequence[float], b: Sequence[float]) -> XYZ:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _cross(a: Sequence[float], b: Sequence[float]) -> XYZ:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _consecutive(addresses: Sequence[int] | np.ndarray) -> slice:
    """The slice covering `addresses`, which an arm's MJCF lays out one after another."""
    index = [int(a) for a in addresses]
    if index != list(range(index[0], index[0] + len(index))):
        raise ValueError(f"expected consecutive addresses, got {index}")
    return slice(index[0], index[-1] + 1)
