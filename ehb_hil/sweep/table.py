"""The results of a sweep as data: ``runs.parquet`` (one row per run) and the statistics of ``summary.json``.

Columns of ``runs.parquet`` (pyarrow), in order: ``run``, ``draw``, ``seed`` (int64); one column per
varied parameter under its ``node.parameter`` name (the value used, absolute, in the parameter's
unit and type); every metric of the true and the measured x1 under its dotted name
(``true.max_abs_e_ideal``, ``measured.max_abs_z1``, … float64, ``*.diverged`` bool; null where a
metric is undefined); ``passed`` (bool, the base test's checks), ``failed_checks`` (text, empty when
passed) and ``margin`` (float64: the margin to the tightest limit, relative, < 0 when failed).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehb_hil.campaign.summary import json_safe
from ehb_hil.campaign.summary import write_summary as write_json
from ehb_hil.params.lookup import spec_of
from ehb_hil.sweep import SweepError
from ehb_hil.sweep.evaluate import BOOL_METRICS, IDENTIFICATION_COLUMNS, METRIC_COLUMNS
from ehb_hil.sweep.plan import RunPlan
from ehb_hil.sweep.spec import Axis, SweepSpec

__all__ = ["QUANTILES", "assemble_rows", "schema", "write_runs", "read_runs", "quantiles", "metric_quantiles",
           "worst_runs", "grid_table", "identification_summary", "summarize", "write_summary"]

#: The quantiles of each metric in ``summary.json``: name -> q.
QUANTILES: dict[str, float] = {"min": 0.0, "p5": 0.05, "p50": 0.5, "p95": 0.95, "p99": 0.99, "max": 1.0}
_VERDICT_COLUMNS = ("passed", "failed_checks", "margin")


def assemble_rows(plans: Sequence[RunPlan], results: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows of ``runs.parquet``: each plan's index, draw, seed and values with its result."""
    if len(plans) != len(results):
        raise SweepError(f"{len(results)} results for {len(plans)} runs")
    return [{"run": p.run, "draw": p.draw, "seed": p.seed, **p.values, **r} for p, r in zip(plans, results)]


def schema(axes: Sequence[Axis]) -> Any:
    """The pyarrow schema of ``runs.parquet`` for these varied parameters."""
    import pyarrow as pa

    kinds = {float: pa.float64(), int: pa.int64(), bool: pa.bool_(), str: pa.string()}
    fields = [pa.field("run", pa.int64()), pa.field("draw", pa.int64()), pa.field("seed", pa.int64())]
    fields += [pa.field(a.key, kinds[spec_of(a.node, a.name).value_type]) for a in axes]
    fields += [pa.field(c, pa.bool_() if c in BOOL_METRICS else pa.float64()) for c in METRIC_COLUMNS]
    fields += [pa.field("passed", pa.bool_()), pa.field("failed_checks", pa.string()), pa.field("margin", pa.float64())]
    return pa.schema(fields)


