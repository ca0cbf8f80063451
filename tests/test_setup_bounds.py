"""Every number of every file sparkd loads is bounded at load (issue #26).

The walk of the schemas (`controllers.settings_walk`) finds each number with its range. Each,
set to NaN, ±inf, a negative, zero or 1e9 in a copy of a shipped (or example) file, is either
refused in one line that names the field and an allowed range, or loads; a setup that loads then
drives the simulated bench for a short run whose every guard output keeps within the UR5e's
published limits (read here from configs/ur5e.toml itself). The runs take about a minute on a
2-core machine: they are marked slow, the refusals are not.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pytest
from pydantic import BaseModel
from typing_extensions import TypedDict

from controllers.bounds import bounded
from controllers.leader_calibration import CalibrationFile
from controllers.settings_walk import ITEM, VALUE, NumericField, numeric_fields
from drivers.scripted_leader import TrajectoryFile
from sim.operator_params import OperatorParams
from sim.task_spec import TaskSpec
from sparkd.cli import main as cli
from sparkd.cli.replay import episode_paths
from sparkd.setup.config import CONFIGS, TASKS, ConfigError, Setup, validate
from sparkd.timing.clock import SimClock
from sparkd.wiring.leaders import make_leaders
from sparkd.wiring.robot import build_sim
from tests.support.configs import copy_configs
from tests.support.recorder import Recorder

VALUES = (math.nan, math.inf, -math.inf, -1.0, 0.0, 1e9)
"""What each number is set to in turn."""
RUN_S = 1.0
"""Simulated time a setup that loads runs for [s]."""
MAX_ACCEL_RAD_S2 = 40.0
"""The most acceleration ur-rtde's speedJ accepts (its rtde_control_interface.h)."""
Q_SLACK_RAD = 1e-3
"""How far past a position limit the simulated servo may carry a joint braking at it [rad]."""


def _toml(path: Path) -> dict[str, Any]:
    with path.open("rb") as f:
        return tomllib.load(f)


PUBLISHED = _toml(CONFIGS / "ur5e.toml")["joints"]
"""The UR5e's joints as configs/ur5e.toml publishes them, read without sparkd's models."""


def _setup_examples() -> list[dict[str, Any]]:
    """configs/sim.toml with its robot and leader inline, and what it leaves empty filled in:
    a rope, a square, a container, a home pose, per-joint stop torques and a bit rate range."""
    data = _toml(CONFIGS / "sim.toml")
    data["robot"], data["leader"] = _toml(CONFIGS / "ur5e.toml"), _toml(CONFIGS / "spark.toml")
    scene = data["scene"]
    scene["ropes"] = [{"xy_m": [-0.2, 0.5]}]
    scene["squares"] = [{"xy_m": [0.45, 0.45], "color": "red"}]
    scene["containers"] = [{"xy_m": [0.3, 0.5]}]
    scene["arms"][0]["home_q_rad"] = scene["arms"][0]["start_q_rad"]
    scene["protective_stop"]["joint_torque_nm"] = [150.0, 150.0, 150.0, 28.0, 28.0, 28.0]
    data["remote"] = {"video_bitrate_kbps": [250, 1500]}
    return [validate(Setup, data, CONFIGS / "sim.toml").model_dump(mode="json")]


def _task_examples() -> list[dict[str, Any]]:
    return [_toml(path) for path in sorted(TASKS.glob("*.toml"))]


def _calibration_examples() -> list[dict[str, Any]]:
    arm = {"joints": {"offset_rad": [0.4, -1.2, 2.9, 0.0, -0.7, 3.0], "sign": [1, -1, 1, -1, 1, 1]},
           "trigger_open_rad": 0.5, "trigger_closed_rad": 1.5}  # fmt: skip
    return [{"version": 1, "arms": {"left": arm, "right": json.loads(json.dumps(arm))}}]


