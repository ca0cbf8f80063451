"""The `sparkd` command: `run` (the default), `operator`, `check`, `calibrate`, `bench`,
`trials`, `service` and `sim`. Each command's modules load only when it runs: `sparkd sim ur`
never loads torch, and `run --backend ur` with the mirror follower loads neither torch nor
MuJoCo."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path

from sparkd.cli.study import add_parser as add_study_parser
from sparkd.cli.study import run_study_command
from sparkd.control.daemon import ServiceFailed
from sparkd.setup.config import DEFAULT_SETUP, ConfigError, load_setup
from sparkd.setup.modes import Mode

SOCKET_HELP = "the daemon's control socket (default: in the runtime directory)"
UNATTENDED_HELP = ("let a leader that is not a person's (scripted:NAME) move real arms: no pedal "
                   "under anyone's foot")  # fmt: skip


def calibration_path(args: argparse.Namespace) -> Path:
    return args.calibration or args.config.parent / "calibration.toml"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sparkd", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the daemon (the default command)")
    run.add_argument("--config", type=Path, default=DEFAULT_SETUP, help="setup TOML file")
    run.add_argument(
        "--mode", choices=[m.value for m in Mode], default="local", help="teleoperation mode"
    )
    run.add_argument(
        "--backend",
        choices=["sim", "ur"],
        default="sim",
        help="robot side: sim (MuJoCo in-process) or ur (the UR5e controllers of [ur])",
    )
    run.add_argument("--clock", choices=["sim", "real"], default="real", help="time source")
    run.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    run.add_argument(
        "--leader",
        default=None,
        help="local mode: serial[:PORTS], or scripted:NAME (demo, push, FILE; the default, demo, "
        "on --backend sim only)",
    )
    run.add_argument("--unattended", action="store_true", help=UNATTENDED_HELP)
    run.add_argument("--glove", default=None, help="serial[:PORTS]: force gloves to drive")
    run.add_argument(
        "--follower", default=None, help="mirror, or force[:PRESET] (default: the setup's [force])"
    )
    run.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="leader calibration (default: calibration.toml beside the config)",
    )
    run.add_argument("--report", type=Path, default=None, help="write the run report (JSON)")
    run.add_argument("--status", action="store_true", help="print a live status line")
    run.add_argument(
        "--trials", type=Path, default=None, help="append each trial to this JSONL file"
    )
    run.add_argument("--control-socket", default=None, help=SOCKET_HELP + "; off: none")
    run.add_argument("--task", default=None, help="sim: a task on the bench (chess, markers, "
                     "handover, or a task file)")  # fmt: skip
    run.add_argument("--task-seed", type=int, default=0, help="sim: the task's random start")
    run.add_argument("--record", type=Path, default=None, metavar="DIR",
                     help="record episodes into this LeRobotDataset (v3.0) folder")  # fmt: skip
    run.add_argument("--fps", type=_fps, default=30, metavar="1…100",
                     help="--record: frames per second (default 30)")  # fmt: skip
    run.add_argument("--record-task", default="teleoperation", metavar="TEXT",
                     help="--record: the task of episodes that are no trial's")  # fmt: skip
    replay = sub.add_parser("replay", help="play a recorded episode back on the arms")
    replay.add_argument("root", type=Path, metavar="DIR", help="the dataset (--record's folder)")
    replay.add_argument("--episode", type=int, default=0, help="the episode's index")
    replay.add_argument("--speed", type=_speed, default=1.0, metavar="0.1…2",
                        help="the episode's pace times this (default 1)")  # fmt: skip
    replay.add_argument("--config", type=Path, default=DEFAULT_SETUP, help="setup TOML file")
    replay.add_argument("--backend", choices=["sim", "ur"], default="sim")
    replay.add_argument("--clock", choices=["sim", "real"], default="real", help="time source")
    replay.add_argument("--pedal", default=None, metavar="held|serial[:PORTS]",
                        help="what must be held for the arms to move: the SPARK leaders' "
                        "pedals (serial), or, on the sim backend only, held (the default "
                        "there)")  # fmt: skip
    replay.add_argument("--calibration", type=Path, default=None, help="leader calibration")
    replay.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    replay.add_argument("--report", type=Path, default=None, help="write the run report (JSON)")
    op = sub.add_parser("operator", help="the operator's bridge: local leaders to a remote robot")
    op.add_argument("--robot", required=True, help="the robot's URL (http[s]://host:port)")
    op.add_argument("--token-file", type=Path, default=None, help="the operator token")
    op.add_argument("--config", type=Path, default=DEFAULT_SETUP, help="setup TOML file")
    op.add_argument("--leader", default="serial", help="serial[:PORTS] or scripted:NAME")
    op.add_argument("--unattended", action="store_true", help=UNATTENDED_HELP)
    op.add_argument("--glove", default=None, help="serial[:PORTS]: force gloves to drive")
    op.add_argument("--calibration", type=Path, default=None, help="leader calibration")
    op.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    op.add_argument("--status", action="store_true", help="print the link's live status line")
    op.add_argument("--task", default=None, help="the task key t starts a trial of")
    op.add_argument("--name", default="", help="the operator's name, for the trials")
    check = sub.add_parser("check", help="validate a setup file")
    check.add_argument("config", type=Path)
    cal = sub.add_parser("calibrate", help="calibrate the SPARK leader arms (guided)")
    cal.add_argument("--config", type=Path, default=DEFAULT_SETUP)
    cal.add_argument("--leader", default="serial", help="serial[:PORTS]: the arms to calibrate")
    cal.add_argument("--calibration", type=Path, default=None, help="file to write")
    bench = sub.add_parser(
        "bench", help="benchmarks (control), the e-stop evidence (estops), or fuzzing (fuzz)"
    )
    bench.add_argument("what", nargs="?", choices=["control", "estops", "fuzz"], default="control")
    bench.add_argument("--config", type=Path, default=DEFAULT_SETUP)
    bench.add_argument("--duration", type=float, default=10.0, help="control: seconds per run")
    bench.add_argument("--trials", type=int, default=10, help="estops: trials per condition")
    bench.add_argument("--inputs", type=int, default=10**6, help="fuzz: generated inputs")
    bench.add_argument("--out", type=Path, default=Path("bench"), help="folder of the results")
    trial = sub.add_parser("trial", help="trials and recovery of the daemon on this PC")
    trial.add_argument(
        "action",
        choices=["start", "success", "fail", "abort", "recover", "home", "discard", "status"],
    )
    trial.add_argument("task", nargs="?", default=None, help="start: the task")
    trial.add_argument("--operator", default="", help="start: who operates")
    trial.add_argument("--control-socket", type=Path, default=None, help=SOCKET_HELP)
    dataset = sub.add_parser("dataset", help="a recorded dataset (--record)")
    dataset_sub = dataset.add_subparsers(dest="action", required=True)
    show = dataset_sub.add_parser("show", help="its episodes, and a figure of one")
    show.add_argument("root", type=Path, metavar="DIR", help="the dataset's folder")
    show.add_argument("--episode", type=int, default=0, help="the episode of the figure")
    show.add_argument("--plot", type=Path, default=None, metavar="PNG",
                      help="write the episode's joint, force and M traces here")  # fmt: skip
    trials = sub.add_parser("trials", help="the trials files' report")
    trials_sub = trials.add_subparsers(dest="action", required=True)
    report = trials_sub.add_parser("report", help="time and e-stops per task and mode")
    report.add_argument("files", type=Path, nargs="+", help="trials files (JSONL)")
    report.add_argument("--out", type=Path, default=Path("trials-report"), help="folder to write")
    add_study_parser(sub)
    service = sub.add_parser("service", help="sparkd as a systemd service on this PC")
    service_sub = service.add_subparsers(dest="action", required=True)
    install = service_sub.add_parser("install", help="write the systemd unit for a setup")
    install.add_argument("--config", type=Path, required=True, help="the setup the service runs")
    install.add_argument("--mode", choices=[m.value for m in Mode], default="local")
    install.add_argument("--backend", choices=["sim", "ur"], default="ur")
    install.add_argument("--leader", default=None, metavar="serial[:PORTS]",
                         help="--mode local: the SPARK arms it follows (required)")  # fmt: skip
    install.add_argument("--record", type=Path, default=None, metavar="DIR",
                         help="record episodes into this folder")  # fmt: skip
    install.add_argument("--user", default=None, help="who runs it (default: who ran sudo)")
    install.add_argument("--unit-dir", type=Path, default=Path("/etc/systemd/system"))
    sim = sub.add_parser("sim", help="device emulators for manual use")
    sim_sub = sim.add_subparsers(dest="device", required=True)
    esp = sim_sub.add_parser("esp32", help="emulated SPARK arms (and gloves) on ptys")
    esp.add_argument("--config", type=Path, default=DEFAULT_SETUP)
    esp.add_argument("--protocol", choices=["v1", "json"], default="v1")
    esp.add_argument("--motion", default="demo", help="scripted motion (demo, push, FILE)")
    esp.add_argument("--gloves", action="store_true", help="also emulate a glove per arm")
    esp.add_argument("--duration", type=float, default=None)
    ur = sim_sub.add_parser("ur", help="emulated UR5e controllers and 2F-85s at [ur]'s addresses")
    ur.add_argument("--config", type=Path, default=DEFAULT_SETUP)
    ur.add_argument("--hosts", default=None, help="one address per arm (default: [ur]'s)")
    ur.add_argument("--duration", type=float, default=None)
    return parser


def check(path: Path) -> str:
    """`sparkd check`: the setup loads; one line about it."""
    setup = load_setup(path)
    arms = ", ".join(m.name for m in setup.scene.arms)
    return (
        f"{path}: ok — {setup.robot.name} with {setup.robot.tool.name}; arms {arms}; "
        f"control {setup.control.rate_hz:g} Hz, physics {1 / setup.scene.timestep_s:g} Hz"
    )


def _fps(text: str) -> int:
    """`--fps`: a whole number of frames per second, 1 … 100."""
    if not text.isdigit() or not 1 <= int(text) <= 100:
        raise argparse.ArgumentTypeError(f"{text!r}: a whole number of frames per second, 1 … 100")
    return int(text)


def _speed(text: str) -> float:
    """`--speed`: a replay's pace, 0.1 … 2 times the recorded one."""
    try:
        speed = float(text)
    except ValueError:
        speed = float("nan")
    if not 0.1 <= speed <= 2.0:
        raise argparse.ArgumentTypeError(f"{text!r}: a pace 0.1 … 2 times the recorded one")
    return speed


