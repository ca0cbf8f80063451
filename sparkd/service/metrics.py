"""The daemon's figures as Prometheus metric families: the control loop's tick period and work
as histograms, overruns, each arm's mode, engaged and still time, stops by cause, tracking
error and leader samples, and what the wiring adds (UR link restarts, the remote link, the
cameras, the recording). Names and meanings: docs/service.md, "Metrics".

`gather` runs on the event loop at the endpoint's refresh rate and only reads counters the
control path keeps anyway; the text is made and served by the endpoint's own process
(`sparkd.service.metrics_endpoint`), so no scrape ever reaches the control loop."""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Iterable, Mapping

import numpy as np
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
    StateSetMetricFamily,
)

from controllers.guard import ArmMode
from drivers.base import Camera
from drivers.ur.arm import UrArm
from sparkd.control.daemon import Daemon
from sparkd.recording.recorder import Recorder
from sparkd.remote.service import RemoteSide
from sparkd.timing.stats import Samples

Source = Callable[[], Iterable[Metric]]
"""More metric families, read when the figures are gathered."""
Refresh = Callable[[], Awaitable[None]]
"""What must be measured (awaited) before a gathering: the remote link's round trip."""

PERIOD_BUCKETS = (0.5, 0.9, 0.95, 0.98, 1.02, 1.05, 1.1, 1.25, 1.5, 2.0, 3.0, 5.0, 10.0)
"""The tick period's histogram buckets, in control periods."""
WORK_BUCKETS_S = (50e-6, 100e-6, 200e-6, 300e-6, 500e-6, 750e-6, 1e-3, 1.5e-3, 2e-3, 5e-3, 20e-3)


class Histogram:
    """Cumulative bucket counts of a `Samples` ring, advanced by what it recorded since."""

    def __init__(self, samples: Samples, bounds: Iterable[float]) -> None:
        self.samples, self.bounds = samples, np.asarray(tuple(bounds))
        self._counts = np.zeros(self.bounds.size + 1, dtype=np.int64)
        self._sum = 0.0
        self._seen = samples.count

    def family(self, name: str, documentation: str) -> HistogramMetricFamily:
        new = self.samples.newer(self._seen)
        self._seen = self.samples.count
        self._counts += np.bincount(np.searchsorted(self.bounds, new, side="left"),
                                    minlength=self._counts.size)  # fmt: skip
        self._sum += float(new.sum())
        cumulative = np.cumsum(self._counts)
        buckets = [(f"{b:g}", int(c)) for b, c in zip(self.bounds, cumulative, strict=False)]
        buckets.append(("+Inf", int(cumulative[-1])))
        return HistogramMetricFamily(name, documentation, buckets=buckets, sum_value=self._sum)


class DaemonMetrics:
    """Gathers `daemon`'s metric families, and those of `sources`."""

    def __init__(self, daemon: Daemon, sources: Iterable[Source] = ()) -> None:
        self.daemon = daemon
        self.sources = list(sources)
        loop = daemon.control_loop
        self._period = Histogram(loop.period, [b * loop.period_s for b in PERIOD_BUCKETS])
        self._work = Histogram(loop.work_time, WORK_BUCKETS_S)
        self._errors = {name: c.telemetry.tracking_error.count
                        for name, c in daemon.controls.items()}  # fmt: skip
        self.gather_time = Samples()
        """How long each gathering took on the event loop [s] (the benchmark's figure)."""

    def gather(self) -> list[Metric]:
        began = time.perf_counter()
        loop = self.daemon.control_loop
        families: list[Metric] = [
            self._period.family("sparkd_control_tick_period_seconds",
                                "Time between consecutive control ticks."),
            self._work.family("sparkd_control_tick_work_seconds",
                              "Time each control tick took to compute and send."),
            counter("sparkd_control_ticks", "Control ticks run.", loop.ticks),
            counter("sparkd_control_overruns", "Control deadlines missed.", loop.overruns),
        ]  # fmt: skip
        families += self._arms()
        for source in self.sources:
            families += source()
        self.gather_time.record(time.perf_counter() - began)
        return families

    def _arms(self) -> list[Metric]:
        labels = ["arm"]
        mode = StateSetMetricFamily("sparkd_arm_mode", "Each arm's guard mode.", labels=labels)
        engaged = CounterMetricFamily(
            "sparkd_arm_engaged_seconds",
            "Time each arm followed its leader, aligned.",
            labels=labels,
        )
        still = CounterMetricFamily(
            "sparkd_arm_still_seconds",
            "Time each arm did not follow its leader, by the guard's reason.",
            labels=["arm", "cause"],
        )
        stops = CounterMetricFamily(
            "sparkd_arm_stops",
            "Stops of each arm (its guard's and the controller's protective stops), by cause.",
            labels=["arm", "cause"],
        )
        pstops = CounterMetricFamily(
            "sparkd_arm_protective_stops",
            "Protective stops of each arm's controller (e-stops).",
            labels=labels,
        )
        error = GaugeMetricFamily(
            "sparkd_arm_tracking_error_radians",
            "Largest joint tracking error while engaged since the last refresh.",
            labels=labels,
        )
        samples = CounterMetricFamily(
            "sparkd_leader_samples",
            "Leader samples each arm's control path took, or dropped as implausible.",
            labels=["arm", "result"],
        )
        frames = CounterMetricFamily("sparkd_leader_bad_frames", "Leader frames their driver "
                                     "dropped for failing a check.", labels=labels)  # fmt: skip
        for name, c in self.daemon.controls.items():
            t, snap = c.telemetry, c.snapshot
            mode.add_metric([name], {m.value: snap.mode is m for m in ArmMode})
            engaged.add_metric([name], t.engaged_s)
            for cause, seconds in t.still_s.items():
                still.add_metric([name, cause or "none"], seconds)
            for cause, n in t.stops.items():
                stops.add_metric([name, cause or "none"], n)
            pstops.add_metric([name], snap.protective_stops)
            new = t.tracking_error.newer(self._errors[name])
            self._errors[name] = t.tracking_error.count
            error.add_metric([name], float(new.max()) if new.size else 0.0)
            samples.add_metric([name, "good"], c.good_samples)
            samples.add_metric([name, "implausible"], c.bad_samples)
            frames.add_metric([name], c.leader.bad_frames)
        return [mode, engaged, still, stops, pstops, error, samples, frames]


