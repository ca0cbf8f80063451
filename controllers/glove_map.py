"""The wrist force as six vibration levels of the force glove, one ERM motor per direction.

Force in base axes → the operator's frame (the tool's by default) → low-pass → deadband →
saturation → curve → a few levels → [d_min, 1] → each axis's + and − motor, clamped to [0, 1].
The motor order, the sign and why each stage: docs/architecture.md, "The glove mapping".
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, model_validator

from controllers.bounds import bounded, positive
from controllers.vectors import XYZ

_FORCE_BOUND_N = 1e6
"""Forces are clipped to ±this per base axis [N] before any arithmetic: a reading this large is
a glitch, and the bound keeps every later step finite."""


class GloveMapParams(BaseModel):
    """How the wrist force drives the glove's six motors."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    frame: Literal["tool", "base"] = "tool"
    """Axes the motors stand for: the TCP's ("tool", F_tool = Rᵀ·F_base) or the arm base's."""
    lowpass_s: Annotated[float, bounded(0.0, 1.0, "s")] = 0.016
    """Time constant of the first-order low-pass on the force [s] (0.016 s ≈ 10 Hz cutoff,
    the lower end of the reference's 10–30 Hz; 0 disables it)."""
    deadband_n: Annotated[float, bounded(0.0, 100.0, "N")] = 3.0
    """Force on each axis below which its motors stay off [N]; subtracted above it."""
    saturation_n: Annotated[float, positive(500.0, "N")] = 15.0
    """Force on an axis at and above which its motor is at full drive [N]."""
    curve: Literal["linear", "log"] = "log"
    """Shape from normalised force x ∈ [0, 1] to intensity: x, or log1p(k·x)/log1p(k)."""
    log_k: Annotated[float, positive(100.0)] = 4.0
    """Compression k of the log curve. At k = (saturation − deadband)/deadband, the curve is
    log(F/deadband)/log(saturation/deadband), so the level thresholds form a geometric series
    of forces (3, 5.1, 8.8, 15 N with the defaults): each level is an equal relative step."""
    levels: Annotated[int, bounded(1, 255)] = 4
    """Number of distinguishable intensities besides off."""
    d_min: Annotated[float, bounded(0.0, 1.0)] = 0.3
    """Drive of the lowest level, 0 … 1: the ERM's start voltage over the supply (calibrate per
    glove; the reference gives no figure)."""
    rate_hz: Annotated[float, bounded(1.0, 50.0, "Hz")] = 50.0
    """Rate the daemon calls `GloveMap.step` at [Hz]; the mapper itself does not limit it."""

    @model_validator(mode="after")
    def _saturation_above_deadband(self) -> GloveMapParams:
        if self.saturation_n <= self.deadband_n:
            raise ValueError(
                f"glove saturation_n ({self.saturation_n} N) must exceed "
                f"deadband_n ({self.deadband_n} N)"
            )
        return self


def drive_table(levels: int, d_min: float) -> np.ndarray:
    """Drive of each quantised level: 0 (off), then `levels` steps evenly from d_min to 1.

    Level n ≥ 1 drives d_min + (1 − d_min)·(n − 1)/(levels − 1); a single level drives 1.
    With x ∈ (0, 1] the force past the deadband over the span to saturation, after the curve,
    level n < levels covers x ∈ [(n − 1)/(levels − 1), n/(levels − 1)); the top level is x = 1.
    Shape (levels + 1,), read-only.
    """
    on = np.ones(1) if levels == 1 else np.linspace(d_min, 1.0, levels)
    table = np.concatenate(([0.0], on))
    table.setflags(write=False)
    return table


def pwm_u8(levels: np.ndarray) -> np.ndarray:
    """Levels 0 … 1 as the glove's 8-bit PWM duties 0 … 255, rounded; non-finite → 0.

    Shape kept, dtype uint8.
    """
    levels = np.asarray(levels, dtype=float)
    clean = np.where(np.isfinite(levels), np.clip(levels, 0.0, 1.0), 0.0)
    return np.rint(clean * 255.0).astype(np.uint8)


