"""`ForceController`: SPARK-Remote-FC's optimisation, batched over the arms.

qd = −s·∇θ loss [rad/s], shape (n, 6), over the paper terms and the extra terms
(`controllers.force.terms`), each term's gradient in closed form (numpy, through the points'
Jacobians) with its torch graph as the reference; what needs no gradient (filter, M,
targets) is numpy (`closed_form`). The loss, the sign of τ, why closed forms by default and
why one torch thread: docs/architecture.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from controllers.force.autograd import AUTOGRAD_ENGINE, vjp
from controllers.force.closed_form import deadband, ramp, torque_scale
from controllers.force.contact_force import estimate_tcp_force, force_ramp, yield_step
from controllers.force.kinematics import DTYPE, TCP, TorchChain, base_transform
from controllers.force.params import ForceParams
from controllers.force.terms import (
    AnalyticTerm,
    ArmClearance,
    JointLimitMargin,
    JointTargets,
    TcpFloor,
    Term,
    TermInputs,
)
from controllers.joint_map import wrap_angle
from controllers.kinematics import DHChain
from controllers.robot_model import RobotModel

TERM_NAMES = ("torque", "follow", "floor", "clearance", "joint_limits")
"""Every term `ForceOutput.terms` reports; a term that is off reports 0."""


@dataclass(frozen=True, slots=True)
class ForceOutput:
    """One tick of the force controller."""

    qd: np.ndarray
    """Joint speed requests [rad/s]; NaN for an arm whose torque sample was not finite.
    Shape (n, 6)."""
    m: np.ndarray
    """Blend ratio M per arm, 0 (follow) … m_ceiling (torque). Shape (n,)."""
    tau_peak: np.ndarray
    """max_j |τ_f| per arm, the low-passed torque M is computed from (with the newton
    budget: max_j |τ| as sampled) [N·m]. Shape (n,)."""
    force_n: np.ndarray
    """‖F_f‖ per arm, the low-passed TCP force M is computed from in the newton budget (0
    otherwise) [N]. Shape (n,)."""
    terms: dict[str, float]
    """Each term's weighted loss, summed over the arms (`TERM_NAMES`)."""


