"""``ehb-hil export``: a recorded run as one table (CSV or Parquet) for pandas, MATLAB or a spreadsheet.

:func:`export_columns` lays out :func:`~ehb_hil.bag.reader.read_run`'s :class:`RunData` as columns,
one row per truth sample (the time base of every score), one column per signal with its SI unit,
NaN where a signal has no sample at that instant (docs/bags.md#export):

- CSV (:func:`write_csv`): one header row of names that carry their unit as a suffix (``x1_rad``,
  ``x2_rad_per_s``, ``D_Nm``, ``stamp_ns``), valid MATLAB identifiers, so ``readtable``,
  ``pandas.read_csv`` and a spreadsheet all read the file with their defaults into numeric
  columns. Floats are written with ``repr`` (shortest text that round-trips exactly), NaN as
  ``NaN``, infinities as ``Inf`` / ``-Inf``; ASCII only.
- Parquet (:func:`write_parquet`): plain names (``x1``, ``D``), float64 (``stamp_ns`` int64), the
  unit and a description in each field's metadata (``unit``, ``description``), the run's
  metadata (test name, clock mode, bag, ``run.yaml``, score, fault windows) in the schema's.

No rclpy: the bag layer reads the MCAP file itself.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ehb_hil.bag import BagError, refuse_to_overwrite
from ehb_hil.bag.reader import RunData, fault_windows, read_run
from ehb_hil.bag.settings import run_settings
from ehb_hil.cliargs import OneLineParser, parse_or_exit
from ehb_hil.core.sensors import push_rod_to_angle
from ehb_hil.errors import EXIT_OK, EXIT_USAGE

__all__ = ["FORMATS", "SUFFIXES", "UNIT_TOKENS", "ExportColumn", "STATE_UNITS", "default_output",
           "export_columns", "export_run", "main", "parquet_metadata", "write_csv", "write_parquet"]

#: The table formats, by ``--format`` name.
FORMATS: tuple[str, ...] = ("csv", "parquet")
#: Output suffix -> format (``--format`` defaults from it).
SUFFIXES: dict[str, str] = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}

#: SI unit -> the token a CSV column name ends with (``x2`` in rad/s: ``x2_rad_per_s``). "1" is
#: dimensionless, "-" a state column whose unit the exporter does not know.
UNIT_TOKENS: dict[str, str] = {
    "s": "s", "ns": "ns", "m": "m", "rad": "rad", "rad/s": "rad_per_s", "rad/s²": "rad_per_s2",
    "rad/s³": "rad_per_s3", "rad/s⁴": "rad_per_s4", "rad·s": "rad_s", "N·m": "Nm", "1": "1",
    "1/s": "per_s", "1/s²": "per_s2", "s²": "s2", "kg·m²": "kg_m2", "-": "unknown",
}

# The coefficient each FTAC estimate est_<name> estimates (docs/model.md#the-controller) and its unit.
_COEFFICIENT_UNITS = {"a1": "1/s²", "a2": "1/s²", "a3": "1/s", "b1": "1/s²", "b2": "1/s²", "b3": "1/s",
                      "tau1": "s²", "tau2": "kg·m²", "D1": "rad/s²", "D2": "rad/s²"}
_ESTIMATE_OF = {"tau1": "tau1", "a2": "a2", "a3": "a3", "D1": "D1", "a1": "a1", "a21": "a2", "a31": "a3",
                "D11": "D1", "tau2": "tau2", "b1": "b1", "b2": "b2", "b3": "b3", "D2": "D2", "a11": "a1",
                "a22": "a2", "a32": "a3", "D12": "D1"}

#: ``/ehb/controller/state`` column -> (unit, description); a name not here gets unit "-".
STATE_UNITS: dict[str, tuple[str, str]] = {
    "x1_hat": ("rad", "observer estimate of x1"), "x2_hat": ("rad/s", "observer estimate of x2"),
    "x3_hat": ("rad", "observer estimate of x3"), "x4_hat": ("rad/s", "observer estimate of x4"),
    "z1": ("rad", "FTAC error z1 = x1_hat - x_d"), "z2": ("rad/s", "FTAC error z2 = x2_hat - alpha1"),
    "z3": ("rad", "FTAC error z3 = x3_hat - alpha2"), "z4": ("rad/s", "FTAC error z4 = x4_hat - alpha3"),
    "error": ("rad", "PID error x_d - x1_hat"), "integral": ("rad·s", "PID integral of the error"),
    **{f"est_{name}": (_COEFFICIENT_UNITS[coefficient], f"FTAC estimate of {coefficient}")
       for name, coefficient in _ESTIMATE_OF.items()},
}

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_NOT_IDENTIFIER_CHAR = re.compile(r"[^A-Za-z0-9_]")


@dataclass(frozen=True)
class ExportColumn:
    """One column of the exported table.

    Attributes
    ----------
    name : str
        Plain name, a valid Python and MATLAB identifier (``x1``, ``u_command``, ``est_tau1``): the
        Parquet column name.
    unit : str
        SI unit as the docs write it (``rad/s``, ``N·m``); ``1`` dimensionless, ``-`` unknown.
    description : str
        What the column holds (one line).
    values : numpy.ndarray
        One value per sample: float64 (NaN = no sample at that instant), int64 for ``stamp_ns``.
    """

    name: str
    unit: str
    description: str
    values: NDArray[Any]

    @property
    def csv_name(self) -> str:
        """The CSV header: the name with its unit token appended (``x2_rad_per_s``; ``stamp_ns`` as is)."""
        token = UNIT_TOKENS.get(self.unit, "unknown")
        return self.name if self.name.endswith("_" + token) else f"{self.name}_{token}"


def _state_name(name: str, taken: set[str]) -> str:
    """A controller-state name as a column name: an identifier not used by another column."""
    column = name if _IDENTIFIER.match(name) else "state_" + _NOT_IDENTIFIER_CHAR.sub("_", name)
    if column in taken:
        column = "state_" + column
    base, k = column, 2
    while column in taken:
        column, k = f"{base}_{k}", k + 1
    return column


def export_columns(data: RunData) -> list[ExportColumn]:
    """The table of a run: its signals on the truth samples, in order, with units.

    Parameters
    ----------
    data : RunData
        The run (:func:`~ehb_hil.bag.reader.read_run`).

    Returns
    -------
    list[ExportColumn]
        ``t``, ``stamp_ns``, the plant's truth (``x1``-``x4``, ``D``, ``u_applied``), the command
        (``u_command``), the sensors (``hall``, ``push_rod``, ``duty``) and the x1 they give
        (``x1_measured`` = 2π·push_rod/lead, the lead of ``run.yaml``), the reference (``x_d``,
        ``x_d1``-``x_d4``, ``r``), the errors of the true x1 (``e_ideal`` = x1 − r, ``z1_true`` =
        x1 − x_d), then the ``/ehb/controller/state`` columns in the order of the bag.
    """
    lead, _ = run_settings(data)
    x1_measured = np.asarray(push_rod_to_angle(data.push_rod, lead), dtype=float)
    signal = (
        ("t", "s", "run time of the sample (lockstep: simulated time; realtime: since the first reference sample)",
         data.t),
        ("stamp_ns", "ns", "header stamp of the /ehb/truth sample", data.stamp_ns),
        ("x1", "rad", "true driven-gear angle (/ehb/truth)", data.x1),
        ("x2", "rad/s", "true driven-gear rate (/ehb/truth)", data.x2),
        ("x3", "rad", "true motor angle (/ehb/truth)", data.x3),
        ("x4", "rad/s", "true motor rate (/ehb/truth)", data.x4),
        ("D", "N·m", "mesh torque (/ehb/truth)", data.D),
        ("u_applied", "N·m", "torque the plant applied from this sample on (/ehb/truth)", data.u_applied),
        ("u_command", "N·m", "controller's torque command computed from this sample (/ehb/command)",
         data.u_command),
        ("hall", "rad", "Hall-quantised motor angle (/ehb/sensors/hall)", data.hall),
        ("push_rod", "m", "decoded push-rod displacement (/ehb/sensors/push_rod)", data.push_rod),
        ("duty", "1", "decoded PWM duty, 0..1 (/ehb/sensors/push_rod)", data.duty),
        ("x1_measured", "rad", f"x1 from the push rod, 2*pi*push_rod/lead, lead {lead!r} m", x1_measured),
        ("x_d", "rad", "smoothed reference (/ehb/reference)", data.x_d),
        ("x_d1", "rad/s", "first derivative of x_d", data.x_d1),
        ("x_d2", "rad/s²", "second derivative of x_d", data.x_d2),
        ("x_d3", "rad/s³", "third derivative of x_d", data.x_d3),
        ("x_d4", "rad/s⁴", "fourth derivative of x_d", data.x_d4),
        ("r", "rad", "ideal (unsmoothed) profile (/ehb/reference)", data.r),
        ("e_ideal", "rad", "x1 - r: error of the true x1 against the ideal profile (the paper's claims)",
         data.x1 - data.r),
        ("z1_true", "rad", "x1 - x_d: error of the true x1 against the smoothed reference", data.x1 - data.x_d),
    )
    columns = [ExportColumn(name, unit, text, np.asarray(values)) for name, unit, text, values in signal]
    taken = {c.name for c in columns}
    for name, values in data.state.items():
        unit, text = STATE_UNITS.get(name, ("-", "controller state"))
        column = _state_name(name, taken)
        taken.add(column)
        columns.append(ExportColumn(column, unit, f"{text} (/ehb/controller/state {name!r})",
                                    np.asarray(values, dtype=float)))
    return columns


# ------------------------------------------------------------------------------------ writing
def _float_text(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "Inf" if value > 0 else "-Inf"
    return repr(value)


def _text_column(values: NDArray[Any]) -> list[str]:
    if values.dtype.kind in "iu":
        return list(map(str, values.tolist()))
    values = values.astype(float)
    texts = list(map(repr, values.tolist()))
    for k in np.flatnonzero(~np.isfinite(values)).tolist():
        texts[k] = _float_text(float(values[k]))
    return texts


def _replace_atomically(path: Path, write: Callable[[Path], None]) -> None:
    """Write ``path`` through a temporary file beside it, renamed over it once complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_csv(data: RunData, path: str | Path) -> Path:
    """Write the run's table (:func:`export_columns`) as CSV.

    Parameters
    ----------
    data : RunData
        The run.
    path : str or Path
        The file (replaced if it exists; parent directories are created).

    Returns
    -------
    Path
        `path`.

    Notes
    -----
    One header row of :attr:`ExportColumn.csv_name` (unit suffixes), comma-separated, ``\\n`` line
    ends, ASCII. Floats as ``repr`` (they read back bit for bit), NaN as ``NaN``, ±inf as ``Inf``
    and ``-Inf``; ``stamp_ns`` as an integer.
    """
    path = Path(path)
    columns = export_columns(data)
    texts = [_text_column(c.values) for c in columns]

    def write(target: Path) -> None:
        # Every field is a number or an identifier: nothing to quote, so the rows are joined directly
        # (9 times faster than csv.writer; the csv module reads the file back as written).
        with open(target, "w", newline="", encoding="ascii") as handle:
            handle.write(",".join(c.csv_name for c in columns) + "\n")
            handle.writelines(",".join(row) + "\n" for row in zip(*texts))

    try:
        _replace_atomically(path, write)
    except OSError as exc:
        raise BagError(f"{path}: cannot write the CSV file: {exc.strerror or exc}") from None
    return path


