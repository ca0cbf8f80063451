"""The bimanual bench as one MuJoCo model: floor, table, both arms with grippers, the props (chess
pieces, markers), a knotted rope, the squares marked on the table and a box."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco

from controllers.robot_model import RobotModel
from sim.mjcf import arm_mjcf, fmt, look_at
from sim.rope import add_rope, centre_line
from sim.scene_spec import Container, Prop, SceneSpec

WORLD_BIT = 1
"""contype bit of the floor, the table and the props; they collide with everything."""
ARM_BITS = {"left": 2, "right": 4}
"""contype bit of each arm: an arm's geoms collide with the world and the other arm only."""
ALL_BITS = 0x7FFF_FFFF

_PIECES: dict[str, list[tuple[str, str, tuple[float, float, float], float]]] = {
    # (geom type, size, centre above the board [m], mass [kg]) per part, bottom at z = 0.
    "pawn": [
        ("cylinder", "0.014 0.006", (0.0, 0.0, 0.006), 0.012),
        ("capsule", "0.008 0.011", (0.0, 0.0, 0.023), 0.006),
        ("sphere", "0.011", (0.0, 0.0, 0.042), 0.006),
    ],
    "rook": [
        ("cylinder", "0.016 0.006", (0.0, 0.0, 0.006), 0.014),
        ("cylinder", "0.012 0.02", (0.0, 0.0, 0.032), 0.016),
        ("cylinder", "0.014 0.006", (0.0, 0.0, 0.058), 0.01),
    ],
    "king": [
        ("cylinder", "0.019 0.007", (0.0, 0.0, 0.007), 0.02),
        ("capsule", "0.011 0.0255", (0.0, 0.0, 0.0395), 0.02),
        ("cylinder", "0.014 0.005", (0.0, 0.0, 0.07), 0.01),
        ("box", "0.003 0.003 0.006", (0.0, 0.0, 0.081), 0.005),
    ],
    "marker": [
        ("cylinder", "0.009 0.06", (0.0, 0.0, 0.06), 0.012),
        ("cylinder", "0.006 0.008", (0.0, 0.0, 0.128), 0.003),
    ],
}
"""Chess pieces of plausible size (pawn 5 cm, rook 6 cm, king 9 cm) and mass (24–55 g), and a
marker pen (12 cm, 15 g)."""
COLORS = {"natural": "0.93 0.9 0.82 1", "red": "0.8 0.15 0.12 1", "green": "0.15 0.6 0.2 1",
          "blue": "0.15 0.3 0.8 1"}  # fmt: skip
"""Each `Color`'s RGBA."""
WALL_M = 0.006
"""A container's wall and floor thickness [m]."""

FRONT_CAMERA_POS_M = (0.0, -0.9, 1.6)
"""The "front" camera stands behind the arm bases, where the operator's head would be [m]."""
FRONT_CAMERA_TARGET_M = (0.0, 0.45, 0.8)
"""The point of the workspace it looks at [m]."""


