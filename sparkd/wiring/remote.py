"""The remote side of a remote mode, wired to the daemon: the operator's leaders and gloves
through it, and the files of the tokens it made."""

from __future__ import annotations

from pathlib import Path

from drivers.base import Glove, LeaderArm
from sparkd.control.daemon import Daemon
from sparkd.remote.peer_session import Role
from sparkd.remote.service import RemoteSide
from sparkd.remote.signalling import Signalling, ViewerConfig
from sparkd.setup.config import Setup
from sparkd.setup.modes import Mode
from sparkd.setup.runtime_dir import private_directory
from sparkd.timing.clock import Clock


def remote_side(setup: Setup, mode: Mode, clock: Clock, backend: str) -> RemoteSide:
    """The remote side for `setup`'s arms on `backend`, which the viewer config tells peers:
    only a simulated robot offers an operator the page's sliders (and shows the arms), and
    only toward one does `sparkd operator` drive with a script unless told it is unattended."""
    arms = [m.name for m in setup.scene.arms]
    viewer = ViewerConfig.of(setup, backend)
    return RemoteSide(setup.remote, clock, arms, mode.value, viewer)


def remote_sources(remote: RemoteSide, mode: Mode) -> tuple[dict[str, LeaderArm], dict[str, Glove]]:
    """The operator's leaders, and their gloves where `mode` drives them."""
    return dict(remote.leaders.arms), dict(remote.gloves) if mode.glove else {}


def attach_token_files(daemon: Daemon, signalling: Signalling, folder: Path) -> dict[Role, Path]:
    """The tokens `signalling` made, in files of the private `folder` (made if missing) for the
    run, removed at its end; the files by role."""
    files = signalling.save_generated(private_directory(folder, "the token files"))

    async def remove() -> None:
        for path in files.values():
            path.unlink(missing_ok=True)

    daemon.add_closer(remove)
    return files
