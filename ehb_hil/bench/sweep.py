"""Speed figures of ``ehb-hil sweep``, printed, never asserted (``ehb-hil bench --sweep SPEC``).

The first runs of a sweep spec (``--sweep-runs N``; more than the spec draws are drawn on with the
spec's seed) are computed, in one benchmark run, by

* the offline runner in this process, on its first two runs: the reference, one core, no engine;
* the compiled batch engine in this process (:mod:`ehb_hil.core.batch`), one core, once its loop is
  compiled or loaded from numba's cache (that time is printed on its own line);
* the local process pool and a Dask LocalCluster, every core, with the batch engine (the sweep's
  default ``--runner``), pool or cluster start-up and each worker's cache load included: what a
  user waits for.

Each figure is wall time per run-step (one run advanced by one control period), and per run-step and
core (wall × workers). The ratios to the offline runner come from the same benchmark run, so they
hold on a noisy machine where the absolute figures do not.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path
from typing import Any

from ehb_hil.sweep.engines import Batch, DaskEngine, LocalEngine
from ehb_hil.sweep.evaluate import evaluate_chunk_batch, evaluate_run, run_record
from ehb_hil.sweep.plan import plan_runs
from ehb_hil.sweep.spec import load_spec

__all__ = ["sweep_benchmark"]

_OFFLINE = "offline runner (this process)"
_BATCH = "batch engine (this process)"


def sweep_benchmark(spec_path: str | Path, *, runs: int = 8, workers: int | None = None,
                    offline_runs: int = 2) -> dict[str, dict[str, float]]:
    """Time the first ``runs`` runs of a sweep spec through the offline runner and each engine; print a table.

    Parameters
    ----------
    spec_path : str or Path
        A sweep spec (e.g. ``config/sweeps/plants_30pct.yaml``).
    runs : int
        Runs given to the batch engine and to each parallel engine (the spec's first ones).
    workers : int, optional
        Workers of the parallel engines (default: every core).
    offline_runs : int
        Runs timed through the offline runner alone (the reference).

    Returns
    -------
    dict
        Per row name: ``workers``, ``wall_s``, ``runs_per_s``, ``us_per_run_step``,
        ``us_per_run_step_core`` and ``ratio`` (per core, to the offline runner's µs per run-step);
        ``"compile"``: ``wall_s`` of the batch engine's first call on one run.
    """
    spec = load_spec(spec_path)
    draws = math.ceil(runs / max(1, spec.grid_points))
    if spec.runs < draws and any(axis.random for axis in spec.axes):
        spec = dataclasses.replace(spec, runs=draws)  # the same streams: the spec's first runs, then more
    plans = plan_runs(spec)[:runs]
    overrides = [plan.overrides(spec.axes) for plan in plans]
    batch = Batch(base_config=spec.base_config, overrides=overrides, thresholds=spec.thresholds)
    steps = len(run_record(spec.base_config, overrides[0]).t)  # control periods per run
    cores = workers or os.cpu_count() or 1

    rows: dict[str, dict[str, float]] = {}

    def record(name: str, count: int, used: int, wall: float) -> None:
        per_step = wall / (count * steps) * 1e6
        rows[name] = {"workers": used, "wall_s": wall, "runs_per_s": count / wall,
                      "us_per_run_step": per_step, "us_per_run_step_core": per_step * used}

    sample = overrides[:max(1, min(offline_runs, len(overrides)))]
    start = time.perf_counter()
    for run in sample:
        evaluate_run(spec.base_config, run, spec.thresholds)
    record(_OFFLINE, len(sample), 1, time.perf_counter() - start)

    start = time.perf_counter()
    evaluate_chunk_batch(spec.base_config, overrides[:1], spec.thresholds)
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    evaluate_chunk_batch(spec.base_config, overrides, spec.thresholds)
    record(_BATCH, len(overrides), 1, time.perf_counter() - start)

    engines: list[tuple[str, Any]] = [
        (f"local, {cores} workers, batch", LocalEngine(workers=cores, evaluate=evaluate_chunk_batch, runner="batch")),
        (f"dask LocalCluster, {cores} workers, batch",
         DaskEngine(workers=cores, evaluate=evaluate_chunk_batch, runner="batch"))]
    for name, engine in engines:
        start = time.perf_counter()  # the pool's or cluster's start-up included: what a user waits for
        engine.run(batch, lambda done: None)
        record(name, len(overrides), engine.workers, time.perf_counter() - start)

    reference = rows[_OFFLINE]["us_per_run_step"]
    for row in rows.values():
        row["ratio"] = row["us_per_run_step_core"] / reference
    print(f"sweep: {spec.path.name}, test {spec.test.name}, {len(overrides)} runs of {steps} control periods "
          f"({steps * 1e-3:.2f} s at 1 kHz) each, {cores} cores")
    print(f"  {'':<42}{'workers':>8}{'wall s':>9}{'runs/s':>9}{'µs/run-step':>13}{'× cores':>10}{'ratio':>8}")
    for name, row in rows.items():
        print(f"  {name:<42}{row['workers']:>8.0f}{row['wall_s']:>9.2f}{row['runs_per_s']:>9.2f}"
              f"{row['us_per_run_step']:>13.2f}{row['us_per_run_step_core']:>10.2f}{row['ratio']:>8.4f}")
    print(f"  batch engine's first call (1 run): {compile_s:.2f} s, its loop compiled or loaded from numba's cache")
    print("  ratio: µs per run-step and core against the offline runner's (the batch engine's target: <= 1/50 = 0.02)")
    rows["compile"] = {"wall_s": compile_s}
    return rows
