"""One chunk of runs: configuration in, one row of metrics and verdict per run out (no ROS).

:func:`evaluate_chunk` is the seam between a sweep and what computes it: every engine calls it with
picklable arguments (plain dicts, a :class:`~ehb_hil.bag.score.Thresholds`) in whatever process it
runs. A run is the base configuration with the run's overrides (:func:`ehb_hil.params.merge_layers`),
built by :func:`ehb_hil.core.build.build_rig` and run by :func:`ehb_hil.core.offline.run_closed_loop`;
its metrics are checked by :func:`ehb_hil.bag.score.check_metrics`, the campaign's checks.
:func:`evaluate_chunk_batch` has the same signature and rows, its runs computed by the compiled batch
engine (:mod:`ehb_hil.core.batch`); ``--runner`` chooses (:data:`RUNNERS`, default ``batch``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Callable

import numpy as np

from ehb_hil.bag.score import Thresholds, check_metrics, failed_checks_text
from ehb_hil.core.build import build_rig, plant_params
from ehb_hil.core.identifier import IDENTIFIED, true_identified
from ehb_hil.core.metrics import METRIC_NAMES
from ehb_hil.core.batch import BatchRun, batch_supported, group_key, run_batch
from ehb_hil.core.offline import RunRecord, run_closed_loop
from ehb_hil.params import merge_layers

__all__ = ["METRIC_COLUMNS", "IDENTIFICATION_COLUMNS", "BOOL_METRICS", "Evaluate", "RUNNERS", "evaluate_chunk",
           "evaluate_chunk_batch", "evaluate_run", "flatten_metrics",
           "limit_margin", "main_metric", "run_record", "trace"]

#: The identifying adaptation's relative estimation error at the end of the run, (estimate − true)/true,
#: per identified quantity (null for the other laws).
IDENTIFICATION_COLUMNS: tuple[str, ...] = tuple(f"identified.{name}_error" for name in IDENTIFIED)
#: The metric columns of a row, ``true.<metric>`` then ``measured.<metric>``, then the identification's.
METRIC_COLUMNS: tuple[str, ...] = tuple(
    f"{key}.{name}" for key in ("true", "measured") for name in METRIC_NAMES) + IDENTIFICATION_COLUMNS
#: The metric columns that hold booleans.
BOOL_METRICS: frozenset[str] = frozenset(c for c in METRIC_COLUMNS if c.endswith(".diverged"))
#: What an engine calls per chunk: (base configuration, overrides per run, thresholds) -> rows.
Evaluate = Callable[[Mapping[str, Mapping[str, Any]], Sequence[Mapping[str, Mapping[str, Any]]], Thresholds],
                    list[dict[str, Any]]]


def flatten_metrics(metrics: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``{"true": {...}, "measured": {...}}`` as ``{"true.max_abs_z1": ..., ...}``; NaN as None."""
    flat: dict[str, Any] = {}
    for key in ("true", "measured"):
        for name in METRIC_NAMES:
            value = metrics[key].get(name)
            if isinstance(value, (bool, np.bool_)):
                value = bool(value)
            elif value is not None:
                value = float(value)
                if math.isnan(value):
                    value = None
            flat[f"{key}.{name}"] = value
    return flat


def limit_margin(checks: Sequence[Mapping[str, Any]]) -> float | None:
    """The run's margin to its tightest limit: min over the checks of (limit − value)/limit.

    Dimensionless; < 0 for a failed limit. A limit of 0 counts as an absolute margin (−value). None
    when a checked value is undefined (a diverged run's window without samples).
    """
    margins = []
    for check in checks:
        if check["name"] == "diverged":
            continue
        value, limit = check["value"], float(check["limit"])
        if value is None or not math.isfinite(float(value)):
            return None
        margins.append((limit - float(value)) / limit if limit > 0 else limit - float(value))
    return min(margins) if margins else None


def main_metric(thresholds: Thresholds, amplitude: float) -> tuple[str, float | None]:
    """The test's main tracking metric and its limit: the first measured limit (``measured.max_abs_z1``
    for the HIL tests), else ``true.max_abs_e_ideal`` with its limit for ``amplitude`` (rad)."""
    measured = dict(thresholds.measured_limits)
    if "max_abs_z1" in measured:
        return "measured.max_abs_z1", float(measured["max_abs_z1"])
    if measured:
        name, limit = next(iter(measured.items()))
        return f"measured.{name}", float(limit)
    return "true.max_abs_e_ideal", thresholds.e_ideal_limit(amplitude)


def run_record(base_config: Mapping[str, Mapping[str, Any]],
               overrides: Mapping[str, Mapping[str, Any]]) -> RunRecord:
    """One run offline: the base configuration with the overrides, built and run in closed loop.

    Raises
    ------
    ParamError, ValueError
        The overrides give an invalid configuration, or the core refuses it.
    """
    return _run_config(merge_layers(base_config, overrides))


def _run_config(config: Mapping[str, Mapping[str, Any]]) -> RunRecord:
    with np.errstate(all="ignore"):  # a diverging run overflows on its way to the divergence stop
        return run_closed_loop(build_rig(config))


