"""Loading the TOML setup into pydantic models, with errors that name the file, field and value."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
import tomli_w
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    field_validator,
    model_validator,
)
from typing_extensions import TypedDict

from controllers.bounds import bounded, positive
from controllers.force import PRESET_NAMES, PRESETS, ForceParams
from controllers.glove_map import GloveMapParams
from controllers.gripper_map import GripperMapParams
from controllers.guard import GuardParams
from controllers.kinematics import DHChain
from controllers.leader_calibration import CALIBRATION_VERSION, ArmCalibration, CalibrationFile
from controllers.mirror import MirrorParams
from controllers.robot_model import JOINT_ANGLE, RobotModel
from controllers.vectors import vector
from drivers.scripted_leader import TrajectoryFile
from drivers.ur.params import UrLinkParams
from sim.operator_params import OperatorParams
from sim.scene_spec import SceneSpec
from sim.task_spec import TaskSpec
from sparkd.setup.camera_params import CAMERA_NAME, CameraParams, default_cameras
from sparkd.setup.remote_params import RemoteParams
from sparkd.setup.service_params import ServiceParams

M = TypeVar("M", bound=BaseModel)

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
"""The setups shipped with sparkd (package data; `configs/` at the repository's root links here)."""
DEFAULT_SETUP = CONFIGS / "sim.toml"
"""The simulated bench, the default of every command."""


class ConfigError(Exception):
    """A configuration file is missing, is not TOML, or holds a bad value."""


class LeaderModel(BaseModel):
    """The SPARK leader arms (`configs/spark.toml`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scale: Annotated[float, positive(1.0)]
    """Leader link lengths over the follower's (SPARK: 1:2)."""
    encoder_bits: Annotated[int, bounded(8, 16, "bits")]
    """Resolution of the joint encoders [bits]."""
    reference_q_rad: vector(6, JOINT_ANGLE)
    """The pose a leader is held in while `sparkd calibrate` captures its offsets: the
    follower's home pose [rad]."""


class Ports(BaseModel):
    """Serial ports by arm name; stable paths (`/dev/serial/by-id/...`) survive replugs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    leader: dict[Literal["left", "right"], str] = {}
    glove: dict[Literal["left", "right"], str] = {}


class GloveParams(BaseModel):
    """The force gloves: their serial protocol and the wrench → vibration mapping."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    protocol: Literal["v1", "json"] = "v1"
    """sparkd's glove frames v1, or the published STM32 firmware's JSON."""
    timeout_ms: Annotated[int, bounded(1, 255, "ms")] = 200
    """The glove stops its motors this long after the last frame (v1 only) [ms]."""
    map: GloveMapParams = GloveMapParams()


def _overrides_of(model: type[BaseModel]) -> Any:
    """The type of a table of some of `model`'s fields, each validated as `model` validates it
    (so that a bad one is named at its own path), no other field allowed."""
    fields = {
        name: Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
        for name, info in model.model_fields.items()
    }
    table = TypedDict(f"{model.__name__}Overrides", fields, total=False)  # type: ignore[operator]
    table.__pydantic_config__ = ConfigDict(extra="forbid")  # type: ignore[attr-defined]
    return table


ForceOverrides = _overrides_of(ForceParams)


class ForceConfig(BaseModel):
    """Whether the force controller replaces the mirror follower, and with which parameters."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = False
    """Follow through the force controller instead of the mirror follower."""
    preset: str = "sparkd"
    """The parameter set to start from, a name in `controllers.force.PRESET_NAMES`."""
    overrides: ForceOverrides = {}
    """Fields of `ForceParams` to change from the preset."""

    @field_validator("preset")
    @classmethod
    def _known_preset(cls, name: str) -> str:
        if name not in PRESET_NAMES:
            raise ValueError(f"must be one of the force presets {', '.join(PRESET_NAMES)}")
        return name

    @model_validator(mode="after")
    def _overrides_are_valid(self) -> ForceConfig:
        """Overrides that clash with the preset (a ramp that no longer rises) are refused
        when the setup loads (so `sparkd check` names them), not when the follower is built;
        each override is already in its own range."""
        try:
            self.params()
        except ValidationError as e:
            problems = "; ".join(err["msg"].removeprefix("Value error, ") for err in e.errors())
            raise ValueError(f"overrides of preset {self.preset!r}: {problems}") from None
        return self

    def params(self) -> ForceParams:
        """The preset with the overrides applied, validated."""
        return ForceParams.model_validate({**PRESETS[self.preset].model_dump(), **self.overrides})


class ControlParams(BaseModel):
    """Rates of the daemon's loops."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rate_hz: Annotated[float, bounded(100.0, 1000.0, "Hz")] = 500.0
    """Control tick rate [Hz]; 500 Hz is the UR5e controller's."""
    status_hz: Annotated[float, bounded(0.1, 50.0, "Hz")] = 2.0
    """Refresh rate of the live status line [Hz]."""


class Setup(BaseModel):
    """A whole setup file (`configs/sim.toml` is the default) with the files it names loaded."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    robot: RobotModel
    leader: LeaderModel
    scene: SceneSpec
    control: ControlParams = ControlParams()
    mirror: MirrorParams = MirrorParams()
    guard: GuardParams = GuardParams()
    gripper: GripperMapParams = GripperMapParams()
    glove: GloveParams = GloveParams()
    force: ForceConfig = ForceConfig()
    ports: Ports = Ports()
    ur: UrLinkParams | None = None
    """The UR5e controllers `--backend ur` drives (`configs/lab.example.toml`)."""
    remote: RemoteParams = RemoteParams()
    """The viewer, signalling and peers of the remote modes."""
    cameras: dict[Annotated[str, StringConstraints(pattern=CAMERA_NAME)], CameraParams] = Field(
        default_factory=default_cameras, min_length=1
    )
    """The named cameras, the first the viewer's main view (`[cameras.<name>]`)."""
    service: ServiceParams = ServiceParams()
    """The daemon as a service: logging, the stall limit, metrics (`[service]`)."""

    @model_validator(mode="after")
    def _guard_within_the_robot(self) -> Setup:
        for k, joint in enumerate(self.robot.joints):
            limit = self.guard.speed_limit_rad_s[k]
            if limit > joint.speed_max_rad_s:
                raise ValueError(
                    f"guard.speed_limit_rad_s[{k}] = {limit:g} rad/s exceeds the {joint.name} "
                    f"joint's {joint.speed_max_rad_s:g} rad/s ({self.robot.name}): allowed "
                    f"(0, {joint.speed_max_rad_s:g}]"
                )
        return self

    @model_validator(mode="after")
    def _poses_within_the_joint_ranges(self) -> Setup:
        """The leader's reference pose and each arm's start and home poses inside the robot's
        joint ranges: an arm that starts outside them, or is sent home there, voids them."""
        poses = [("leader.reference_q_rad", self.leader.reference_q_rad)]
        for k, arm in enumerate(self.scene.arms):
            poses.append((f"scene.arms[{k}].start_q_rad", arm.start_q_rad))
            if arm.home_q_rad is not None:
                poses.append((f"scene.arms[{k}].home_q_rad", arm.home_q_rad))
        for where, q in poses:
            for i, (angle, joint) in enumerate(zip(q, self.robot.joints, strict=True)):
                if not joint.q_min_rad <= angle <= joint.q_max_rad:
                    raise ValueError(
                        f"{where}[{i}] = {angle:g} rad is outside robot.joints[{i}] "
                        f"({joint.name}) q_min_rad … q_max_rad: allowed "
                        f"[{joint.q_min_rad:g}, {joint.q_max_rad:g}] rad"
                    )
        return self

    @model_validator(mode="after")
    def _poses_above_the_table(self) -> Setup:
        """Every frame of the DH chain, the TCP's included, above the table top (the TCP's
        floor where that is lower) in the start and home poses: `home` drives the arm there,
        and the simulated arm starts there."""
        chain = DHChain(self.robot)
        floor = self.scene.table.top_z_m - max(self.guard.tcp_floor_below_table_m, 0.0)
        after = [f"after {j.name}" for j in self.robot.joints] + ["the TCP"]
        for k, arm in enumerate(self.scene.arms):
            for pose in ("start_q_rad", "home_q_rad"):
                if (q := getattr(arm, pose)) is None:
                    continue
                z = [arm.base_pos_m[2] + p[2] for _, p in chain.walk(np.asarray(q))[1:]]
                i = int(np.argmin(z))
                if z[i] < floor:
                    raise ValueError(
                        f"scene.arms[{k}].{pose} puts DH frame {i + 1} ({after[i]}) of the "
                        f"robot at z = {z[i]:g} m, under the table (scene.table.top_z_m, less "
                        f"guard.tcp_floor_below_table_m): allowed z ≥ {floor:g} m"
                    )
        return self

    @model_validator(mode="after")
    def _views_on_the_bench(self) -> Setup:
        views = ["front", *(f"{arm.name}/wrist" for arm in self.scene.arms)]
        for name, camera in self.cameras.items():
            if camera.source == "scene" and camera.view not in views:
                raise ValueError(f"cameras.{name}.view = {camera.view!r}: the bench has "
                                 f"{', '.join(views)}")  # fmt: skip
        return self


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def _field_path(loc: tuple[int | str, ...], data: object) -> str:
    """`loc` as the file writes it, `goal.prop`: without the member tag pydantic puts in the
    path of a discriminated union (`goal.handover.prop`), a step the file does not have."""
    out, node = "", data
    for k, part in enumerate(loc):
        if isinstance(node, dict) and part not in node and k < len(loc) - 1:
            continue
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
        if isinstance(node, dict):
            node = node.get(part)
        else:
            inside = isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node)
            node = node[part] if inside else None  # type: ignore[index]
    return out


