"""The metrics endpoint's benchmark: the control tick period while a scrape storm (a few
clients on loopback, each scraping up to `RATE_HZ` times a second for the whole run: thousands
of times what a Prometheus server asks) hits the endpoint, beside the same daemon with no
endpoint, in turn; the scrapes answered, and the time one gathering of the figures takes on
the event loop."""

from __future__ import annotations

import asyncio
import http.client
import multiprocessing
import os
import threading
import time
import urllib.request
from multiprocessing.connection import Connection

from sparkd.bench.demo_daemon import demo_daemon, run_demo_daemon
from sparkd.control.daemon import Daemon
from sparkd.service.metrics import DaemonMetrics
from sparkd.service.metrics_endpoint import MetricsEndpoint
from sparkd.setup.config import Setup
from sparkd.setup.service_params import MetricsParams
from sparkd.timing.stats import Samples

PAIRS = 2
"""Runs of each, in turn."""
CLIENTS = 4
"""Scrapers of the storm, each with one request in flight."""
RATE_HZ = 50.0
"""Scrapes a second each client asks at most: the storm's bound."""


async def bench_metrics(setup: Setup, duration_s: float) -> dict[str, dict[str, object]]:
    """Scraped against no endpoint, in turn (`PAIRS` rounds of `duration_s` runs): the storm's
    clients at the daemon's own priority, as a Prometheus server on the robot PC would run,
    and niced (19), which leaves what the endpoint itself costs the daemon."""
    plain, scraped, niced, gathers = Samples(), Samples(), Samples(), Samples()
    scrapes = 0
    for _ in range(PAIRS):
        daemon = await run_demo_daemon(setup, duration_s)
        plain.extend(daemon.control_loop.period)
        for nice, into in ((0, scraped), (19, niced)):
            daemon, count, gathered = await _stormed(setup, duration_s, nice)
            gathers.extend(gathered)
            into.extend(daemon.control_loop.period)
            scrapes += count
    rate = {"unit": "1/s", "value": scrapes / (2 * PAIRS * duration_s), "clients": CLIENTS,
            "bound": CLIENTS * RATE_HZ}  # fmt: skip
    return {
        "metrics.tick_period_us": scraped.entry(),
        "metrics.tick_period_us.niced_storm": niced.entry(),
        "metrics.tick_period_us.baseline": plain.entry(),
        "metrics.scrapes_per_s": rate,
        "metrics.gather_us": gathers.entry(),
    }


async def _stormed(setup: Setup, duration_s: float, nice: int) -> tuple[Daemon, int, Samples]:
    """The demo daemon with its endpoint under a storm whose clients run at `nice`; the
    daemon after `duration_s`, the scrapes answered, and the gatherings' times."""
    daemon = demo_daemon(setup)
    metrics = DaemonMetrics(daemon)
    endpoint = MetricsEndpoint(metrics, MetricsParams(port=0, refresh_s=1.0))
    await endpoint.start()
    assert endpoint.port is not None
    daemon.add_service(endpoint.run)
    context = multiprocessing.get_context("spawn")
    here, there = context.Pipe()
    args = (there, endpoint.port, CLIENTS, duration_s, nice)
    storm = context.Process(target=scrape_storm, args=args, daemon=True)
    storm.start()
    await daemon.run(duration_s)
    count = await asyncio.to_thread(here.recv)
    storm.join()
    return daemon, count, metrics.gather_time


def scrape_storm(conn: Connection, port: int, clients: int, duration_s: float, nice: int) -> None:
    """The storm's process at `nice`: `clients` threads scraping for `duration_s`; sends the
    count."""
    os.nice(nice)
    url = f"http://127.0.0.1:{port}/metrics"
    end = time.monotonic() + duration_s
    counts = [0] * clients

    def scrape(k: int) -> None:
        next_at = time.monotonic()
        while (now := time.monotonic()) < end:
            time.sleep(max(0.0, next_at - now))
            next_at = max(next_at + 1.0 / RATE_HZ, time.monotonic())
            try:
                with urllib.request.urlopen(url, timeout=5) as response:
                    response.read()
                counts[k] += 1
            except (OSError, http.client.HTTPException):
                pass  # refused, cut or timed out: the storm goes on

    threads = [threading.Thread(target=scrape, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    conn.send(sum(counts))
