"""`sparkd run`: the daemon in a mode, on the simulated bench or the UR5e arms, until Ctrl-C,
SIGTERM or `--duration`, then the run report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sparkd.cli.main import calibration_path
from sparkd.control.report import report
from sparkd.control.signals import recover_on_signal, stop_on_signals
from sparkd.control.status import StatusLine, terminal
from sparkd.remote.service import RemoteSide
from sparkd.service.journal import configure_logging
from sparkd.setup.config import ConfigError, Setup, load_setup, load_task
from sparkd.setup.modes import Mode
from sparkd.setup.runtime_dir import runtime_dir
from sparkd.timing.clock import Clock, RealClock, SimClock
from sparkd.trials.control_socket import default_path
from sparkd.trials.trials_file import TrialsFile
from sparkd.wiring.cameras import make_cameras
from sparkd.wiring.leaders import from_operator, local_leader, make_gloves, make_leaders
from sparkd.wiring.recording import attach_recorder
from sparkd.wiring.remote import attach_token_files, remote_side, remote_sources
from sparkd.wiring.robot import build_sim, build_ur, for_mode, open_ur_arms
from sparkd.wiring.service import attach_service
from sparkd.wiring.trials import attach_control_socket, attach_task, attach_trials, for_task


def _sources(
    args: argparse.Namespace, mode: Mode, setup: Setup, clock: Clock
) -> tuple[dict, dict, list, RemoteSide | None]:
    """Leaders, gloves and their services: the local devices of `--leader`/`--glove`, or in a
    remote mode the operator's, through the remote side."""
    if not mode.remote:
        leader = local_leader(args.leader, args.backend, args.unattended)
        leaders, services = make_leaders(leader, setup, clock, calibration_path(args))
        gloves, glove_services = make_gloves(args.glove, setup, clock)
        return leaders, gloves, [*services, *glove_services], None
    if args.leader is not None or args.glove is not None:
        raise from_operator(mode)
    remote = remote_side(setup, mode, clock, args.backend)
    leaders, gloves = remote_sources(remote, mode)
    return leaders, gloves, [remote.run], remote


def _trials_file(args: argparse.Namespace) -> TrialsFile | None:
    """`--trials`' file, which must be one sparkd may append to."""
    if args.trials is None:
        return None
    try:
        with args.trials.open("a", encoding="utf-8"):
            pass
    except OSError as e:
        raise ConfigError(f"--trials {args.trials}: {e.strerror}") from None
    return TrialsFile(args.trials)


def _listening(path: Path) -> None:
    print(f"sparkd: trials and recovery on this PC: sparkd trial … (socket {path})",
          file=sys.stderr, flush=True)  # fmt: skip


async def run_daemon(args: argparse.Namespace) -> dict:
    """`sparkd run`: until Ctrl-C, SIGTERM or `--duration`; the run report."""
    mode = Mode(args.mode)
    loaded = load_setup(args.config)
    configure_logging(loaded.service.log_level)
    setup = for_mode(loaded, mode, args.follower)
    task = None if args.task is None else load_task(args.task)
    if task is not None and args.backend != "sim":
        raise ConfigError(f"--task {args.task}: tasks are of the simulated bench (--backend sim)")
    if task is not None:
        setup = for_task(setup, task, args.task_seed)
    clock: Clock = SimClock() if args.clock == "sim" else RealClock()
    file = _trials_file(args)
    # Leaders and the remote side first: their errors (a token file, a port) then come before
    # the UR link workers are up, with nothing to close.
    leaders, gloves, jobs, remote = _sources(args, mode, setup, clock)
    arms = await open_ur_arms(setup) if args.backend == "ur" else None
    if arms is None:
        daemon = build_sim(setup, clock, leaders, gloves, jobs)
    else:
        daemon = build_ur(setup, clock, leaders, arms, gloves, jobs)
    trials = attach_trials(daemon, mode, file)
    if task is not None:
        attach_task(daemon, trials, task)
    # Episodes are trials where trials are run (a trials file, a task on the bench), else
    # stretches with an arm engaged.
    by_trials = args.trials is not None or task is not None
    # The cameras run where something takes their pictures: the peers, or the recording.
    try:
        cameras = make_cameras(setup, daemon) if remote or args.record else {}
    except ConfigError:
        for close in daemon.closers:  # the UR link workers are up already
            await close()
        raise
    recorder = None if args.record is None else attach_recorder(
        daemon, args.record, args.fps, args.record_task, trials, by_trials, cameras,
        {name: camera.size for name, camera in setup.cameras.items()},
    )  # fmt: skip
    path = None
    if args.control_socket != "off":
        path = default_path() if args.control_socket is None else Path(args.control_socket)
        attach_control_socket(daemon, trials, path, _listening)
    if remote is not None:
        remote.attach(daemon, cameras, 1.0 / setup.glove.map.rate_hz, trials=trials)
        # The tokens made at start go beside the control socket; the URL holding them only to
        # a person's terminal, never to a log (the journal under systemd).
        signalling, folder = remote.signalling, runtime_dir() if path is None else path.parent
        files = attach_token_files(daemon, signalling, folder)

        async def invite() -> None:  # once the server listens, at the port it took
            await signalling.listening.wait()
            where = signalling.invitation if sys.stderr.isatty() else signalling.directions(files)
            print(f"sparkd: {mode.value}: open the viewer at {where}", file=sys.stderr, flush=True)

        daemon.add_service(invite)
    sinks = await attach_service(daemon, loaded, args.config, load_setup, ur_arms=arms,
                                 remote=remote, cameras=cameras, recorder=recorder,
                                 trials=trials)  # fmt: skip
    if args.status:
        sinks.append(terminal(sys.stderr))
    if sinks:
        daemon.add_loop("status", 1.0 / setup.control.status_hz, StatusLine(daemon, sinks))
    recover_on_signal(daemon)
    await daemon.run(args.duration, stop_on_signals())
    duration = clock.now() if args.duration is None else args.duration
    result = report(daemon, args.mode, args.backend, args.clock, duration)
    if remote is not None:
        result["remote"] = remote.report()
    result["trials"] = [t.model_dump() for t in trials.finished]
    if recorder is not None:
        result["recording"] = recorder.report()
    return result


def summary(result: dict) -> str:
    """The run report in a few lines for the terminal."""
    lines = [
        f"{result['ticks']} ticks, period p99 {result['tick_period_us']['p99']:.0f} µs, "
        f"work p99 {result['tick_work_us']['p99']:.0f} µs, {result['overruns']} overruns"
    ]
    for name, arm in result["arms"].items():
        lines.append(
            f"{name}: tracking p99 {arm['tracking_error_rad']['p99']:.4f} rad, "
            f"max speed {arm['max_speed_rad_s']:.2f} rad/s, "
            f"peak force {arm['peak_tcp_force_n']:.1f} N, e-stops {arm['estops']}, "
            f"engaged {arm['engaged_s']:.1f} s"
        )
        if arm["still_s"] and arm["mode"] not in ("engaged", "aligning"):
            why = f" ({arm['reason']})" if arm["reason"] else ""
            lines.append(f"{name}: {arm['mode']} at the end{why}")
    return "\n".join(lines)
