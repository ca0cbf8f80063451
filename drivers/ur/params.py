"""Settings of the UR5e link: each arm's controller address, payload and TCP, and the worker's
timing. They sit in the setup's `[ur]` table (configs/lab.example.toml shows a real bench).
Also the link worker's exit codes, which the worker and its supervisor both read."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, IPvAnyAddress, model_validator

from controllers.bounds import bounded, positive
from controllers.vectors import vector

PORT = bounded(1, 65535)
"""A TCP port."""
Backoff = Annotated[float, positive(60.0, "s")]
"""A wait before restarting a dead link worker [s]."""

EXIT_OK, EXIT_REFUSED, EXIT_LOST, EXIT_PROGRAM_STOPPED, EXIT_FAILED = 0, 2, 3, 4, 5
"""Exit codes of a link worker: shut down as asked; the arm was not ready (the dashboard
pre-check refused, and the worker's last line on stderr says why); the link was lost; the
program stopped by itself; ur-rtde failed."""


class UrArmParams(BaseModel):
    """One arm's controller and what is mounted on its flange."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: IPvAnyAddress
    """The controller's address; RTDE 30004, dashboard 29999 and script 30003 are on it."""
    gripper_host: IPvAnyAddress | None = None
    """Where the Robotiq URCap socket listens; the controller's address when unset."""
    gripper_port: Annotated[int, PORT] = 63352
    payload_kg: Annotated[float, bounded(0.0, 5.0, "kg")] = 0.925
    """Mass on the flange [kg]: the 2F-85 with its coupling is 0.925 kg. The wrist wrench is
    only payload-compensated if this is right."""
    payload_cog_m: vector(3, bounded(-0.5, 0.5, "m")) = [0.0, 0.0, 0.058]
    """Its centre of gravity from the flange, in flange axes [m]."""
    tcp_pose: vector(6, bounded(-math.pi, math.pi, "m or rad")) = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]
    """TCP from the flange: x, y, z [m] and a rotation vector [rad]; 150 mm is the 2F-85's
    fingertip centre, as in configs/ur5e.toml."""
    torque_sign: Literal[1, -1] = 1
    """Multiplies `getJointTorques`: set -1 if the real arm reports the residual torque with
    the opposite sign of sparkd's convention (pressing down reads into the table)."""


class UrLinkParams(BaseModel):
    """The UR link workers' timing, the same for every arm."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    arms: dict[Literal["left", "right"], UrArmParams]
    frequency_hz: Annotated[float, bounded(125.0, 500.0, "Hz")] = 500.0
    """The worker's loop and the RTDE streams (e-Series: 500 Hz, CB3: 125 Hz)."""
    watchdog_hz: Annotated[float, bounded(10.0, 500.0, "Hz")] = 50.0
    """The RTDE watchdog: no command for 1/this seconds stops the program on the controller."""
    lost_link_s: Annotated[float, positive(1.0, "s")] = 0.02
    """A controller timestamp that has not advanced for this long is a lost link [s]."""
    command_timeout_s: Annotated[float, positive(0.5, "s")] = 0.05
    """A daemon command older than this is stale: the worker decelerates by itself [s]."""
    stop_decel_rad_s2: Annotated[float, bounded(1.0, 40.0, "rad/s²")] = 10.0
    """The worker's own stops [rad/s²] (stale commands, shutdown), bounded as the guard's."""
    construct_timeout_s: Annotated[float, positive(60.0, "s")] = 15.0
    """A worker not streaming this long after it started is hung and is killed [s]; ur-rtde's
    control constructor alone may wait 5 s for the program."""
    heartbeat_timeout_s: Annotated[float, positive(1.0, "s")] = 0.25
    """A streaming worker whose loop has not beaten for this long is hung and is killed [s]."""
    restart_backoff_s: tuple[Backoff, Backoff] = (0.5, 8.0)
    """First and longest wait before restarting a dead worker [s]; it doubles per failure."""
    unlock_wait_s: Annotated[float, bounded(5.0, 30.0, "s")] = 5.2
    """How long after a protective stop recovery unlocks it [s]: UR refuses before 5 s."""
    rt_priority: Annotated[int, bounded(-1, 99)] = -1
    """SCHED_FIFO priority ur-rtde gives the worker on an RT kernel (0 = its maximum, 90;
    Linux's range is 1 … 99); -1 leaves the scheduler alone."""

    @model_validator(mode="after")
    def _backoff_grows(self) -> UrLinkParams:
        first, longest = self.restart_backoff_s
        if first > longest:
            raise ValueError(f"restart_backoff_s = [{first:g}, {longest:g}]: the first wait "
                             f"must not exceed the longest, allowed [{first:g}, 60] s")  # fmt: skip
        return self