def scene_xml(robot: RobotModel, scene: SceneSpec) -> str:
    """The whole bench as MJCF text; arm parts are named "<arm name>/…" (see `mjcf.ArmNames`)."""
    root = ET.Element("mujoco", model="sparkd bench")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    option = ET.SubElement(
        root, "option", timestep=fmt(scene.timestep_s), integrator="implicitfast"
    )
    # Resting pieces fall asleep (no collision or solver work) until something touches them;
    # awake, they cost more than both arms together.
    ET.SubElement(option, "flag", sleep="enable")
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="720")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset,
        "texture",
        name="grid",
        type="2d",
        builtin="checker",
        width="512",
        height="512",
        rgb1="0.32 0.34 0.36",
        rgb2="0.26 0.28 0.3",
    )
    ET.SubElement(asset, "material", name="floor", texture="grid", texrepeat="8 8")
    world = ET.SubElement(root, "worldbody")
    for section in ("actuator", "equality", "sensor"):
        ET.SubElement(root, section)

    world_geom = {"contype": str(WORLD_BIT), "conaffinity": str(ALL_BITS)}
    ET.SubElement(world, "light", name="key", pos="0 -0.5 3", dir="0 0.3 -1", directional="true")
    ET.SubElement(
        world, "light", name="fill", pos="1.5 1.5 2.5", dir="-0.5 -0.5 -1", diffuse="0.3 0.3 0.3"
    )
    ET.SubElement(
        world, "geom", name="floor", type="plane", size="4 4 0.1", material="floor", **world_geom
    )
    table = scene.table
    top = table.top_z_m
    ET.SubElement(
        world,
        "geom",
        name="table",
        type="box",
        rgba="0.55 0.42 0.3 1",
        size=fmt((table.size_xy_m[0] / 2, table.size_xy_m[1] / 2, top / 2)),
        pos=fmt((*table.center_xy_m, top / 2)),
        **world_geom,
    )
    ET.SubElement(
        world,
        "camera",
        name="front",
        pos=fmt(FRONT_CAMERA_POS_M),
        xyaxes=fmt(look_at(FRONT_CAMERA_POS_M, FRONT_CAMERA_TARGET_M, (0.0, 0.0, 1.0))),
        fovy="60",
    )
    for i, prop in enumerate(scene.props):
        _piece(world, prop_name(i, prop), prop, top, world_geom)
    for i, rope in enumerate(scene.ropes):
        add_rope(world, rope_name(i), centre_line(rope, top), rope, world_geom, COLORS[rope.color])
    for i, square in enumerate(scene.squares):
        # A thin slab just above the top, drawn only (contype 0): pieces stand on the table.
        half = square.size_m / 2
        ET.SubElement(world, "geom", name=f"square{i}", type="box", rgba=COLORS[square.color],
                      size=fmt((half, half, 0.0005)), pos=fmt((*square.xy_m, top + 0.0005)),
                      contype="0", conaffinity="0")  # fmt: skip
    for i, box in enumerate(scene.containers):
        _container(world, f"container{i}", box, top, world_geom)

    for mount in scene.arms:
        arm = arm_mjcf(
            robot,
            scene.servo,
            f"{mount.name}/",
            mount.base_pos_m,
            mount.base_yaw_rad,
            ARM_BITS[mount.name],
        )
        for section in ("worldbody", "actuator", "equality", "sensor"):
            part = arm.find(section)
            if part is not None:
                root.find(section).extend(part)
    return ET.tostring(root, encoding="unicode")


def build_scene(robot: RobotModel, scene: SceneSpec) -> mujoco.MjModel:
    """The compiled bench model."""
    return mujoco.MjModel.from_xml_string(scene_xml(robot, scene))


def prop_name(index: int, prop: Prop) -> str:
    """The body (and free joint) name of the scene's `index`-th prop: "king0", "pawn2", …"""
    return f"{prop.kind}{index}"


def rope_name(index: int) -> str:
    """The name of the scene's `index`-th rope (its bodies are "<name>_<segment>")."""
    return f"rope{index}"


def _piece(world: ET.Element, name: str, prop: Prop, top_z_m: float, geom: dict[str, str]) -> None:
    """A free chess piece standing on the table top."""
    body = ET.SubElement(world, "body", name=name, pos=fmt((*prop.xy_m, top_z_m)))
    ET.SubElement(body, "freejoint", name=name)
    for k, (kind, size, pos, mass) in enumerate(_PIECES[prop.kind]):
        ET.SubElement(
            body,
            "geom",
            name=f"{name}_{k}",
            type=kind,
            size=size,
            pos=fmt(pos),
            mass=fmt(mass),
            rgba=COLORS[prop.color],
            **geom,
        )


def _container(world: ET.Element, name: str, box: Container, top_z_m: float,
               geom: dict[str, str]) -> None:  # fmt: skip
    """An open box fixed on the table: a floor and four walls."""
    body = ET.SubElement(world, "body", name=name, pos=fmt((*box.xy_m, top_z_m)))
    (lx, ly), h, w = box.inner_m, box.height_m, WALL_M
    parts = {
        "floor": ((lx / 2 + w, ly / 2 + w, w / 2), (0.0, 0.0, w / 2)),
        "wall_x0": ((w / 2, ly / 2 + w, h / 2), (-(lx + w) / 2, 0.0, h / 2)),
        "wall_x1": ((w / 2, ly / 2 + w, h / 2), ((lx + w) / 2, 0.0, h / 2)),
        "wall_y0": ((lx / 2, w / 2, h / 2), (0.0, -(ly + w) / 2, h / 2)),
        "wall_y1": ((lx / 2, w / 2, h / 2), (0.0, (ly + w) / 2, h / 2)),
    }
    for part, (size, pos) in parts.items():
        ET.SubElement(body, "geom", name=f"{name}_{part}", type="box", size=fmt(size),
                      pos=fmt(pos), rgba="0.35 0.35 0.4 1", **geom)  # fmt: skip