def _jsonable(value: Any) -> Any:
    """Plain JSON values: numpy scalars as Python, non-finite floats as None, other objects as text."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return str(value)


def _clock_mode(meta: Mapping[str, Any]) -> str:
    """``clock_mode`` of run.yaml, else of the plant's or reference's parameters it recorded, else unknown."""
    if isinstance(meta.get("clock_mode"), str) and meta["clock_mode"]:
        return meta["clock_mode"]
    for key in ("parameters", "config"):  # the recorder's run.yaml, an offline bag's (synth)
        nodes = meta.get(key)
        for node in ("plant", "reference"):
            values = nodes.get(node) if isinstance(nodes, Mapping) else None
            if isinstance(values, Mapping) and isinstance(values.get("clock_mode"), str) and values["clock_mode"]:
                return values["clock_mode"]
    return "unknown"


def parquet_metadata(data: RunData, *, score: Mapping[str, Any] | None = None,
                     columns: Sequence[ExportColumn] | None = None) -> dict[str, str]:
    """The schema metadata of an exported Parquet file (every value a string; JSON where structured).

    Parameters
    ----------
    data : RunData
        The run.
    score : Mapping, optional, keyword-only
        Its score (:func:`~ehb_hil.bag.score.score_run`); left out if None.
    columns : sequence of ExportColumn, optional, keyword-only
        Its table, if already laid out (:func:`export_columns` of `data` otherwise).

    Returns
    -------
    dict[str, str]
        ``test_name``, ``clock_mode`` (``lockstep`` or ``realtime``: that of ``run.yaml``, else the
        plant's or reference's parameter it recorded, else ``unknown``), ``bag`` (its path),
        ``samples``, ``units`` (JSON: column -> unit), ``run`` (``run.yaml`` as JSON), ``faults``
        (JSON list of ``kind``, ``start_s``, ``end_s`` (s, null: still active at the end),
        ``values``), ``score`` (JSON, when given).
    """
    meta = data.meta if isinstance(data.meta, Mapping) else {}
    faults = [{"kind": f.kind, "start_s": f.start_s, "end_s": f.end_s, "values": dict(f.values)}
              for f in fault_windows(data)]
    result = {
        "test_name": str(meta.get("test_name", data.path.name)),
        "clock_mode": _clock_mode(meta),
        "bag": str(data.path),
        "samples": str(int(data.stamp_ns.size)),
        "units": json.dumps({c.name: c.unit for c in (export_columns(data) if columns is None else columns)},
                            ensure_ascii=False),
        "run": json.dumps(_jsonable(meta), ensure_ascii=False),
        "faults": json.dumps(_jsonable(faults), ensure_ascii=False),
    }
    if score is not None:
        result["score"] = json.dumps(_jsonable(score), ensure_ascii=False)
    return result


def write_parquet(data: RunData, path: str | Path, *, score: bool = True) -> Path:
    """Write the run's table (:func:`export_columns`) as Parquet (pyarrow, zstd, one row group).

    Parameters
    ----------
    data : RunData
        The run.
    path : str or Path
        The file (replaced if it exists; parent directories are created).
    score : bool, keyword-only
        Score the run (:func:`~ehb_hil.bag.score.score_run`, default thresholds) into the schema
        metadata; a run that cannot be scored is written without a score.

    Returns
    -------
    Path
        `path`.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    columns = export_columns(data)
    summary = None
    if score:
        from ehb_hil.bag.score import score_run

        try:
            summary = score_run(data)
        except BagError:
            summary = None
    fields, arrays = [], []
    for c in columns:
        kind = pa.int64() if c.values.dtype.kind in "iu" else pa.float64()
        fields.append(pa.field(c.name, kind, nullable=False,
                               metadata={"unit": c.unit, "description": c.description}))
        arrays.append(pa.array(c.values.astype(np.int64 if kind == pa.int64() else np.float64), type=kind))
    schema = pa.schema(fields, metadata=parquet_metadata(data, score=summary, columns=columns))
    table = pa.Table.from_arrays(arrays, schema=schema)
    try:
        _replace_atomically(path, lambda target: pq.write_table(table, target, compression="zstd"))
    except OSError as exc:
        raise BagError(f"{path}: cannot write the Parquet file: {getattr(exc, 'strerror', None) or exc}") from None
    return path


