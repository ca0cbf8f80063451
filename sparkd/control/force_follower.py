"""The force controller as the daemon's follower: one optimisation over every arm, with M,
max|τ|, the TCP force and each loss term recorded per tick for the run report."""

from __future__ import annotations

import numpy as np

from controllers.force.controller import ForceController, ForceOutput
from controllers.mirror import Mirror, MirrorParams
from sparkd.control.followers import FollowInput
from sparkd.timing.stats import Samples


class ForceFollower:
    """The force controller over every arm at once.

    An arm without a leader sample is fed its own pose as the leader's, so the batch keeps its
    shape and the clearance term still sees it; its request is dropped. The leaders' velocity
    for the controller's feed-forward is the mirror follower's estimate (`Mirror.fresh_velocity`
    with `mirror`'s filter and hold), taken only where the preset feeds any forward.
    """

    def __init__(self, controller: ForceController, arms: list[str], mirror: MirrorParams) -> None:
        self.controller = controller
        self.arms = arms
        self._velocity = (
            {arm: Mirror(mirror) for arm in arms}
            if controller.params.leader_feedforward > 0.0
            else None
        )
        self.last: ForceOutput | None = None
        """The latest step's output: M, peak torque and each loss term."""
        self.m = {arm: Samples() for arm in arms}
        """Blend ratio M per tick, by arm."""
        self.tau_peak = {arm: Samples() for arm in arms}
        """max|τ| per tick, by arm [N·m]."""
        self.force_n = {arm: Samples() for arm in arms}
        """‖F_f‖ per tick, by arm, with the newton budget (0 otherwise) [N]."""
        self.terms: dict[str, Samples] = {}
        """Each loss term's value per tick (summed over the arms)."""
        self._q_leader = np.zeros((len(arms), 6))
        self._q = np.zeros((len(arms), 6))
        self._tau = np.zeros((len(arms), 6))
        self._force = np.zeros((len(arms), 3))
        self._qd_leader = np.zeros((len(arms), 6))

    def step(self, inputs: dict[str, FollowInput], dt_s: float) -> dict[str, np.ndarray]:
        for k, arm in enumerate(self.arms):
            i = inputs[arm]
            self._q[k] = i.q
            self._q_leader[k] = i.q if i.q_target is None else i.q_target
            self._tau[k] = i.joint_torque
            self._force[k] = i.wrench[:3]
            if self._velocity is not None:
                fresh = self._velocity[arm].fresh_velocity
                self._qd_leader[k] = (
                    0.0 if i.q_target is None else fresh(i.q_target, i.leader_time_s, i.age_s)
                )
        qd_leader = None if self._velocity is None else self._qd_leader
        self.last = out = self.controller.step(
            self._q_leader, self._q, self._tau, dt_s, self._force, qd_leader
        )
        for k, arm in enumerate(self.arms):
            self.m[arm].record(float(out.m[k]))
            self.tau_peak[arm].record(float(out.tau_peak[k]))
            self.force_n[arm].record(float(out.force_n[k]))
        for name, value in out.terms.items():
            self.terms.setdefault(name, Samples()).record(value)
        return {
            arm: self.last.qd[k].copy()
            for k, arm in enumerate(self.arms)
            if inputs[arm].q_target is not None
        }

    def blend_ratio(self, arm: str) -> float | None:
        return None if self.last is None else float(self.last.m[self.arms.index(arm)])

    def report(self) -> dict[str, object]:
        """M, max|τ| and the TCP force per arm, and each loss term's peak."""
        force = {
            "arms": {
                arm: {
                    "m": {k: self.m[arm].summary()[k] for k in ("p50", "p99", "max")},
                    "tau_peak_nm_max": self.tau_peak[arm].summary()["max"],
                    "force_n_max": self.force_n[arm].summary()["max"],
                }
                for arm in self.arms
            },
            "terms_max": {name: s.summary()["max"] for name, s in self.terms.items()},
        }
        return {"force": force}
