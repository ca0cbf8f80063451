"""Emulated UR5e controllers, one per loopback address, backed by one MuJoCo world.

Each address serves a real controller's ports (RTDE 30004, dashboard 29999, script 30003, the
Robotiq URCap 63352) and the test side channel (30099, `sim.fault_port`) on a 2 ms cycle. A
process of its own (`sparkd sim ur`): ur-rtde's constructors hold the GIL while they wait. The
cycle runs on the emulators' own runner (`sim.cycle`), not the product's loop and clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import math
import time
from collections.abc import Sequence

from controllers.robot_model import RobotModel
from drivers.base import SafetyMode
from sim.arm import MujocoArm
from sim.control_script import PLAYING, STOPPED, ControlScript, ScriptPort
from sim.cycle import Cycle, MonotonicTime, TimeSource
from sim.dashboard_server import POWER_ON, RUNNING, DashboardServer
from sim.fault_port import FaultPort
from sim.gripper import MujocoGripper
from sim.robotiq_server import RobotiqServer
from sim.rtde_server import RtdeServer, idle_state
from sim.scene_spec import SceneSpec
from sim.world import World

CYCLE_S = 0.002
"""The e-Series controller cycle (500 Hz)."""


class ArmController:
    """One arm's emulated controller on `host`: its state, program and servers."""

    def __init__(self, host: str, arm: MujocoArm, gripper: MujocoGripper, clock: TimeSource):
        self.host = host
        self.arm = arm
        self._clock = clock
        self._start = clock.now()
        self.state = idle_state(arm.state().q.tolist())
        self.state.values["runtime_state"] = STOPPED  # until ur-rtde uploads its program
        self.state.values["joint_torque"] = [0.0] * 6
        self.script = ControlScript(self.state, arm)
        self.refuse = False
        """Fault: never start an uploaded program."""
        self.safety: SafetyMode | None = None
        """Fault: the safety status the controller is held in (an emergency or safeguard stop,
        a violation, a fault), over the arm's own; None: the arm's own."""
        self.rtde = RtdeServer(self.state, host)
        self.dashboard = DashboardServer(self.script, host, self.now, arm.release_protective_stop)
        self.script_port = ScriptPort(self.script, host, self.startable)
        self.services = (
            self.rtde, self.dashboard, self.script_port, RobotiqServer(gripper, host),
            FaultPort(self, host),
        )  # fmt: skip

    def now(self) -> float:
        """Time since the controller started [s]."""
        return self._clock.now() - self._start

    def startable(self) -> bool:
        """Whether a program sent over the network would start now: a controller runs one
        only in remote control, with the arm powered and its brakes released, and in normal
        or reduced safety."""
        v = self.state.values
        return (
            not self.refuse
            and self.dashboard.remote
            and v["robot_mode"] == RUNNING
            and v["safety_mode"] in (SafetyMode.NORMAL, SafetyMode.REDUCED)
        )

    def begin_cycle(self, now: float, cycle_s: float) -> None:
        """Take the inputs that arrived by `now` (`time.perf_counter()`) and run the program's
        cycle (before physics); `cycle_s` is the cycle's nominal controller time [s]."""
        self.rtde.apply_inputs(now)
        self.script.cycle(cycle_s)

    def end_cycle(self, now: float, cycle_s: float) -> None:
        """Mirror the arm after physics into the controller state and stream it. The
        timestamp is the cycle's nominal time, as a real controller counts its cycles."""
        s, v = self.arm.state(), self.state.values
        if s.safety_mode != v["safety_mode"] and s.safety_mode == 3:
            self.script.protective_stop(cycle_s)
        safety = int(s.safety_mode if self.safety is None else self.safety)
        running = v["runtime_state"] == PLAYING
        powered = v["robot_mode"] >= POWER_ON  # type: ignore[operator]
        v.update(
            timestamp=cycle_s,
            actual_q=s.q.tolist(),
            actual_qd=s.qd.tolist(),
            target_q=s.q.tolist(),
            target_qd=s.qd.tolist(),
            actual_TCP_pose=s.tcp_pose.tolist(),
            actual_TCP_force=s.wrench.tolist(),
            joint_torque=s.joint_torque.tolist(),
            safety_mode=safety,
            safety_status_bits=1 << (safety - 1),
            robot_status_bits=(1 if powered else 0) | (2 if running else 0),
        )
        self.rtde.publish(now)

    def fault(self, command: str, argument: str) -> dict[str, object]:
        """One request of the fault port (`sim.fault_port` lists them)."""
        if command == "freeze":
            self.state.streaming = False
        elif command == "thaw":
            self.state.streaming = True
        elif command == "drop":
            return {"dropped": sum(p.drop() for p in (self.rtde, self.dashboard, self.script_port))}
        elif command == "pstop":
            self.arm.protective_stop()
        elif command == "refuse":
            self.refuse = argument == "on"
        elif command in ("local", "remote"):
            self.dashboard.remote = command == "remote"
        elif command == "play":
            if not argument:
                raise ValueError("play needs a program's name")
            self.script.play(self.now(), argument)
        elif command == "safety":
            self._hold_safety(argument)
        elif command == "latency":
            self.state.latency_s = float(argument) / 1000.0
        elif command == "stats":
            return self.stats()
        elif command == "applied":
            return {"applied": [[t, *qd] for t, qd in self.script.applied]}
        else:
            raise ValueError(f"unknown request {command!r}")
        return {}

    def _hold_safety(self, name: str) -> None:
        """The `safety NAME` request: hold the controller in UR's safety status NAME, as the
        pendant's emergency stop, a safeguard input or the safety system would; a stop ends the
        program, as on a real controller, and it stays ended when the status clears. NORMAL
        gives the arm back its own status (a protective stop is `pstop`'s)."""
        names = [m.name for m in SafetyMode if m is not SafetyMode.PROTECTIVE_STOP]
        if name not in names:
            raise ValueError(f"safety {name!r}: not one of {', '.join(names)}")
        held = SafetyMode[name]
        self.safety = None if held is SafetyMode.NORMAL else held
        if held not in (SafetyMode.NORMAL, SafetyMode.REDUCED):
            self.script.stop(self.now(), name.lower().replace("_", " "))
        # The dashboard answers at once; the next cycle mirrors the same.
        own = self.arm.state().safety_mode
        self.state.values["safety_mode"] = int(own if self.safety is None else self.safety)

    def stats(self) -> dict[str, object]:
        """The controller's ground truth for tests."""
        s, v = self.script, self.state.values
        return {
            "host": self.host,
            "cycles": s.cycles,
            "doubled": s.doubled,
            "doubled_examples": s.doubled_examples,
            "commands": {str(k): n for k, n in sorted(s.commands.items())},
            "runtime_state": v["runtime_state"],
            "remote": self.dashboard.remote,
            "robot_mode": v["robot_mode"],
            "program_stops": s.stops[-20:],
            "safety_mode": v["safety_mode"],
            "protective_stops": self.arm.protective_stops,
            "early_unlocks": self.dashboard.early_unlocks,
            "settings": s.settings,
            "q": v["actual_q"],
            "qd": v["actual_qd"],
            "packages_sent": self.rtde.packages_sent,
        }


