"""Every number a settings model holds, with its range: a walk over the model's field types.

Nested models and typed dicts, lists, tuples, dicts, `Annotated`, `Optional` and unions are
followed down to each `int` or `float`, which comes back with the `Bounds` its annotation
carries (None where it has none). The tests walk every file sparkd loads with it, so that a
number added without a range fails them by name, whatever model it sits in. Pure: reads the
classes, never a file.
"""

from __future__ import annotations

import types
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union, get_args, get_origin, get_type_hints

from pydantic import BaseModel
from typing_extensions import is_typeddict

from controllers.bounds import Bounds

ITEM = "[]"
"""The path step into any element of a list or variable-length tuple."""
VALUE = "{}"
"""The path step into any value of a dict."""


@dataclass(frozen=True, slots=True)
class NumericField:
    """One number a model holds."""

    path: tuple[str, ...]
    """Field names from the root, with `ITEM`, `VALUE` or `[i]` (a fixed tuple's position)
    for the steps into containers."""
    kind: type
    """`int` or `float`."""
    bounds: Bounds | None

    @property
    def name(self) -> str:
        """The path as the setup's errors write it, `robot.joints[].q_min_rad`, `ur.arms.{}.…`."""
        out = ""
        for step in self.path:
            out += step if step.startswith("[") else (f".{step}" if out else step)
        return out


def numeric_fields(model: type[BaseModel], prefix: tuple[str, ...] = ()) -> list[NumericField]:
    """Every number `model` holds, each field's in declaration order."""
    found: list[NumericField] = []
    for name, info in model.model_fields.items():
        found += _walk(info.annotation, tuple(info.metadata), (*prefix, name))
    return found


def _walk(tp: Any, metadata: tuple[Any, ...], path: tuple[str, ...]) -> list[NumericField]:
    origin, args = get_origin(tp), get_args(tp)
    if origin is Annotated:
        return _walk(args[0], metadata + tuple(args[1:]), path)
    if tp is bool or origin is Literal:
        return []
    if tp in (int, float):
        bounds = next((m for m in reversed(metadata) if isinstance(m, Bounds)), None)
        return [NumericField(path, tp, bounds)]
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return numeric_fields(tp, path)
    if is_typeddict(tp):
        hints = get_type_hints(tp, include_extras=True)
        return [f for name, hint in hints.items() for f in _walk(hint, (), (*path, name))]
    if origin in (Union, types.UnionType):
        return [f for arg in args if arg is not type(None) for f in _walk(arg, (), path)]
    if origin is list or (origin is tuple and len(args) == 2 and args[1] is Ellipsis):
        return _walk(args[0], (), (*path, ITEM))
    if origin is tuple:
        return [f for i, arg in enumerate(args) for f in _walk(arg, (), (*path, f"[{i}]"))]
    if origin is dict:
        return _walk(args[1], (), (*path, VALUE))
    return []
