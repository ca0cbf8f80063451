"""The daemon: the control loop over every arm's control path, the world loop of a simulated
bench, the services beside them, and an orderly stop that brings the arms to rest first."""

from __future__ import annotations

import asyncio
import gc
import logging
from collections.abc import Callable, Coroutine, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import Glove
from sparkd.control.arm_control import ArmControl
from sparkd.control.followers import Follower
from sparkd.control.haptics import Haptics
from sparkd.control.snapshot import ArmSnapshot
from sparkd.setup.config import ConfigError, Setup
from sparkd.timing.clock import Clock
from sparkd.timing.loop import Loop

if TYPE_CHECKING:
    from sim.world import World

Service = Callable[[], Coroutine[Any, Any, None]]
"""A coroutine function the daemon runs beside its loops (a serial link, a camera, a server)."""

log = logging.getLogger(__name__)


class ServiceFailed(RuntimeError):
    """A service failed, and the process stops (the daemon brings the arms to rest first)."""

    def __init__(self, cause: BaseException, after: str = "") -> None:
        """`after`: what was done about it, for the message."""
        named = isinstance(cause, ConfigError)  # its message names the setting already
        text = str(cause) if named else f"{type(cause).__name__}: {cause}"
        super().__init__(f"{text} ({after})" if after else text)
        self.cause = cause