def evaluate_run(base_config: Mapping[str, Mapping[str, Any]], overrides: Mapping[str, Mapping[str, Any]],
                 thresholds: Thresholds) -> dict[str, Any]:
    """One run's row through the offline runner: every metric (:data:`METRIC_COLUMNS`), ``passed``,
    ``failed_checks``, ``margin``.

    A run that cannot be built or run is a row with ``passed`` false, no metrics, and the error in
    ``failed_checks``; a diverged run fails its ``diverged`` check.
    """
    try:
        config = merge_layers(base_config, overrides)
        return _scored_row(_run_config(config), thresholds, config)
    except Exception as exc:  # one bad run must not lose the sweep: it is a failed row
        return _error_row(exc)


def _scored_row(record: RunRecord | BatchRun, thresholds: Thresholds,
                config: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The row of a run that ran (offline or in a batch): its metrics checked against the limits, and
    the identifying adaptation's final estimates against the true plant of ``config``."""
    metrics = record.metrics()
    finite_r = record.r[np.isfinite(record.r)]
    amplitude = float(np.max(np.abs(finite_r))) if finite_r.size else 0.0
    checks = check_metrics(metrics, amplitude, thresholds)
    row = flatten_metrics(metrics)
    row.update({"passed": all(c["passed"] for c in checks), "failed_checks": failed_checks_text(checks),
                "margin": limit_margin(checks)})
    identified = record.identified
    if identified is None or record.stopped_early:
        row.update(dict.fromkeys(IDENTIFICATION_COLUMNS))
    else:
        truth = true_identified(plant_params(config["plant"]))
        for name, column, value in zip(IDENTIFIED, IDENTIFICATION_COLUMNS, identified):
            row[column] = value / truth[name] - 1.0
    return row


def _error_row(exc: Exception) -> dict[str, Any]:
    row: dict[str, Any] = {column: None for column in METRIC_COLUMNS}
    row.update({"passed": False, "failed_checks": f"error: {type(exc).__name__}: {' '.join(str(exc).split())}",
                "margin": None})
    return row


def evaluate_chunk(base_config: Mapping[str, Mapping[str, Any]],
                   overrides_list: Sequence[Mapping[str, Mapping[str, Any]]],
                   thresholds: Thresholds) -> list[dict[str, Any]]:
    """The rows of a chunk of runs, in order (:func:`evaluate_run` each).

    Parameters
    ----------
    base_config : Mapping
        The complete parameter set of the base test, node -> {name -> value} (plain dicts: picklable).
    overrides_list : sequence of Mapping
        Per run, its overrides node -> {name -> value} (absolute values, in the parameters' units).
    thresholds : Thresholds
        The base test's pass/fail limits.

    Returns
    -------
    list of dict
        One row per run, in the order of `overrides_list`: the metric columns, ``passed``,
        ``failed_checks`` and ``margin`` (no run index: the caller knows it).
    """
    return [evaluate_run(base_config, overrides, thresholds) for overrides in overrides_list]


def evaluate_chunk_batch(base_config: Mapping[str, Mapping[str, Any]],
                         overrides_list: Sequence[Mapping[str, Mapping[str, Any]]],
                         thresholds: Thresholds) -> list[dict[str, Any]]:
    """As :func:`evaluate_chunk`, the runs computed by the compiled batch engine (:mod:`ehb_hil.core.batch`).

    Runs that share everything but the plant go through one compiled loop; a run with plant faults
    (which the batch engine does not run), and every run of a group the batch refuses, go through
    the offline runner, so the rows are the same as :func:`evaluate_chunk`'s either way.
    """
    rows: list[dict[str, Any] | None] = [None] * len(overrides_list)
    groups: dict[str, list[tuple[int, Mapping[str, Mapping[str, Any]]]]] = {}
    for index, overrides in enumerate(overrides_list):
        try:
            config = merge_layers(base_config, overrides)
        except Exception as exc:
            rows[index] = _error_row(exc)
            continue
        if batch_supported(config):
            groups.setdefault(group_key(config), []).append((index, config))
        else:
            rows[index] = evaluate_run(base_config, overrides, thresholds)
    for members in groups.values():
        try:
            with np.errstate(all="ignore"):
                runs = run_batch([config for _, config in members])
            for (index, config), run in zip(members, runs):
                rows[index] = _scored_row(run, thresholds, config)
        except Exception:  # e.g. one plant the core refuses: each run offline, with its own error row
            for index, _ in members:
                rows[index] = evaluate_run(base_config, overrides_list[index], thresholds)
    return rows  # type: ignore[return-value]


#: What ``--runner`` chooses: the function that computes a chunk of runs.
RUNNERS: dict[str, Evaluate] = {"batch": evaluate_chunk_batch, "offline": evaluate_chunk}


def trace(base_config: Mapping[str, Mapping[str, Any]], overrides: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The tracking signals of one run, for a figure: ``t`` (s), ``x1`` true and ``x1_measured``,
    ``x_d`` and ``r`` (rad), ``diverged``; empty for a run that cannot be built."""
    try:
        record = run_record(base_config, overrides)
    except Exception:
        return {}
    return {"t": record.t, "x1": record.x[:, 0], "x1_measured": record.x1_measured, "x_d": record.xd[:, 0],
            "r": record.r, "diverged": record.stopped_early}
