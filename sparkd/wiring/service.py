"""The daemon as a service, wired: the service manager's notifications and watchdog, the stall
check, the Prometheus endpoint over what the run has (UR links, remote side, cameras,
recording, trials) and the reload on SIGHUP. docs/service.md says what each does."""

from __future__ import annotations

import asyncio
import signal
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

from drivers.base import Camera
from drivers.ur.arm import UrArm
from sparkd.control.daemon import Daemon
from sparkd.control.status import Sink
from sparkd.recording.recorder import Recorder
from sparkd.remote.service import RemoteSide
from sparkd.service import metrics
from sparkd.service.metrics_endpoint import MetricsEndpoint
from sparkd.service.notify import Notifier
from sparkd.service.readiness import announce
from sparkd.service.reload import Reloader
from sparkd.service.watchdog import Watchdog
from sparkd.setup.config import Setup
from sparkd.setup.hosts import url_host
from sparkd.timing.clock import RealClock
from sparkd.trials.service import Trials


async def attach_service(
    daemon: Daemon,
    loaded: Setup,
    path: Path,
    load: Callable[[Path], Setup],
    *,
    ur_arms: Mapping[str, UrArm] | None = None,
    remote: RemoteSide | None = None,
    cameras: Mapping[str, Camera] | None = None,
    recorder: Recorder | None = None,
    trials: Trials | None = None,
) -> list[Sink]:
    """Everything of `docs/service.md` on `daemon`, before it starts; `loaded`: the setup as
    read from `path` (by `load`), for the reload. The sinks the status line should also go
    to (the service manager's `STATUS=`)."""
    sinks: list[Sink] = []
    notifier = Notifier.from_environment()
    if notifier is not None:
        announce(daemon, notifier, lambda: ur_arms is None or all(a.streaming for a in
                                                                  ur_arms.values()))  # fmt: skip
        sinks.append(notifier.status)
    watch_stalls(daemon, notifier)
    params = daemon.setup.service.metrics
    if params.enabled:
        sources = [
            *([] if ur_arms is None else [metrics.ur_links(ur_arms)]),
            *([] if remote is None else [metrics.remote_link(remote)]),
            *([] if not cameras else [metrics.cameras(cameras)]),
            *([] if recorder is None else [metrics.recording(recorder)]),
            *([] if trials is None else [metrics.trials(trials)]),
        ]
        refreshers = [] if remote is None else [remote.measure_round_trip]
        endpoint = MetricsEndpoint(metrics.DaemonMetrics(daemon, sources), params, refreshers)
        await endpoint.start()
        daemon.add_service(endpoint.run)
        print(f"sparkd: metrics at http://{url_host(params.host)}:{endpoint.port}/metrics",
              file=sys.stderr, flush=True)  # fmt: skip
    reloader = Reloader(daemon, path, loaded, load)
    asyncio.get_running_loop().add_signal_handler(signal.SIGHUP, reloader)
    return sinks


def watch_stalls(daemon: Daemon, notifier: Notifier | None = None) -> None:
    """On the real clock, the stall exit, and `notifier`'s watchdog pings if it keeps one
    (`sparkd.service.watchdog`); simulated time has no stalls to watch."""
    if isinstance(daemon.clock, RealClock):
        Watchdog(daemon, notifier, daemon.setup.service.stall_s).start()
