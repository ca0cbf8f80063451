"""The Prometheus endpoint in a process of its own: the daemon hands it the metric families it
gathered (`sparkd.service.metrics`) every refresh, and it serves the newest as text to every
scrape. A storm of scrapes then costs this process, on the idle scheduling class, never the
control loop (measured: `metrics.tick_period_us` in bench/results.json). Only requests addressed
to one of the endpoint's names are answered, as the signalling does (`sparkd.setup.hosts`)."""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import socket
import threading
from collections.abc import Callable, Iterable
from multiprocessing.connection import Connection
from typing import Any
from wsgiref.simple_server import WSGIRequestHandler

from prometheus_client import CollectorRegistry, make_wsgi_app
from prometheus_client.core import Metric
from prometheus_client.exposition import ThreadingWSGIServer
from prometheus_client.registry import Collector

from sparkd.service.metrics import DaemonMetrics, Refresh
from sparkd.setup.config import ConfigError
from sparkd.setup.hosts import is_loopback, known_hosts
from sparkd.setup.service_params import MetricsParams
from sparkd.timing.idle_process import start_idle

log = logging.getLogger(__name__)

WsgiApp = Callable[[dict[str, Any], Callable[..., Any]], Iterable[bytes]]


class MetricsEndpoint:
    """Serves `metrics`' families at `params.host`:`params.port`, path `/metrics`, refreshed
    every `params.refresh_s`; `refreshers` are awaited before each gathering. `run()` is its
    service coroutine; `port` is the bound port once `start` has returned."""

    def __init__(self, metrics: DaemonMetrics, params: MetricsParams,
                 refreshers: Iterable[Refresh] = ()) -> None:  # fmt: skip
        self.metrics, self.params, self.refreshers = metrics, params, list(refreshers)
        self.port: int | None = None
        self._process: multiprocessing.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._slot: list[list[Metric]] = []
        self._wake = threading.Event()
        self._closed = False

    async def start(self) -> None:
        """Start the endpoint's process and wait until it listens; a port it cannot bind is a
        `ConfigError` naming the setting."""
        context = multiprocessing.get_context("spawn")
        here, there = context.Pipe()
        p = self.params
        process = context.Process(target=serve, args=(there, p.host, p.port, p.allowed_hosts),
                                  daemon=True)  # fmt: skip
        start_idle(process)  # a scrape waits for the control loop, never the other way round
        there.close()
        hello = await asyncio.to_thread(_receive, here)
        if not isinstance(hello, int):
            process.kill()
            here.close()
            raise ConfigError(f"service.metrics: cannot listen on {p.host}:{p.port}: {hello}")
        self.port, self._process, self._conn = hello, process, here
        if not is_loopback(p.host):
            log.warning("service.metrics: serving %s:%d beyond this machine (allow_remote): "
                        "anyone who reaches it reads the daemon's figures",
                        p.host, hello)  # fmt: skip
        threading.Thread(target=self._send, name="metrics-send", daemon=True).start()

    async def run(self) -> None:
        """Hand fresh figures over every refresh until cancelled, then stop the process."""
        if self.port is None:
            await self.start()
        try:
            while True:
                for refresh in self.refreshers:
                    await refresh()
                self._slot[:] = [self.metrics.gather()]  # the sender takes the newest only
                self._wake.set()
                await asyncio.sleep(self.params.refresh_s)
        finally:
            self.close()

    def _send(self) -> None:
        """The sender thread: pickling and the pipe's writes stay off the event loop."""
        while self._wake.wait() and not self._closed:
            self._wake.clear()
            if not self._slot:
                continue
            families = self._slot.pop()
            try:
                assert self._conn is not None
                self._conn.send(families)
            except (OSError, ValueError):
                return  # the process is gone; the daemon goes on without metrics

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        if self._process is not None:
            self._process.kill()
            self._process.join(1.0)
        if self._conn is not None:
            self._conn.close()


def _receive(conn: Connection) -> object:
    try:
        return conn.recv()
    except EOFError:
        return "the endpoint's process ended"


class _Newest(Collector):
    """The families last received."""

    def __init__(self) -> None:
        self.families: list[Metric] = []

    def collect(self) -> Iterable[Metric]:
        return self.families


class _Quiet(WSGIRequestHandler):
    """No line on stderr per request."""

    def log_message(self, format: str, *args: object) -> None:
        pass


def host_checked(app: WsgiApp, hosts: frozenset[str]) -> WsgiApp:
    """`app` for requests whose `Host` header is one of `hosts` (lower case); any other gets
    403 before `app` sees it: a page on a rebound DNS name cannot read the figures."""

    def checked(environ: dict[str, Any], start_response: Callable[..., Any]) -> Iterable[bytes]:
        host = environ.get("HTTP_HOST", "")
        if host.lower() in hosts:
            return app(environ, start_response)
        start_response("403 Forbidden", [("Content-Type", "text/plain; charset=utf-8")])
        return [f"unknown Host {host[:100]!r} (see [service.metrics] allowed_hosts)\n".encode()]

    return checked


def serve(conn: Connection, host: str, port: int, allowed_hosts: list[str]) -> None:
    """The endpoint's process: listen, report the port (or why not), then keep the newest
    families until the daemon closes the pipe."""
    newest = _Newest()
    registry = CollectorRegistry(auto_describe=False)
    registry.register(newest)
    try:
        family, *_, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                 flags=socket.AI_PASSIVE)[0]  # fmt: skip
        server_class = type("Server", (ThreadingWSGIServer,), {"address_family": family})
        server = server_class((address[0], port), _Quiet)
    except OSError as e:
        conn.send(e.strerror or str(e))
        return
    hosts = known_hosts(host, allowed_hosts, server.server_port, default_port=80)
    server.set_app(host_checked(make_wsgi_app(registry), hosts))
    threading.Thread(target=server.serve_forever, name="metrics-http", daemon=True).start()
    conn.send(server.server_port)
    try:
        while True:
            newest.families = conn.recv()
    except (EOFError, OSError):
        pass  # the daemon went away
