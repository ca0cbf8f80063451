"""Benchmarks of one force-controller tick for both arms of the default setup: `force.step_us.*`
through torch (the paper terms; the extra terms slack, then all active; the public autograd
API); the daemon's own path, every term's gradient in closed form (the extra terms slack,
then all active); and the numpy closed form of the paper terms alone.
What each measures: docs/architecture.md, "The bench".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from controllers.force import PRESETS
from controllers.force.closed_form import closed_form
from controllers.force.controller import ForceController, ForceOutput
from controllers.kinematics import DHChain
from sparkd.setup.config import DEFAULT_SETUP, Setup, load_setup
from sparkd.timing.stats import Samples

Entry = dict[str, object]
Case = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""Leader angles, arm angles, residual torques, each (2, 6); the F/T force, (2, 3)."""


def _controller(setup: Setup, preset: str, **options: bool) -> ForceController:
    """`preset`'s controller on the default bench; `options` as `ForceController` takes them."""
    arms = setup.scene.arms
    top = setup.scene.table.top_z_m
    return ForceController(
        PRESETS[preset],
        setup.robot,
        bases=[(a.base_pos_m, a.base_yaw_rad) for a in arms],
        floor_z_m=[top - a.base_pos_m[2] for a in arms],
        **options,
    )


def _crowded(
    setup: Setup, start: np.ndarray, **options: bool
) -> tuple[ForceController, np.ndarray]:
    """The `sparkd` controller where every extra term is active, and the pose it is active at:
    the arms 10 cm apart, the floor plane at the TCPs, the pans 0.2 rad past their margin."""
    q = start.copy()
    q[:, 0] = 2 * math.pi - 0.1
    tcp_z = DHChain(setup.robot).tcp_position(q[0])[2]
    yaw = setup.scene.arms[0].base_yaw_rad
    controller = ForceController(
        PRESETS["sparkd"],
        setup.robot,
        bases=[((-0.05, 0.0, 0.75), yaw), ((0.05, 0.0, 0.75), yaw)],
        floor_z_m=[tcp_z, tcp_z],
        **options,
    )
    return controller, q


def bench_force(
    setup: Setup | None = None, calls: int = 5000, warmup: int = 300
) -> dict[str, Entry]:
    """p50/p99 of one step for both arms [µs], `calls` samples of each."""
    setup = load_setup(DEFAULT_SETUP) if setup is None else setup
    rng = np.random.default_rng(0)
    start = np.array([a.start_q_rad for a in setup.scene.arms])
    crowded_graph, crowded_q = _crowded(setup, start, graph_always=True)
    crowded, _ = _crowded(setup, start)

    def draw(q0: np.ndarray) -> list[Case]:
        return [
            (
                q0 + rng.uniform(-0.3, 0.3, q0.shape),
                q0 + rng.uniform(-0.01, 0.01, q0.shape),
                rng.uniform(-40.0, 40.0, q0.shape),
                rng.uniform(-30.0, 30.0, (len(q0), 3)),
            )
            for _ in range(64)
        ]

    cases, crowded_cases = draw(start), draw(crowded_q)
    paper = _controller(setup, "paper", graph_always=True)
    terms = _controller(setup, "sparkd", graph_always=True)
    shortcut = _controller(setup, "sparkd")
    public = _controller(setup, "paper", direct_engine=False, graph_always=True)
    capacity = setup.robot.column("torque_max_nm")
    dt = 1.0 / setup.control.rate_hz

    def step(c: ForceController) -> Callable[[Case], ForceOutput]:
        return lambda case: c.step(case[0], case[1], case[2], dt, case[3])

    def baseline(case: Case) -> np.ndarray:
        return closed_form(paper.params, case[0], case[1], case[2], capacity)

    runs: dict[str, tuple[Callable[[Case], object], list[Case]]] = {
        "force.step_us.torch": (step(paper), cases),
        "force.step_us.torch_terms": (step(terms), cases),
        "force.step_us.torch_terms_active": (step(crowded_graph), crowded_cases),
        "force.step_us.terms_slack": (step(shortcut), cases),
        "force.step_us.terms_active": (step(crowded), crowded_cases),
        "force.step_us.closed_form": (baseline, cases),
        "force.step_us.torch_autograd_grad": (step(public), cases),
    }
    samples = {name: Samples() for name in runs}
    clock = time.perf_counter
    for k in range(warmup + calls):
        for name, (run, inputs) in runs.items():
            case = inputs[k % len(inputs)]
            t0 = clock()
            run(case)
            elapsed = clock() - t0
            if k >= warmup:
                samples[name].record(elapsed)
    results: dict[str, Entry] = {}
    for name, s in samples.items():
        summary = s.summary(1e6)
        results[name] = {
            "unit": "us",
            "p50": summary["p50"],
            "p99": summary["p99"],
            "n": summary["n"],
        }
    return results


if __name__ == "__main__":
    for name, entry in bench_force().items():
        print(f"{name}: p50 {entry['p50']:.1f} p99 {entry['p99']:.1f} {entry['unit']}")