class Daemon:
    """Runs the control loop over a set of arms, and the world loop when the arms are simulated."""

    def __init__(
        self,
        setup: Setup,
        clock: Clock,
        controls: dict[str, ArmControl],
        follower: Follower,
        world: World | None,
        gloves: dict[str, Glove] | None = None,
        services: Sequence[Service] = (),
        closers: Sequence[Service] = (),
    ) -> None:
        """`services`: coroutines that run beside the loops, such as the serial links;
        `closers`: what runs last at shutdown, once the arms are at rest (the UR links)."""
        self.setup = setup
        self.clock = clock
        self.controls = controls
        self.follower = follower
        self.world = world
        self.enabled = True
        self._at_rest = asyncio.Event()
        period = 1.0 / setup.control.rate_hz
        self.loops: list[Loop] = []
        if world is not None:
            self.loops.append(Loop("world", setup.scene.timestep_s, lambda _: world.step(), clock))
        self.control_loop = Loop("control", period, self._tick, clock)
        self.loops.append(self.control_loop)
        self.haptics = Haptics(controls, gloves, setup.glove.map) if gloves else None
        if self.haptics is not None:
            self.loops.append(Loop("haptics", self.haptics.period_s, self.haptics.tick, clock))
        self.services = services
        self.closers = closers
        self._tasks: list[asyncio.Task[None]] = []
        self.failure: BaseException | None = None
        """The first loop or service that failed (a server that could not start, a control
        tick that raised): the daemon stops the arms and `run` raises it."""
        self.failed = asyncio.Event()
        """Set when `failure` is."""
        self.run_ticks = 0
        """Control ticks until the run's end, before the shutdown's deceleration."""
        self.run_end: dict[str, ArmSnapshot] = {}
        """Each arm's snapshot at the run's end, before the shutdown's deceleration."""
        self._tick_hooks: list[Callable[[float], None]] = []
        self._stop_hooks: list[Callable[[], None]] = []
        self._follower_error = ""

    def _tick(self, now_s: float) -> None:
        """One control tick, top to bottom: read every arm, follow, guard and send each."""
        readings = {name: c.read(now_s) for name, c in self.controls.items()}
        inputs = {name: r.follow_input() for name, r in readings.items()}
        try:
            requests = self.follower.step(inputs, self.control_loop.period_s)
        except Exception as e:  # a failing controller must stop the arms, not the loop
            if str(e) != self._follower_error:
                log.error("follower failed (%s); stopping the arms", e)
            self._follower_error = str(e)
            requests = {name: np.full(6, np.nan) for name in self.controls}
        for name, control in self.controls.items():
            blend = self.follower.blend_ratio(name)
            control.command(now_s, readings[name], requests.get(name), self.enabled, blend)
        if not self.enabled and all(c.at_rest for c in self.controls.values()):
            self._at_rest.set()
        for hook in self._tick_hooks:
            hook(now_s)

    def add_loop(self, name: str, period_s: float, work: Callable[[float], None]) -> Loop:
        """Another periodic job on the daemon's clock (the status line, say)."""
        loop = Loop(name, period_s, work, self.clock)
        self.loops.append(loop)
        return loop

    def on_tick(self, hook: Callable[[float], None]) -> None:
        """Call `hook(now_s)` at the end of every control tick: it must take microseconds (the
        service manager's watchdog ping, say)."""
        self._tick_hooks.append(hook)

    def on_stop(self, hook: Callable[[], None]) -> None:
        """Call `hook()` when the shutdown begins, before the arms decelerate."""
        self._stop_hooks.append(hook)

    def add_service(self, service: Service) -> None:
        """Another coroutine to run beside the loops (a camera, say); before `start`."""
        self.services = [*self.services, service]

    def add_closer(self, close: Service) -> None:
        """Another coroutine to run last at shutdown, once the arms are at rest."""
        self.closers = [*self.closers, close]

    def start(self) -> None:
        """Start every loop as a task of the running event loop. What exists by now is frozen
        out of the garbage collector: a full collection walking torch's and MuJoCo's objects
        stalls the loop for tens of milliseconds."""
        gc.freeze()
        self._tasks = [asyncio.create_task(service()) for service in self.services]
        self._tasks += [
            asyncio.create_task(loop.run(), name=f"{loop.name} loop") for loop in self.loops
        ]
        for task in self._tasks:
            task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task[None]) -> None:
        """Any loop or service that ends with an exception fails the daemon: the arms are
        brought to rest and `run` raises (the process exits non-zero, for its service manager
        to restart it). A dead control loop can no longer stop the arms through the guard, so
        they are halted here at once."""
        if task.cancelled() or task.exception() is None:
            return
        if self.control_loop_dead:
            self.halt()
        if self.failure is not None:
            return
        self.failure = task.exception()
        trace = None if isinstance(self.failure, ConfigError) else self.failure  # a bug: show where
        log.error("%s failed, stopping: %s", task.get_name(), self.failure, exc_info=trace)
        self.failed.set()

    @property
    def control_loop_dead(self) -> bool:
        """The control loop's task has ended (it raised): nothing ticks the guards any more."""
        return any(t.done() and t.get_name() == "control loop" for t in self._tasks)

    def halt(self) -> None:
        """Command every arm to rest at the stop deceleration, past the guards."""
        for control in self.controls.values():
            control.halt(self.setup.guard.stop_decel_rad_s2)

    def request_recover(self, arm: str) -> asyncio.Task[None]:
        """Unlock `arm`'s protective stop; it moves again only after a new pedal press."""
        return asyncio.create_task(self.controls[arm].arm.recover(), name=f"recover-{arm}")

    def home(self) -> list[str]:
        """Every arm not in a protective stop takes the way home as its leader (hold-to-run:
        see `ArmControl.home`); the arms that started homing."""
        homes = {m.name: np.array(m.home_q) for m in self.setup.scene.arms}
        speed = self.setup.guard.home_speed_rad_s
        return [name for name, control in self.controls.items()
                if not control.snapshot.protective_stop
                and control.home(homes[name], speed, self.clock)]  # fmt: skip

    def recover_protective_stops(self) -> list[str]:
        """Recover every arm whose guard is in a protective stop, each moving again only after
        its pedal is released and pressed; the arms asked (the outcome is logged)."""
        stopped = [name for name, c in self.controls.items() if c.snapshot.protective_stop]
        for name in stopped:
            log.warning("%s: recovering from the protective stop", name)
            self.request_recover(name).add_done_callback(_recovered(name))
        return stopped

    @property
    def stop_time_s(self) -> float:
        """Longest time any stop can take: the top speed over the stop deceleration [s]."""
        g = self.setup.guard
        return max(g.speed_limit_rad_s) / g.stop_decel_rad_s2

    async def shutdown(self) -> None:
        """Decelerate every arm to rest through its guard, then stop the loops."""
        self.run_ticks = self.control_loop.ticks
        self.run_end = {name: c.snapshot for name, c in self.controls.items()}
        for hook in self._stop_hooks:
            hook()
        self.enabled = False
        if self.control_loop_dead:
            self.halt()  # the arms decelerate by themselves; the guards no longer tick
        margin = self.stop_time_s + 10 * self.control_loop.period_s
        # A dead control loop reports no rest: the ramp gets its whole time.
        await self.clock.run_for(margin, () if self.control_loop_dead else (self._at_rest,))
        self.halt()
        if self.haptics is not None:
            self.haptics.off()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        for close in self.closers:
            await close()

    async def run(self, duration_s: float | None, stop: asyncio.Event | None = None) -> None:
        """Run until `duration_s` has passed on the clock or `stop` is set, then shut down."""
        self.start()
        await self.clock.run_for(duration_s, (self.failed, *((stop,) if stop else ())))
        await self.shutdown()
        if self.failure is not None:
            raise ServiceFailed(self.failure, "the arms were stopped first") from self.failure


def _recovered(name: str) -> Callable[[asyncio.Task[None]], None]:
    def done(task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None:
            log.error("%s: recovery failed: %s", name, task.exception())
        elif not task.cancelled():
            log.warning("%s: recovered; release and press the pedal to move", name)

    return done