def write_runs(rows: Sequence[Mapping[str, Any]], axes: Sequence[Axis], path: Path) -> Path:
    """Write the rows as ``runs.parquet`` (one row group; zstd)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table_schema = schema(axes)
    columns = {name: [row.get(name) for row in rows] for name in table_schema.names}
    table = pa.Table.from_pydict(columns, schema=table_schema)
    try:
        pq.write_table(table, path, compression="zstd")
    except OSError as exc:
        raise SweepError(f"{path}: cannot write: {exc}") from None
    return path


def read_runs(path: Path) -> Any:
    """``runs.parquet`` as a pyarrow Table."""
    import pyarrow.parquet as pq

    return pq.read_table(path)


def quantiles(values: Sequence[Any]) -> dict[str, float | int | None]:
    """min, p5, p50, p95, p99, max (linear interpolation) of the finite values, and their ``count``."""
    finite = np.array([float(v) for v in values if v is not None and math.isfinite(float(v))], dtype=float)
    out: dict[str, float | int | None] = {"count": int(finite.size)}
    for name, q in QUANTILES.items():
        out[name] = float(np.quantile(finite, q)) if finite.size else None
    return out


def metric_quantiles(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float | int | None]]:
    """:func:`quantiles` of every numeric metric column (and the margin), by column name."""
    columns = [c for c in METRIC_COLUMNS if c not in BOOL_METRICS] + ["margin"]
    return {c: quantiles([row.get(c) for row in rows]) for c in columns}


def _worst_key(value: Any, *, largest: bool) -> float:
    """Sort key: undefined or non-finite values first (a diverged run is the worst), then by value."""
    if value is None or not math.isfinite(float(value)):
        return -math.inf
    return -float(value) if largest else float(value)


def worst_runs(rows: Sequence[Mapping[str, Any]], axes: Sequence[Axis], column: str, count: int, *,
               largest: bool = True) -> list[dict[str, Any]]:
    """The ``count`` worst runs by ``column`` (largest first, or smallest with ``largest=False``), with
    their parameters, main figures and verdict; undefined values first."""
    ranked = sorted(rows, key=lambda r: (_worst_key(r.get(column), largest=largest), r["run"]))
    return [{"run": r["run"], "seed": r["seed"], "values": {a.key: r[a.key] for a in axes},
             column: r.get(column), "true.max_abs_e_ideal": r.get("true.max_abs_e_ideal"),
             "measured.max_abs_z1": r.get("measured.max_abs_z1"), "true.peak_abs_u": r.get("true.peak_abs_u"),
             "margin": r.get("margin"), "passed": r["passed"], "failed_checks": r["failed_checks"]}
            for r in ranked[:count]]


def grid_table(rows: Sequence[Mapping[str, Any]], grid_axes: Sequence[Axis], metric: str) -> list[dict[str, Any]]:
    """Per grid point (in run order): its ``values``, ``runs``, ``passed``, ``pass_rate`` and the ``median``
    of ``metric``."""
    if not grid_axes:
        return []
    cells: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        cells.setdefault(tuple(row[a.key] for a in grid_axes), []).append(row)
    out = []
    for point, members in cells.items():
        passed = sum(1 for r in members if r["passed"])
        out.append({"values": dict(zip((a.key for a in grid_axes), point)), "runs": len(members), "passed": passed,
                    "pass_rate": passed / len(members), "median": quantiles([r.get(metric) for r in members])["p50"]})
    return out


def _axis_summary(axis: Axis) -> dict[str, Any]:
    return {"key": axis.key, "kind": axis.kind, "args": list(axis.args), "relative": axis.relative, "base": axis.base,
            "unit": axis.unit}


def summarize(spec: SweepSpec, rows: Sequence[Mapping[str, Any]], nominal: Mapping[str, Any], *,
              main: tuple[str, float | None], timing: Mapping[str, Any], worst_count: int = 5) -> dict[str, Any]:
    """What ``summary.json`` holds (before the figures and the confirmation are added).

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    rows : sequence of Mapping
        The rows of ``runs.parquet``.
    nominal : Mapping
        The row of the base test itself (no override).
    main : (str, float or None)
        The main tracking metric's column and limit.
    timing : Mapping
        ``wall_s``, ``runs_per_s``, ``engine``, ``workers``, ...
    worst_count : int, optional
        Runs in each list of worst runs.
    """
    passed = sum(1 for r in rows if r["passed"])
    metric, limit = main
    return {
        "spec": str(spec.path), "spec_document": dict(spec.document), "description": spec.description,
        "scenario": spec.scenario.name, "test": spec.test.name, "seed": spec.seed,
        "draws": spec.runs, "grid_points": spec.grid_points, "runs": len(rows),
        "axes": [_axis_summary(a) for a in spec.axes],
        "thresholds": dataclasses.asdict(spec.thresholds),
        "main_metric": {"name": metric, "limit": limit},
        "passed": passed, "failed": len(rows) - passed, "pass_rate": passed / len(rows) if rows else None,
        "nominal": dict(nominal),
        "quantiles": metric_quantiles(rows),
        "identification": identification_summary(rows),
        "worst": {"by_metric": worst_runs(rows, spec.axes, metric, worst_count),
                  "by_margin": worst_runs(rows, spec.axes, "margin", worst_count, largest=False)},
        "grid": grid_table(rows, spec.grid_axes, metric),
        "timing": dict(timing),
    }


def identification_summary(rows: Sequence[Mapping[str, Any]], *, within: float = 0.1) -> dict[str, Any] | None:
    """Per identified quantity, the share of runs whose final estimate is within ``within`` (relative)
    of the true plant's value, over the runs that identified (None if no run did)."""
    shares = {}
    for column in IDENTIFICATION_COLUMNS:
        errors = [float(r[column]) for r in rows if r.get(column) is not None]
        if errors:
            good = sum(1 for e in errors if math.isfinite(e) and abs(e) <= within)
            shares[column.split(".", 1)[1].removesuffix("_error")] = {"runs": len(errors), "within": good,
                                                                     "share": good / len(errors)}
    return {"within": within, "parameters": shares} if shares else None


def write_summary(summary: Mapping[str, Any], path: Path) -> Path:
    """``summary.json``: strict JSON (:func:`~ehb_hil.campaign.summary.json_safe`), written atomically
    as the campaign's."""
    return write_json(json_safe(summary), path)
