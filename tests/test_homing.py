"""`home`: the arm returns to its home pose through the guard, hold-to-run, at the home speed,
and the operator's leader takes over again once it is there and the pedal is up."""

from __future__ import annotations

import numpy as np

from controllers.guard import ArmMode
from drivers.base import SafetyMode
from sparkd.setup.config import Setup
from sparkd.timing.clock import SimClock
from sparkd.wiring.robot import build_sim
from tests.support.held_pedal import following_under_a_held_pedal, held_after_a_new_leader
from tests.support.leaders import FootLeader
from tests.support.recorder import Recorder

AWAY = np.array([0.4, -0.2, 0.0, 0.0, 0.0, 0.0])


async def test_an_arm_goes_home_only_while_its_pedal_is_held(setup: Setup) -> None:
    clock = SimClock()
    home = {m.name: np.array(m.home_q) for m in setup.scene.arms}
    feet = {name: FootLeader(q + AWAY, clock) for name, q in home.items()}
    daemon = build_sim(setup, clock, feet)  # type: ignore[arg-type]
    left, foot = daemon.controls["left"], feet["left"]
    rec = Recorder(daemon)
    daemon.start()
    await clock.run_until(0.1)
    foot.pedal = True  # the operator's leader takes the arm away from home
    await clock.run_until(3.0)
    assert np.abs(left.arm.state().q - (home["left"] + AWAY)).max() < 0.01
    foot.pedal = False
    await clock.run_until(3.5)
    assert daemon.home() == ["left", "right"]
    assert daemon.home() == []  # homing already
    await clock.run_until(3.6)
    assert left.snapshot.homing and left.snapshot.mode is ArmMode.IDLE
    held = left.arm.state().q
    await clock.run_until(4.6)  # pedal up: nothing moves
    assert np.abs(left.arm.state().q - held).max() < 1e-4
    foot.pedal = True
    await clock.run_until(5.1)  # half a second of the way home
    moved = left.arm.state().q
    assert 0.05 < np.abs(moved - held).max() < 0.3
    foot.pedal = False  # let go: it stops there
    await clock.run_until(6.0)
    stopped = left.arm.state().q
    await clock.run_until(7.0)
    assert np.abs(left.arm.state().q - stopped).max() < 1e-4 and left.snapshot.homing
    foot.pedal = True  # hold again: the rest of the way
    await clock.run_until(9.5)
    assert np.abs(left.arm.state().q - home["left"]).max() < 0.01
    # Never faster than the home speed: the guard caps every joint at it.
    speeds = [np.abs(out.qd).max() for t, out in rec.out["left"] if t > 3.5]
    assert max(speeds) <= setup.guard.home_speed_rad_s + 1e-9
    foot.pedal = False  # home and up: the operator's leader drives again
    await clock.run_until(10.0)
    assert not left.snapshot.homing
    foot.pedal = True
    await clock.run_until(13.0)
    assert np.abs(left.arm.state().q - (home["left"] + AWAY)).max() < 0.01
    # The right arm was home already: its leader took over again at once.
    assert not daemon.controls["right"].snapshot.homing
    await daemon.shutdown()


async def test_an_arm_in_a_protective_stop_does_not_home(setup: Setup) -> None:
    clock = SimClock()
    feet = {m.name: FootLeader(np.array(m.start_q_rad), clock) for m in setup.scene.arms}
    daemon = build_sim(setup, clock, feet)  # type: ignore[arg-type]
    daemon.start()
    daemon.controls["left"].arm.protective_stop()
    await clock.run_until(0.1)
    assert daemon.controls["left"].arm.state().safety_mode is SafetyMode.PROTECTIVE_STOP
    assert daemon.home() == ["right"]
    await clock.run_until(0.2)
    assert not daemon.controls["left"].snapshot.homing
    await daemon.shutdown()


async def test_home_asked_under_a_held_pedal_waits_for_a_release_and_a_press(setup: Setup) -> None:
    """A local `home` during a remote operator's hold: the arm stops where it is, and goes
    home only once that pedal has been released and pressed again."""
    home = {m.name: np.array(m.home_q) for m in setup.scene.arms}
    bench = await following_under_a_held_pedal(setup, home, AWAY)
    clock, daemon, left, foot = bench.clock, bench.daemon, bench.left, bench.foot
    assert daemon.home() == ["left", "right"]
    held = await held_after_a_new_leader(bench, setup.guard.stop_decel_rad_s2)
    assert left.snapshot.homing and left.snapshot.mode is ArmMode.IDLE
    foot.pedal = False
    await clock.run_until(5.1)
    assert np.abs(left.arm.state().q - held).max() < 1e-4
    foot.pedal = True  # a fresh press: the way home
    await clock.run_until(8.0)
    assert np.abs(left.arm.state().q - home["left"]).max() < 0.01
    await daemon.shutdown()