def main(argv: list[str] | None = None) -> int:
    """`sparkd [COMMAND] ...`: 0 on success, 2 for a bad setting or argument, 1 for a failure
    at run time (the arms were stopped first)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv.insert(0, "run")  # `run` is the default only when no command is named
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="sparkd: %(message)s")
    try:
        if args.command == "check":
            print(check(args.config))
        elif args.command == "bench" and args.what == "estops":
            from sparkd.bench.estops import bench_estops

            print(bench_estops(load_setup(args.config), args.trials, args.out))
        elif args.command == "bench" and args.what == "fuzz":
            from sparkd.bench.control import write_results
            from sparkd.bench.fuzz import bench_fuzz

            results = bench_fuzz(load_setup(args.config), args.inputs)
            print(write_results(args.out / "results.json", results))
        elif args.command == "bench":
            from sparkd.bench.control import run_bench

            print(run_bench(args.config, args.duration, args.out / "results.json"))
        elif args.command == "calibrate":
            from sparkd.cli.calibrate import run_calibration

            out = calibration_path(args)
            print(asyncio.run(run_calibration(load_setup(args.config), args.leader, out)))
        elif args.command == "operator":
            from sparkd.cli.operator import run_operator

            asyncio.run(run_operator(args))
        elif args.command == "trial":
            from sparkd.cli.trial import run_trial

            return run_trial(args)
        elif args.command == "dataset":
            from sparkd.cli.dataset import show_dataset

            print(show_dataset(args.root, args.episode, args.plot), end="")
        elif args.command == "trials":
            from sparkd.cli.trials import write_report

            print(write_report(args.files, args.out), end="")
        elif args.command == "study":
            return run_study_command(args)
        elif args.command == "service":
            from sparkd.cli.service import default_user, install_unit

            args.user = args.user or default_user()
            print(install_unit(args))
        elif args.command == "sim" and args.device == "ur":
            from sparkd.cli.emulators import serve_ur

            hosts = None if args.hosts is None else args.hosts.split(",")
            asyncio.run(serve_ur(load_setup(args.config), hosts, args.duration))
        elif args.command == "replay":
            if args.clock == "sim" and args.backend == "ur":
                raise ConfigError("--backend ur runs on real arms: it needs --clock real")
            from sparkd.cli.replay import prepare_replay
            from sparkd.cli.run import summary

            args.pedal = args.pedal or ("held" if args.backend == "sim" else "serial")

            async def replay() -> dict:  # type: ignore[type-arg]
                return await (await prepare_replay(args)).run(args)

            result = asyncio.run(replay())
            if args.report is not None:
                args.report.write_text(json.dumps(result, indent=2) + "\n")
            replayed = result["replay"]
            print(summary(result))
            ending = "played to the end" if replayed["complete"] else "NOT played to the end"
            print(f"episode {replayed['episode']}: {ending}")
            return 0 if replayed["complete"] else 1
        elif args.command == "sim":
            from sparkd.cli.emulators import run_emulators

            setup = load_setup(args.config)
            run = run_emulators(setup, args.motion, args.protocol, args.gloves, args.duration)
            asyncio.run(run)
        else:
            if args.clock == "sim" and args.duration is None:
                raise ConfigError("--clock sim needs --duration: simulated time has no end")
            if args.clock == "sim" and args.backend == "ur":
                raise ConfigError("--backend ur runs on real arms: it needs --clock real")
            if args.clock == "sim" and args.mode != "local":
                raise ConfigError(f"--mode {args.mode} has remote peers: it needs --clock real")
            from sparkd.cli.run import run_daemon, summary

            result = asyncio.run(run_daemon(args))
            if args.status:
                print(file=sys.stderr)
            if args.report is not None:
                args.report.write_text(json.dumps(result, indent=2) + "\n")
            print(summary(result))
    except ConfigError as e:
        print(f"sparkd: error: {e}", file=sys.stderr)
        return 2
    except ServiceFailed as e:
        print(f"sparkd: error: {e}", file=sys.stderr)
        return 2 if isinstance(e.cause, ConfigError) else 1

    return 0


if __name__ == "__main__":
    raise SystemExit(main())