# ------------------------------------------------------------------------------------ command line
def default_output(bag: str | Path, fmt: str) -> Path:
    """``<BAG>.csv`` or ``<BAG>.parquet`` beside the bag directory (never inside it).

    Raises
    ------
    BagError
        The bag path has no name to derive a file name from (``/``).
    """
    bag_path = Path(os.path.abspath(bag))
    if not bag_path.name:
        raise BagError(f"{bag}: cannot name an output after this path; give --out FILE")
    return bag_path.with_name(bag_path.name + ("." + fmt))


def _resolve(bag: str, out: str | None, fmt: str | None) -> tuple[Path, str]:
    """The output file and format of ``--out`` and ``--format`` (either may be missing)."""
    if out is None:
        fmt = fmt or "csv"
        return default_output(bag, fmt), fmt
    path = Path(out)
    by_suffix = SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        return path, by_suffix or "csv"
    if by_suffix is not None and by_suffix != fmt:
        raise BagError(f"--out {out}: the suffix {path.suffix} says {by_suffix}, but --format is {fmt}")
    return path, fmt


def _check_output(path: Path, *, force: bool) -> None:
    if path.is_dir():
        raise BagError(f"--out {path}: is a directory; give a file name")
    refuse_to_overwrite(path, force=force, what="the export file")


