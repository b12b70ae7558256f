"""``ehb-hil``: the umbrella command of the rig emulator.

Each subcommand is also a ``ros2 run ehb_hil <name>`` executable on a ROS 2 machine (see setup.py's
``ROS_EXECUTABLES``); ``pip install .`` puts only ``ehb-hil`` on PATH, so no generic name such as
``simulate`` or ``controller`` shadows another tool.

User errors (bad parameters, unreadable files) end with one line on stderr and exit status 2; a
traceback means a bug. A front end: nothing in ehb_hil imports it; the commands of other modules
(campaign, sweep, score, compare, replay, bench, the nodes) are reached by module name.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Callable, Sequence

from ehb_hil.errors import EXIT_USAGE, EhbHilError
from ehb_hil.params import SCHEMA, ParamError, dump_yaml
from ehb_hil.params import load_rig_config

__all__ = ["main", "simulate_main"]


class UserError(EhbHilError):
    """A problem with the user's input; reported as one line, exit status 2."""


# --------------------------------------------------------------------------- simulate
def _simulate_parser(prog: str = "ehb-hil simulate") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Run the closed loop offline (one process, fixed "
                                "rates) and print the metrics for the true and the measured driven-gear angle.")
    p.add_argument("--profile", choices=SCHEMA["reference"]["profile"].choices,
                   help="reference profile (reference.profile)")
    p.add_argument("--amplitude", type=float, help="profile amplitude in rad (reference.amplitude)")
    p.add_argument("--controller", choices=SCHEMA["controller"]["controller_type"].choices,
                   help="control law (controller.controller_type)")
    p.add_argument("--beta", type=float, help="finite-time power β (controller.beta)")
    p.add_argument("--disturbance", choices=SCHEMA["plant"]["disturbance.kind"].choices,
                   help="disturbance model (plant.disturbance.kind)")
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="ROS 2 params file overriding any subset of the defaults (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                   help="override one parameter, e.g. --set plant.torque_limit=500 (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    return p


def _flag_overrides(args: argparse.Namespace) -> dict[str, dict]:
    flags = {("reference", "profile"): args.profile, ("reference", "amplitude"): args.amplitude,
             ("controller", "controller_type"): args.controller, ("controller", "beta"): args.beta,
             ("plant", "disturbance.kind"): args.disturbance}
    extra: dict[str, dict] = {}
    for (node, name), value in flags.items():
        if value is not None:
            extra.setdefault(node, {})[name] = value
    return extra


def simulate(args: argparse.Namespace) -> int:
    from ehb_hil.core.build import build_rig
    from ehb_hil.core.offline import run_closed_loop

    config = load_rig_config(args.config, args.set, _flag_overrides(args))
    try:
        rig = build_rig(config)
    except ValueError as exc:  # a combination the schema cannot see, caught by a core constructor
        raise UserError(f"invalid configuration: {exc}") from None
    start = time.perf_counter()
    record = run_closed_loop(rig)
    wall = time.perf_counter() - start
    metrics = record.metrics()
    ref, ctrl = config["reference"], config["controller"]
    steps = len(record.t)
    result = {
        "profile": ref["profile"], "amplitude": ref["amplitude"], "slope": ref["slope"], "final": ref["final"],
        "controller": ctrl["controller_type"],
        "beta": ctrl["beta"], "disturbance": config["plant"]["disturbance.kind"],
        "metrics": metrics,
        "timing": {"steps": steps, "simulated_s": steps / ctrl["control_rate"], "wall_s": wall,
                   "us_per_step": wall / steps * 1e6},
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(_format_result(result))
    return 1 if metrics["true"]["diverged"] else 0


def _format_result(result: dict) -> str:
    timing = result["timing"]
    shape = (f"slope {result['slope']:g} rad/s to {result['final']:g} rad" if result["profile"] == "ramp"
             else f"A={result['amplitude']:g} rad")
    lines = [f"{result['profile']} {shape}, {result['controller']} (β={result['beta']:g}), "
             f"disturbance {result['disturbance']}: {timing['steps']} steps, {timing['simulated_s']:.3f} s "
             f"simulated in {timing['wall_s']:.2f} s ({timing['us_per_step']:.0f} µs/step)",
             f"  {'metric':<22}{'true':>12}{'measured':>12}"]
    true, measured = result["metrics"]["true"], result["metrics"]["measured"]
    for name in true:
        lines.append(f"  {name:<22}{_fmt(true[name]):>12}{_fmt(measured[name]):>12}")
    return "\n".join(lines)


def _fmt(value) -> str:
    from ehb_hil.bag import format_value

    return format_value(value, 4)


# --------------------------------------------------------------------------- config
def _config_parser(prog: str = "ehb-hil config") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Print the default parameters of a node as a "
                                "ROS 2 params file (the content of config/<node>.yaml).")
    p.add_argument("node", choices=tuple(SCHEMA))
    return p


def show_config(args: argparse.Namespace) -> int:
    sys.stdout.write(dump_yaml(args.node))
    return 0


COMMANDS: dict[str, tuple[Callable[[str], argparse.ArgumentParser], Callable[[argparse.Namespace], int]]] = {
    "simulate": (_simulate_parser, simulate),
    "config": (_config_parser, show_config),
}


# Node executables: their arguments are ROS arguments (--ros-args -p name:=value --params-file FILE),
# handed to rclpy untouched. name -> module with main(args=None).
NODES = {
    "plant": "ehb_hil.nodes.plant_node",
    "controller": "ehb_hil.nodes.controller_node",
    "reference": "ehb_hil.nodes.reference_node",
    "recorder": "ehb_hil.nodes.recorder_node",
    "rig": "ehb_hil.nodes.rig",
    "score_listener": "ehb_hil.nodes.score_listener",
}


# Commands with their own argument parsers: name -> (module, function taking argv and prog).
TOOLS = {
    "campaign": ("ehb_hil.campaign.runner", "main", "run a scenario's tests on the rig (the HIL campaign), "
                 "score and report them"),
    "score": ("ehb_hil.bag.score", "main", "score a recorded bag: metrics, timing, pass/fail, figures, report"),
    "compare": ("ehb_hil.bag.compare", "main", "overlay several bags in figures and one table"),
    "export": ("ehb_hil.bag.export", "main", "write a bag as one table (CSV or Parquet), one row per sample"),
    "replay": ("ehb_hil.nodes.replay_node", "main", "republish a bag's topics with their recorded timing"),
    "sweep": ("ehb_hil.sweep.command", "main", "run a test under varied parameters offline (process pool or Dask): "
              "runs.parquet, summary, figures, report"),
    "bench": ("ehb_hil.bench", "main", "print speed figures (never asserted by tests)"),
    "layouts": ("ehb_hil.layouts", "main", "print (or --copy) the Foxglove and PlotJuggler layouts that show a bag "
                "as Fig. 15-17"),
}


def _run_tool(name: str, argv: Sequence[str]) -> int:
    import importlib

    module, function, _ = TOOLS[name]
    return getattr(importlib.import_module(module), function)(list(argv), prog=f"ehb-hil {name}")


def _run_node(name: str, argv: Sequence[str]) -> int:
    import importlib

    module = importlib.import_module(NODES[name])
    return module.main(args=[f"ehb-hil {name}", *argv])


def _run(name: str, argv: Sequence[str] | None, prog: str) -> int:
    make_parser, command = COMMANDS[name]
    args = make_parser(prog).parse_args(argv)
    try:
        return command(args)
    except (UserError, ParamError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in COMMANDS:
        return _run(argv[0], argv[1:], f"ehb-hil {argv[0]}")
    if argv and argv[0] in NODES:
        return _run_node(argv[0], argv[1:])
    if argv and argv[0] in TOOLS:
        return _run_tool(argv[0], argv[1:])
    if argv and argv[0] == "bag":
        if len(argv) > 1 and argv[1] == "repair":
            from ehb_hil.bag.repair import main as repair_main

            return repair_main(argv[2:])
        print("usage: ehb-hil bag repair BAG [--force]", file=sys.stderr)
        return EXIT_USAGE
    usage = ("usage: ehb-hil {" + ",".join([*COMMANDS, *TOOLS, "bag", *NODES]) + "} ...\n\n"
             + __doc__.strip().splitlines()[0] + "\n\ncommands:\n"
             + "\n".join(f"  {n:<16}{COMMANDS[n][0]('').description.split('.')[0]}" for n in COMMANDS)
             + "\n" + "\n".join(f"  {n:<16}{TOOLS[n][2]}" for n in TOOLS)
             + "\n  bag repair      rebuild a readable bag and metadata.yaml from what a killed recorder left"
             + "\n" + "\n".join(f"  {n:<16}" + ("several of the nodes in one process (ROS 2; arguments: NODE ... "
                                                   "--ros-args ...)" if n == "rig" else
                                                   f"the {n} node (ROS 2; arguments: --ros-args ...)") for n in NODES))
    if argv and argv[0] in ("-h", "--help"):
        print(usage)
        return 0
    print(usage, file=sys.stderr)
    if argv:
        print(f"ehb-hil: error: unknown command {argv[0]!r}", file=sys.stderr)
    return EXIT_USAGE


def simulate_main() -> int:
    """``ros2 run ehb_hil simulate``."""
    return _run("simulate", None, "simulate")


if __name__ == "__main__":
    raise SystemExit(main())
