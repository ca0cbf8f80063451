"""The glove mapper: wrist force → six ERM levels."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from controllers.glove_map import GloveMap, GloveMapParams, pwm_u8

IDENTITY = np.zeros(6)


def wrench(fx: float = 0.0, fy: float = 0.0, fz: float = 0.0) -> np.ndarray:
    return np.array([fx, fy, fz, 0.0, 0.0, 0.0])


def unfiltered(**overrides: object) -> GloveMap:
    """A mapper in base axes without the low-pass, so one call shows the static map."""
    fields: dict[str, object] = {"frame": "base", "lowpass_s": 0.0, **overrides}
    return GloveMap(GloveMapParams.model_validate(fields))


def level_set(levels: int, d_min: float) -> np.ndarray:
    """{0} ∪ {d_min + k·(1 − d_min)/(levels − 1)}, or {0, 1} for a single level."""
    if levels == 1:
        return np.array([0.0, 1.0])
    k = np.arange(levels)
    return np.concatenate(([0.0], d_min + k * (1 - d_min) / (levels - 1)))


def in_set(values: np.ndarray, allowed: np.ndarray) -> bool:
    return bool(np.isclose(values[:, None], allowed[None, :], rtol=0, atol=1e-12).any(1).all())


AXIS_SIGN = [(axis, sign) for axis in range(3) for sign in (1.0, -1.0)]


def motor(axis: int, sign: float) -> int:
    """Index of a direction's motor in +x −x +y −y +z −z."""
    return 2 * axis + (0 if sign > 0 else 1)


@pytest.mark.parametrize(("axis", "sign"), AXIS_SIGN)
def test_below_the_deadband_is_off_and_just_above_is_d_min_on_one_motor(
    axis: int, sign: float
) -> None:
    m = unfiltered(deadband_n=3.0, d_min=0.3)
    force = np.zeros(3)
    force[axis] = sign * 2.999
    assert np.array_equal(m.step(wrench(*force), IDENTITY, 0.02), np.zeros(6))
    force[axis] = sign * 3.001
    out = m.step(wrench(*force), IDENTITY, 0.02)
    expected = np.zeros(6)
    expected[motor(axis, sign)] = 0.3
    assert np.array_equal(out, expected)


@pytest.mark.parametrize(("axis", "sign"), AXIS_SIGN)
@pytest.mark.parametrize("magnitude", [15.0, 15.001, 40.0, 1e9, 1e300])
def test_at_and_past_saturation_only_that_directions_motor_is_at_full_drive(
    axis: int, sign: float, magnitude: float
) -> None:
    m = unfiltered(saturation_n=15.0)
    force = np.zeros(3)
    force[axis] = sign * magnitude
    out = m.step(wrench(*force), IDENTITY, 0.02)
    expected = np.zeros(6)
    expected[motor(axis, sign)] = 1.0
    assert np.array_equal(out, expected)
    # SPARK's bug: a large negative force became a duty over 255 and the firmware ignored it.
    assert pwm_u8(out).max() == 255


def test_pressing_the_tool_onto_the_table_drives_plus_z_in_base_mode() -> None:
    out = unfiltered().step(wrench(fz=20.0), IDENTITY, 0.02)
    assert out[4] == 1.0 and out.sum() == 1.0


@pytest.mark.parametrize(
    ("rotvec", "base_force", "tool_motor"),
    [
        # Tool turned +90° about z: tool x = base +y, tool y = base −x, so base +x is tool −y.
        ((0.0, 0.0, math.pi / 2), (20.0, 0.0, 0.0), 3),
        # Same pose: base +y is tool +x.
        ((0.0, 0.0, math.pi / 2), (0.0, 20.0, 0.0), 0),
        # Tool turned +90° about x: tool y = base +z, tool z = base −y, so base +z is tool +y.
        ((math.pi / 2, 0.0, 0.0), (0.0, 0.0, 20.0), 2),
        # Tool pointing down (180° about x, the usual UR pose): base +z is tool −z.
        ((math.pi, 0.0, 0.0), (0.0, 0.0, 20.0), 5),
    ],
)
def test_tool_mode_rotates_the_force_into_the_tool_axes_and_base_mode_does_not(
    rotvec: tuple[float, float, float], base_force: tuple[float, float, float], tool_motor: int
) -> None:
    pose = np.array([0.3, -0.2, 0.4, *rotvec])
    tool = unfiltered(frame="tool").step(wrench(*base_force), pose, 0.02)
    base = unfiltered(frame="base").step(wrench(*base_force), pose, 0.02)
    expected_tool = np.zeros(6)
    expected_tool[tool_motor] = 1.0
    assert np.allclose(tool, expected_tool)
    axis = int(np.flatnonzero(base_force)[0])
    expected_base = np.zeros(6)
    expected_base[2 * axis] = 1.0
    assert np.array_equal(base, expected_base)


