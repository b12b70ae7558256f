"""``ehb-hil export`` (ehb_hil.bag.export): a bag as one CSV or Parquet table.

Real rosbag2 (MCAP) bags are written into tmp_path with ehb_hil.bag.synth from short offline runs,
exported in both formats and read back with the csv module and pyarrow (pandas is not installed),
column by column against read_run's arrays.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ehb_hil.bag import BagError
from ehb_hil.bag.export import (STATE_UNITS, UNIT_TOKENS, _state_name, default_output, export_columns,
                                write_csv, write_parquet)
from ehb_hil.bag.export import main as export_main
from ehb_hil.bag.reader import RunData, read_run
from ehb_hil.bag.synth import write_run_bag
from ehb_hil.core.build import build_rig
from ehb_hil.core.controllers.ftac import ESTIMATES
from ehb_hil.core.offline import run_closed_loop
from ehb_hil.params import load_rig_config

DURATION = 0.5  # s of profile after the 0.25 s lead-in: 751 samples
FAULT = ("push_rod_dropout", 0.3, 0.35, {"fault.push_rod_dropout_hold": "true"})

#: Column -> the RunData attribute it must equal (derived columns are checked separately).
SIGNALS = {"t": "t", "stamp_ns": "stamp_ns", "x1": "x1", "x2": "x2", "x3": "x3", "x4": "x4", "D": "D",
           "u_applied": "u_applied", "u_command": "u_command", "hall": "hall", "push_rod": "push_rod",
           "duty": "duty", "x_d": "x_d", "x_d1": "x_d1", "x_d2": "x_d2", "x_d3": "x_d3", "x_d4": "x_d4",
           "r": "r"}
UNITS = {"t": "s", "stamp_ns": "ns", "x1": "rad", "x2": "rad/s", "x3": "rad", "x4": "rad/s", "D": "N·m",
         "u_applied": "N·m", "u_command": "N·m", "hall": "rad", "push_rod": "m", "duty": "1",
         "x1_measured": "rad", "x_d": "rad", "x_d1": "rad/s", "x_d2": "rad/s²", "x_d3": "rad/s³",
         "x_d4": "rad/s⁴", "r": "rad", "e_ideal": "rad", "z1_true": "rad"}
MATLAB_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}\Z")  # a MATLAB identifier (namelengthmax 63)


def _bag(path: Path, controller: str = "ftac", duration: float = DURATION, **kwargs) -> Path:
    config = load_rig_config(extra={"reference": {"amplitude": 2.0, "duration": duration},
                                    "controller": {"controller_type": controller}})
    return write_run_bag(run_closed_loop(build_rig(config)), path, test_name=f"{controller}_2rad",
                         config=config, **kwargs)


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    return _bag(tmp_path_factory.mktemp("bags") / "ftac_2rad", faults=[FAULT],
                diagnostics={"ehb_hil/controller": {"overruns": 0}})


@pytest.fixture(scope="module")
def run(bag) -> RunData:
    return read_run(bag)


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="ascii") as handle:
        rows = list(csv.reader(handle))
    return rows[0], rows[1:]


def _expected(data: RunData) -> dict[str, np.ndarray]:
    """Every column the export must hold, from read_run's arrays (not from the exporter)."""
    signals = {name: getattr(data, attr) for name, attr in SIGNALS.items()}
    derived = {"x1_measured": 2 * math.pi * data.push_rod / 0.005,  # the synthetic bag's lead
               "e_ideal": data.x1 - data.r, "z1_true": data.x1 - data.x_d}
    return {name: derived[name] if name in derived else signals[name] for name in UNITS} | dict(data.state)


def _csv_name(name: str, unit: str) -> str:
    token = UNIT_TOKENS[unit]
    return name if name.endswith("_" + token) else f"{name}_{token}"


