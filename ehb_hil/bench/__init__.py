"""``ehb-hil bench``: speed figures of the rig emulator, printed, never asserted by tests.

A front end (nothing in ehb_hil imports it; ``ehb-hil bench`` reaches it by name). One module per
kind of figure, each imported when its benchmark is asked for (the ROS ones import rclpy):

* :mod:`~ehb_hil.bench.offline`: µs per control step of the offline runner, with a breakdown;
* :mod:`~ehb_hil.bench.bags`: reading and scoring a bag;
* :mod:`~ehb_hil.bench.ros`: the lockstep and realtime rig, the recorder, a ping-pong round trip;
* :mod:`~ehb_hil.bench.faults`: the fault response of the lockstep rig, one campaign test per kind;
* :mod:`~ehb_hil.bench.sweep`: µs per run-step of the sweep engines against the offline runner.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ehb_hil.errors import EXIT_USAGE, EhbHilError
from ehb_hil.params import ParamError
from ehb_hil.sweep import SweepError

__all__ = ["main", "bench_main"]


class BenchUsageError(EhbHilError):
    """Bad ``ehb-hil bench`` options; one line on stderr, exit status 2."""


def _parser(prog: str = "ehb-hil bench") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Print speed figures (never asserted by tests).")
    p.add_argument("--offline", action="store_true", help="µs per 1 kHz control step of the offline runner "
                   "for each controller, with a breakdown (the default when no benchmark is named)")
    p.add_argument("--lockstep", action="store_true", help="the three nodes in lockstep, in separate processes and "
                   "composed in one: steps per wall second and CPU per step next to a ping-pong round trip measured in "
                   "the same run")
    p.add_argument("--realtime", action="store_true", help="the three nodes at 1 kHz on the wall clock: late "
                   "cycles, sensor-to-actuation latency, CPU per node")
    p.add_argument("--bags", action="store_true", help="reading and scoring a 3π s bag (written from an "
                   "offline run into a temporary directory): messages/s against rosbags' raw iteration")
    p.add_argument("--recorder", action="store_true", help="CPU per step of every process while the recorder "
                   "records one whole lockstep test (plant, controller, reference at full speed), on each rig")
    p.add_argument("--faults", nargs="*", metavar="KIND", default=None,
                   help="fault response on the lockstep rig: one campaign test per plant fault kind (default: every "
                   "kind of the schema): time to safe torque, recovery to |x1 − x_d| ≤ 0.1 rad, peak |z1|")
    p.add_argument("--sweep", metavar="SPEC", default=None,
                   help="a sweep spec's first runs through the offline runner and each sweep engine: µs per "
                   "run-step and core, as ratios to the offline runner (e.g. config/sweeps/plants_30pct.yaml)")
    p.add_argument("--sweep-runs", type=int, default=8, metavar="N", help="runs per engine for --sweep (default 8)")
    p.add_argument("--rig", choices=("both", "processes", "composed"), default="both",
                   help="--lockstep and --recorder: the nodes in separate processes, composed in one process, or both "
                   "in the same run with their ratio (default both)")
    p.add_argument("--seconds", type=float, default=None,
                   help="length of the lockstep (default 2 s) and realtime (default 5 s) runs")
    p.add_argument("--repeat", type=int, default=3, help="offline: runs per figure; the best is reported (default 3)")
    p.add_argument("--rounds", type=int, default=3, help="--lockstep: turns of each rig; the medians are reported "
                   "(default 3)")
    return p


def _bench(args: argparse.Namespace) -> int:
    if args.repeat < 1:
        raise BenchUsageError(f"--repeat must be ≥ 1, got {args.repeat}")
    if args.seconds is not None and not args.seconds > 0:
        raise BenchUsageError(f"--seconds must be > 0, got {args.seconds}")
    seconds = {} if args.seconds is None else {"seconds": args.seconds}
    rigs = ("processes", "composed") if args.rig == "both" else (args.rig,)
    if args.rounds < 1:
        raise BenchUsageError(f"--rounds must be ≥ 1, got {args.rounds}")
    if args.sweep_runs < 1:
        raise BenchUsageError(f"--sweep-runs must be ≥ 1, got {args.sweep_runs}")
    if args.offline or not (args.lockstep or args.realtime or args.bags or args.recorder
                            or args.faults is not None or args.sweep is not None):
        from ehb_hil.bench.offline import offline_benchmark

        offline_benchmark(repeat=args.repeat)
    if args.sweep is not None:
        from ehb_hil.bench.sweep import sweep_benchmark

        sweep_benchmark(args.sweep, runs=args.sweep_runs)
    if args.bags:
        from ehb_hil.bench.bags import bag_benchmark

        bag_benchmark(args.repeat)
    if args.recorder:
        from ehb_hil.bench.ros import recorder_benchmark

        recorder_benchmark(rigs=rigs)
    if args.lockstep or args.realtime:
        from ehb_hil.bench.ros import lockstep_benchmark, realtime_benchmark

        if args.lockstep:
            lockstep_benchmark(rigs=rigs, rounds=args.rounds, **seconds)
        if args.realtime:
            realtime_benchmark(**seconds)
    if args.faults is not None:
        from ehb_hil.bench.faults import fault_benchmark

        try:
            fault_benchmark(args.faults or None)
        except ValueError as exc:
            raise BenchUsageError(str(exc)) from None
    return 0


def main(argv: Sequence[str] | None = None, *, prog: str = "ehb-hil bench") -> int:
    """``ehb-hil bench [--offline] [--lockstep] [--realtime] [--bags] [--recorder] [--faults [KIND ...]] [--sweep SPEC]``."""
    args = _parser(prog).parse_args(argv)
    try:
        return _bench(args)
    except (BenchUsageError, ParamError, SweepError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


def bench_main() -> int:
    """``ros2 run ehb_hil bench``."""
    return main(prog="bench")
