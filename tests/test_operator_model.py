"""The simulated operator on its own, against a scripted stand-in for its senses (named so: the
study's tests drive it through the real daemon): it turns back a tactile reaction time after
the glove buzzes, lifts the pedal on a protective stop while the other hand keeps still, and
engages again after the unlock; the link is seeded; every parameter has its source."""

from __future__ import annotations

import re

import numpy as np
import pytest

from controllers.force.kinematics import base_transform
from controllers.kinematics import DHChain
from sim.link_model import DelayLine
from sim.operator_model import ArmSeen, History, Phase, SimulatedOperator
from sim.operator_params import Link
from sim.operator_plans import Stage
from sparkd.setup.config import OPERATOR, Setup, load_operator

STEP_S = 0.002


class ScriptedSenses:
    """A stand-in for the operator's senses (not the daemon): each arm follows the hand
    perfectly, the glove buzzes from `buzz_s`, and `stopped` holds the arms that are in a
    protective stop; an arm is held up at `surface_z_m` where that is set, its tip hidden from
    view where `hidden`."""

    def __init__(self, operator: SimulatedOperator, buzz_s: float = float("inf")) -> None:
        self.operator, self.buzz_s = operator, buzz_s
        self.stopped: set[str] = set()
        self.engaged: dict[str, bool] = {}
        self.surface_z_m = -float("inf")
        self.hidden = False

    def seen(self, arm: str, t_s: float) -> ArmSeen | None:
        hand = self.operator.hands[arm]
        tcp = hand.commanded.at(t_s)
        if tcp is None:
            return None
        engaged = self.engaged.get(arm, hand.pedal) and arm not in self.stopped
        q = hand.segment.at(t_s)
        tcp = np.array([tcp[0], tcp[1], max(tcp[2], self.surface_z_m)])
        return ArmSeen(stopped=arm in self.stopped, engaged=engaged, tcp_m=tcp, q_rad=q,
                       tip_shown=not self.hidden)  # fmt: skip

    def felt(self, arm: str, t_s: float) -> float | None:
        return 1.0 if t_s >= self.buzz_s else 0.0

    def prop_height_m(self, prop: int) -> float:
        return 1.0


def _operator(setup: Setup, plan: dict[str, list[Stage]]) -> SimulatedOperator:
    mounts = {m.name: (base_transform(m.base_pos_m, m.base_yaw_rad), np.array(m.start_q_rad))
              for m in setup.scene.arms}  # fmt: skip
    limits = (setup.robot.column("q_min_rad"), setup.robot.column("q_max_rad"))
    return SimulatedOperator(plan, DHChain(setup.robot), mounts, load_operator(), True, 3, limits)


def _down(setup: Setup, arm: str, drop_m: float) -> list[Stage]:
    """One judged approach `drop_m` straight down from where `arm`'s TCP starts."""
    mount = next(m for m in setup.scene.arms if m.name == arm)
    base = base_transform(mount.base_pos_m, mount.base_yaw_rad)
    tcp = base @ np.append(DHChain(setup.robot).tcp_position(np.array(mount.start_q_rad)), 1)
    x, y, z = tcp[:3]
    return [Stage("descend", (x, y, z - drop_m), 0.0, judged=True)]


def test_a_buzz_turns_the_hand_back_one_tactile_reaction_time_later(setup: Setup) -> None:
    operator = _operator(setup, {"left": _down(setup, "left", 0.15), "right": []})
    senses = ScriptedSenses(operator)
    hand, t = operator.hands["left"], 0.0
    while hand.segment.approach_s == float("inf") or t < hand.segment.approach_s + 0.3:
        operator.step(t, senses)
        t += STEP_S
    senses.buzz_s = t  # in the homing stretch, the hand still going down
    reaction = load_operator().perception.tactile_reaction_s
    z = []
    while hand.contacts == 0:
        operator.step(t, senses)
        z.append(hand.commanded.at(t)[2])
        t += STEP_S
    assert t - STEP_S - senses.buzz_s == pytest.approx(reaction, abs=1.5 * STEP_S)
    assert z[-1] < z[0]  # it went on down until then …
    for _ in range(200):
        operator.step(t, senses)
        t += STEP_S
    assert hand.commanded.at(t)[2] > z[-1]  # … and backed off after


