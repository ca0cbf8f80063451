"""What a refused JSON message says: its first problem, where it is and what."""

from __future__ import annotations

from pydantic import ValidationError


def first_error(e: ValidationError, what: str) -> str:
    """`where: message` of `e`'s first error; `what` names the whole when the problem has no
    field (a message that is not JSON at all)."""
    first = e.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or what
    return f"{where}: {first['msg']}"
