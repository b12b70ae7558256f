"""``ehb-hil sweep``: spec validation, reproducible draws, the local and Dask engines, the outputs, and one
worst run confirmed on the ROS 2 rig.

Real parts throughout: the command runs as a user runs it (a subprocess of ``python -m ehb_hil.cli``), the
local engine on a real process pool, the Dask engine on a real ``distributed.LocalCluster``, real parquet
files. The sweeps are short (1 s profiles, a handful of runs) so that they cost a few CPU seconds each.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ehb_hil.errors import EXIT_USAGE
from ehb_hil.sweep.command import main as sweep_main
from ehb_hil.sweep.engines import chunk_bounds
from ehb_hil.sweep.evaluate import METRIC_COLUMNS, evaluate_chunk_batch
from ehb_hil.sweep.plan import draw_seed, draw_values, overrides_of, plan_runs
from ehb_hil.sweep.spec import load_spec

REPO = Path(__file__).resolve().parents[1]

#: A 6 rad test shortened to 1 s of profile: J_l doubled and more fails its limits, the base passes.
MIXED = """\
    test: hil_6rad
    runs: 2
    seed: 3
    parameters:
      reference: {duration: 1.0}
    vary:
      plant.k_d: {uniform: [0.9, 1.1], relative: true}
      plant.J_l: {grid: [1.0, 2.5], relative: true}
    """


def write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


def sweep(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ehb_hil.cli", "sweep", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def read_table(path: Path):
    import pyarrow.parquet as pq

    return pq.read_table(path)


# ------------------------------------------------------------------------------------------ bad specs
BASE = "test: hil_2rad\nruns: 3\nparameters: {reference: {duration: 1.0}}\n"


@pytest.mark.parametrize("body, needle", [
    (BASE + "vary: {plant.J_l: {uniform: [0.7, 1.3]}}\nextra: 1\n", "unknown key 'extra'"),
    ("scenario: nosuch\ntest: a\nruns: 1\nvary: {plant.J_l: {grid: [0.5]}}\n", "scenario: unknown scenario 'nosuch'"),
    ("test: hil_9rad\nruns: 1\nvary: {plant.J_l: {grid: [0.5]}}\n", "test: unknown test 'hil_9rad'"),
    (BASE + "vary: {plant.J_x: {uniform: [0.7, 1.3]}}\n", "vary.plant.J_x: unknown parameter 'plant.J_x'"),
    (BASE + "vary: {plnt.J_l: {uniform: [0.7, 1.3]}}\n", "vary.plnt.J_l: unknown node 'plnt'"),
    (BASE + "vary: {plant.J_l: {grid: [0.5, -1.0]}}\n", "vary.plant.J_l: grid[1]: plant.J_l: expected a float > 0"),
    (BASE + "vary: {controller.beta: {grid: [0.6, 1.5]}}\n", "vary.controller.beta: grid[1]: controller.beta"),
    (BASE + "vary: {controller.controller_type: {grid: [ftac, lqr]}}\n", "vary.controller.controller_type: grid[1]"),
    (BASE + "vary: {plant.J_l: {grid: []}}\n", "vary.plant.J_l: grid: expected a non-empty list"),
    (BASE + "vary: {plant.J_l: {uniform: [1.3, 0.7]}}\n", "vary.plant.J_l: uniform: low 1.3 > high 0.7"),
    (BASE + "vary: {plant.J_l: {uniform: [0.7]}}\n", "vary.plant.J_l: uniform: expected [low, high]"),
    (BASE + "vary: {plant.k_d: {normal: [0.33, -0.03]}}\n", "vary.plant.k_d: normal: the standard deviation"),
    (BASE + "vary: {plant.k_d: {log_uniform: [0.0, 1.0]}}\n", "vary.plant.k_d: log_uniform: expected 0 < low"),
    (BASE + "vary: {plant.k_d: {poisson: [3]}}\n", "vary.plant.k_d: unknown key 'poisson'"),
    (BASE + "vary: {plant.k_d: {uniform: [0.9, 1.1], grid: [1.0]}}\n", "vary.plant.k_d: expected exactly one"),
    (BASE + "vary: {plant.k_d: {uniform: [0.9, 1.1], relative: maybe}}\n", "vary.plant.k_d: relative"),
    (BASE + "vary: {plant.hall.pole_pairs: {uniform: [2, 6]}}\n", "vary.plant.hall.pole_pairs: uniform: random"),
    (BASE + "vary: {plant.clock_mode: {grid: [realtime]}}\n", "vary.plant.clock_mode"),
    (BASE + "vary: {}\n", "vary: expected a non-empty mapping"),
    # A drawn value outside the schema's range: k_d > 0, and 40 draws of N(0.01, 1) go negative.
    ("test: hil_2rad\nruns: 40\nvary: {plant.k_d: {normal: [0.01, 1.0]}}\n", "vary.plant.k_d: run "),
    ("test: hil_2rad\nruns: 0\nvary: {plant.J_l: {uniform: [0.4, 0.6]}}\n", "runs: expected an integer >= 1"),
    ("test: hil_2rad\nvary: {plant.J_l: {uniform: [0.4, 0.6]}}\n", "runs: required with a random axis"),
    ("test: hil_2rad\nruns: 2\nseed: -1\nvary: {plant.J_l: {uniform: [0.4, 0.6]}}\n", "seed: expected an integer"),
    ("test: hil_2rad\nparameters: {plant: {J_l: -1.0}}\nvary: {plant.k_d: {grid: [0.3]}}\n", "parameters: plant.J_l"),
    ("test: [\n", "YAML"),
    ("- a list\n", "expected a mapping"),
])
def test_a_bad_spec_stops_before_any_run_with_one_line_naming_the_key(tmp_path: Path, capsys, body: str,
                                                                      needle: str) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(body)
    out = tmp_path / "out"
    code = sweep_main([str(spec), "--out", str(out)])
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert code == EXIT_USAGE, err
    assert len(lines) == 1 and lines[0].startswith(f"ehb-hil sweep: error: {spec}:"), err
    assert needle in lines[0], lines[0]
    assert not out.exists(), "nothing may be written for a bad spec"


@pytest.mark.parametrize("args, needle", [
    (["--workers", "0"], "--workers: expected an integer >= 1"),
    (["--confirm", "-1"], "--confirm: expected an integer >= 0"),
    (["--scheduler", "tcp://127.0.0.1:8786"], "--scheduler: only with --engine dask"),
    (["--engine", "spark"], "--engine: invalid choice"),
])
def test_bad_options_exit_2_with_one_line(tmp_path: Path, capsys, args: list[str], needle: str) -> None:
    spec = write(tmp_path / "spec.yaml", MIXED)
    code = sweep_main([str(spec), "--out", str(tmp_path / "out"), *args])
    err = capsys.readouterr().err
    assert code == EXIT_USAGE and len(err.splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "out").exists()


def test_a_non_empty_output_directory_needs_force(tmp_path: Path, capsys) -> None:
    spec = write(tmp_path / "spec.yaml", MIXED)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert sweep_main([str(spec), "--out", str(out)]) == EXIT_USAGE
    assert "use --force" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"


# ------------------------------------------------------------------------------------------ draws
def test_draws_are_reproducible_per_row_and_independent_of_the_number_of_runs(tmp_path: Path) -> None:
    spec = load_spec(write(tmp_path / "spec.yaml", """\
        test: hil_6rad
        runs: 6
        seed: 11
        vary:
          plant.J_l: {uniform: [0.7, 1.3], relative: true}
          plant.k_d: {normal: [0.33, 0.01]}
          plant.C_l: {loguniform: [0.05, 0.5]}
          controller.beta: {grid: [0.6, 0.67, 0.7]}
        """))
    plans = plan_runs(spec)
    assert [p.run for p in plans] == list(range(18)) and spec.total == 18
    assert plans == plan_runs(spec), "the same spec gives the same runs"
    # Crossed: each draw with every grid value, the grid varying fastest; the draws shared.
    assert [p.values["controller.beta"] for p in plans[:6]] == [0.6, 0.67, 0.7] * 2
    assert plans[0].values["plant.J_l"] == plans[2].values["plant.J_l"] != plans[3].values["plant.J_l"]
    for p in plans:
        # A row's seed alone reproduces its draws (default_rng(seed), one variate per random axis in order).
        assert draw_values(spec.axes, p.seed) == {k: v for k, v in p.values.items() if k != "controller.beta"}
        assert 0.7 * 0.52 <= p.values["plant.J_l"] <= 1.3 * 0.52 and 0.05 <= p.values["plant.C_l"] <= 0.5
    assert len({p.seed for p in plans}) == 6 and all(0 <= p.seed < 2**63 for p in plans)
    # One stream per draw: the child d of SeedSequence(seed), whatever the number of draws.
    assert [draw_seed(11, d) for d in range(6)] == [p.seed for p in plans[::3]]
    child = np.random.SeedSequence(11).spawn(6)[4]
    assert draw_seed(11, 4) == int(child.generate_state(1, np.uint64)[0] >> np.uint64(1))
    shorter = load_spec(write(tmp_path / "short.yaml", (tmp_path / "spec.yaml").read_text().replace("runs: 6", "runs: 2")))
    assert plan_runs(shorter) == plans[:6]
    # Chunks cover every run once, in order, for any number of workers.
    for workers in (1, 2, 3, 7, 64):
        bounds = chunk_bounds(18, workers)
        assert bounds[0][0] == 0 and bounds[-1][1] == 18 and all(a[1] == b[0] for a, b in zip(bounds, bounds[1:]))


def test_a_pure_grid_ignores_runs_and_the_example_spec_loads(tmp_path: Path) -> None:
    spec = load_spec(write(tmp_path / "grid.yaml", """\
        test: hil_2rad
        runs: 50
        vary:
          controller.beta: {grid: [0.6, 0.7]}
          plant.J_l: {grid: [0.8, 1.2], relative: true}
        """))
    plans = plan_runs(spec)
    assert spec.total == 4 and [p.values for p in plans] == [
        {"controller.beta": b, "plant.J_l": j} for b in (0.6, 0.7) for j in (0.8 * 0.52, 1.2 * 0.52)]
    example = load_spec(REPO / "config" / "sweeps" / "plants_30pct.yaml")
    assert example.test.name == "hil_6rad" and example.total == 30
    assert [a.key for a in example.axes] == [f"plant.{n}" for n in ("J_l", "J_m", "C_l", "C_m", "k_d", "beta_l",
                                                                     "beta_r")]
    assert all(a.kind == "uniform" and a.relative and a.args == (0.7, 1.3) for a in example.axes)


def test_a_scenario_file_next_to_the_spec_is_the_base_and_its_layers_apply(tmp_path: Path) -> None:
    write(tmp_path / "mine.yaml", """\
        scenario: mine
        parameters: {reference: {amplitude: 3.0}}
        thresholds: {e_ideal_small: 0.3, e_ideal_large: 0.4, measured_limits: {max_abs_z1: 0.5}}
        tests:
          - {name: short, parameters: {reference: {duration: 2.0}}}
        """)
    spec = load_spec(write(tmp_path / "spec.yaml", """\
        scenario: mine.yaml
        test: short
        parameters: {plant: {k_d: 0.4}}
        vary: {plant.J_l: {grid: [0.5, 2.0], relative: true}}
        """))
    assert spec.scenario.name == "mine" and spec.thresholds.measured_limits == {"max_abs_z1": 0.5}
    config = spec.base_config
    assert (config["reference"]["amplitude"], config["reference"]["duration"], config["plant"]["k_d"]) == (3.0, 2.0, 0.4)
    assert config["plant"]["clock_mode"] == "lockstep"
    assert [p.values["plant.J_l"] for p in plan_runs(spec)] == [0.26, 1.04]


def test_importing_the_sweep_engines_loads_no_ros_and_no_dask() -> None:
    code = ("import sys\nimport ehb_hil.sweep.engines, ehb_hil.sweep.spec, ehb_hil.sweep.plan, ehb_hil.sweep.command\n"
            "print(sorted({m.split('.')[0] for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'rosidl', 'rmw', 'std_msgs', 'sensor_msgs', 'distributed', 'dask')}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


# ------------------------------------------------------------------------------------------ engines, outputs
@pytest.fixture(scope="module")
def mixed_spec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write(tmp_path_factory.mktemp("spec") / "mixed.yaml", MIXED)


@pytest.fixture(scope="module")
def local_sweep(mixed_spec: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path_factory.mktemp("local") / "out"
    return sweep(str(mixed_spec), "--out", str(out), "--workers", "2"), out


@pytest.fixture(scope="module")
def dask_sweep(mixed_spec: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path_factory.mktemp("dask") / "out"
    return sweep(str(mixed_spec), "--out", str(out), "--engine", "dask", "--workers", "2", "--quiet"), out


def test_local_sweep_writes_runs_summary_report_and_figures(local_sweep, mixed_spec: Path) -> None:
    result, out = local_sweep
    assert result.returncode == 0, result.stdout + result.stderr
    table = read_table(out / "runs.parquet")
    assert table.num_rows == 4
    assert table.column_names == ["run", "draw", "seed", "plant.k_d", "plant.J_l", *METRIC_COLUMNS, "passed",
                                  "failed_checks", "margin"]
    assert "true.max_abs_e_ideal" in METRIC_COLUMNS and "measured.max_abs_z1" in METRIC_COLUMNS
    assert str(table.schema.field("true.diverged").type) == "bool" and str(table.schema.field("passed").type) == "bool"
    rows = table.to_pylist()
    assert [r["run"] for r in rows] == [0, 1, 2, 3] and [r["draw"] for r in rows] == [0, 0, 1, 1]
    assert [r["plant.J_l"] for r in rows] == [0.52, 1.3, 0.52, 1.3]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 4 and summary["test"] == "hil_6rad" and summary["spec_document"]["seed"] == 3
    assert summary["timing"]["engine"] == "local" and summary["timing"]["workers"] == 2
    assert summary["timing"]["wall_s"] > 0 and summary["timing"]["runs_per_s"] > 0
    q = summary["quantiles"]["measured.max_abs_z1"]
    assert q["count"] == 4 and q["min"] <= q["p5"] <= q["p50"] <= q["p95"] <= q["p99"] <= q["max"]
    assert q["max"] == max(r["measured.max_abs_z1"] for r in rows)
    assert summary["main_metric"] == {"name": "measured.max_abs_z1", "limit": 0.18}
    worst = summary["worst"]["by_metric"]
    assert worst[0]["measured.max_abs_z1"] == q["max"] and set(worst[0]["values"]) == {"plant.k_d", "plant.J_l"}
    assert summary["nominal"]["passed"] is True
    figures = {p.name for p in (out / "figures").glob("*.png")}
    assert {"scatter.png", "hist_z1.png", "worst_tracking.png"} <= figures
    assert all((out / "figures" / f).stat().st_size > 10_000 for f in figures)
    report = (out / "report.md").read_text()
    assert "Pass rate: 2/4" in report and "## Worst runs by measured.max_abs_z1" in report
    assert "(figures/scatter.png)" in report and "| measured.max_abs_z1 | 4 |" in report
    # Not on a terminal: a progress line per 10 % (here per run, 5 with the nominal one).
    assert "sweep: 5/5 runs (100 %)" in result.stdout


def test_passed_is_the_base_tests_limits_and_some_runs_fail(local_sweep) -> None:
    _, out = local_sweep
    rows = read_table(out / "runs.parquet").to_pylist()
    # hil_6rad: max |x1 − r| <= 0.2 rad (6 rad > the 2 rad split), measured max |z1| <= 0.18 rad.
    for row in rows:
        expected = (not row["true.diverged"] and row["true.max_abs_e_ideal"] <= 0.2
                    and row["measured.max_abs_z1"] <= 0.18)
        assert row["passed"] is expected, row
        assert (row["failed_checks"] == "") is expected
        assert (row["margin"] >= 0) is expected
    assert [r["passed"] for r in rows] == [True, False, True, False]  # J_l × 2.5 fails, the base J_l passes
    assert "measured.max_abs_z1 = " in rows[1]["failed_checks"]


def test_rows_do_not_depend_on_the_chunking_or_the_process(local_sweep, mixed_spec: Path) -> None:
    """All four runs in one chunk in this process give the same floats as two workers' chunks (the
    default runner, the compiled batch: the same code both ways, so the same bits)."""
    _, out = local_sweep
    spec = load_spec(mixed_spec)
    plans = plan_runs(spec)
    rows = read_table(out / "runs.parquet").to_pylist()
    here = evaluate_chunk_batch(spec.base_config, [p.overrides(spec.axes) for p in plans], spec.thresholds)
    assert [{k: r[k] for k in here[0]} for r in rows] == here
    assert [r["seed"] for r in rows] == [p.seed for p in plans]
    assert [overrides_of(spec.axes, r) for r in rows] == [p.overrides(spec.axes) for p in plans]


def test_dask_local_cluster_gives_the_local_engines_rows_exactly(local_sweep, dask_sweep) -> None:
    (local_result, local_out), (dask_result, dask_out) = local_sweep, dask_sweep
    assert local_result.returncode == 0, local_result.stdout + local_result.stderr
    assert dask_result.returncode == 0, dask_result.stdout + dask_result.stderr
    local, dask = read_table(local_out / "runs.parquet"), read_table(dask_out / "runs.parquet")
    assert local.schema.equals(dask.schema)
    for name in local.column_names:
        a, b = local.column(name).to_pylist(), dask.column(name).to_pylist()
        assert a == b, f"{name}: {a} != {b}"  # the same floats bit for bit (no NaN: undefined is null)
    assert local.equals(dask)
    summary = json.loads((dask_out / "summary.json").read_text())
    assert summary["timing"]["engine"] == "dask" and summary["timing"]["workers"] == 2
    assert dask_result.stdout == ""  # --quiet


# ------------------------------------------------------------------------------------------ confirm on the rig
def test_confirm_runs_the_worst_run_on_the_rig_and_the_metrics_agree(tmp_path: Path) -> None:
    spec = write(tmp_path / "spec.yaml", """\
        test: hil_2rad
        runs: 2
        seed: 5
        parameters:
          reference: {duration: 1.0}
        vary:
          plant.J_l: {uniform: [0.8, 1.2], relative: true}
        """)
    out = tmp_path / "out"
    result = sweep(str(spec), "--out", str(out), "--workers", "2", "--confirm", "1")
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    confirm = summary["confirm"]
    worst = summary["worst"]["by_metric"][0]
    [run] = confirm["runs"]
    assert run["run"] == worst["run"] and run["status"] == "passed", run
    for column in ("true.max_abs_e_ideal", "measured.max_abs_z1", "true.peak_abs_u"):
        values = run["metrics"][column]
        assert values["batch"] == worst[column]
        assert math.isfinite(values["rig"]) and abs(values["rig"] - values["batch"]) <= 1e-9, (column, values)
    assert confirm["agree"] is True
    rig = json.loads((out / "confirm" / "summary.json").read_text())
    assert rig["mode"] == "lockstep" and [t["name"] for t in rig["tests"]] == [run["test"]]
    assert (out / "confirm" / run["test"] / "bag" / "metadata.yaml").is_file()
    assert (out / "confirm" / "scenario.yaml").is_file()
    assert "## Confirmed on the rig" in (out / "report.md").read_text()

