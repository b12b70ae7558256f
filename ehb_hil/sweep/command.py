"""``ehb-hil sweep SPEC.yaml``: run a sweep spec offline, write runs.parquet, summary.json, figures, report.md.

Steps: read and validate the spec and every run's values (:mod:`~ehb_hil.sweep.spec`,
:mod:`~ehb_hil.sweep.plan`; a problem stops here, before any output, with one line and exit status 2),
prepare the output directory (as the campaign's: ``bags/sweep_<spec>-<UTC time>``, a non-empty one only
with ``--force``), compute the runs and the nominal base test on the engine, write ``runs.parquet``, draw
the figures (re-running the worst runs offline for their traces), confirm the K worst on the rig
(``--confirm K``), write ``summary.json`` and ``report.md``.

Exit status: 0 when the sweep is complete (whatever its pass rate: the rows say which runs fail),
1 when a confirmed run's rig metrics differ from the batch's, 2 for bad input, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ehb_hil.campaign import CampaignError
from ehb_hil.cliargs import OneLineParser, parse_or_exit
from ehb_hil.errors import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from ehb_hil.sweep import SweepError
from ehb_hil.sweep.engines import ENGINES, Batch, make_engine
from ehb_hil.sweep.evaluate import RUNNERS, main_metric, trace
from ehb_hil.sweep.figures import draw_figures
from ehb_hil.sweep.plan import overrides_of, plan_runs
from ehb_hil.sweep.progress import RunProgress
from ehb_hil.sweep.report import write_report
from ehb_hil.sweep.spec import SweepSpec, load_spec
from ehb_hil.sweep.table import assemble_rows, summarize, worst_runs, write_runs, write_summary

__all__ = ["main", "sweep_main", "WORST_TRACES"]

#: Worst runs whose tracking is drawn (re-run offline).
WORST_TRACES = 3


def _parser(prog: str) -> argparse.ArgumentParser:
    p = OneLineParser(prog=prog, description="Run a sweep spec (a scenario test and the parameters that vary) "
                      "offline on many cores or a Dask cluster; write runs.parquet, summary.json, figures and "
                      "report.md. Exit status 0 when complete, 1 when a confirmed run disagrees, 2 for bad input.")
    p.add_argument("spec", metavar="SPEC.yaml", help="the sweep spec (see docs/sweep.md)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: bags/sweep_<spec>-<UTC time>)")
    p.add_argument("--engine", choices=ENGINES, default="local",
                   help="local: a process pool on this machine (default); dask: a Dask cluster")
    p.add_argument("--scheduler", metavar="ADDRESS", help="with --engine dask: the scheduler of a running cluster, "
                   "e.g. tcp://HOST:8786 (default: a LocalCluster of --workers processes)")
    p.add_argument("--workers", type=int, metavar="N", help="worker processes (default: one per core)")
    p.add_argument("--runner", choices=tuple(RUNNERS), default="batch",
                   help="batch: the compiled batch engine, runs with plant faults offline (default); "
                        "offline: every run through the offline runner")
    p.add_argument("--confirm", type=int, default=0, metavar="K",
                   help="run the K worst runs again as a campaign on the ROS 2 rig in lockstep (DIR/confirm/)")
    p.add_argument("--force", action="store_true", help="replace a non-empty --out directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar or progress lines")
    return p


def _prepare(args: argparse.Namespace) -> tuple[SweepSpec, list[Any], Any, Path]:
    """Everything checked before any run: options, spec, every run's values, engine, output directory."""
    if args.workers is not None and args.workers < 1:
        raise SweepError(f"--workers: expected an integer >= 1, got {args.workers}")
    if args.confirm < 0:
        raise SweepError(f"--confirm: expected an integer >= 0, got {args.confirm}")
    spec = load_spec(args.spec)
    plans = plan_runs(spec)
    engine = make_engine(args.engine, workers=args.workers, scheduler=args.scheduler, runner=args.runner)
    # The campaign's output conventions (default name, refusal of a non-empty directory); importing the
    # runner loads no rclpy (test_architecture), and this runs in the main process only.
    from ehb_hil.campaign.runner import default_out_dir, prepare_out_dir

    out = prepare_out_dir(Path(args.out) if args.out else default_out_dir(f"sweep_{spec.path.stem}"), force=args.force)
    return spec, plans, engine, out


