"""The vector types of the parameter models and the kinematics, defined once: fixed-length
lists of bounded numbers for pydantic fields (a setup file's arrays), a tuple for a point in
space."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field

from controllers.bounds import Bounds


def vector(n: int, element: Bounds) -> Any:
    """The field type of a list of `n` numbers, each within `element`."""
    return Annotated[list[Annotated[float, element]], Field(min_length=n, max_length=n)]


XYZ = tuple[float, float, float]
"""A point or a direction in space [m or unitless]."""