class ForceController:
    """The force controller of n arms (2 normally). Keeps the torque low-pass between ticks.

    `bases`: (position in the world [m], yaw about z [rad]) per arm; `floor_z_m`: the floor
    plane (the table top) per arm, as a height in that arm's base frame [m]. The clearance
    term needs two arms and is left out for any other count. Construction sets torch to one
    intra-op thread for the whole process (docs/architecture.md says why); `direct_engine=False`
    differentiates through the public `torch.autograd.grad` (`controllers.force.autograd`).
    Every term here has its gradient in closed form too (`AnalyticTerm`), through the
    Jacobians of the watched points, and that is what runs; only a term without one is
    differentiated through a torch graph. `graph_always=True` builds the graph of every active
    term instead, the reference that the tests hold the closed forms to. `chain`: the
    kinematics, shared with the guards so that each arm is walked once a tick.
    """

    def __init__(
        self,
        params: ForceParams,
        model: RobotModel,
        bases: Sequence[tuple[Sequence[float], float]],
        floor_z_m: Sequence[float],
        direct_engine: bool = True,
        graph_always: bool = False,
        chain: DHChain | None = None,
    ) -> None:
        n = len(bases)
        if n < 1 or len(floor_z_m) != n:
            raise ValueError(f"force controller: {n} bases but {len(floor_z_m)} floor heights")
        torch.set_num_threads(1)
        self.params = params
        self.n = n
        self._engine = AUTOGRAD_ENGINE if direct_engine else None
        self._graph_always = graph_always
        self._shape = (n, 6)
        self._scale = torque_scale(params, model.column("torque_max_nm"))
        transforms = np.stack([base_transform(pos, yaw) for pos, yaw in bases])
        self._joint = JointTargets(n)
        terms: list[Term] = [self._joint]
        if params.floor_weight > 0:
            world_floor = transforms[:, 2, 3] + np.asarray(floor_z_m, dtype=np.float64)
            terms.append(TcpFloor(params.floor_weight, world_floor, params.floor_margin_m))
        if params.clearance_weight > 0 and n == 2:
            terms.append(ArmClearance(params.clearance_weight, params.clearance_m))
        if params.joint_limit_weight > 0:
            margin = params.joint_limit_margin_rad
            terms.append(JointLimitMargin(params.joint_limit_weight, model, margin, n))
        self.terms: tuple[Term, ...] = tuple(terms)
        self._closed = {k: t for k, t in enumerate(terms) if isinstance(t, AnalyticTerm)}
        """The terms with a closed-form gradient, by index: they need no graph."""
        self._theta = torch.zeros(n, 6, dtype=DTYPE, requires_grad=True)
        dh = DHChain(model) if chain is None else chain
        self._inputs = TermInputs(self._theta, TorchChain(model), dh, transforms)
        # numpy views of the graph's inputs: written in place each tick, no torch op needed
        self._theta_np = self._inputs.q
        self._targets_np = self._joint.targets.numpy()
        self._weights_np = [t.weights.numpy() for t in self.terms]
        self._a_signed = params.a_rad_per_nm * params.torque_sign
        self._newtons = params.contact == "tcp_force"
        self._table_z = np.asarray(floor_z_m, dtype=np.float64)
        """The table top in each arm's base frame [m]."""
        self._signal_f = np.zeros((n, 3) if self._newtons else self._shape)
        """The low-passed contact signal: the residual torques (n, 6) [N·m], or the TCP force
        (n, 3) [N] in the newton budget."""

        self._primed = np.zeros(n, dtype=bool)
        """Per arm: the low-pass holds a sample (else the next one is taken as it is)."""
        self._all_primed = False

    def reset(self) -> None:
        """Clear the low-pass: the next sample is taken as it is."""
        self._signal_f[:] = 0.0
        self._primed[:] = False
        self._all_primed = False

    def _filter(self, signal: np.ndarray, dt_s: float) -> np.ndarray | None:
        """Low-pass `signal` into `_signal_f`; returns the arms whose sample was not finite
        (their filter holds), or None when all were."""
        lag = self.params.torque_lowpass_s
        dt_s = max(dt_s, 0.0)
        blend = 1.0 if lag == 0.0 else dt_s / (dt_s + lag)
        filtered = self._signal_f
        if self._all_primed and math.isfinite(signal.sum()):
            if lag == 0.0:
                filtered[...] = signal
            else:
                filtered += blend * (signal - filtered)
            return None
        ok = np.isfinite(signal).all(axis=1)
        rate = (np.where(self._primed, blend, 1.0) * ok)[:, None]
        filtered += rate * (np.where(ok[:, None], signal, 0.0) - filtered)
        self._primed |= ok
        self._all_primed = bool(self._primed.all())
        return None if ok.all() else ~ok

    def _torque_target(
        self, q: np.ndarray, tau: np.ndarray, dt_s: float, hat: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The published form: M from max|τ_f| (per-joint normalised or not), θ̂ = θ − a·τ_eff
        written into `hat`; M, max|τ_f| and the arms whose τ was not finite."""
        p = self.params
        bad = self._filter(tau, dt_s)
        tau_f = self._signal_f
        magnitude = np.abs(tau_f)
        tau_peak = magnitude.max(axis=1)
        m = ramp(p, (magnitude * self._scale).max(axis=1) if p.per_joint_normalised else tau_peak)
        # θ̂ = θ − a·deadband(sign·τ) = θ − (a·sign)·deadband(τ): the deadband is odd
        width = p.torque_deadband_nm
        np.multiply(deadband(tau_f, width) if width > 0.0 else tau_f, self._a_signed, out=hat)
        np.subtract(q, hat, out=hat)
        return m, tau_peak, bad

    def _force_target(
        self, q: np.ndarray, jac: np.ndarray, tau: np.ndarray, force: np.ndarray | None,
        dt_s: float, hat: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:  # fmt: skip
        """The newton budget: M from ‖F_f‖, θ̂ = θ + J⁺·c·F_eff written into `hat`; M, ‖F_f‖
        and the arms whose force was not finite. F is the F/T sensor's, or estimated from τ."""
        p = self.params
        if p.force_source == "joint_torque":
            force = estimate_tcp_force(jac, tau * p.torque_sign)
        elif force is None or force.shape != (self.n, 3):
            shape = None if force is None else force.shape
            raise ValueError(f"force controller: the F/T force must be ({self.n}, 3), got {shape}")
        bad = self._filter(force, dt_s)
        force_f = self._signal_f
        force_n = np.sqrt(np.einsum("ai,ai->a", force_f, force_f))
        np.add(q, yield_step(p, jac, force_f, force_n), out=hat)
        return force_ramp(p, force_n), force_n, bad

    def step(
        self,
        q_leader: np.ndarray,
        q: np.ndarray,
        tau: np.ndarray,
        dt_s: float,
        force: np.ndarray | None = None,
        qd_leader: np.ndarray | None = None,
    ) -> ForceOutput:
        """Speed requests for arms at `q` following `q_leader` [rad] under residual torque `tau`
        [N·m] and, for the newton budget from the F/T sensor, the external TCP force `force`
        in base axes [N], shape (n, 3); `dt_s` after the previous tick [s]; `qd_leader`: the
        leaders' velocity for the feed-forward [rad/s] (None: none). Arrays (n, 6)."""
        if q_leader.shape != self._shape or q.shape != self._shape or tau.shape != self._shape:
            raise ValueError(
                f"force controller: expected arrays of shape {self._shape}, got "
                f"{q_leader.shape}, {q.shape}, {tau.shape}"
            )
        p = self.params
        self._theta_np[...] = q
        x = self._inputs
        x.clear()
        hat, spark = self._targets_np
        if self._newtons:  # (the TCP's kinematics are walked once a tick, then kept in `x`)
            jac = x.base_kinematics()[1][:, TCP]
            m, force_n, bad = self._force_target(q, jac, tau, force, dt_s, hat)
            tau_peak = np.abs(tau).max(axis=1)
        else:
            m, tau_peak, bad = self._torque_target(q, tau, dt_s, hat)
            force_n = np.zeros(self.n)
        np.add(q, wrap_angle(q_leader - q), out=spark)
        joint_weights = self._weights_np[0]
        joint_weights[0] = m[:, None]
        np.subtract(1.0, joint_weights[0], out=joint_weights[1])
        active = [k for k, term in enumerate(self.terms) if term.active(x)]
        closed = {} if self._graph_always else self._closed
        grad = np.zeros(self._shape)
        losses: dict[int, np.ndarray] = {}
        for k in active:
            if k in closed:
                losses[k], term_grad = closed[k].closed_form(x)
                grad += term_grad
        graphed = [k for k in active if k not in closed]
        if graphed:
            built = self._graph(graphed)
            weights = tuple(self.terms[k].weights for k in graphed)
            grad += vjp(built, self._theta, weights, self._engine).numpy()
            losses.update(zip(graphed, (loss.numpy(force=True) for loss in built), strict=True))
        qd = grad * -p.s_1_s
        if qd_leader is not None and p.leader_feedforward > 0.0:
            qd += (p.leader_feedforward * (1.0 - m))[:, None] * qd_leader
        if p.approach_zone_m > 0.0:
            points, jacobians = x.base_kinematics()
            self._cap_approach(qd, points[:, TCP], jacobians[:, TCP])
        if bad is not None:
            qd[bad] = np.nan
        terms = dict.fromkeys(TERM_NAMES, 0.0)
        for k, loss in losses.items():
            names = self.terms[k].names
            weighted = (loss * self._weights_np[k]).reshape(len(names), -1)
            terms.update(zip(names, weighted.sum(axis=1).tolist(), strict=True))
        return ForceOutput(qd=qd, m=m, tau_peak=tau_peak, force_n=force_n, terms=terms)

    def _cap_approach(self, qd: np.ndarray, tcp: np.ndarray, jac: np.ndarray) -> None:
        """In place: an arm whose TCP is within the approach zone over the table and heads
        for it faster than the approach speed loses the excess vertical speed, by the least
        joint change (along ∂z/∂θ), its other motion kept; then, moving faster than the zone
        speed, it is slowed to it as a whole. `tcp` (n, 3), `jac` (n, 3, 6)."""
        p = self.params
        for k in np.flatnonzero(tcp[:, 2] - self._table_z < p.approach_zone_m):
            row = jac[k, 2]
            excess = -p.approach_speed_m_s - float(row @ qd[k])
            if excess > 0.0 and float(row @ row) > 1e-9:  # (no vertical reach: nothing to cap)
                qd[k] += row * (excess / float(row @ row))
            speed = float(np.linalg.norm(jac[k] @ qd[k]))
            if speed > p.zone_speed_m_s:
                qd[k] *= p.zone_speed_m_s / speed

    def _graph(self, active: list[int]) -> tuple[torch.Tensor, ...]:
        """The losses of the `active` terms, built with gradients on."""
        with torch.enable_grad():
            return tuple(self.terms[k](self._inputs) for k in active)
