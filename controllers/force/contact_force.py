"""The contact force at the TCP for the force controller's newton budget: estimated from the
residual joint torques through the TCP Jacobian, and turned into the torque target's joint
step (the formulas and the damping: docs/architecture.md, "The contact-force budget").

Free of torch: numpy on 3×6 Jacobians, per arm.
"""

from __future__ import annotations

import numpy as np

from controllers.force.closed_form import blend_ramp
from controllers.force.params import ForceParams

JACOBIAN_DAMPING_M = 0.02
"""λ of the damped least squares (J·Jᵀ + λ²·I)⁻¹ [m]: near a singularity, where a direction
of J·Jᵀ shrinks under λ², neither the estimate nor the step blows up."""


_DAMPING = JACOBIAN_DAMPING_M**2 * np.eye(3)


def _damped_solve(jac: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """(J·Jᵀ + λ²·I)⁻¹·rhs per arm: `jac` (n, 3, 6), `rhs` (n, 3) → (n, 3)."""
    gram = jac @ jac.transpose(0, 2, 1)
    gram += _DAMPING
    return np.linalg.solve(gram, rhs[..., None])[..., 0]


def estimate_tcp_force(jac: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The external force on the tool at the TCP, in base axes [N], from the residual joint
    torques `tau` (sparkd's sign: into a contact) [N·m]: τ = −Jᵀ·F for a contact at the TCP
    with no moment, so F = −(J·Jᵀ + λ²)⁻¹·J·τ. `jac` (n, 3, 6), `tau` (n, 6) → (n, 3)."""
    return -_damped_solve(jac, (jac @ tau[..., None])[..., 0])


def force_ramp(params: ForceParams, force_n: np.ndarray) -> np.ndarray:
    """M from the TCP force's norm [N]: clamp((‖F‖ − F_min)/(F_max − F_min), 0, m_ceiling)."""
    return blend_ramp(force_n, params.force_min_n, params.force_max_n, params.m_ceiling)


def yield_step(
    params: ForceParams, jac: np.ndarray, force: np.ndarray, norm: np.ndarray
) -> np.ndarray:
    """The joint step that moves the TCP c·F_eff along the force [rad]: J⁺·(c·F_eff), with
    J⁺ = Jᵀ·(J·Jᵀ + λ²)⁻¹ and F_eff the force with its norm `norm` deadbanded. (n, 3), (n,)
    → (n, 6)."""
    kept = np.maximum(norm - params.force_deadband_n, 0.0)  # 0 wherever norm is
    scale = params.compliance_m_per_n * kept / np.maximum(norm, 1e-12)
    return np.einsum("aij,ai->aj", jac, _damped_solve(jac, scale[:, None] * force))
