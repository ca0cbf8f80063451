"""The remote side of a remote mode, wired to the daemon: the operator's leaders and gloves
through it."""

from __future__ import annotations

from drivers.base import Glove, LeaderArm
from sparkd.remote.service import RemoteSide
from sparkd.remote.signalling import ViewerConfig
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.timing.clock import Clock


def remote_side(setup: Setup, mode: Mode, clock: Clock, virtual_leader: bool) -> RemoteSide:
    """The remote side for `setup`'s arms; `virtual_leader`: the robot is simulated, so the
    viewer page may offer an operator its sliders (and shows the arms)."""
    arms = [m.name for m in setup.scene.arms]
    viewer = ViewerConfig.of(setup) if virtual_leader else None
    return RemoteSide(setup.remote, clock, arms, mode.value, virtual_leader, viewer)


def remote_sources(remote: RemoteSide, mode: Mode) -> tuple[dict[str, LeaderArm], dict[str, Glove]]:
    """The operator's leaders, and their gloves where `mode` drives them."""
    return dict(remote.leaders.arms), dict(remote.gloves) if mode.glove else {}
