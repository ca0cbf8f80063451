"""Whether a task of the simulated bench is done, read off the world's state (and which arms
have held which props on the way). The rules: docs/trials.md, "Tasks in simulation"."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.knot import determinant
from sim.rope import rope_bodies, rope_nodes
from sim.scene import prop_name, rope_name
from sim.scene_spec import SceneSpec
from sim.task_spec import InContainer, OnSquares, TaskSpec, Untied
from sim.world import World

UPRIGHT_TILT_RAD = math.radians(20.0)
"""A piece leaning more than this is down, not standing [rad]."""
RESTING_M = 0.01
"""A piece this close to the table top (its base) rests on it [m]."""


@dataclass(frozen=True, slots=True)
class TaskResult:
    done: bool
    detail: str
    """What is still missing, or "done"."""


class TaskMonitor:
    """Watches `task` in `world` (built from `task_scene`'s `scene`): `update()` after steps
    (it notes which arms have held which props), `result()` at any time."""

    def __init__(self, task: TaskSpec, scene: SceneSpec, world: World) -> None:
        self.task, self.scene, self.model, self.data = task, scene, world.model, world.data
        self.ropes = [rope_bodies(world.model, rope_name(i)) for i in range(len(scene.ropes))]
        self.bodies = [world.model.body(prop_name(i, p)).id for i, p in enumerate(scene.props)]
        self.held_by: list[set[str]] = [set() for _ in scene.props]
        """The arms whose two fingers have touched each prop at once (held it)."""
        self._prop_of = {body: i for i, body in enumerate(self.bodies)}
        self._arm_of = {finger: arm for arm, gripper in world.grippers.items()
                        for finger in gripper.finger_bodies}  # fmt: skip
        self._body_of = world.model.geom_bodyid

    def update(self) -> None:
        """Note which props each arm holds now (a contact with each of its two fingers)."""
        touching: dict[tuple[int, str], set[int]] = {}
        for c in self.data.contact[: self.data.ncon]:
            a, b = int(self._body_of[c.geom1]), int(self._body_of[c.geom2])
            for finger, other in ((a, b), (b, a)):
                arm, prop = self._arm_of.get(finger), self._prop_of.get(other)
                if arm is not None and prop is not None:
                    touching.setdefault((prop, arm), set()).add(finger)
        for (prop, arm), fingers in touching.items():
            if len(fingers) == 2:
                self.held_by[prop].add(arm)

    def result(self) -> TaskResult:
        goal = self.task.goal
        if isinstance(goal, OnSquares):
            missing = [f"{s.color} square {i}" for i, s in enumerate(self.scene.squares)
                       if not any(self._on(i, k) for k in self._of_color(s.color))]  # fmt: skip
            return TaskResult(
                not missing, "done" if not missing else "empty: " + ", ".join(missing)
            )
        if isinstance(goal, InContainer):
            out = [prop_name(i, p) for i, p in enumerate(self.scene.props)
                   if p.kind == goal.prop_kind and not self._inside(i)]  # fmt: skip
            return TaskResult(not out, "done" if not out else "outside: " + ", ".join(out))
        if isinstance(goal, Untied):
            knot = determinant(rope_nodes(self.model, self.data, self.ropes[goal.rope]))
            done = knot == 1
            return TaskResult(done, "done" if done else f"knotted: rope{goal.rope} "
                              f"(knot determinant {knot})")  # fmt: skip
        held = self.held_by[goal.prop]
        arms = {m.name for m in self.scene.arms}
        if held != arms:
            return TaskResult(False, f"held by {sorted(held) or 'no arm'}, not by both")
        if not self._on(goal.square, goal.prop):
            return TaskResult(False, "not standing on its square")
        return TaskResult(True, "done")

    def _of_color(self, color: str) -> list[int]:
        return [i for i, p in enumerate(self.scene.props) if p.color == color]

    def _on(self, square: int, prop: int) -> bool:
        """Prop `prop` stands upright on square `square`, resting on the table."""
        s = self.scene.squares[square]
        body = self.bodies[prop]
        x, y, z = self.data.xpos[body]
        upright = self.data.xmat[body][8] >= math.cos(UPRIGHT_TILT_RAD)
        half = s.size_m / 2
        inside = abs(x - s.xy_m[0]) <= half and abs(y - s.xy_m[1]) <= half
        return bool(upright and inside and z - self.scene.table.top_z_m <= RESTING_M)

    def _inside(self, prop: int) -> bool:
        """Prop `prop`'s centre of mass is within container 0's walls, below its rim."""
        box = self.scene.containers[0]
        x, y, z = self.data.xipos[self.bodies[prop]]
        inside = (
            abs(x - box.xy_m[0]) <= box.inner_m[0] / 2
            and abs(y - box.xy_m[1]) <= box.inner_m[1] / 2
        )
        return bool(inside and z - self.scene.table.top_z_m <= box.height_m)