def validate(model: type[M], data: dict[str, Any], path: Path) -> M:
    """`model` from `data`, or a ConfigError listing each bad field of `path` with its value."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        lines = []
        for err in e.errors():
            where = _field_path(err["loc"], data)
            # A model-level check names its fields and values itself; its input is the model.
            model_level = not where or isinstance(err["input"], dict)
            value = "" if err["type"] == "missing" or model_level else f" (got {err['input']!r})"
            message = err["msg"].removeprefix("Value error, ")
            lines.append(f"{path}: {where + ': ' if where else ''}{message}{value}")
        raise ConfigError("\n".join(lines)) from None


def _load_named(data: dict[str, Any], key: str, model: type[M], base: Path) -> None:
    """Replace `data[key]`, a file name relative to `base`, with that file's model."""
    name = data.get(key)
    if not isinstance(name, str):
        raise ConfigError(f"{base}: {key}: expected the name of a TOML file (got {name!r})")
    path = base.parent / name
    data[key] = validate(model, _read_toml(path), path)


def load_setup(path: str | Path) -> Setup:
    """The setup in `path`; its `robot` and `leader` files are read relative to it."""
    path = Path(path)
    data = _read_toml(path)
    _load_named(data, "robot", RobotModel, path)
    _load_named(data, "leader", LeaderModel, path)
    return validate(Setup, data, path)


