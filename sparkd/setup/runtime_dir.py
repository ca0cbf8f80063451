"""The daemon's private runtime directory: its control socket and the tokens it makes live in
a directory only its user may enter, so no other user can plant a listener there, read a
token, or replace either (docs/trials.md, "On the robot PC")."""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from sparkd.setup.config import ConfigError


def runtime_dir() -> Path:
    """systemd's runtime directory for the service (`RuntimeDirectory=sparkd`, mode 0700), else
    `sparkd/` in the user's runtime directory, else `sparkd-UID/` in the temporary directory."""
    service = os.environ.get("RUNTIME_DIRECTORY")
    if service:
        return Path(service.split(":")[0])
    user = os.environ.get("XDG_RUNTIME_DIR")
    if user:
        return Path(user) / "sparkd"
    return Path(tempfile.gettempdir()) / f"sparkd-{os.getuid()}"


def private_directory(folder: Path, what: str) -> Path:
    """`folder`, made with mode 0700 if it is missing (its parent must exist). A ConfigError
    naming `what` (the setting it is for) unless it is a real directory (not a symlink) owned
    by this process's user that neither group nor others may enter: in the temporary
    directory another user could have made it first, with a listener of theirs inside."""
    try:
        folder.mkdir(mode=0o700)
    except FileExistsError:
        pass
    except OSError as e:
        raise ConfigError(f"{what}: cannot make {folder}: {e.strerror}") from None
    info = folder.lstat()
    if not stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"{what}: {folder} is not a directory (a symlink or a file): refused")
    if info.st_uid != os.getuid():
        raise ConfigError(f"{what}: {folder} is owned by uid {info.st_uid}, not this user "
                          f"(uid {os.getuid()}): refused")  # fmt: skip
    if info.st_mode & 0o077:
        raise ConfigError(f"{what}: {folder} has mode {stat.S_IMODE(info.st_mode):04o}, open "
                          "to group or others: refused (chmod 700 it)")  # fmt: skip
    return folder
