"""Which processes a test's nodes run in: one process per node, or the four composed in one ``rig`` process.

``processes``
    ``reference``, ``controller``, ``plant`` and ``recorder`` each in a process of its own: the rig a
    user splits across machines, and the only one in realtime (each node keeps its own core and its
    own SCHED_FIFO thread) and for tests whose faults signal one node's process.
``composed``
    The four nodes in one process (``ehb-hil rig``, :mod:`ehb_hil.nodes.rig`), as ROS 2 composition
    does: the same nodes, parameters, topics and bag over Fast DDS, delivered within the process.
    Lockstep only. A lockstep run publishes the same ``/ehb/truth`` either way (the plant owns the
    clock: the result does not depend on the transport's timing).
``auto``
    ``composed`` where it applies (lockstep, no fault signalling a node), else ``processes``.

A foreign controller (a test's ``controller_command``, :mod:`ehb_hil.campaign.foreign`) always runs
in a process of its own; composed, the other three share the ``rig`` process.

Nothing here imports rclpy.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehb_hil.campaign.foreign import controller_spec, parse_controller_command
from ehb_hil.campaign.processes import NodeSpec
from ehb_hil.campaign.scenario import ScenarioTest, run_duration
from ehb_hil.params import params_file_text

__all__ = ["RIG_CHOICES", "COMPOSED", "PROCESSES", "STOP_ORDER", "RIG_NODES", "RIG_PROCESS", "Layout",
           "choose_rig", "composed_spec", "layout_for", "REALTIME_PRIORITY", "REALTIME_ENVIRONMENT",
           "realtime_priority_available", "realtime_prefix", "node_environment"]

COMPOSED, PROCESSES = "composed", "processes"
#: The values of ``--rig``.
RIG_CHOICES = ("auto", COMPOSED, PROCESSES)
#: Stop order at the end of a test; the recorder last, so it sees everything the others published.
STOP_ORDER = ("reference", "controller", "plant", "recorder")
#: The nodes whose parameters a test's params file holds.
RIG_NODES = ("plant", "controller", "reference")
#: The name of the composed process (its output files, ``rig[name]``).
RIG_PROCESS = "rig"
#: SCHED_FIFO priority of realtime node processes (1-99; low: kernel threads keep precedence).
REALTIME_PRIORITY = 10
#: The environment of realtime node processes, on top of the rig's: one BLAS thread each. OpenBLAS's
#: worker threads spin while they wait; at SCHED_FIFO next to the loop's other nodes the reference's
#: start-up (one matrix product for its table, 0.12 s alone) once spun on both cores for minutes,
#: and realtime tests failed with "reference hung".
REALTIME_ENVIRONMENT = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@functools.cache
def realtime_priority_available() -> bool:
    """Whether node processes can be started at SCHED_FIFO priority here (``chrt``, root or CAP_SYS_NICE).

    Probed once per process (a ``chrt`` subprocess): what the process may do does not change.
    """
    if shutil.which("chrt") is None:
        return False
    try:
        return subprocess.run(["chrt", "--fifo", str(REALTIME_PRIORITY), "true"], capture_output=True,
                              timeout=5).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def realtime_prefix() -> list[str]:
    """The command prefix that starts a realtime node at SCHED_FIFO :data:`REALTIME_PRIORITY`; empty where
    not allowed."""
    return ["chrt", "--fifo", str(REALTIME_PRIORITY)] if realtime_priority_available() else []


def node_environment(mode: str) -> dict[str, str] | None:
    """The base environment of a test's node processes: this process's, plus :data:`REALTIME_ENVIRONMENT` in
    realtime; None (this process's, unchanged) in lockstep."""
    return {**os.environ, **REALTIME_ENVIRONMENT} if mode == "realtime" else None


def choose_rig(requested: str, mode: str, test: ScenarioTest) -> tuple[str, str]:
    """The rig a test runs on, and why: (``composed`` or ``processes``, a reason for the summary).

    Parameters
    ----------
    requested : str
        ``auto``, ``composed`` or ``processes`` (``--rig``).
    mode : str
        ``lockstep`` or ``realtime``.
    test : ScenarioTest
        Its faults decide: a fault signals one node's process, which a composed rig does not have.
    """
    if requested not in RIG_CHOICES:
        raise ValueError(f"rig: expected one of {', '.join(RIG_CHOICES)}, got {requested!r}")
    if requested == PROCESSES:
        return PROCESSES, "requested (--rig processes)"
    if mode == "realtime":
        return PROCESSES, "realtime: one process per node"
    if test.faults:
        nodes = ", ".join(sorted({f.node for f in test.faults}))
        return PROCESSES, f"its faults signal the {nodes} process"
    return COMPOSED, "lockstep" + (" (--rig composed)" if requested == COMPOSED else "")


@dataclass(frozen=True)
class Layout:
    """The processes of one test.

    Attributes
    ----------
    rig : str
        ``composed`` or ``processes``.
    reason : str
        Why (:func:`choose_rig`).
    specs : tuple of NodeSpec
        The processes, in stop order (the recorder's, alone or with the others, last).
    process_of : mapping
        Node name -> the name of the process that holds it.
    controller_command : str or None
        The foreign controller's command line (its process is ``controller``), None for ours.
    """

    rig: str
    reason: str
    specs: tuple[NodeSpec, ...]
    process_of: Mapping[str, str]
    controller_command: str | None = None

    @property
    def foreign_controller(self) -> bool:
        """Whether the controller under test is not ehb_hil's."""
        return self.controller_command is not None

    @property
    def names(self) -> tuple[str, ...]:
        """The process names, in stop order."""
        return tuple(spec.name for spec in self.specs)

    def holds_recorder(self, process: str) -> bool:
        """Whether ``process`` holds the recorder (it gets longer to stop: it closes the bag)."""
        return self.process_of["recorder"] == process


def _node_parameters(test: ScenarioTest, config: Mapping[str, Mapping[str, Any]], bag: Path,
                     mode: str) -> dict[str, dict[str, Any]]:
    """What the campaign sets on each node on top of the test's params file."""
    lockstep = mode == "lockstep"
    duration = run_duration(config)
    return {
        # The reference waits for the recorder in both modes: realtime, its profile is the test's clock.
        "reference": {"wait_for_recorder": True},
        "controller": {"wait_for_recorder": lockstep},
        # Realtime: the reference's profile is the test's clock (it starts last).
        "plant": {"wait_for_recorder": lockstep, "run_duration": duration if lockstep else 0.0,
                  # The probe times the faults on /clock: it must hear sample 0 too.
                  "clock_observers": 1 if test.faults and lockstep else 0},
        "recorder": {"output": str(bag), "test_name": test.name, "clock_mode": mode},
    }


def composed_spec(per_node: Mapping[str, Mapping[str, Any]], params: Path, *, command: Sequence[str],
                  params_files: Sequence[Path] = (), comment: str = "") -> NodeSpec:
    """The composed process of the nodes of ``per_node``, their settings written to the params file ``params``.

    Parameters
    ----------
    per_node : mapping
        Node name -> its parameters (keyed by node name in ``params``, as every params file is); the
        nodes, in stop order.
    params : path
        The params file to write.
    command : sequence of str
        The ``rig`` command before its node names (``ehb-hil rig``).
    params_files : sequence of path
        Params files read before ``params`` (whose values then win).
    comment : str
        A first line for the file.
    """
    document = {node: {"ros__parameters": dict(values)} for node, values in per_node.items()}
    params.write_text(params_file_text(document, comment))
    return NodeSpec(RIG_PROCESS, command=[*command, *per_node], params_files=[*params_files, params])


def layout_for(test: ScenarioTest, config: Mapping[str, Mapping[str, Any]], params: Path, bag: Path, *,
                mode: str, rig: str, executable: Sequence[str]) -> Layout:
    """The processes of ``test`` on the ``rig`` :func:`choose_rig` picks (a composed one writes ``rig.yaml``).

    Parameters
    ----------
    params : path
        The test's params file (plant, controller, reference); a composed rig's per-node settings go
        into ``rig.yaml`` beside it, keyed by node name like any params file.
    bag : path
        The recorder's output.
    executable : sequence of str
        The ``ehb-hil`` command.
    """
    chosen, reason = choose_rig(rig, mode, test)
    per_node = _node_parameters(test, config, bag, mode)
    exe = list(executable)
    # A HIL loop on the wall clock runs at real-time priority, as on the real rig's target: the
    # timer-driven nodes then keep their 1 kHz against ordinary load (Linux still reserves 5 % of
    # each core for everything else, so a runaway node cannot lock the machine). The recorder
    # too, at the same priority: below the loop's, on two cores, it lost 80 % of the truth.
    prefix = realtime_prefix() if mode != "lockstep" else []
    command = test.controller_command
    foreign = (controller_spec(parse_controller_command(command, f"test {test.name}: controller_command"), params,
                               mode=mode, prefix=tuple(prefix)) if command is not None else None)
    if chosen == COMPOSED:
        held = [node for node in STOP_ORDER if foreign is None or node != "controller"]
        spec = composed_spec({node: per_node[node] for node in held}, params.with_name("rig.yaml"),
                             command=[*executable, "rig"], params_files=[params],
                             comment="Written by ehb-hil campaign: what the campaign sets on each node of the composed rig.")
        process_of = {node: RIG_PROCESS for node in held}
        specs: tuple[NodeSpec, ...] = (spec,)
        if foreign is not None:
            process_of["controller"] = foreign.name
            specs = (foreign, spec)  # stop order: the controller, then the rig (reference, plant, recorder)
        return Layout(COMPOSED, reason, specs, process_of, command)
    specs = tuple(foreign if node == "controller" and foreign is not None else
                  NodeSpec(node, command=prefix + exe + [node], params_files=[params] if node != "recorder" else [],
                           parameters=per_node[node]) for node in STOP_ORDER)
    return Layout(PROCESSES, reason, specs, {node: node for node in STOP_ORDER}, command)
