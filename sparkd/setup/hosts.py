"""Host names and addresses of the daemon's HTTP servers (the signalling, the metrics): which
binds stay on this machine or listen everywhere, and which `Host` headers a server answers, so
that a web page on a rebound DNS name cannot reach it through a browser."""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable
from typing import Annotated

from pydantic import AfterValidator

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
"""The names a loopback bind also answers to."""


def is_loopback(host: str) -> bool:
    """`host` (a name or an address, IPv6 with or without brackets) is this machine only."""
    bare = host.removeprefix("[").removesuffix("]")
    return bare == "localhost" or (is_ip(bare) and ipaddress.ip_address(bare).is_loopback)


def is_wildcard(host: str) -> bool:
    """Binding `host` listens on every address of the machine."""
    return host == "" or (is_ip(host) and ipaddress.ip_address(host).is_unspecified)


def is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def check_host_names(names: list[str]) -> list[str]:
    """`names` if each is a host name or address without scheme or port (an `allowed_hosts`
    setting), else a ValueError naming the first that is not."""
    for name in names:
        bare = name.removeprefix("[").removesuffix("]")
        if not bare or any(c in bare for c in "/ @") or (":" in bare and not is_ip(bare)):
            raise ValueError(f"allowed_hosts: {name!r} is not a host name or address "
                             "(without scheme or port)")  # fmt: skip
    return names


HostNames = Annotated[list[str], AfterValidator(check_host_names)]
"""An `allowed_hosts` setting: names or addresses without scheme or port."""


def url_host(name: str) -> str:
    """A host name or address as a URL or a `Host` header writes it: IPv6 in brackets."""
    bare = name.lower().removeprefix("[").removesuffix("]")
    return f"[{bare}]" if ":" in bare else bare


def known_hosts(bind: str, allowed: Iterable[str], port: int, default_port: int) -> frozenset[str]:
    """The `Host` header values (lower case) a request to a server bound at `bind`:`port` may
    carry: each of the `allowed` names, the bind address unless it is a wildcard, and on
    loopback `LOOPBACK_NAMES`, each with the port, and bare where the port is the scheme's
    `default_port`."""
    names = set(allowed)
    if not is_wildcard(bind):
        names.add(bind)
    if is_loopback(bind):
        names.update(LOOPBACK_NAMES)
    hosts = set()
    for name in names:
        host = url_host(name)
        hosts.add(f"{host}:{port}")
        if port == default_port:
            hosts.add(host)
    return frozenset(hosts)
