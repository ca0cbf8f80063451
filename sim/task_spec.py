"""The seed's tasks on the simulated bench, as settings: what each puts on the table (seeded,
randomised starts) and what done means (`sim.task_monitor` reads it off the world). The
tasks: docs/trials.md, "Tasks in simulation"."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from controllers.bounds import bounded
from sim.scene_spec import Container, Prop, Rope, SceneSpec, Square

INDEX = bounded(0, 99)
"""An index into one of the task's lists; checked against its length too."""


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class OnSquares(_Spec):
    """Every square holds a piece of its colour, standing."""

    kind: Literal["on_squares"] = "on_squares"


class InContainer(_Spec):
    """Every prop of `prop_kind` lies inside container 0."""

    kind: Literal["in_container"] = "in_container"
    prop_kind: Literal["pawn", "rook", "king", "marker"] = "marker"


class Handover(_Spec):
    """Prop `prop` stands on square `square`, and both arms have held it on the way."""

    kind: Literal["handover"] = "handover"
    prop: Annotated[int, INDEX] = 0
    square: Annotated[int, INDEX] = 0


class Untied(_Spec):
    """Rope `rope` is knotted no more (`sim.knot`)."""

    kind: Literal["untied"] = "untied"
    rope: Annotated[int, INDEX] = 0


Goal = Annotated[OnSquares | InContainer | Handover | Untied, Field(discriminator="kind")]


class TaskSpec(_Spec):
    """One task: its props, ropes, marks and container, how much its start varies, and its
    goal."""

    name: str = Field(pattern=r"^[a-z][a-z0-9_-]{0,31}$")
    description: str
    props: list[Prop] = []
    ropes: list[Rope] = []
    squares: list[Square] = []
    containers: list[Container] = Field(default=[], max_length=1)
    start_jitter_m: Annotated[float, bounded(0.0, 0.05, "m")] = 0.01
    """Each prop and rope starts up to this far from its place, in x and in y, drawn from the
    seed [m]."""
    goal: Goal

    @model_validator(mode="after")
    def _consistent(self) -> TaskSpec:
        if not self.props and not self.ropes:
            raise ValueError(f"task {self.name}: props or ropes: a task needs something to move")
        indices = {Untied: [("rope", self.ropes)],
                   Handover: [("prop", self.props), ("square", self.squares)]}  # fmt: skip
        for field, items in indices.get(type(self.goal), []):
            index = getattr(self.goal, field)
            if index >= len(items):
                raise ValueError(
                    f"task {self.name}: goal.{field} = {index}, but the task has "
                    f"{len(items)} {field}(s): allowed [0, {len(items) - 1}]"
                )
        return self


def task_scene(scene: SceneSpec, task: TaskSpec, seed: int) -> SceneSpec:
    """`scene` with `task`'s props and ropes (each moved by the seeded jitter), squares and
    container in place of its own."""
    rng = np.random.default_rng(seed)
    jitter = task.start_jitter_m

    def moved(items: list[Prop] | list[Rope]) -> list[dict[str, object]]:
        shifts = rng.uniform(-jitter, jitter, (len(items), 2))
        return [x.model_dump() | {"xy_m": (np.array(x.xy_m) + d).tolist()}
                for x, d in zip(items, shifts, strict=True)]  # fmt: skip

    fields = {"props": moved(task.props), "ropes": moved(task.ropes),
              "squares": task.model_dump()["squares"],
              "containers": task.model_dump()["containers"]}  # fmt: skip
    return SceneSpec.model_validate(scene.model_dump() | fields)
