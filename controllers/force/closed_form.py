"""The numpy side of the force controller: torque shaping, the blend ratio M, and the paper
terms' closed form, per arm from the low-passed torque (the formulas: docs/architecture.md).

Nothing here needs a gradient, so the controller computes it outside the graph; `closed_form`
is what the torch objective is checked against. Free of torch.
"""

from __future__ import annotations

import numpy as np

from controllers.force.params import ForceParams
from controllers.joint_map import wrap_angle


def deadband(x: np.ndarray, width: float) -> np.ndarray:
    """Subtract-and-clip deadband: sign(x)·max(|x| − width, 0), continuous at ±width."""
    return x - np.minimum(np.maximum(x, -width), width)


def torque_scale(params: ForceParams, capacity_nm: np.ndarray) -> np.ndarray:
    """Per-joint factor c_j on |τ| for M: max(C)/C_j when normalised, else 1. Shape (6,)."""
    capacity_nm = np.asarray(capacity_nm, dtype=np.float64)
    if params.per_joint_normalised:
        return capacity_nm.max() / capacity_nm
    return np.ones_like(capacity_nm)


def blend_ramp(x: np.ndarray, low: float, high: float, ceiling: float) -> np.ndarray:
    """M rising from 0 at `low` to 1 at `high`, clamped to [0, `ceiling`]. Shape kept."""
    return np.minimum(np.maximum((x - low) * (1.0 / (high - low)), 0.0), ceiling)


def ramp(params: ForceParams, peak_nm: np.ndarray) -> np.ndarray:
    """M from the peak (normalised) torque [N·m]: clamp((peak − τ_min)/(τ_max − τ_min), 0,
    m_ceiling). Shape kept."""
    return blend_ramp(peak_nm, params.tau_min_nm, params.tau_max_nm, params.m_ceiling)


def mode_ratio(params: ForceParams, tau: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """M per arm from the (low-passed) torque `tau` [N·m], shape (n, 6) → (n,)."""
    return ramp(params, (np.abs(tau) * scale).max(axis=-1))


def effective_torque(params: ForceParams, tau: np.ndarray) -> np.ndarray:
    """τ_eff = deadband(torque_sign·τ, τ_deadband) [N·m]. Shape kept, a new array."""
    signed = params.torque_sign * tau
    width = params.torque_deadband_nm
    return deadband(signed, width) if width > 0.0 else signed


def closed_form(
    params: ForceParams,
    q_leader: np.ndarray,
    q: np.ndarray,
    tau: np.ndarray,
    capacity_nm: np.ndarray,
) -> np.ndarray:
    """qd of the paper terms alone, in numpy [rad/s]: −2s·M·a·τ_eff + 2s·(1 − M)·wrap(θ_spark − θ).

    `tau` is the already low-passed torque [N·m]; `capacity_nm` the joints' torque capacities,
    shape (6,). Arrays (n, 6) → (n, 6). The 2 is the derivative of the squares in the loss.
    """
    m = mode_ratio(params, tau, torque_scale(params, capacity_nm))[..., None]
    tau_eff = effective_torque(params, tau)
    gain = 2.0 * params.s_1_s
    return gain * ((1.0 - m) * wrap_angle(q_leader - q) - m * params.a_rad_per_nm * tau_eff)