async def serve(
    robot: RobotModel, scene: SceneSpec, hosts: Sequence[str], lifetime_s: float | None
) -> None:
    """Serve the controllers of `scene`'s arms, in mount order on `hosts`, for `lifetime_s`
    seconds (None: until cancelled); print each one's summary as a JSON line at the end. An
    OSError names an address that cannot be served."""
    if len(hosts) != len(scene.arms):
        names = ", ".join(m.name for m in scene.arms)
        raise ValueError(f"{len(hosts)} hosts for {len(scene.arms)} arms ({names})")
    world = World(robot, scene)
    clock = MonotonicTime()
    controllers = [
        ArmController(host, world.arms[m.name], world.grippers[m.name], clock)
        for host, m in zip(hosts, scene.arms, strict=True)
    ]
    for controller in controllers:
        for service in controller.services:
            try:
                await service.start()
            except OSError as e:
                raise OSError(
                    e.errno,
                    f"cannot serve {service.host}:{service.port} ({e.strerror}): is another "
                    "emulator running there?",
                ) from None
    steps = max(1, round(CYCLE_S / world.timestep_s))
    # Everything built so far (MuJoCo, pydantic, torch's imports) is permanent: a full garbage
    # collection walking it stalls for tens of milliseconds (docs/architecture.md, "The UR
    # controller emulator"), and a controller cycle must never stall like that.
    gc.freeze()

    def step(_: float) -> None:
        # The cycle's nominal time: its deadline's index, late or not (skipped ones counted).
        now, cycle_s = time.perf_counter(), cycle.deadline * CYCLE_S
        for c in controllers:
            c.begin_cycle(now, cycle_s)
        for _ in range(steps):
            world.step()
        for c in controllers:
            c.end_cycle(now, cycle_s)

    print("UR controllers on " + ", ".join(hosts), flush=True)
    cycle = Cycle(CYCLE_S, step)
    task = asyncio.create_task(cycle.run())
    try:
        await asyncio.sleep(math.inf if lifetime_s is None else lifetime_s)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        work, period = cycle.work_time.summary(1e6), cycle.period.summary(1e6)
        for controller in controllers:
            for service in controller.services:
                await service.close()
            print(json.dumps(controller.stats()), flush=True)
        print(json.dumps({"overruns": cycle.overruns, "work_us": work, "period_us": period}))
