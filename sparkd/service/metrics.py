"""The daemon's figures as Prometheus metric families: the control loop's tick period and work
as histograms, overruns, each arm's mode, engaged and still time, stops by cause, tracking
error and leader samples, and what the wiring adds (UR link restarts, the remote link and each
peer's video, the cameras, the recording, the trials). Names and meanings: docs/service.md,
"Metrics".

`gather` runs on the event loop at the endpoint's refresh rate and only reads counters the
control path keeps anyway; the text is made and served by the endpoint's own process
(`sparkd.service.metrics_endpoint`), so no scrape ever reaches the control loop."""

from __future__ import annotations

import itertools
import time
from collections.abc import Awaitable, Callable, Hashable, Iterable, Mapping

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
from sparkd.remote.peer_session import PeerSession
from sparkd.remote.service import RemoteSide
from sparkd.timing.stats import Samples
from sparkd.trials.service import Trials

Source = Callable[[], Iterable[Metric]]
"""More metric families, read when the figures are gathered."""
Refresh = Callable[[], Awaitable[None]]
"""What must be measured (awaited) before a gathering: the remote link's round trip."""

PERIOD_BUCKETS = (0.5, 0.9, 0.95, 0.98, 1.02, 1.05, 1.1, 1.25, 1.5, 2.0, 3.0, 5.0, 10.0)
"""The tick period's histogram buckets, in control periods."""
WORK_BUCKETS_S = (50e-6, 100e-6, 200e-6, 300e-6, 500e-6, 750e-6, 1e-3, 1.5e-3, 2e-3, 5e-3, 20e-3)
TRIAL_STATES = ("idle", "running", "paused")
"""`sparkd_trial_state`'s states: no trial, one running, one whose timer an e-stop paused."""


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


class Rates:
    """Rates of growing counts since the last gathering, by key [1/s]: 0 for a key the last
    gathering did not see (the first gathering, a new peer's track); keys seen no more are
    forgotten."""

    def __init__(self) -> None:
        self._last: dict[Hashable, tuple[int, float]] = {}
        self._next: dict[Hashable, tuple[int, float]] = {}

    def per_s(self, key: Hashable, count: int, now_s: float) -> float:
        self._next[key] = (count, now_s)
        last = self._last.get(key)
        return 0.0 if last is None else (count - last[0]) / max(now_s - last[1], 1e-9)

    def gathered(self) -> None:
        """The gathering is over: its counts are the next one's baseline."""
        self._last, self._next = self._next, {}


