"""The guard's hard limits alone: for any command and setting, each only slows joints, never
speeds one up nor turns it around, and each still does its job."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.limits import joint_envelope, scale_to_speed, tcp_floor
from tests.support.examples import examples

speeds = st.lists(st.floats(-10.0, 10.0), min_size=6, max_size=6).map(np.array)
positive = st.floats(1e-3, 50.0)


def assert_only_slows(out: np.ndarray, qd: np.ndarray) -> None:
    assert np.all(np.abs(out) <= np.abs(qd))
    assert np.all(out * qd >= 0.0)


@settings(max_examples=examples(300), deadline=None)
@given(qd=speeds, cap=st.lists(positive, min_size=6, max_size=6).map(np.array))
def test_the_speed_cap_only_slows(qd: np.ndarray, cap: np.ndarray) -> None:
    out = scale_to_speed(qd, cap)
    assert_only_slows(out, qd)
    assert np.all(np.abs(out) <= cap * (1 + 1e-12))


@settings(max_examples=examples(300), deadline=None)
@given(
    qd=speeds,
    q=st.lists(st.floats(-7.0, 7.0), min_size=6, max_size=6).map(np.array),
    accel=positive,
)
def test_the_joint_envelope_only_slows(qd: np.ndarray, q: np.ndarray, accel: float) -> None:
    lower, upper = np.full(6, -2 * math.pi), np.full(6, 2 * math.pi)
    out = joint_envelope(qd, q, lower, upper, accel)
    assert_only_slows(out, qd)
    # Towards a limit no faster than can stop before it; beyond it, not further out.
    up = np.where(q < upper, np.sqrt(2 * accel * np.clip(upper - q, 0, None)), 0.0)
    down = np.where(q > lower, np.sqrt(2 * accel * np.clip(q - lower, 0, None)), 0.0)
    assert np.all(out <= up + 1e-12) and np.all(-out <= down + 1e-12)


@settings(max_examples=examples(500), deadline=None)
@given(
    qd=speeds,
    jz=st.lists(st.one_of(st.floats(-1.0, 1.0), st.floats(-1e-6, 1e-6)), min_size=6,
                max_size=6).map(np.array),
    height=st.one_of(st.floats(-0.5, 0.5), st.floats(-1e-4, 1e-4)),
    decel=st.floats(0.1, 10.0),
)  # fmt: skip
def test_the_tcp_floor_only_slows_the_joints_that_lower_the_tcp(
    qd: np.ndarray, jz: np.ndarray, height: float, decel: float
) -> None:
    out = tcp_floor(qd, height, jz, 0.0, decel)  # the plane at 0: `height` exactly
    assert_only_slows(out, qd)
    raising = jz * qd >= 0.0
    assert np.array_equal(out[raising], qd[raising])  # the others keep their motion
    # The TCP's downward speed within what stops it above the plane (none below it).
    cap = math.sqrt(2 * decel * max(height, 0.0))
    vz = sum(a * b for a, b in zip(jz, out, strict=True))
    assert vz >= -cap - 1e-9
    if jz @ qd >= -cap:
        assert np.array_equal(out, qd)  # nothing to do: nothing done