@pytest.mark.parametrize("hidden", [False, True])
def test_the_arm_seen_held_up_reads_as_contact_unless_its_tip_is_hidden(
    setup: Setup, hidden: bool
) -> None:
    """Without a glove only the view tells of contact: behind the other arm, a piece or a
    wall (`tip_shown` False) the hand pushes on to the end of its approach."""
    operator = _operator(setup, {"left": _down(setup, "left", 0.15), "right": []})
    senses = ScriptedSenses(operator)
    hand, t = operator.hands["left"], 0.0
    while hand.segment.approach_s == float("inf") or t < hand.segment.approach_s:
        operator.step(t, senses)
        t += STEP_S
    senses.surface_z_m = hand.commanded.at(t)[2] - 0.002  # the homing ends 2 mm on
    senses.hidden = hidden
    end = hand.segment.end_s
    while t < end and hand.contacts == 0:
        operator.step(t, senses)
        t += STEP_S
    assert hand.contacts == (0 if hidden else 1)


def test_a_stop_lifts_the_pedal_the_other_hand_waits_and_the_unlock_engages_again(
    setup: Setup,
) -> None:
    plan = {"left": _down(setup, "left", 0.15), "right": _down(setup, "right", 0.15)}
    operator = _operator(setup, plan)
    senses = ScriptedSenses(operator)
    left, right = operator.hands["left"], operator.hands["right"]
    t = 0.0
    while t < 2.0:
        operator.step(t, senses)
        t += STEP_S
    assert left.phase is right.phase is Phase.WORKING and left.pedal
    senses.stopped = {"left"}
    senses.engaged["left"] = False
    seeing = load_operator().perception.visual_reaction_s
    for _ in range(round((seeing + 0.1) / STEP_S)):
        operator.step(t, senses)
        t += STEP_S
    assert left.phase is Phase.STOPPED and not left.pedal
    held = operator.step(t, senses)["right"].q
    for _ in range(100):
        t += STEP_S
        assert np.array_equal(operator.step(t, senses)["right"].q, held)
    senses.stopped = set()
    while not left.pedal:
        operator.step(t, senses)
        t += STEP_S
    assert left.phase is Phase.ENGAGING and right.held_since is not None
    senses.engaged["left"] = True
    for _ in range(round((seeing + 0.1) / STEP_S)):
        operator.step(t, senses)
        t += STEP_S
    assert left.phase is Phase.WORKING and left.retries == 1
    assert not np.array_equal(operator.step(t, senses)["right"].q, held)  # moving again


def test_history_gives_the_newest_value_at_or_before_a_time() -> None:
    history: History[int] = History(keep_s=1.0)
    assert history.at(5.0) is None
    for k in range(1000):
        history.add(k * 0.01, k)
    assert history.at(9.5) == 950 and history.at(9.505) == 950 and history.at(20.0) == 999
    assert history.at(0.5) is None  # older than the kept second: gone


def test_the_link_is_seeded_and_keeps_to_its_profile() -> None:
    link = Link(delay_s=0.012, jitter_s=0.004, loss=0.05)

    def arrivals(seed: int) -> list[tuple[float, int]]:
        line: DelayLine[int] = DelayLine(link, np.random.default_rng(seed))
        for k in range(2000):
            line.send(k * 0.002, k)
        return list(line.arrived(10.0))

    first = arrivals(1)
    assert first == arrivals(1) and first != arrivals(2)
    delays = [arrival - k * 0.002 for arrival, k in first]
    assert min(delays) >= 0.008 - 1e-12 and max(delays) <= 0.016 + 1e-12
    assert 0.03 < 1 - len(first) / 2000 < 0.07  # 5 % lost
    assert [a for a, _ in first] == sorted(a for a, _ in first)


def test_a_link_whose_jitter_exceeds_its_delay_is_refused() -> None:
    with pytest.raises(ValueError, match=r"jitter_s = 0\.02 s exceeds delay_s = 0\.01 s"):
        Link(delay_s=0.01, jitter_s=0.02)


def test_every_parameter_of_the_operator_file_says_where_it_comes_from() -> None:
    blocks = OPERATOR.read_text(encoding="utf-8").split("\n\n")
    keys = 0
    for block in blocks:
        lines = [line for line in block.splitlines() if not line.startswith("[")]
        values = [line for line in lines if re.match(r"\w+ = ", line)]
        keys += len(values)
        assert not values or any(line.startswith("#") for line in lines), block
    params = load_operator()
    fields = [type(part).model_fields for part in dict(params).values()]
    assert keys == sum(map(len, fields))  # every field, each once
