"""Bounded settings: the metadata of a number field that must be finite and inside a range.

pydantic's `Field(gt=0)` lets `inf` through and names one bound only; a setting needs both
ends, and its error has to say the whole allowed range so that a user can fix the file without
reading the code. Use as `Annotated[float, positive(0.5, "s")]` (or on an `int`). The range is
readable back (`Bounds`), which is how `controllers.settings_walk` finds a number without one.
The ranges themselves are justified in `docs/architecture.md`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pydantic import GetCoreSchemaHandler, ValidationError
from pydantic_core import CoreSchema, core_schema


@dataclass(frozen=True, slots=True)
class Bounds:
    """A number in [low, high] (in (low, high] with `low_open`) [`unit`], as pydantic metadata:
    anything else, NaN, ±inf and a value of the wrong type included, is refused with the
    allowed range named."""

    low: float
    high: float
    unit: str = ""
    low_open: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"bounds need finite low < high (got {self.low}, {self.high})")

    @property
    def allowed(self) -> str:
        """The range as the error names it: `(0, 0.5] s`."""
        span = f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"
        return f"{span} {self.unit}" if self.unit else span

    def holds(self, value: float) -> bool:
        """`value` is finite and inside the range."""
        above = value > self.low if self.low_open else value >= self.low
        return math.isfinite(value) and above and value <= self.high

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> CoreSchema:
        message = f"must be {'a whole' if source is int else 'a finite'} number in {self.allowed}"

        def check(value: Any, number_of: core_schema.ValidatorFunctionWrapHandler) -> Any:
            try:
                number = number_of(value)
            except ValidationError:
                raise ValueError(message) from None
            if not self.holds(number):
                raise ValueError(message)
            return number

        return core_schema.no_info_wrap_validator_function(check, handler(source))


def bounded(low: float, high: float, unit: str = "", *, low_open: bool = False) -> Bounds:
    """A finite number in [low, high] (in (low, high] with `low_open`) [`unit`]."""
    return Bounds(low, high, unit, low_open)


def positive(high: float, unit: str = "") -> Bounds:
    """A finite number in (0, high] [`unit`]: a gain, a speed, a timeout."""
    return Bounds(0.0, high, unit, low_open=True)
