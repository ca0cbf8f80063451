"""Settings of sparkd as a service on the robot PC: its log level, how long a stalled control
loop may go without a tick, and the Prometheus endpoint. They sit in the setup's `[service]`
table; docs/service.md says what each is for."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

LogLevel = Literal["debug", "info", "warning", "error"]


class MetricsParams(BaseModel):
    """The Prometheus endpoint (`[service.metrics]`), off unless enabled."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = False
    host: str = "127.0.0.1"
    """Address the endpoint binds; loopback by default (it needs no token: read-only)."""
    port: int = Field(default=9820, ge=0, le=65535)
    """Its TCP port; 0 takes a free one (the tests)."""
    refresh_s: float = Field(default=1.0, ge=0.1, le=60.0)
    """How often the daemon hands the endpoint fresh figures [s]; scrapes between read the
    last ones, so their number costs the control loop nothing."""


class ServiceParams(BaseModel):
    """`[service]`: the daemon under its service manager."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    log_level: LogLevel = "info"
    """The lowest level logged; SIGHUP reloads it."""
    stall_s: float = Field(default=2.0, ge=0.1, le=60.0)
    """A control loop (real clock) without a tick for this long is stalled: the daemon exits
    with status 3, for its service manager to restart it [s]."""
    metrics: MetricsParams = MetricsParams()
