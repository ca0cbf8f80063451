"""The force glove path: each engaged arm's wrist wrench becomes its glove's six motor levels.

It runs in its own loop at the glove mapper's rate (≤ 50 Hz: faster buys nothing an ERM motor
or a fingertip can render). A glove whose arm is not engaged gets zeros at once, and its filter
is cleared, so the motors never buzz from a contact the operator no longer controls.
"""

from __future__ import annotations

import numpy as np

from controllers.glove_map import GloveMap, GloveMapParams
from drivers.base import Glove
from sparkd.control.arm_control import ArmControl

OFF = np.zeros(6)


class Haptics:
    """Drives `gloves[name]` from `controls[name]`'s arm."""

    def __init__(
        self, controls: dict[str, ArmControl], gloves: dict[str, Glove], params: GloveMapParams
    ) -> None:
        self.controls = controls
        self.gloves = gloves
        self.period_s = 1.0 / params.rate_hz
        self.maps = {name: GloveMap(params) for name in gloves}
        self.levels = {name: OFF for name in gloves}
        """Each glove's six motor levels as last set (0 … 1, +x −x +y −y +z −z)."""

    def set_params(self, params: GloveMapParams) -> None:
        """Map with `params` from the next tick (a reload); their rate must stay the same."""
        if 1.0 / params.rate_hz != self.period_s:
            raise ValueError("the glove map's rate_hz cannot change while the daemon runs")
        self.maps = {name: GloveMap(params) for name in self.gloves}

    def tick(self, now_s: float) -> None:
        for name, glove in self.gloves.items():
            control, glove_map = self.controls[name], self.maps[name]
            snap = control.snapshot
            if snap.engaged:
                levels = glove_map.step(snap.wrench, snap.tcp_pose, self.period_s)
            else:
                glove_map.reset()
                levels = OFF
            glove.set_levels(levels)
            self.levels[name] = levels

    def off(self) -> None:
        """Every motor to zero (on shutdown)."""
        for glove in self.gloves.values():
            glove.set_levels(OFF)