# ------------------------------------------------------------------------------------ CSV
def test_csv_holds_every_sample_and_signal_exactly(bag, run, tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert export_main([str(bag), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"{out}: 751 rows x {len(_expected(run))} columns (csv)"
    header, rows = _read_csv(out)
    assert len(rows) == run.stamp_ns.size == 751
    assert all(len(row) == len(header) for row in rows)
    expected = _expected(run)
    units = {**UNITS, **{name: STATE_UNITS[name][0] for name in run.state}}
    assert header == [_csv_name(name, units[name]) for name in expected]
    assert header[:4] == ["t_s", "stamp_ns", "x1_rad", "x2_rad_per_s"] and "D_Nm" in header
    assert "x_d4_rad_per_s4" in header and "est_tau2_kg_m2" in header and "duty_1" in header
    for j, (name, values) in enumerate(expected.items()):
        text = [row[j] for row in rows]
        if name == "stamp_ns":
            np.testing.assert_array_equal(np.array([int(v) for v in text], dtype=np.int64), values)
            continue
        got = np.array([float(v) for v in text])
        if name == "x1_measured":  # derived through push_rod_to_angle: equal to the last bit or so
            np.testing.assert_allclose(got, values, rtol=1e-15, atol=0, equal_nan=True, err_msg=name)
        else:  # repr round-trips: bit for bit, NaN where the bag has no sample
            np.testing.assert_array_equal(got, values, err_msg=name)
    assert np.isnan(expected["duty"]).all() and all(row[header.index("duty_1")] == "NaN" for row in rows)


def test_csv_names_suit_matlab_pandas_and_spreadsheets(bag, tmp_path):
    out = tmp_path / "run.csv"
    assert export_main([str(bag), "--out", str(out)]) == 0
    raw = out.read_bytes()
    raw.decode("ascii")  # no encoding question in Excel or MATLAB
    assert b"\r" not in raw and not raw.startswith(b"\xef\xbb\xbf")
    header, _ = _read_csv(out)
    assert len(set(header)) == len(header)
    assert all(MATLAB_NAME.match(name) for name in header), [n for n in header if not MATLAB_NAME.match(n)]
    # one header line, then numbers only: every default reader gets numeric columns
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert table.shape == (751, len(header))


def test_csv_writes_special_floats_so_that_they_read_back(run, tmp_path):
    special = [math.inf, -math.inf, math.nan, -0.0, 5e-324, 1.7976931348623157e308, 0.1 + 0.2, -1e-300]
    x2 = run.x2.copy()
    x2[:len(special)] = special
    data = dataclasses.replace(run, x2=x2)
    path = write_csv(data, tmp_path / "special.csv")
    header, rows = _read_csv(path)
    column = [row[header.index("x2_rad_per_s")] for row in rows]
    assert column[:3] == ["Inf", "-Inf", "NaN"]
    got = np.array([float(v) for v in column])
    np.testing.assert_array_equal(got, x2)
    assert math.copysign(1.0, got[3]) == -1.0


# ------------------------------------------------------------------------------------ Parquet
def test_parquet_holds_every_sample_with_units_and_run_metadata(bag, run, tmp_path, capsys):
    out = tmp_path / "run.parquet"
    assert export_main([str(bag), "--out", str(out)]) == 0  # the format from the suffix
    assert "(parquet)" in capsys.readouterr().out
    table = pq.read_table(out)
    expected = _expected(run)
    assert table.num_rows == run.stamp_ns.size == 751
    assert table.column_names == list(expected)
    for name, values in expected.items():
        got = table.column(name).to_numpy()
        assert got.dtype == (np.int64 if name == "stamp_ns" else np.float64), name
        if name == "x1_measured":
            np.testing.assert_allclose(got, values, rtol=1e-15, atol=0, equal_nan=True)
        else:
            np.testing.assert_array_equal(got, values, err_msg=name)
    units = {**UNITS, **{name: STATE_UNITS[name][0] for name in run.state}}
    for field in table.schema:
        assert field.metadata[b"unit"].decode() == units[field.name], field.name
        assert field.metadata[b"description"]
    meta = {k.decode(): v.decode() for k, v in table.schema.metadata.items()}
    assert meta["test_name"] == "ftac_2rad" and meta["bag"] == str(bag) and meta["samples"] == "751"
    assert meta["clock_mode"] == "lockstep"  # an offline bag: from the reference's parameters
    assert json.loads(meta["units"]) == units
    assert json.loads(meta["run"])["config"]["controller"]["controller_type"] == "ftac"
    faults = json.loads(meta["faults"])
    assert [(f["kind"], f["start_s"], f["end_s"]) for f in faults] == [FAULT[:3]]
    score = json.loads(meta["score"])
    assert score["test_name"] == "ftac_2rad" and isinstance(score["passed"], bool)
    assert score["metrics"]["true"]["max_abs_e_ideal"] == pytest.approx(np.nanmax(np.abs(expected["e_ideal"][
        run.t >= score["profile_start"]])))


@pytest.mark.parametrize("extra, clock_mode", [
    ({"clock_mode": "realtime"}, "realtime"),  # the recorder's run.yaml
    ({"config": {}}, "unknown"),  # no parameters recorded
])
def test_parquet_clock_mode_comes_from_run_yaml(extra, clock_mode, run, tmp_path):
    data = dataclasses.replace(run, meta={**run.meta, **extra})  # the same signals, another run.yaml
    out = write_parquet(data, tmp_path / "x.parquet", score=False)
    metadata = pq.read_schema(out).metadata
    assert metadata[b"clock_mode"] == clock_mode.encode() and b"score" not in metadata


# ------------------------------------------------------------------------------------ units
def test_every_controller_state_has_a_unit(run, tmp_path):
    assert {f"est_{name}" for name in ESTIMATES} <= set(STATE_UNITS)
    assert set(run.state) <= set(STATE_UNITS)
    pid = read_run(_bag(tmp_path / "pid_2rad", controller="pid", duration=0.05))
    columns = {c.name: c for c in export_columns(pid)}
    assert {"error", "integral"} <= set(pid.state)
    assert columns["error"].unit == "rad" and columns["integral"].unit == "rad·s"
    assert columns["integral"].csv_name == "integral_rad_s" and columns["x2"].csv_name == "x2_rad_per_s"
    assert all(c.unit != "-" for c in export_columns(run)) and all(c.unit in UNIT_TOKENS for c in columns.values())


def test_unknown_state_names_become_identifiers_without_clashes():
    taken = {"t", "x1", "z1_true"}
    assert _state_name("x1", taken) == "state_x1"
    assert _state_name("gain 2/s", taken) == "state_gain_2_s"
    assert _state_name("", taken) == "state_"
    assert _state_name("9lives", taken) == "state_9lives"
    assert _state_name("est_foo", taken) == "est_foo"
    taken |= {"state_x1"}
    assert _state_name("x1", taken) == "state_x1_2"


def test_an_unknown_state_column_is_kept_with_unit_unknown(run):
    data = dataclasses.replace(run, state={**run.state, "mystery": np.zeros(run.t.size)})
    column = export_columns(data)[-1]
    assert (column.name, column.unit, column.csv_name) == ("mystery", "-", "mystery_unknown")


# ------------------------------------------------------------------------------------ outputs
def test_default_output_is_beside_the_bag_and_never_overwritten(bag, tmp_path, capsys):
    copy = tmp_path / "campaign" / "hil_2rad"
    shutil.copytree(bag, copy)
    before = sorted(p.name for p in copy.iterdir())
    assert export_main([str(copy) + "/"]) == 0
    assert export_main([str(copy), "--format", "parquet"]) == 0
    csv_file, parquet_file = tmp_path / "campaign" / "hil_2rad.csv", tmp_path / "campaign" / "hil_2rad.parquet"
    assert csv_file.is_file() and parquet_file.is_file()
    assert sorted(p.name for p in copy.iterdir()) == before  # nothing written into the bag
    assert default_output(copy, "csv") == csv_file
    capsys.readouterr()
    stamp = csv_file.stat().st_mtime_ns
    csv_file.write_text("keep me\n")
    assert export_main([str(copy)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--force" in err and str(csv_file) in err
    assert csv_file.read_text() == "keep me\n"
    assert export_main([str(copy), "--force"]) == 0
    assert csv_file.read_text().startswith("t_s,stamp_ns,") and csv_file.stat().st_mtime_ns >= stamp
    assert not list((tmp_path / "campaign").glob(".*.tmp"))  # no temporary file left behind


def test_format_from_suffix_and_explicit(bag, tmp_path):
    assert export_main([str(bag), "--out", str(tmp_path / "a.pq")]) == 0
    assert pq.read_table(tmp_path / "a.pq").num_rows == 751
    assert export_main([str(bag), "--out", str(tmp_path / "a.txt")]) == 0  # unknown suffix: csv
    assert (tmp_path / "a.txt").read_text().startswith("t_s,")
    assert export_main([str(bag), "--out", str(tmp_path / "b.dat"), "--format", "parquet"]) == 0
    assert pq.read_table(tmp_path / "b.dat").num_rows == 751
    assert export_main([str(bag), "--out", str(tmp_path / "sub" / "dir" / "c.csv")]) == 0  # parents made


def test_the_umbrella_command_runs_export(bag, tmp_path):
    from ehb_hil.cli import TOOLS, main

    assert TOOLS["export"][:2] == ("ehb_hil.bag.export", "main")
    assert main(["export", str(bag), "--out", str(tmp_path / "u.csv")]) == 0
    assert (tmp_path / "u.csv").is_file()


# ------------------------------------------------------------------------------------ bad input
def _unfinished(bag: Path, path: Path) -> Path:
    shutil.copytree(bag, path)
    mcap = next(path.glob("*.mcap"))
    with open(mcap, "r+b") as handle:
        handle.truncate(mcap.stat().st_size // 2)
    (path / "metadata.yaml").unlink()
    return path


@pytest.mark.parametrize("case, phrase", [
    ("missing bag", "no such bag"),
    ("not a bag", "not a rosbag2 bag"),
    ("unfinished bag", "ehb-hil bag repair"),
    ("bad format", "argument --format: invalid choice: 'xlsx'"),
    ("no bag", "the following arguments are required: bag"),
    ("suffix against format", "the suffix .csv says csv, but --format is parquet"),
    ("output exists", "exists (use --force to overwrite it)"),
    ("output is a directory", "is a directory"),
    ("unknown option", "unrecognized arguments: --topics"),
])
def test_bad_input_is_one_line_and_exit_2(case, phrase, bag, tmp_path, capsys):
    out = tmp_path / "out.csv"
    argv = [str(bag), "--out", str(out)]
    if case == "missing bag":
        argv[0] = str(tmp_path / "nowhere")
    elif case == "not a bag":
        (tmp_path / "empty").mkdir()
        argv[0] = str(tmp_path / "empty")
    elif case == "unfinished bag":
        argv[0] = str(_unfinished(bag, tmp_path / "cut"))
    elif case == "bad format":
        argv += ["--format", "xlsx"]
    elif case == "no bag":
        argv = []
    elif case == "suffix against format":
        argv += ["--format", "parquet"]
    elif case == "output exists":
        out.write_text("old\n")
    elif case == "output is a directory":
        out.mkdir()
        argv += ["--force"]
    elif case == "unknown option":
        argv += ["--topics", "/ehb/truth"]
    assert export_main(argv) == 2
    captured = capsys.readouterr()
    assert len(captured.err.strip().splitlines()) == 1, captured.err
    assert phrase in captured.err and captured.err.startswith("ehb-hil export: error: ")
    assert "Traceback" not in captured.err and captured.out == ""
    if case == "output exists":
        assert out.read_text() == "old\n"
    elif case != "output is a directory":
        assert not out.exists()
    if case == "unfinished bag":
        assert str(tmp_path / "cut") in captured.err


def test_the_api_raises_bag_errors(bag, tmp_path):
    from ehb_hil.bag.export import export_run

    with pytest.raises(BagError, match="unknown format 'xls'"):
        export_run(bag, tmp_path / "x.xls", fmt="xls")
    with pytest.raises(BagError, match="give --out FILE"):
        default_output("/", "csv")