def load_trajectory(path: str | Path) -> TrajectoryFile:
    """A leader trajectory file (keyframes per arm)."""
    path = Path(path)
    return validate(TrajectoryFile, _read_toml(path), path)


TASKS = CONFIGS / "tasks"
"""The shipped tasks of the simulated bench, one TOML file each."""


def load_task(name: str) -> TaskSpec:
    """The task `name` (a shipped one, `configs/tasks/NAME.toml`) or the task file `name`."""
    path = Path(name) if name.endswith(".toml") else TASKS / f"{name}.toml"
    if not path.exists():
        shipped = ", ".join(sorted(p.stem for p in TASKS.glob("*.toml")))
        raise ConfigError(f"--task {name}: no such task (shipped: {shipped}; or a .toml file)")
    return validate(TaskSpec, _read_toml(path), path)


OPERATOR = CONFIGS / "operator.toml"
"""The simulated operator of `sparkd study`, each parameter with its source."""


def load_operator(path: str | Path = OPERATOR) -> OperatorParams:
    """The simulated operator's parameters in `path`."""
    path = Path(path)
    return validate(OperatorParams, _read_toml(path), path)


def load_calibration(path: str | Path) -> CalibrationFile:
    """The leader calibration in `path`, or a ConfigError that says how to make one."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(
            f"{path}: no leader calibration: a hardware leader needs one. Connect the SPARK "
            "arms and run `sparkd calibrate --leader serial` (or pass --calibration FILE)"
        )
    return validate(CalibrationFile, _read_toml(path), path)


def write_calibration(path: Path, arms: dict[str, ArmCalibration]) -> CalibrationFile:
    """Write the calibration file of `arms` to `path`."""
    cal = CalibrationFile(version=CALIBRATION_VERSION, arms=arms)  # type: ignore[arg-type]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        "# SPARK leader calibration, written by `sparkd calibrate`.\n"
        + tomli_w.dumps(cal.model_dump(mode="json"))
    )
    return cal


def with_stop_limit(setup: Setup, tool_force_n: float) -> Setup:
    """`setup` with the simulated controllers' protective stop at `tool_force_n` [N]."""
    pstop = setup.scene.protective_stop.model_copy(update={"tool_force_n": tool_force_n})
    scene = setup.scene.model_copy(update={"protective_stop": pstop})
    return setup.model_copy(update={"scene": scene})


def with_follower(setup: Setup, spec: str | None) -> Setup:
    """`setup` with the follower `spec` names: `mirror`, `force` or `force:PRESET`."""
    if spec is None:
        return setup
    kind, _, preset = spec.partition(":")
    if kind == "mirror" and not preset:
        force = setup.force.model_copy(update={"enabled": False})
    elif kind == "force":
        update: dict[str, object] = {"enabled": True}
        if preset:
            update["preset"] = preset
        data = {**setup.force.model_dump(), **update}
        force = validate(ForceConfig, data, Path(f"--follower {spec}"))
    else:
        raise ConfigError(f"--follower {spec!r}: expected mirror, force or force:PRESET")
    return setup.model_copy(update={"force": force})
