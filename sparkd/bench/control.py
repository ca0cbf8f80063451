"""`sparkd bench`: the control loop on the real clock (the mirror follower, then the force
controller's default preset) beside a plain asyncio.sleep loop, then the
leader path, the force controller, the UR link, the remote link, the offer storm and the browser
(the other `sparkd.bench` modules). Writes `bench/results.json`, keeping the entries already
there; its format and what each figure means: docs/architecture.md, "The bench".
"""

from __future__ import annotations

import asyncio
import datetime
import json
import os
import platform
import time
from pathlib import Path

from sparkd.bench.browser import bench_browser_latency
from sparkd.bench.demo_daemon import run_demo_daemon
from sparkd.bench.force import bench_force
from sparkd.bench.metrics import bench_metrics
from sparkd.bench.offers import bench_offers
from sparkd.bench.record import bench_record
from sparkd.bench.remote import bench_remote
from sparkd.bench.serial import bench_serial
from sparkd.bench.ur import bench_ur
from sparkd.setup.config import Setup, load_setup, load_task, with_follower
from sparkd.timing.stats import Samples
from sparkd.wiring.trials import for_task


def machine() -> str:
    """CPU model, core count and OS of this host."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


async def _sleep_loop(period_s: float, duration_s: float) -> Samples:
    """Periods of a loop that sleeps with asyncio.sleep to absolute deadlines."""
    periods = Samples()
    start = last = time.monotonic()
    k = 1
    while last - start < duration_s:
        await asyncio.sleep(max(start + k * period_s - time.monotonic(), 0.0))
        now = time.monotonic()
        periods.record(now - last)
        last, k = now, k + 1
    return periods


async def _knot(setup: Setup, duration_s: float) -> dict[str, dict[str, object]]:
    """The physics step with the knot task's rope on the table (the demo leader moving the
    arms beside it), and its check: the knot read off the rope's nodes."""
    from sim.task_monitor import TaskMonitor  # MuJoCo: only for the simulated bench

    task = load_task("knot")
    staged = for_task(setup, task, seed=0)
    daemon = await run_demo_daemon(staged, duration_s)
    assert daemon.world is not None
    monitor, checks = TaskMonitor(task, staged.scene, daemon.world), Samples()
    for _ in range(1000):
        began = time.perf_counter()
        monitor.result()
        checks.record(time.perf_counter() - began)
    return {"sim.step_us.knot": daemon.loops[0].work_time.entry(),
            "task.check_us.knot": checks.entry()}  # fmt: skip


async def _measure(config: Path, duration_s: float) -> dict[str, dict[str, object]]:
    setup = load_setup(config)
    daemon = await run_demo_daemon(setup, duration_s)
    control = daemon.control_loop
    world = daemon.loops[0]
    forced = (await run_demo_daemon(with_follower(setup, "force"), duration_s)).control_loop
    baseline = await _sleep_loop(control.period_s, min(duration_s, 3.0))
    return {
        "control.tick_period_us": control.period.entry(),
        "control.tick_work_us": control.work_time.entry(),
        "control.overruns": {"unit": "count", "value": control.overruns},
        "control.tick_period_us.force": forced.period.entry(),
        "control.tick_work_us.force": forced.work_time.entry(),
        "control.overruns.force": {"unit": "count", "value": forced.overruns},
        "sim.step_us": world.work_time.entry(),
        **await _knot(setup, duration_s / 2),
        "baseline.asyncio_sleep_period_us": baseline.entry(),
    }


async def _all(config: Path, duration_s: float, out_dir: Path) -> dict[str, dict[str, object]]:
    results = await _measure(config, duration_s)
    setup = load_setup(config)
    results.update(await bench_serial(setup, duration_s / 2))
    results.update(bench_force(setup))
    results.update(await bench_ur(setup, duration_s))
    results.update(await bench_record(setup, duration_s))
    results.update(await bench_metrics(setup, duration_s))
    results.update(await bench_remote(setup, duration_s))
    results.update(await bench_offers(setup, duration_s))
    results.update(await bench_browser_latency(out_dir, setup, duration_s))
    return results


def run_bench(config: Path, duration_s: float, out: Path) -> str:
    """Measure, merge into `out`, and return a short summary."""
    return write_results(out, asyncio.run(_all(config, duration_s, out.parent)))


def write_results(out: Path, results: dict[str, dict[str, object]], host: str | None = None) -> str:
    """Merge `results` into the results file `out`, and a summary. Each entry names the
    machine (`host`, default this one) and time it was measured on: the runs that fill the
    file (bench, fuzz, study) may be of different machines, and the entries of other runs
    keep their own."""
    doc = json.loads(out.read_text()) if out.exists() else {}
    entries: dict[str, dict[str, object]] = doc.get("results", {})
    for entry in entries.values():  # a file from before the stamps: its header's run
        entry.setdefault("machine", doc.get("machine"))
        entry.setdefault("date", doc.get("date"))
    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    stamp = {"machine": host or machine(), "date": now}
    entries.update({name: {**r, **stamp} for name, r in results.items()})
    machines = sorted({str(e["machine"]) for e in entries.values()})
    doc = {"machines": machines, "results": entries}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    lines = [f"{out}: {stamp['machine']}"]
    for name, r in results.items():
        # Six significant digits: a ratio of 0.9987 must not print as 1.0.
        figure = f"p50 {r['p50']:.1f} p99 {r['p99']:.1f}" if "p50" in r else f"{r['value']:.6g}"
        share = f" ({r['ratio']:.3%} of the deadlines)" if "ratio" in r else ""
        lines.append(f"  {name}: {figure} {r['unit']}{share}")
    return "\n".join(lines)