def _trajectory_examples() -> list[dict[str, Any]]:
    start = _toml(CONFIGS / "sim.toml")["scene"]["arms"][0]["start_q_rad"]
    arm = {"t_s": [0.0, 1.0], "q_rad": [start, list(start)], "gripper": [0.0, 1.0],
           "pedal_s": [[0.5, 2.0]], "silent_s": [[1.0, 1.1]]}  # fmt: skip
    return [{"left": arm, "right": json.loads(json.dumps(arm))}]


FILES: dict[str, tuple[type[BaseModel], Callable[[], list[dict[str, Any]]]]] = {
    "setup": (Setup, _setup_examples),
    "task": (TaskSpec, _task_examples),
    "operator": (OperatorParams, lambda: [_toml(CONFIGS / "operator.toml")]),
    "calibration": (CalibrationFile, _calibration_examples),
    "trajectory": (TrajectoryFile, _trajectory_examples),
}
"""Each kind of file sparkd loads: its model and example contents, shipped ones first."""
FOUND = {"setup": 127, "task": 13, "operator": 21, "calibration": 3, "trajectory": 10}
"""How many numbers each holds (the walk may find more, never fewer)."""

LEAVES = [(kind, field) for kind, (model, _) in FILES.items() for field in numeric_fields(model)]


def _locate(data: Any, field: NumericField, create: bool) -> tuple[Any, Any, str] | None:
    """The container and key of `field` in `data` (the first element of a list, the first
    value of a dict) and the path as the errors write it; None where `data` does not hold it.
    With `create`, a missing last key of a table is made (a table of overrides)."""
    node, name = data, ""
    for k, step in enumerate(field.path):
        last = k == len(field.path) - 1
        if step.startswith("["):
            index = 0 if step == ITEM else int(step[1:-1])
            if not isinstance(node, list) or len(node) <= index:
                return None
            key, name = index, f"{name}[{index}]"
        else:
            if not isinstance(node, dict):
                return None
            key = next(iter(node), None) if step == VALUE else step
            if key is None or (key not in node and not (last and create)):
                return None
            name = f"{name}.{key}" if name else str(key)
        if last:
            return node, key, name
        node = node[key]
    return None


def _with(kind: str, field: NumericField, value: float) -> tuple[dict[str, Any], str]:
    """An example of `kind` with `field` set to `value` (an int field's value as an int where
    it is whole), and the field's path in it."""
    examples = FILES[kind][1]()
    for create in (False, True):
        for data in examples:
            if (found := _locate(data, field, create)) is not None:
                node, key, name = found
                whole = field.kind is int and math.isfinite(value) and value == int(value)
                node[key] = int(value) if whole else value
                return data, name
    raise AssertionError(f"no example {kind} file holds {field.name}: add one")


def _outside(value: float, message: str) -> bool:
    """Whether `value` lies outside the first interval, `[a, b]` or `(a, b]`, the message
    names; the interval must be finite."""
    found = re.search(r"([\[(])(-?[\d.e+-]+), (-?[\d.e+-]+)\]", message)
    assert found, f"no allowed range named: {message}"
    low, high = float(found[2]), float(found[3])
    assert math.isfinite(low) and math.isfinite(high), message
    above = value > low if found[1] == "(" else value >= low
    return not (math.isfinite(value) and above and value <= high)


def _judge_refusal(message: str, kind: str, field: NumericField, name: str, value: float) -> None:
    """One line. Refused by the field's own range: it names the field and a finite range
    without the value. Refused by a check across fields: it names the field or its section
    and what is allowed."""
    what = f"{kind} {name} = {value!r}"
    assert "\n" not in message and "Traceback" not in message, f"{what}: {message}"
    if f"{name}: " in message:
        assert _outside(value, message[message.index(f"{name}: ") :]), f"{what}: {message}"
    else:
        assert field.path[-1] in message or field.path[0] in message, f"{what}: {message}"
        assert re.search(r"allowed .*\d", message), f"{what}: nothing allowed: {message}"


@contextmanager
def _named(what: str) -> Iterator[None]:
    """Any exception but a ConfigError or a failed check fails the test naming `what`: a
    traceback where one line naming the field was due."""
    try:
        yield
    except (ConfigError, AssertionError):
        raise
    except Exception as e:
        pytest.fail(f"{what}: {type(e).__name__}: {e}")


