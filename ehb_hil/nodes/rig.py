"""The ``rig`` executable: several of the rig's nodes in one process, as ROS 2 composition does.

``ehb-hil rig plant controller reference recorder --ros-args --params-file P [--params-file Q]``
creates the named nodes in one process, on one context (one DDS participant) and one
EventsExecutor. They stay separate nodes (their own names, parameters, topics, services and
diagnostics) on Fast DDS; only the transport between them changes: Fast DDS delivers a sample
between two endpoints of one process in the publishing call, without the shared-memory transport,
its receive threads and the wake-up of another process. In lockstep that is most of a step's cost
(docs/benchmarks.md#composed-rig).

Parameters come from params files keyed by node name (``plant:``, ``controller:``, ``reference:``,
``recorder:``, each with ``ros__parameters``): every node reads its own section, as it does in a
process of its own. A ``-p name:=value`` on this command line would apply to every node, so per-node
values belong in a params file.

The nodes are created in a fixed order (the recorder first, so that its subscriptions exist when the
others start publishing; the plant starts stepping only once the graph is up, whatever the order) and
closed in the reverse order on SIGINT/SIGTERM: reference, controller, plant (each logs its summary),
then the recorder, which drains what is still queued and closes the bag.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any, Callable, Sequence

from ehb_hil.errors import EXIT_USAGE
from ehb_hil.topics import RECORDER_NODE

__all__ = ["COMPOSABLE_NODES", "main"]

#: The nodes a rig process can hold, in creation order (closed in the reverse): name -> "module:class".
COMPOSABLE_NODES: dict[str, str] = {
    RECORDER_NODE: "ehb_hil.nodes.recorder_node:RecorderNode",
    "plant": "ehb_hil.nodes.plant_node:PlantNode",
    "controller": "ehb_hil.nodes.controller_node:ControllerNode",
    "reference": "ehb_hil.nodes.reference_node:ReferenceNode",
}
_PROG = "ehb-hil rig"


def _factory(name: str) -> Callable[[], Any]:
    module, cls = COMPOSABLE_NODES[name].split(":")
    return getattr(importlib.import_module(module), cls)


def main(args: Sequence[str] | None = None) -> int:
    """``ehb-hil rig NODE [NODE ...] --ros-args ...``; exit status 2 for an unknown node or a bad parameter."""
    from ehb_hil.nodes.common import run_nodes

    argv = list(sys.argv if args is None else args)
    ros_start = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    names = argv[1:ros_start]
    unknown = [n for n in names if n not in COMPOSABLE_NODES]
    if not names or unknown or len(set(names)) != len(names):
        what = (f"unknown node {unknown[0]!r}" if unknown else "a node named twice" if names
                else "no node named")
        print(f"{_PROG}: error: {what}: expected some of {', '.join(COMPOSABLE_NODES)}, each once "
              "(then --ros-args ...)", file=sys.stderr)
        return EXIT_USAGE
    ordered = [name for name in COMPOSABLE_NODES if name in names]
    return run_nodes([_factory(name) for name in ordered], argv, prog=_PROG)


if __name__ == "__main__":
    raise SystemExit(main())
