"""The simulated bench with an operator's pedal held throughout: the scene of the tests that
hand an engaged arm a new leader (the way home, a replay) in the middle of a hold."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparkd.control.arm_control import ArmControl
from sparkd.control.daemon import Daemon
from sparkd.setup.config import Setup
from sparkd.timing.clock import SimClock
from sparkd.wiring.robot import build_sim
from tests.support.leaders import FootLeader


@dataclass
class HeldPedal:
    """The bench, its left arm following its operator under a pedal held since 0.1 s (the
    right arm's never pressed)."""

    clock: SimClock
    daemon: Daemon
    left: ArmControl
    foot: FootLeader
    """The left operator's leader: its pedal is pressed until a test lifts it."""
    speed_rad_s: float
    """The left arm's fastest joint speed at 3.1 s, while it follows [rad/s]."""


async def following_under_a_held_pedal(
    setup: Setup, start: dict[str, np.ndarray], away: np.ndarray
) -> HeldPedal:
    """Each arm's leader at `start` + `away`, the left one's pedal pressed at 0.1 s and held; at
    3 s the left arm is engaged and its operator moves half way back: at 3.1 s it is moving."""
    clock = SimClock()
    feet = {name: FootLeader(q + away, clock) for name, q in start.items()}
    daemon = build_sim(setup, clock, feet)  # type: ignore[arg-type]
    left, foot = daemon.controls["left"], feet["left"]
    daemon.start()
    await clock.run_until(0.1)
    foot.pedal = True
    await clock.run_until(3.0)
    assert left.snapshot.engaged
    foot.q = start["left"] + 0.5 * away
    await clock.run_until(3.1)
    speed = float(np.abs(left.arm.state().qd).max())
    assert left.snapshot.engaged and speed > 0.2
    return HeldPedal(clock, daemon, left, foot, speed)


async def held_after_a_new_leader(bench: HeldPedal, stop_decel_rad_s2: float) -> np.ndarray:
    """Where the left arm rests once handed a new leader at 3.1 s with the pedal still held: it
    slows to rest within the stop's distance (from 3.1 to 3.5 s), then holds still to 5 s."""
    asked = bench.left.arm.state().q
    await bench.clock.run_until(3.5)
    held = bench.left.arm.state().q
    stop_rad = bench.speed_rad_s**2 / (2 * stop_decel_rad_s2)
    assert np.abs(held - asked).max() < stop_rad + 0.01  # + the servo's lag
    await bench.clock.run_until(5.0)
    assert np.abs(bench.left.arm.state().q - held).max() < 1e-4
    assert bench.left.snapshot.reason.startswith("new leader: ")
    return held
