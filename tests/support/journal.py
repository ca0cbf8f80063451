"""journald's end of its native protocol for the tests: a real `AF_UNIX` datagram socket that
`sparkd.service.journal` sends to, and the protocol's decoding as systemd documents it
(`KEY=value` lines, or a key line, a little-endian 64-bit length and the value)."""

from __future__ import annotations

import socket
import struct
from pathlib import Path


def decode(data: bytes) -> dict[str, str]:
    """One datagram's fields."""
    fields, at = {}, 0
    while at < len(data):
        end = data.index(b"\n", at)
        line = data[at:end]
        if b"=" in line:
            key, value = line.split(b"=", 1)
            at = end + 1
        else:
            key = line
            (size,) = struct.unpack_from("<Q", data, end + 1)
            start = end + 1 + 8
            value = data[start : start + size]
            assert data[start + size : start + size + 1] == b"\n"
            at = start + size + 1
        fields[key.decode()] = value.decode()
    return fields


class JournalSocket:
    """Bound at `path`; `receive` waits for the next record."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.bind(str(path))
        self._socket.settimeout(5.0)

    def receive(self) -> dict[str, str]:
        return decode(self._socket.recv(1 << 20))

    def close(self) -> None:
        self._socket.close()