def run_sweep(spec: SweepSpec, plans: list[Any], engine: Any, out: Path, *, confirm: int = 0,
              quiet: bool = False) -> dict[str, Any]:
    """Run a prepared sweep into ``out``; the summary (what ``summary.json`` holds)."""
    overrides = [plan.overrides(spec.axes) for plan in plans]
    batch = Batch(base_config=spec.base_config, overrides=[*overrides, {}], thresholds=spec.thresholds)
    start = time.monotonic()
    with RunProgress(len(batch.overrides), enabled=not quiet) as progress:
        results = engine.run(batch, progress.advance)
    wall = time.monotonic() - start
    rows = assemble_rows(plans, results[:-1])
    nominal = results[-1]
    write_runs(rows, spec.axes, out / "runs.parquet")
    main = main_metric(spec.thresholds, abs(float(spec.base_config["reference"]["amplitude"])))
    timing = {"wall_s": wall, "runs_per_s": len(batch.overrides) / wall if wall > 0 else None,
              "engine": engine.name, "workers": engine.workers, "runner": engine.runner,
              "runs_computed": len(batch.overrides)}  # the sweep's runs and the nominal one
    summary = summarize(spec, rows, nominal, main=main, timing=timing)
    worst = [next(r for r in rows if r["run"] == w["run"])
             for w in worst_runs(rows, spec.axes, main[0], max(WORST_TRACES, confirm))]
    traces = [(row, trace(spec.base_config, overrides_of(spec.axes, row))) for row in worst[:WORST_TRACES]]
    z1_limit = dict(spec.thresholds.measured_limits).get("max_abs_z1")
    summary["figures"] = draw_figures(rows, spec.axes, main[0], main[1], z1_limit, nominal, traces, out / "figures")
    summary["runs_file"] = str(out / "runs.parquet")
    if confirm:
        from ehb_hil.sweep.confirm import confirm_runs

        summary["confirm"] = confirm_runs(spec, worst[:confirm], out / "confirm", quiet=quiet)
    write_summary(summary, out / "summary.json")
    write_report(summary, out / "report.md")
    return summary


def _end_lines(summary: dict[str, Any], out: Path, prog: str) -> list[str]:
    timing, main = summary["timing"], summary["main_metric"]
    q = summary["quantiles"].get(main["name"], {})
    p50, top = (float("nan") if q.get(k) is None else q[k] for k in ("p50", "max"))
    lines = [f"{prog}: {summary['passed']}/{summary['runs']} passed ({summary['pass_rate']:.1%}); {main['name']} "
             f"p50 {p50:.4g}, max {top:.4g} rad; "
             f"{timing['wall_s']:.1f} s wall, {timing['runs_per_s']:.2f} runs/s ({timing['engine']}, "
             f"{timing['workers']} workers); {out / 'report.md'}"]
    confirm = summary.get("confirm")
    if confirm:
        lines.append(f"{prog}: confirmed {len(confirm['runs'])} run(s) on the rig: "
                     + ("agree" if confirm["agree"] else "DO NOT AGREE")
                     + f" with the batch (max |difference| {confirm['max_abs_difference']})")
    return lines


def main(argv: Sequence[str] | None = None, *, prog: str = "ehb-hil sweep") -> int:
    """``ehb-hil sweep SPEC.yaml [--out DIR] [--engine local|dask] [--scheduler ADDRESS] [--workers N]
    [--confirm K] [--force] [--quiet]``."""
    args = parse_or_exit(_parser(prog), argv)
    if isinstance(args, int):
        return args
    try:
        spec, plans, engine, out = _prepare(args)
    except (SweepError, CampaignError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not args.quiet:
        print(f"{prog}: {len(plans)} runs of {spec.scenario.name}/{spec.test.name} ({spec.runs} draws × "
              f"{spec.grid_points} grid points) + the nominal run, engine {engine.name}"
              f"{' at ' + args.scheduler if args.scheduler else f' ({engine.workers} workers)'}; output {out}",
              flush=True)
    try:
        summary = run_sweep(spec, plans, engine, out, confirm=args.confirm, quiet=args.quiet)
    except SweepError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    if not args.quiet:
        print("\n".join(_end_lines(summary, out, prog)))
    confirm = summary.get("confirm")
    return EXIT_FAILED if confirm and not confirm["agree"] else EXIT_OK


def sweep_main() -> int:
    """``ros2 run ehb_hil sweep``."""
    return main(prog="sweep")


if __name__ == "__main__":
    raise SystemExit(main())
