"""The simulated operator's parameters (`configs/operator.toml`, where each one's source is
given): how fast a person moves the leader, how well they judge depth on the table and over
video, how they notice contact, and the network between them and the robot. The same values
serve every mode; the mode only decides what the operator can see and feel."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, model_validator

from controllers.bounds import bounded, positive


class _Params(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Motion(_Params):
    """How the operator's hand moves the leader (the follower moves `1 / leader_scale` as far
    in the same joint angles)."""

    leader_scale: Annotated[float, positive(1.0)] = 0.5
    """Leader size over follower size: SPARK's arms are 1:2 replicas of the UR5e."""
    hand_speed_m_s: Annotated[float, positive(1.0, "m/s")] = 0.12
    """Mean hand speed of a free move (reach, lift, carry) [m/s]."""
    approach_hand_speed_m_s: Annotated[float, positive(0.2, "m/s")] = 0.015
    """Mean hand speed over the last stretch of an approach to a surface [m/s]."""
    approach_m: Annotated[float, positive(0.2, "m")] = 0.05
    """Length of that last stretch, at the follower [m]."""
    min_move_s: Annotated[float, positive(2.0, "s")] = 0.8
    """The shortest a deliberate move takes [s]."""
    squeeze_s: Annotated[float, positive(5.0, "s")] = 1.0
    """How long the trigger is held squeezed before the lift (the gripper closes) [s]."""
    release_s: Annotated[float, positive(5.0, "s")] = 0.6
    """How long the trigger is held released before moving away [s]."""
    back_off_m: Annotated[float, bounded(0.0, 0.05, "m")] = 0.008
    """How far the operator backs off from a contact they noticed, at the follower [m]."""


class Perception(_Params):
    """What the operator can tell, and how fast."""

    in_person_depth_sd_m: Annotated[float, bounded(0.0, 0.05, "m")] = 0.003
    """Error of a judged approach's end, along the approach, seeing the arms directly [m]."""
    remote_depth_sd_m: Annotated[float, bounded(0.0, 0.1, "m")] = 0.02
    """The same over the one camera's video [m]: the seed's loss of depth perception."""
    visible_gap_m: Annotated[float, bounded(0.0, 0.05, "m")] = 0.005
    """A gap this wide between a held piece and the table shows in any view: a placement
    never ends farther above the table than this [m]."""
    visual_lag_m: Annotated[float, positive(0.1, "m")] = 0.01
    """The arm seen this far behind the hand, along the approach, reads as contact [m]."""
    visual_reaction_s: Annotated[float, positive(2.0, "s")] = 0.3
    """From a cue in view to the hand's response [s]."""
    tactile_reaction_s: Annotated[float, positive(2.0, "s")] = 0.2
    """From a glove's vibration to the hand's response [s]."""
    glove_notice_level: Annotated[float, positive(1.0)] = 0.3
    """A glove motor at or above this drive (0 … 1) is felt [1]."""
    lift_check_m: Annotated[float, positive(0.2, "m")] = 0.02
    """After a lift, a piece not this far up shows the grasp failed, and it is tried again."""


class Experimenter(_Params):
    """The person beside the robot who clears protective stops."""

    recover_after_s: Annotated[float, bounded(0.0, 60.0, "s")] = 5.0
    """From a protective stop to its unlock [s] (the UR refuses an unlock for 5 s)."""


class Link(_Params):
    """The network between operator and robot, one way, as the impairment relay sets it."""

    name: str = "campus-to-campus"
    delay_s: Annotated[float, bounded(0.0, 1.0, "s")] = 0.012
    """One-way delay [s]."""
    jitter_s: Annotated[float, bounded(0.0, 1.0, "s")] = 0.004
    """Each message's delay is uniform in `delay_s` ± this (never below 0) [s]."""
    loss: Annotated[float, bounded(0.0, 1.0)] = 0.005
    """Share of messages lost, each direction."""
    video_latency_s: Annotated[float, bounded(0.0, 2.0, "s")] = 0.08
    """Capture to screen on top of the one-way delay: encode, jitter buffer, decode [s]."""

    @model_validator(mode="after")
    def _jitter_below_delay(self) -> Link:
        if self.jitter_s > self.delay_s:
            raise ValueError(f"jitter_s = {self.jitter_s:g} s exceeds delay_s = "
                             f"{self.delay_s:g} s: allowed [0, {self.delay_s:g}] s")  # fmt: skip
        return self


class OperatorParams(_Params):
    """All of the simulated operator, as `configs/operator.toml` holds it."""

    motion: Motion = Motion()
    perception: Perception = Perception()
    experimenter: Experimenter = Experimenter()
    link: Link = Link()