def _load(kind: str, data: dict[str, Any]) -> BaseModel:
    return validate(FILES[kind][0], data, Path(f"{kind}.toml"))


async def _run_within_the_published_limits(setup: Setup, what: str) -> None:
    """`setup`'s bench led by the scripted demo for `RUN_S`: every command within the UR5e's
    joint speeds and ur-rtde's acceleration, every arm within its joint ranges."""
    clock = SimClock()
    daemon = build_sim(setup, clock, make_leaders("scripted:demo", setup, clock)[0])
    rec = Recorder(daemon)
    await daemon.run(RUN_S)
    speed = np.array([j["speed_max_rad_s"] for j in PUBLISHED])
    low = np.maximum([j["q_min_rad"] for j in PUBLISHED], setup.robot.column("q_min_rad"))
    high = np.minimum([j["q_max_rad"] for j in PUBLISHED], setup.robot.column("q_max_rad"))
    for arm, outputs in rec.out.items():
        assert outputs, f"{what}: no tick"
        for (t, out), q in zip(outputs, rec.q[arm], strict=True):
            assert np.all(np.abs(out.qd) <= speed + 1e-9), f"{what}: {arm} at {t} s: {out.qd}"
            assert 0.0 < out.accel_rad_s2 <= MAX_ACCEL_RAD_S2, f"{what}: {arm}: {out}"
            inside = (q >= low - Q_SLACK_RAD) & (q <= high + Q_SLACK_RAD)
            assert np.all(inside), f"{what}: {arm} at {t} s: q = {q}"


def test_the_walk_finds_every_number_with_its_range() -> None:
    class Inner(BaseModel):
        gain: Annotated[float, bounded(0.0, 2.0)] = 1.0
        loose: float = 0.0
        on: bool = True
        sign: Literal[1, -1] = 1

    class Overrides(TypedDict, total=False):
        rate_hz: Annotated[float, bounded(1.0, 10.0, "Hz")]

    class Outer(BaseModel):
        inner: Inner | None = None
        items: list[Inner] = []
        pair: tuple[Annotated[int, bounded(1, 9)], float] = (1, 0.0)
        named: dict[str, list[Annotated[float, bounded(-1.0, 1.0, "m")]]] = {}
        table: Overrides = {}
        label: str = ""

    found = {f.name: (f.kind, f.bounds and f.bounds.allowed) for f in numeric_fields(Outer)}
    assert found == {
        "inner.gain": (float, "[0, 2]"), "inner.loose": (float, None),
        "items[].gain": (float, "[0, 2]"), "items[].loose": (float, None),
        "pair[0]": (int, "[1, 9]"), "pair[1]": (float, None),
        "named.{}[]": (float, "[-1, 1] m"), "table.rate_hz": (float, "[1, 10] Hz"),
    }  # fmt: skip


@pytest.mark.parametrize("kind", FILES)
def test_every_number_of_every_file_has_a_finite_range(kind: str) -> None:
    fields = numeric_fields(FILES[kind][0])
    print(f"{kind}: {len(fields)} numeric fields")
    assert len(fields) >= FOUND[kind]
    unbounded = [f.name for f in fields if f.bounds is None]
    assert not unbounded, f"numbers without a range: {', '.join(unbounded)}"
    for f in fields:
        assert f.bounds is not None and math.isfinite(f.bounds.low), f.name
        assert math.isfinite(f.bounds.high) and f.bounds.low < f.bounds.high, f.name


def _tried(kind: str, field: NumericField, value: float) -> tuple[BaseModel | None, str]:
    """`field` set to `value` in an example of `kind`, loaded: the model, or None where it was
    refused as it should be (one line naming the field and a range); and what was tried."""
    data, name = _with(kind, field, value)
    what = f"{kind} {name} = {value!r}"
    try:
        with _named(what):
            loaded = _load(kind, data)
    except ConfigError as e:
        _judge_refusal(str(e), kind, field, name, value)
        return None, what
    assert math.isfinite(value), f"{what}: loaded"
    return loaded, what