@pytest.mark.parametrize(("levels", "d_min"), [(1, 0.3), (2, 0.3), (4, 0.3), (6, 0.0), (4, 1.0)])
@pytest.mark.parametrize("curve", ["linear", "log"])
def test_outputs_take_only_the_quantised_levels_and_reach_each_of_them(
    levels: int, d_min: float, curve: str
) -> None:
    m = unfiltered(levels=levels, d_min=d_min, curve=curve)
    allowed = level_set(levels, d_min)
    seen = []
    for f in np.linspace(-30.0, 30.0, 6001):
        out = m.step(wrench(f, -0.5 * f, 0.25 * f), IDENTITY, 0.02)
        assert in_set(out, allowed), out
        seen.append(out)
    assert in_set(allowed, np.unique(np.concatenate(seen)))


def test_default_levels_step_at_a_geometric_series_of_forces_up_to_saturation() -> None:
    # Defaults: log curve with k = (15 − 3)/3, 4 levels, so thresholds at 3·5^(n/3) N.
    m = unfiltered()
    third = (1 - 0.3) / 3
    for f, drive in [
        (2.99, 0.0),
        (3.01, 0.3),
        (5.12, 0.3),
        (5.14, 0.3 + third),
        (8.76, 0.3 + third),
        (8.78, 0.3 + 2 * third),
        (14.99, 0.3 + 2 * third),
        (15.0, 1.0),
    ]:
        assert m.step(wrench(fz=-f), IDENTITY, 0.02)[5] == pytest.approx(drive), f


def test_the_deadband_is_subtracted_not_just_gated() -> None:
    m = unfiltered(deadband_n=3.0, saturation_n=15.0, curve="linear", levels=255, d_min=0.0)
    # Half-way from the deadband to saturation is half drive (a gate would give 9/15 = 0.6).
    assert m.step(wrench(fx=9.0), IDENTITY, 0.02)[0] == pytest.approx(0.5, abs=1 / 254)


def test_log_curve_gives_more_drive_than_linear_to_a_mid_range_force() -> None:
    for f in (5.5, 6.0, 6.5):
        log = unfiltered(curve="log").step(wrench(fy=-f), IDENTITY, 0.02)[3]
        linear = unfiltered(curve="linear").step(wrench(fy=-f), IDENTITY, 0.02)[3]
        assert log > linear > 0
    fine = {"levels": 255, "d_min": 0.0}
    for f in np.linspace(3.5, 14.5, 23):
        log = unfiltered(curve="log", **fine).step(wrench(fy=-f), IDENTITY, 0.02)[3]
        linear = unfiltered(curve="linear", **fine).step(wrench(fy=-f), IDENTITY, 0.02)[3]
        assert log > linear
    for f in (2.0, 15.0):
        log = unfiltered(curve="log").step(wrench(fy=-f), IDENTITY, 0.02)
        linear = unfiltered(curve="linear").step(wrench(fy=-f), IDENTITY, 0.02)
        assert np.array_equal(log, linear)


@pytest.mark.parametrize("dts", [[0.05], [0.005] * 10, [0.01, 0.002, 0.03, 0.008]])
def test_a_force_step_reaches_63_percent_after_one_time_constant(dts: list[float]) -> None:
    tau = 0.05
    m = GloveMap(
        GloveMapParams(
            frame="base",
            lowpass_s=tau,
            deadband_n=0.0,
            saturation_n=10.0,
            curve="linear",
            levels=255,
            d_min=0.0,
        )
    )
    for dt in dts:
        out = m.step(wrench(fz=10.0), IDENTITY, dt)
    assert sum(dts) == pytest.approx(tau)
    assert m.force_n[2] == pytest.approx(10.0 * (1 - math.exp(-1.0)), rel=1e-9)
    assert out[4] == pytest.approx(1 - math.exp(-1.0), abs=1 / 254)
    # A zero or negative dt holds the filter.
    held = m.force_n.copy()
    m.step(wrench(fz=-50.0), IDENTITY, 0.0)
    m.step(wrench(fz=-50.0), IDENTITY, -1.0)
    assert np.array_equal(m.force_n, held)