def export_run(bag: str | Path, out: str | Path | None = None, *, fmt: str | None = None,
               force: bool = False) -> tuple[Path, str, RunData]:
    """Export one bag to a table file.

    Parameters
    ----------
    bag : str or Path
        The bag directory (metadata.yaml + .mcap).
    out : str or Path, optional
        The file to write; default ``<BAG>.<format>`` beside the bag directory.
    fmt : {"csv", "parquet"}, optional, keyword-only
        Table format; default from the suffix of `out` (``.csv``, ``.parquet``, ``.pq``), else csv.
    force : bool, keyword-only
        Replace an existing output file.

    Returns
    -------
    (Path, str, RunData)
        The file written, its format and the run.

    Raises
    ------
    BagError
        Bad format, a suffix of `out` contradicting `fmt`, an existing output without `force`, or a
        bag that cannot be read (an unfinished one: the message says to run ``ehb-hil bag repair``).
    """
    if fmt is not None and fmt not in FORMATS:
        raise BagError(f"--format: unknown format {fmt!r}; valid: {', '.join(FORMATS)}")
    path, fmt = _resolve(str(bag), None if out is None else str(out), fmt)
    _check_output(path, force=force)
    data = read_run(bag)
    (write_csv if fmt == "csv" else write_parquet)(data, path)
    return path, fmt, data


def _parser(prog: str) -> OneLineParser:
    p = OneLineParser(prog=prog, description="Write a recorded run as one table: one row per truth sample, "
                      "one column per signal (SI units; NaN where not measured). Exit status 0 written, "
                      "2 bad input.")
    p.add_argument("bag", help="bag directory (metadata.yaml + .mcap)")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="table format (default: from the --out suffix .csv/.parquet/.pq, else csv)")
    p.add_argument("--out", metavar="FILE", help="file to write (default: <BAG>.csv or <BAG>.parquet beside "
                   "the bag directory)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    return p


def main(argv: Sequence[str] | None = None, *, prog: str = "ehb-hil export") -> int:
    """``ehb-hil export BAG [--format csv|parquet] [--out FILE] [--force]``.

    Returns
    -------
    int
        0 written (one line on stdout: file, rows, columns), 2 bad input (one line on stderr).
    """
    args = parse_or_exit(_parser(prog), argv)
    if isinstance(args, int):
        return args
    try:
        path, fmt, data = export_run(args.bag, args.out, fmt=args.format, force=args.force)
    except BagError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"{path}: {data.stamp_ns.size} rows x {len(export_columns(data))} columns ({fmt})")
    return EXIT_OK