def counter(name: str, documentation: str, value: float) -> CounterMetricFamily:
    """A counter without labels."""
    return CounterMetricFamily(name, documentation, value=value)


def gauge(name: str, documentation: str, value: float) -> GaugeMetricFamily:
    """A gauge without labels."""
    return GaugeMetricFamily(name, documentation, value=value)


def ur_links(arms: Mapping[str, UrArm]) -> Source:
    """The UR link workers' restarts."""

    def gather() -> list[Metric]:
        restarts = CounterMetricFamily("sparkd_ur_link_restarts", "Restarts of each arm's UR "
                                       "link worker.", labels=["arm"])  # fmt: skip
        for name, arm in arms.items():
            restarts.add_metric([name], arm.restarts)
        return [restarts]

    return gather


def remote_link(remote: RemoteSide) -> Source:
    """The remote link: the operator's leader delay and round trip, e-stops by role."""

    def gather() -> list[Metric]:
        delay = remote.leaders.delay_s
        rtt = remote.round_trip_s
        estops = CounterMetricFamily("sparkd_remote_estops", "E-stops the peers sent, by role.",
                                     labels=["role"])  # fmt: skip
        for role, n in remote.estops.items():
            estops.add_metric([role.value], n)
        return [
            gauge("sparkd_remote_operator_connected", "1 while an operator is connected.",
                  remote.signalling.operator is not None),
            gauge("sparkd_remote_leader_delay_seconds", "Delay of the operator's leader "
                  "messages (NaN without an operator).", np.nan if delay is None else delay),
            gauge("sparkd_remote_round_trip_seconds", "The operator link's round trip, from "
                  "its RTCP reports (NaN before one).", np.nan if rtt is None else rtt),
            counter("sparkd_remote_leader_messages", "Leader messages the operator sent.",
                    remote.leaders.received),
            estops,
        ]  # fmt: skip

    return gather


def cameras(cams: Mapping[str, Camera]) -> Source:
    """Each camera's frames, and its rate since the last refresh."""
    seen: dict[str, tuple[int, float | None]] = {n: (c.delivered, None) for n, c in cams.items()}

    def gather() -> list[Metric]:
        frames = CounterMetricFamily("sparkd_camera_frames", "Frames each camera delivered.",
                                     labels=["camera"])  # fmt: skip
        fps = GaugeMetricFamily("sparkd_camera_fps", "Each camera's frame rate since the last "
                                "refresh.", labels=["camera"])  # fmt: skip
        now = time.monotonic()
        for name, camera in cams.items():
            count, (last, at) = camera.delivered, seen[name]
            frames.add_metric([name], count)
            fps.add_metric([name], 0.0 if at is None else (count - last) / max(now - at, 1e-9))
            seen[name] = (count, now)
        return [frames, fps]

    return gather


def recording(recorder: Recorder) -> Source:
    """The recording's state and counts."""

    def gather() -> list[Metric]:
        return [
            gauge("sparkd_recording_active", "1 while an episode is being recorded.",
                  recorder.in_episode),
            gauge("sparkd_recording_failed", "1 once the recording has stopped on a failure.",
                  recorder.failure is not None),
            counter("sparkd_recording_episodes", "Episodes written.", recorder.written),
            counter("sparkd_recording_frames", "Frames written.", recorder.writer.total_frames),
            counter("sparkd_recording_frames_dropped", "Camera pictures the encoders were too "
                    "far behind to take.", recorder.frames_dropped),
        ]  # fmt: skip

    return gather
