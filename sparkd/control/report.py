"""The `--report` JSON of a finished run: the control loop's timing and each arm's figures."""

from __future__ import annotations

from sparkd.control.arm_control import ArmControl
from sparkd.control.daemon import Daemon
from sparkd.control.snapshot import ArmSnapshot


def arm_report(control: ArmControl, end: ArmSnapshot) -> dict[str, object]:
    """The report's figures of one arm; `end`: its snapshot at the run's end."""
    t = control.telemetry
    err = t.tracking_error.summary()
    return {
        "mode": end.mode.value,
        "reason": end.reason,
        "still_s": t.still_s,
        "stops": dict(t.stops),
        "tracking_error_rad": {"p50": err["p50"], "p99": err["p99"], "max": err["max"]},
        "max_speed_rad_s": t.max_speed_rad_s,
        "peak_tcp_force_n": t.peak_tcp_force_n,
        "estops": control.snapshot.protective_stops,
        "engaged_s": t.engaged_s,
        "leader_bad_samples": control.snapshot.leader_bad_samples,
    }


def report(daemon: Daemon, mode: str, backend: str, clock: str, duration_s: float) -> dict:
    """The `--report` JSON of a finished run."""
    loop = daemon.control_loop
    ends = daemon.run_end
    arms = {name: arm_report(c, ends.get(name, c.snapshot)) for name, c in daemon.controls.items()}
    period = loop.period.summary(1e6)
    work = loop.work_time.summary(1e6)
    return {
        "mode": mode,
        "backend": backend,
        "clock": clock,
        "duration_s": duration_s,
        "ticks": daemon.run_ticks,
        "tick_period_us": {"p50": period["p50"], "p99": period["p99"]},
        "tick_work_us": {"p50": work["p50"], "p99": work["p99"]},
        "overruns": loop.overruns,
        "arms": arms,
        **daemon.follower.report(),
    }