def test_reset_forgets_the_filtered_force() -> None:
    m = GloveMap(GloveMapParams(frame="base", lowpass_s=0.1))
    for _ in range(50):
        m.step(wrench(fx=-20.0), IDENTITY, 0.02)
    # Released, the filter still decays: one short step later the motor is on.
    assert m.step(wrench(), IDENTITY, 0.001)[1] > 0
    m.reset()
    assert np.array_equal(m.force_n, np.zeros(3))
    assert np.array_equal(m.step(wrench(), IDENTITY, 0.001), np.zeros(6))


def test_a_non_finite_force_or_tool_orientation_turns_the_motors_off() -> None:
    m = GloveMap(GloveMapParams(lowpass_s=0.0))
    assert m.step(wrench(fx=20.0), IDENTITY, 0.02)[0] == 1.0
    assert np.array_equal(m.step(wrench(fx=math.nan), IDENTITY, 0.02), np.zeros(6))
    assert np.array_equal(m.force_n, np.zeros(3))
    bad_pose = np.array([0.0, 0.0, 0.0, math.inf, 0.0, 0.0])
    assert np.array_equal(m.step(wrench(fx=20.0), bad_pose, 0.02), np.zeros(6))
    # In base mode the orientation is not used, so a bad one does not matter.
    assert unfiltered().step(wrench(fx=20.0), bad_pose, 0.02)[0] == 1.0


def test_wrong_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="shape"):
        unfiltered().step(np.zeros(3), IDENTITY, 0.02)


def test_params_are_validated() -> None:
    with pytest.raises(ValidationError, match="rate_hz"):
        GloveMapParams(rate_hz=60.0)
    with pytest.raises(ValidationError, match="saturation_n"):
        GloveMapParams(deadband_n=5.0, saturation_n=5.0)
    with pytest.raises(ValidationError, match="levels"):
        GloveMapParams(levels=0)
    with pytest.raises(ValidationError):
        GloveMapParams(d_min=1.2)
    with pytest.raises(ValidationError):
        GloveMapParams.model_validate({"deadband": 3.0})
    with pytest.raises(ValidationError):
        GloveMapParams().levels = 5  # type: ignore[misc]


def test_pwm_u8_rounds_clamps_and_drops_non_finite() -> None:
    levels = np.array([0.0, 0.2, 0.5, 0.999, 1.0, 1.5, -0.3, math.nan, math.inf])
    pwm = pwm_u8(levels)
    assert pwm.dtype == np.uint8
    assert pwm.tolist() == [0, 51, 128, 255, 255, 255, 0, 0, 0]


finite = st.floats(allow_nan=False, allow_infinity=False)
vec6 = st.lists(finite, min_size=6, max_size=6).map(np.array)
params = st.builds(
    GloveMapParams,
    frame=st.sampled_from(["tool", "base"]),
    lowpass_s=st.sampled_from([0.0, 1e-9, 0.016, 1.0]),
    curve=st.sampled_from(["linear", "log"]),
    log_k=st.sampled_from([1e-6, 4.0, 100.0]),
    levels=st.integers(1, 255),
    d_min=st.floats(0.0, 1.0),
)


@given(params, st.lists(st.tuples(vec6, vec6, finite), min_size=1, max_size=6))
def test_any_finite_input_gives_levels_in_range_one_motor_per_axis_at_most(
    p: GloveMapParams, samples: list[tuple[np.ndarray, np.ndarray, float]]
) -> None:
    m = GloveMap(p)
    allowed = level_set(p.levels, p.d_min)
    for w, pose, dt in samples:
        out = m.step(w, pose, dt)
        assert out.shape == (6,)
        assert np.isfinite(out).all() and (out >= 0).all() and (out <= 1).all()
        assert not ((out[0::2] > 0) & (out[1::2] > 0)).any()
        assert in_set(out, allowed)
        assert np.isfinite(m.force_n).all()
