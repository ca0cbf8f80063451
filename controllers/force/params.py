"""`ForceParams`, the force controller's settings, validated at the configuration's load.

Free of torch: the configuration layer imports it, and a daemon that runs the mirror follower
(`--backend ur` included) must not load torch.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, model_validator

from controllers.bounds import bounded, positive


class ForceParams(BaseModel):
    """Gains, torque shaping and extra terms of the force controller."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    contact: Literal["joint_torque", "tcp_force"] = "joint_torque"
    """What M and the torque target read: the residual joint torques (the published
    controllers: M from max|τ|, θ̂ = θ − a·τ_eff), or the external force at the TCP in
    newtons (M from ‖F‖, θ̂ = θ + J⁺·c·F_eff: the TCP yields along the force)."""
    force_source: Literal["ft", "joint_torque"] = "ft"
    """With `contact = "tcp_force"`: the wrist F/T sensor's force (the UR5e has one; no
    joint-torque request needed), or the force estimated from the residual joint torques,
    F = −(J·Jᵀ + λ²)⁻¹·J·τ."""
    a_rad_per_nm: Annotated[float, bounded(-0.05, 0.05, "rad/(N·m)")] = 0.0
    """Torque-to-angle gain a of the torque target θ̂ = θ − a·τ_eff [rad/(N·m)]; negative
    moves along τ (into contact, in sparkd's sign convention)."""
    s_1_s: Annotated[float, positive(20.0, "1/s")]
    """Step size s of qd = −s·∇loss [1/s]; the joint follower's gain is 2s·(1 − M)."""
    tau_min_nm: Annotated[float, bounded(0.0, 500.0, "N·m")] = 0.0
    """Peak (normalised) joint torque at which M starts to rise from 0 [N·m]."""
    tau_max_nm: Annotated[float, positive(500.0, "N·m")] = 70.0
    """Peak (normalised) joint torque at which M reaches 1 [N·m]."""
    force_min_n: Annotated[float, bounded(0.0, 500.0, "N")] = 5.0
    """With `contact = "tcp_force"`: TCP force at which M starts to rise from 0 [N]."""
    force_max_n: Annotated[float, positive(500.0, "N")] = 20.0
    """With `contact = "tcp_force"`: TCP force at which M reaches 1 [N]; set it under the
    arm's protective-stop force limit."""
    compliance_m_per_n: Annotated[float, bounded(0.0, 0.05, "m/N")] = 0.0
    """With `contact = "tcp_force"`: TCP displacement of the torque target per newton of
    (deadbanded) force, along the force [m/N]."""
    force_deadband_n: Annotated[float, bounded(0.0, 100.0, "N")] = 0.0
    """With `contact = "tcp_force"`: taken off the force's magnitude before the compliance
    acts [N] (the sensor's noise)."""
    m_ceiling: Annotated[float, bounded(0.0, 1.0)]
    """Largest M: 1 − m_ceiling of the follower's gain is never given up."""
    per_joint_normalised: bool = False
    """Read each joint's |τ| as the same fraction of the strongest joint's capacity for M."""
    torque_deadband_nm: Annotated[float, bounded(0.0, 100.0, "N·m")] = 0.0
    """Deadband of the torque term, subtracted from |τ| per joint [N·m]."""
    torque_lowpass_s: Annotated[float, bounded(0.0, 1.0, "s")] = 0.0
    """Time constant of the first-order low-pass on τ, or on F with `contact = "tcp_force"`
    [s]; 0 disables it."""
    leader_feedforward: Annotated[float, bounded(0.0, 1.0)] = 0.0
    """Share of the leader's velocity added to the request, weighted 1 − M (the mirror's
    feed-forward; 0 in the published controllers, which are proportional only)."""
    approach_zone_m: Annotated[float, bounded(0.0, 0.2, "m")] = 0.0
    """Height over the table top within which the TCP's speed toward the table is capped at
    `approach_speed_m_s` [m]; 0 turns the cap off."""
    approach_speed_m_s: Annotated[float, positive(1.0, "m/s")] = 0.05
    """The TCP's fastest approach to the table inside `approach_zone_m` [m/s]."""
    zone_speed_m_s: Annotated[float, positive(3.0, "m/s")] = 3.0
    """The TCP's fastest speed in any direction inside `approach_zone_m` [m/s] (3: UR's own
    tool speed limit, i.e. no cap)."""
    torque_sign: Literal[1, -1] = 1
    """+1 when the arm reports τ with sparkd's sign (into a contact), −1 for the opposite."""
    floor_weight: Annotated[float, bounded(0.0, 1000.0, "rad²/m²")] = 0.0
    """Weight of the TCP-floor term [rad²/m²]; 0 leaves the term out of the graph."""
    floor_margin_m: Annotated[float, bounded(0.0, 0.5, "m")] = 0.02
    """Height above the floor plane at which the floor term starts to push [m]."""
    clearance_weight: Annotated[float, bounded(0.0, 1000.0, "rad²/m²")] = 0.0
    """Weight of the clearance term between the two arms [rad²/m²]; 0 leaves it out."""
    clearance_m: Annotated[float, positive(1.0, "m")] = 0.15
    """Distance d_min below which a wrist/TCP point pair of the two arms is pushed apart [m]."""
    joint_limit_weight: Annotated[float, bounded(0.0, 1000.0)] = 0.0
    """Weight of the joint-limit term [1]; 0 leaves it out."""
    joint_limit_margin_rad: Annotated[float, bounded(0.0, 1.0, "rad")] = 0.3
    """Distance from a position limit at which the joint-limit term starts to push [rad]."""

    @model_validator(mode="after")
    def _ramp_increases(self) -> ForceParams:
        if self.tau_max_nm <= self.tau_min_nm:
            raise ValueError(
                f"force tau_max_nm ({self.tau_max_nm} N·m) must exceed "
                f"tau_min_nm ({self.tau_min_nm} N·m)"
            )
        if self.force_max_n <= self.force_min_n:
            raise ValueError(
                f"force force_max_n ({self.force_max_n} N) must exceed "
                f"force_min_n ({self.force_min_n} N)"
            )
        return self

    @property
    def needs_joint_torque(self) -> bool:
        """Whether the controller reads the residual joint torques (on a UR5e, a
        getJointTorques request that takes a controller cycle from speedJ)."""
        return self.contact == "joint_torque" or self.force_source == "joint_torque"
