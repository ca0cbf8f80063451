"""Helper processes (renderers, video encoders) on the CPU time nothing else wants.

SCHED_IDLE runs a process only on a CPU no other thread wants, and any thread that wakes
preempts it at once, so the control loop never waits for a picture (a niced process still cost
it missed deadlines: docs/architecture.md, "Remote operation"). The parent sets it the moment
the process exists: a spawned child spends its first second importing numpy, PyAV or MuJoCo,
and set only by the child, that second ran at the control loop's priority (~130 missed
deadlines at the start of a recording with three cameras). On a machine of more than two CPUs
the helpers also keep off the first one, which is left to the daemon's loops; on two, one CPU
was too few for them beside a local browser (docs/recording.md, "Where the helpers run")."""

from __future__ import annotations

import os
from multiprocessing.process import BaseProcess

SHARED_CPUS = 2
"""On this many CPUs or fewer the helpers may use every one (below)."""


def start_idle(process: BaseProcess) -> None:
    """Start `process` and put it on SCHED_IDLE at once; on a machine of more than
    `SHARED_CPUS` CPUs, on every CPU but the first, which is left to the daemon's loops."""
    process.start()
    assert process.pid is not None
    os.sched_setscheduler(process.pid, os.SCHED_IDLE, os.sched_param(0))
    cpus = os.sched_getaffinity(0)
    if len(cpus) > SHARED_CPUS:
        os.sched_setaffinity(process.pid, cpus - {min(cpus)})
