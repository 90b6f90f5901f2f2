"""Running rollouts: in this process, on a process pool, or as Ray tasks, with one progress bar.

`g1eval`, the stop table (tools/stop_table.py) and the tests run protocols through `run_all`;
results come back in the order of the specs whatever order they finished in.
"""

from __future__ import annotations

import multiprocessing
import os

from g1runtime.commandline.options import progress
from g1runtime.eval.ray_backend import RaySession
from g1runtime.eval.rollout import RolloutResult, RolloutSpec, run_rollout
from g1runtime.system.process import die_with_parent


def run_all(
    specs: list[RolloutSpec], *, workers: int | None, label: str, ray: RaySession | None = None
) -> list[RolloutResult]:
    """Run rollouts on `workers` processes (1: in this process; None: one per core), or as tasks on
    `ray` with at most `workers` in flight (None: no cap); with progress (commandline.options), in the
    order of `specs`."""
    results: list[RolloutResult] = []
    processes = workers if workers is not None else os.cpu_count() or 1
    with progress(len(specs), label, unit="rollouts") as bar:
        if ray is not None:
            results = ray.run(specs, max_in_flight=workers, on_result=lambda _: bar.advance())
        elif processes <= 1:
            for spec in specs:
                results.append(run_rollout(spec))
                bar.advance()
        else:
            ctx = multiprocessing.get_context("spawn")
            # Workers are forked by this (main) thread: PDEATHSIG ends them when g1eval dies, whatever kills it.
            with ctx.Pool(processes, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
                for result in pool.imap_unordered(run_rollout, specs):
                    results.append(result)
                    bar.advance()
    order = {s.label: k for k, s in enumerate(specs)}
    return sorted(results, key=lambda r: order[r.spec.label])