@pytest.mark.parametrize(("kind", "field"), LEAVES, ids=[f"{k}:{f.name}" for k, f in LEAVES])
def test_a_bad_number_is_refused_in_one_line_or_loads(kind: str, field: NumericField) -> None:
    for value in VALUES:
        _tried(kind, field, value)


SETUP_LEAVES = [field for kind, field in LEAVES if kind == "setup"]


@pytest.mark.slow
@pytest.mark.parametrize("field", SETUP_LEAVES, ids=[f.name for f in SETUP_LEAVES])
async def test_a_setup_that_loads_keeps_the_arms_within_the_published_limits(
    field: NumericField,
) -> None:
    baseline = _load("setup", FILES["setup"][1]()[0])
    for value in VALUES:
        loaded, what = _tried("setup", field, value)
        if loaded is not None and loaded != baseline:
            assert isinstance(loaded, Setup)
            with _named(what):
                await _run_within_the_published_limits(loaded, what)


@pytest.mark.parametrize(
    ("file", "old", "new", "named"),
    [
        ("sim.toml", "lost_link_s = 0.05", "lost_link_s = 0.05\nstop_decel_rad_s2 = 1e-9",
         ["ur.stop_decel_rad_s2: must be a finite number in [1, 40] rad/s² (got 1e-09)"]),
        ("sim.toml", "[scene]", "[control]\nrate_hz = 2\n\n[scene]",
         ["control.rate_hz: must be a finite number in [100, 1000] Hz (got 2)"]),
        ("sim.toml", "top_z_m = 0.75", "top_z_m = -1000",
         ["scene.table.top_z_m: must be a finite number in [0.3, 1.5] m (got -1000)"]),
        ("sim.toml", "lost_link_s = 0.05", "lost_link_s = 0.05\nrestart_backoff_s = [-1, nan]",
         ["ur.restart_backoff_s[0]: must be a finite number in (0, 60] s (got -1)",
          "ur.restart_backoff_s[1]: must be a finite number in (0, 60] s (got nan)"]),
        ("sim.toml", "[scene]", "[remote]\noffer_rate_per_s = inf\n\n[scene]",
         ["remote.offer_rate_per_s: must be a finite number in (0, 100] 1/s (got inf)"]),
        ("sim.toml", "[scene]", "[remote]\nmax_sessions = 100000\n\n[scene]",
         ["remote.max_sessions: must be a whole number in [2, 64] (got 100000)"]),
        ("ur5e.toml", "q_max_rad = 6.283185307179586", "q_max_rad = 1e9",
         ["joints[0].q_max_rad: must be a finite number in [-6.28319, 6.28319] rad "
          "(got 1000000000.0)"]),
        ("ur5e.toml", "d_m = 0.1625", "d_m = nan",
         ["joints[0].d_m: must be a finite number in [-1, 1] m (got nan)"]),
    ],
)  # fmt: skip
def test_sparkd_check_refuses_each_of_the_issues_settings_in_one_line(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    file: str,
    old: str,
    new: str,
    named: list[str],
) -> None:
    setup = copy_configs(tmp_path)
    edited = tmp_path / file
    edited.write_text(edited.read_text().replace(old, new, 1))
    assert cli.main(["check", str(setup)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == len(named), err
    assert all(f"{edited}: {line}\n" in err for line in named), err


@pytest.mark.parametrize("fps", [0, 101, 29.97, "30", None])
def test_a_dataset_whose_fps_is_out_of_range_is_refused_naming_file_and_value(
    tmp_path: Path, fps: object
) -> None:
    info = tmp_path / "meta" / "info.json"
    info.parent.mkdir()
    info.write_text(json.dumps({"fps": fps} if fps is not None else {}))
    with pytest.raises(ConfigError) as e:
        episode_paths(tmp_path, 0, ["left", "right"])
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"{info}: fps: ")
    assert "[1, 100]" in message and f"(got {fps!r})" in message
