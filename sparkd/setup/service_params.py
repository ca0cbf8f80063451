"""Settings of sparkd as a service on the robot PC: its log level, how long a stalled control
loop may go without a tick, and the Prometheus endpoint. They sit in the setup's `[service]`
table; docs/service.md says what each is for."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, model_validator

from controllers.bounds import bounded
from sparkd.setup.hosts import HostNames, is_loopback, is_wildcard

LogLevel = Literal["debug", "info", "warning", "error"]


class MetricsParams(BaseModel):
    """The Prometheus endpoint (`[service.metrics]`), off unless enabled."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = False
    host: str = "127.0.0.1"
    """Address the endpoint binds; loopback by default (it needs no token: read-only). Any
    other needs `allow_remote`, and a wildcard (`0.0.0.0`, `::`) also `allowed_hosts`."""
    allow_remote: bool = False
    """Allow a bind off loopback: anyone who reaches the address reads the daemon's figures
    (the daemon logs a warning naming it). Only for a trusted network or behind a firewall."""
    allowed_hosts: HostNames = []
    """Names or addresses (no port) scrapers may reach the endpoint by, besides `host` itself
    and, on a loopback bind, `localhost`, `127.0.0.1` and `::1`: a request whose `Host` header
    is none of them, with the port, is refused (403), as the signalling does."""
    port: Annotated[int, bounded(0, 65535)] = 9820
    """Its TCP port; 0 takes a free one (the tests)."""
    refresh_s: Annotated[float, bounded(0.1, 60.0, "s")] = 1.0
    """How often the daemon hands the endpoint fresh figures [s]; scrapes between read the
    last ones, so their number costs the control loop nothing."""

    @model_validator(mode="after")
    def _reach(self) -> MetricsParams:
        if not is_loopback(self.host) and not self.allow_remote:
            raise ValueError(f"host {self.host!r} is not loopback: anyone who reaches it would "
                             "read the daemon's figures; set allow_remote = true to serve "
                             "them there")  # fmt: skip
        if is_wildcard(self.host) and not self.allowed_hosts:
            raise ValueError(f"host {self.host!r} (every address) needs allowed_hosts: the "
                             "names or addresses scrapers reach the robot PC by")  # fmt: skip
        return self


class ServiceParams(BaseModel):
    """`[service]`: the daemon under its service manager."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    log_level: LogLevel = "info"
    """The lowest level logged; SIGHUP reloads it."""
    stall_s: Annotated[float, bounded(0.1, 60.0, "s")] = 2.0
    """A control loop (real clock) without a tick for this long is stalled: the daemon exits
    with status 3, for its service manager to restart it [s]."""
    metrics: MetricsParams = MetricsParams()
