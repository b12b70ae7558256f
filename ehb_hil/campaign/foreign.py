"""A controller under test that is not ehb_hil's: any command line that starts a ROS 2 node speaking the rig's topics.

The campaign runs it in place of ``ehb-hil controller`` (``--controller-command CMD`` or a scenario's
``controller_command``), in a process of its own, with the test's domain, environment and log
directory, and these ROS arguments appended::

    CMD --ros-args --params-file <test>/params.yaml -p use_sim_time:=<lockstep> \
        -p wait_for_recorder:=<lockstep> -r __node:=controller

The contract it must keep is docs/controller.md. This module holds what the campaign needs to judge
it without knowing its code: the command's validation, its process, and the reasons a test fails
when the controller breaks the contract, read from the plant's counters on ``/diagnostics`` (the
plant is the one node that sees every command). Nothing here imports rclpy.
"""

from __future__ import annotations

import os
import shlex
import shutil
from collections.abc import Mapping
from pathlib import Path

from ehb_hil.campaign import CampaignError
from ehb_hil.campaign.processes import NodeSpec, node_search_path
from ehb_hil.wire import COMMAND_REJECT_REASONS

__all__ = ["CONTROLLER_NODE", "parse_controller_command", "controller_spec", "contract_violations",
           "stall_reason"]

#: The node name the campaign gives a foreign controller (``-r __node:=controller``): its section of the
#: params file, the recorder's parameter capture and the graph checks all use it.
CONTROLLER_NODE = "controller"
#: Plant rejections a controller that keeps the contract never causes. ``stamp_old`` is not among them:
#: a lockstep resend can be answered twice, and the second answer then arrives after its sample.
_VIOLATIONS = (*COMMAND_REJECT_REASONS, "stamp_mismatch")
_WHAT = {"decode": "bytes that are not a sensor_msgs/JointState", "joint_name": "names other than [motor]",
         "length": "an effort that is not exactly one value", "huge": "|u| > 1e6 N·m",
         "stamp_mismatch": "a stamp that is not the sample's"}


def parse_controller_command(text: object, where: str) -> tuple[str, ...]:
    """The argument vector of a controller command line, checked to start an executable that exists.

    Parameters
    ----------
    text : object
        The command line, split as a POSIX shell would (``shlex``); no shell runs it.
    where : str
        Where it came from, for the error (``--controller-command``, a scenario's test).

    Raises
    ------
    CampaignError
        Not a string, empty, unbalanced quotes, or a program that is not found (on :func:`node_search_path`
        for a bare name, relative to the working directory for a path).
    """
    if not isinstance(text, str):
        raise CampaignError(f"{where}: expected a command line (a string), got {text!r}")
    try:
        argv = tuple(shlex.split(text))
    except ValueError as exc:
        raise CampaignError(f"{where}: cannot split {text!r}: {exc}") from None
    if not argv:
        raise CampaignError(f"{where}: expected a command line, got an empty one")
    program = argv[0]
    if os.sep in program:
        if not (os.path.isfile(program) and os.access(program, os.X_OK)):
            raise CampaignError(f"{where}: {program} is not an executable file")
    elif shutil.which(program, path=node_search_path()) is None:
        raise CampaignError(f"{where}: {program!r} not found on PATH")
    if "--ros-args" in argv:
        # Ours are appended; a second section would be legal, but a user's `-r __node:=x` would then lose.
        raise CampaignError(f"{where}: give the command without --ros-args (the campaign appends the params file, "
                            "use_sim_time, wait_for_recorder and the node name)")
    return argv


def controller_spec(argv: tuple[str, ...], params: Path, *, mode: str, prefix: tuple[str, ...] = ()) -> NodeSpec:
    """The process of a foreign controller: ``argv`` with the test's params file, use_sim_time, wait_for_recorder
    and the node name.

    Parameters
    ----------
    argv : tuple of str
        From :func:`parse_controller_command`.
    params : path
        The test's params file (its ``controller`` section: ``clock_mode``, ``control_rate``,
        ``nominal.*``, ...; a node takes the parameters it declares).
    mode : str
        ``lockstep`` (use_sim_time true: the plant's /clock) or ``realtime``.
    prefix : tuple of str
        A command prefix (realtime: the SCHED_FIFO ``chrt`` of every realtime node).
    """
    lockstep = mode == "lockstep"
    # wait_for_recorder as ours gets it: a node that declares it can hold its first answer until the
    # recorder hears the command (a node that does not declare it ignores it).
    return NodeSpec(CONTROLLER_NODE, command=[*prefix, *argv], params_files=[params],
                    parameters={"use_sim_time": lockstep, "wait_for_recorder": lockstep},
                    extra_args=["-r", f"__node:={CONTROLLER_NODE}"])


def _count(values: Mapping[str, str], key: str) -> int:
    try:
        return int(float(values.get(key, 0)))
    except (TypeError, ValueError):
        return 0


def contract_violations(plant: Mapping[str, str]) -> str | None:
    """Why a run's commands broke the contract, from the plant's last ``/diagnostics`` values; None if they did not.

    Parameters
    ----------
    plant : mapping
        The key-value pairs of the plant's ``ehb_hil/plant`` status (as received, text).

    Returns
    -------
    str or None
        One line naming each violation with its count, and what the plant did about it.
    """
    found = []
    nonfinite = _count(plant, "commands_nonfinite")
    if nonfinite:
        found.append(f"{nonfinite} non-finite torques (NaN or inf; the plant applied 0 N·m instead)")
    for reason in _VIOLATIONS:
        n = _count(plant, f"commands_rejected_{reason}")
        if n:
            found.append(f"{n} commands with {_WHAT[reason]} (rejected: {reason})")
    if plant.get("mode") == "realtime" and "commands_received" in plant and _count(plant, "commands_received") == 0:
        found.append("no command at all (the plant held 0 N·m throughout)")
    return "the controller broke the contract: it sent " + "; ".join(found) if found else None


def stall_reason(plant: Mapping[str, str], *, seconds: float, sim_time: float) -> str:
    """Why a lockstep run with a foreign controller stopped progressing: the plant waits for a command.

    Parameters
    ----------
    plant : mapping
        The plant's last ``/diagnostics`` values.
    seconds : float
        How long the run has not progressed (s of wall time).
    sim_time : float
        The sample the plant waits on (s).
    """
    waited = f"no command for the sample at t = {sim_time:.3f} s in {seconds:g} s"
    resends = _count(plant, "resends")
    resent = f" (the plant sent it again {resends} times)" if resends else ""
    wrong = {r: _count(plant, f"commands_rejected_{r}") for r in ("stamp_mismatch", "stamp_old")}
    if any(wrong.values()):
        counts = ", ".join(f"{n} {r}" for r, n in wrong.items() if n)
        return (f"the controller answers with the wrong stamp: {waited}{resent}, and {counts} commands "
                "rejected; a command must carry the header stamp of the sensor sample it answers")
    if _count(plant, "commands_applied") == 0 and _count(plant, "commands_rejected") == 0:
        return f"the controller never answered: {waited}{resent}, and no command reached the plant at all"
    rejected = _count(plant, "commands_rejected")
    return (f"the controller stopped answering: {waited}{resent}"
            + (f"; {rejected} commands were rejected" if rejected else ""))