class PeerLabels:
    """The `peer` label of each open peer session: its role and the smallest index no other
    open session of that role holds (`operator-0`, `viewer-2`), so there are never more
    labels than sessions allowed, and a session keeps its label while it lasts."""

    def __init__(self) -> None:
        self._labels: dict[PeerSession, str] = {}

    def of(self, sessions: Iterable[PeerSession]) -> dict[PeerSession, str]:
        open_ = {s for s in sessions if not s.closed}
        self._labels = {s: label for s, label in self._labels.items() if s in open_}
        for session in open_ - self._labels.keys():
            held = set(self._labels.values())
            labels = (f"{session.role.value}-{i}" for i in itertools.count())
            self._labels[session] = next(label for label in labels if label not in held)
        return self._labels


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
    """The remote link: the operator's leader delay, round trip and messages (taken and
    dropped), haptics sent and skipped, events dropped, e-stops by role, and each peer's
    video by camera."""
    peers, rates = PeerLabels(), Rates()

    def gather() -> list[Metric]:
        leaders, signalling = remote.leaders, remote.signalling
        delay = leaders.delay_s
        rtt = remote.round_trip_s
        estops = CounterMetricFamily("sparkd_remote_estops", "E-stops the peers sent, by role.",
                                     labels=["role"])  # fmt: skip
        for role, n in remote.estops.items():
            estops.add_metric([role.value], n)
        dropped = CounterMetricFamily(
            "sparkd_remote_leader_messages_dropped",
            "Leader messages the robot dropped: malformed, too late, or older than one taken.",
            labels=["reason"],
        )
        for reason, n in (("bad", leaders.bad_messages), ("late", leaders.late),
                          ("old", leaders.old)):  # fmt: skip
            dropped.add_metric([reason], n)
        haptics = CounterMetricFamily(
            "sparkd_remote_haptics_messages",
            "Haptics messages to the peers: sent, or skipped (the peer's channel still busy).",
            labels=["result"],
        )
        haptics.add_metric(["sent"], remote.haptics_sent)
        haptics.add_metric(["skipped"], remote.haptics_skipped)
        events = CounterMetricFamily("sparkd_remote_events_dropped", "Events from the peers "
                                     "dropped: malformed, or past the session's rate limit.",
                                     labels=["reason"])  # fmt: skip
        events.add_metric(["bad"], signalling.bad_events)
        events.add_metric(["over_limit"], signalling.events_over_limit)
        return [
            gauge("sparkd_remote_operator_connected", "1 while an operator is connected.",
                  remote.signalling.operator is not None),
            gauge("sparkd_remote_leader_delay_seconds", "Delay of the operator's leader "
                  "messages (NaN without an operator).", np.nan if delay is None else delay),
            gauge("sparkd_remote_round_trip_seconds", "The operator link's round trip, from "
                  "its RTCP reports (NaN before one).", np.nan if rtt is None else rtt),
            counter("sparkd_remote_leader_messages", "Leader messages the robot took from "
                    "the operator.", leaders.received),
            dropped,
            haptics,
            events,
            estops,
            *peer_video(peers.of(signalling.sessions), rates),
        ]  # fmt: skip

    return gather


def peer_video(labels: Mapping[PeerSession, str], rates: Rates) -> list[Metric]:
    """The frames each peer (by its label in `labels`) was sent of each camera, and their rate
    since the last gathering."""
    names = ["peer", "camera"]
    frames = CounterMetricFamily("sparkd_remote_video_frames", "Video frames sent to each peer, "
                                 "by camera.", labels=names)  # fmt: skip
    fps = GaugeMetricFamily("sparkd_remote_video_fps", "Each peer's video frame rate by camera "
                            "since the last refresh.", labels=names)  # fmt: skip
    now = time.monotonic()
    for session, peer in labels.items():
        for camera, track in session.video.items():
            frames.add_metric([peer, camera], track.sent)
            fps.add_metric([peer, camera], rates.per_s(track, track.sent, now))
    rates.gathered()
    return [frames, fps]


def cameras(cams: Mapping[str, Camera]) -> Source:
    """Each camera's frames, and its rate since the last refresh."""
    rates = Rates()

    def gather() -> list[Metric]:
        frames = CounterMetricFamily("sparkd_camera_frames", "Frames each camera delivered.",
                                     labels=["camera"])  # fmt: skip
        fps = GaugeMetricFamily("sparkd_camera_fps", "Each camera's frame rate since the last "
                                "refresh.", labels=["camera"])  # fmt: skip
        now = time.monotonic()
        for name, camera in cams.items():
            frames.add_metric([name], camera.delivered)
            fps.add_metric([name], rates.per_s(name, camera.delivered, now))
        rates.gathered()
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


def trials(trials: Trials) -> Source:
    """The trial's state, and the e-stops the trials recorded by arm and cause."""

    def gather() -> list[Metric]:
        trial = trials.current
        now = "idle" if trial is None else "paused" if trial.paused else "running"
        state = StateSetMetricFamily("sparkd_trial_state", "The trial's state: none, running, "
                                     "or paused by an e-stop.")  # fmt: skip
        state.add_metric([], {s: s == now for s in TRIAL_STATES})
        estops = CounterMetricFamily("sparkd_trial_estops", "E-stops recorded in trials (one "
                                     "per arm stopped), by arm and cause.",
                                     labels=["arm", "cause"])  # fmt: skip
        for (arm, cause), n in trials.estops.items():
            estops.add_metric([arm, cause], n)
        return [state, estops]

    return gather