def _into_tool(force: XYZ, rotvec: XYZ) -> XYZ | None:
    """Rᵀ·force for R the rotation of `rotvec` (axis · angle [rad]), or None if it overflows.

    Rodrigues by −θ: v·cos θ − (u × v)·sin θ + u·(u·v)·(1 − cos θ).
    """
    rx, ry, rz = rotvec
    vx, vy, vz = force
    angle = math.hypot(rx, ry, rz)
    if not math.isfinite(angle):
        return None
    if angle < 1e-12:
        return force
    ux, uy, uz = rx / angle, ry / angle, rz / angle
    c, s = math.cos(angle), math.sin(angle)
    dot = (ux * vx + uy * vy + uz * vz) * (1.0 - c)
    return (
        vx * c - (uy * vz - uz * vy) * s + ux * dot,
        vy * c - (uz * vx - ux * vz) * s + uy * dot,
        vz * c - (ux * vy - uy * vx) * s + uz * dot,
    )


def _bounded(f: float) -> float:
    return min(max(f, -_FORCE_BOUND_N), _FORCE_BOUND_N)


class GloveMap:
    """Maps one arm's wrist force to its glove; keeps the low-pass state between calls.

    The per-axis work is plain floats, as in `sim/rotation.py`: on three numbers each numpy
    call costs more than the arithmetic ("The glove mapping" in docs/architecture.md).
    """

    def __init__(self, params: GloveMapParams) -> None:
        self.params = params
        self.drive_levels = drive_table(params.levels, params.d_min)
        """Drive of each quantised level, off first. Shape (levels + 1,)."""
        self._drives = tuple(self.drive_levels.tolist())
        self._span_n = params.saturation_n - params.deadband_n
        self._log_norm = math.log1p(params.log_k)
        self._force: XYZ = (0.0, 0.0, 0.0)

    @property
    def force_n(self) -> np.ndarray:
        """The low-passed force in the mapping frame [N], before the deadband. Shape (3,)."""
        return np.array(self._force)

    def reset(self) -> None:
        """Forget the filtered force (after a gap in the wrench stream or on engage)."""
        self._force = (0.0, 0.0, 0.0)

    def step(self, wrench: np.ndarray, tcp_pose: np.ndarray, dt_s: float) -> np.ndarray:
        """Six motor levels 0 … 1, order +x −x +y −y +z −z. Shapes (6,), (6,) → (6,).

        `wrench` is F [N] and T [N·m] on the tool in base axes (only F is used); `tcp_pose` is
        x, y, z [m] and the rotation vector [rad] in the base frame (unused in `base` mode);
        `dt_s` is the time since the previous call [s], ≤ 0 holds the filter. A non-finite
        force or orientation resets the filter and turns every motor off.
        """
        if wrench.shape != (6,) or tcp_pose.shape != (6,):
            raise ValueError(
                f"glove wrench and tcp_pose must have shape (6,), not {wrench.shape} and "
                f"{tcp_pose.shape}"
            )
        fx, fy, fz = wrench[:3].tolist()
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            self.reset()
            return np.zeros(6)
        force = (_bounded(fx), _bounded(fy), _bounded(fz))
        if self.params.frame == "tool":
            rx, ry, rz = tcp_pose[3:6].tolist()
            rotated = _into_tool(force, (rx, ry, rz))
            if rotated is None:
                self.reset()
                return np.zeros(6)
            force = rotated
        a = self._blend(dt_s)
        # (1 − α)·old + α·new, not old + α·(new − old): α = 1 then gives `new` exactly.
        (ox, oy, oz), (nx, ny, nz) = self._force, force
        self._force = ((1 - a) * ox + a * nx, (1 - a) * oy + a * ny, (1 - a) * oz + a * nz)
        out = [0.0] * 6
        for axis, f in enumerate(self._force):
            out[2 * axis if f > 0 else 2 * axis + 1] = self._drive(abs(f))
        return np.array(out)

    def _blend(self, dt_s: float) -> float:
        """Weight α of the new sample, 1 − exp(−dt/τ): exact, so the step response is
        1 − exp(−t/τ) however t is split into calls. No filter: 1; dt ≤ 0 or NaN: 0."""
        if self.params.lowpass_s == 0:
            return 1.0
        if not dt_s > 0:
            return 0.0
        return -math.expm1(-dt_s / self.params.lowpass_s)

    def _drive(self, force_n: float) -> float:
        """Drive 0 … 1 of one motor for a filtered force magnitude [N]."""
        p = self.params
        x = min((force_n - p.deadband_n) / self._span_n, 1.0)
        if not x > 0:
            return 0.0
        if p.curve == "log":
            x = math.log1p(p.log_k * x) / self._log_norm
        # Past the deadband is at least level 1, so the deadband alone decides on or off; the
        # levels below the top share (0, 1) evenly, and only saturation (x = 1) is full drive.
        level = min(1 + math.floor(x * (p.levels - 1)), p.levels)
        return min(max(self._drives[level], 0.0), 1.0)
