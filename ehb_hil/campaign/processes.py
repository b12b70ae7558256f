"""Launch-free orchestration of the rig's node processes (there is no ros2 launch on PyPI, docs/development.md#the-venv).

The pieces, smallest first:

* :func:`reserve_domain_id` holds a ROS domain id that no other ehb_hil run on this machine holds, so
  concurrent runs (tests, campaign workers) never see each other's topics.
* :func:`ros_environment` is the environment a node process needs with the PyPI ROS wheels.
* :class:`NodeProcess` is one node: started with its stdout and stderr in files of a run directory,
  stopped with a signal and a deadline (killed, and reported as hung, after it).
* :class:`Rig` starts a set of nodes with their parameters and stops them in order at exit.

Nothing here imports rclpy at import time (only :func:`probe_context`, when called): the orchestrating
process need not be a ROS process.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import logging
import os
import random
import re
import signal as signal_module
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from ehb_hil.errors import EhbHilError

__all__ = [
    "VALID_DOMAIN_IDS", "DEFAULT_DOMAIN_IDS", "DomainUnavailable", "reserve_domain_id", "ros_environment",
    "node_search_path",
    "node_command", "module_command", "ros_arguments", "NodeProcess", "process_cpu_seconds",
    "remove_fastdds_leftovers", "FASTDDS_PROFILES", "NodeSpec", "NodeHung", "Rig", "probe_context",
]

_log = logging.getLogger(__name__)

#: Domain ids ROS 2 documents as safe on Linux (higher ids collide with ephemeral ports). 0 is left to
#: whatever else runs on the machine with the default domain.
VALID_DOMAIN_IDS: tuple[int, ...] = tuple(range(1, 102))
# TODO(remove once the nodes are merged): 11-60 are held by hand by the helpers writing the nodes
# (their manual runs use fixed ids there and take no lock), so automatic runs stay out of that range.
DEFAULT_DOMAIN_IDS: tuple[int, ...] = tuple(i for i in VALID_DOMAIN_IDS if not 11 <= i <= 60)

_LOCK_DIR = Path(tempfile.gettempdir()) / "ehb_hil_domain_locks"
#: The Fast DDS profile of the rig processes (a 50 ms heartbeat: missed samples are repaired at once).
FASTDDS_PROFILES = Path(__file__).resolve().parents[1] / "fastdds_profiles.xml"


class DomainUnavailable(EhbHilError, RuntimeError):
    """Every domain id of the requested range is held by another run."""


@contextlib.contextmanager
def reserve_domain_id(ids: Iterable[int] = DEFAULT_DOMAIN_IDS, *, lock_dir: Path | str = _LOCK_DIR,
                      timeout: float = 10.0) -> Iterator[int]:
    """Hold a ROS domain id for the duration of the ``with`` block.

    Each id is an ``flock``-ed file ``lock_dir/<id>.lock``: the kernel drops the lock when the holder
    exits in any way (even SIGKILL), so a crashed run never leaks its id. The lock file descriptor is
    not inherited by child processes (Python opens files close-on-exec).

    Parameters
    ----------
    ids : iterable of int
        Candidate ids, each in 1..101; tried from a random start so that concurrent runs rarely race
        for the same one.
    lock_dir : path
        Directory of the lock files (shared by every ehb_hil run on the machine).
    timeout : float
        How long to keep trying when every id is held (s).

    Yields
    ------
    int
        The reserved domain id.

    Raises
    ------
    ValueError
        An id outside 1..101, or no id at all.
    DomainUnavailable
        Every id stayed held for ``timeout`` seconds.
    """
    candidates = list(dict.fromkeys(int(i) for i in ids))
    if not candidates:
        raise ValueError("reserve_domain_id: no candidate domain id")
    bad = [i for i in candidates if i not in VALID_DOMAIN_IDS]
    if bad:
        raise ValueError(f"reserve_domain_id: domain ids must be in 1..101, got {bad}")
    lock_dir = Path(lock_dir)
    lock_dir.mkdir(parents=True, exist_ok=True)
    start = random.randrange(len(candidates))
    order = candidates[start:] + candidates[:start]
    deadline = time.monotonic() + timeout
    while True:
        for domain_id in order:
            fd = os.open(lock_dir / f"{domain_id}.lock", os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                    continue
                raise
            try:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())  # who holds it, for a human looking
                yield domain_id
            finally:
                os.close(fd)  # releases the lock
            return
        if time.monotonic() >= deadline:
            raise DomainUnavailable(f"all {len(order)} candidate ROS domain ids are held by other runs "
                                    f"(locks in {lock_dir})")
        time.sleep(0.05)


# --------------------------------------------------------------------------- environment
def _is_foreign_library_dir(path: str) -> bool:
    """An LD_LIBRARY_PATH entry a ROS wheels bootstrap or a sourced ROS install added (Makefile rule)."""
    return (not path or re.search(r"/site-packages/ros_[^/]*\.libs/?$", path) is not None
            or path.startswith("/opt/ros/") or (Path(path).parent / "pyvenv.cfg").is_file())


def ros_environment(domain_id: int, log_dir: Path | str,
                    base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a node process of this interpreter's venv.

    Parameters
    ----------
    domain_id : int
        ``ROS_DOMAIN_ID`` (from :func:`reserve_domain_id`).
    log_dir : path
        ``ROS_LOG_DIR``: rclpy's per-process log files go there instead of ``~/.ros/log``.
    base : mapping, optional
        The environment to start from (default: this process's).

    Returns
    -------
    dict
        ``base`` with the ROS variables set. ``_ROS_WHEELS_BOOTSTRAP_COMPLETE`` is removed and the
        library directories a bootstrap adds are dropped from ``LD_LIBRARY_PATH``, so the child's
        own bootstrap sets them for its own venv (docs/development.md#the-environment-the-ros-wheels-need); entries of a sourced ROS install are
        dropped from ``PYTHONPATH`` (modules built for another interpreter).
    """
    env = dict(os.environ if base is None else base)
    env["PATH"] = node_search_path(env.get("PATH", ""))
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; would fight ROS_AUTOMATIC_DISCOVERY_RANGE
    for name, drop in (("LD_LIBRARY_PATH", _is_foreign_library_dir),
                       ("PYTHONPATH", lambda p: not p or p.startswith("/opt/ros/"))):
        kept = [p for p in env.get(name, "").split(os.pathsep) if not drop(p)]
        if kept:
            env[name] = os.pathsep.join(kept)
        else:
            env.pop(name, None)
    # Ours unless the user names a Fast DDS profile file (e.g. static peers for two hosts).
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILES))
    env.update({
        "ROS_DOMAIN_ID": str(int(domain_id)),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_LOG_DIR": str(log_dir),
        "AMENT_PREFIX_PATH": sys.prefix,
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
        # Log lines and prints reach the log files as they happen (a hung node's tail is then useful).
        "PYTHONUNBUFFERED": "1",
        "RCUTILS_LOGGING_BUFFERED_STREAM": "0",
    })
    return env


def node_search_path(base: str | None = None) -> str:
    """``PATH`` for node processes: this interpreter's bin directory first, so that ``python3``, ``ehb-hil`` and
    ``ros2`` in a command line (a foreign controller's) resolve to the venv holding rclpy, as after sourcing a
    ROS setup file."""
    first = str(Path(sys.executable).parent)
    rest = os.environ.get("PATH", "") if base is None else base
    return os.pathsep.join([first, *(p for p in rest.split(os.pathsep) if p and p != first)])


# --------------------------------------------------------------------------- command lines
def node_command(executable: str) -> list[str]:
    """The command of an ``ehb-hil`` node subcommand (``plant``, ``controller``, ``reference``)."""
    return [sys.executable, "-m", "ehb_hil.cli", executable]


def module_command(module: str) -> list[str]:
    """The command running a node module with a ``main()`` (e.g. ``ehb_hil.nodes.pingpong``)."""
    return [sys.executable, "-m", module]


def _ros_value(value: Any) -> str:
    """A parameter value as ROS parses ``-p name:=VALUE`` (YAML, rcl's type rules)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        # repr round-trips exactly and always reads back as a double ("2.0", "1e-05").
        return repr(value)
    text = str(value)
    # Quoted, a string that would read as a number or bool stays a string.
    return json.dumps(text) if _looks_typed(text) else text


def _looks_typed(text: str) -> bool:
    """Whether rcl would read ``text`` as something other than a string (``true``, ``2``, ``nan``, ``1e3``)."""
    import yaml

    try:
        float(text)  # rcl reads nan, inf and 1e3 as doubles, where YAML 1.1 sees strings
        return True
    except ValueError:
        pass
    try:
        return not isinstance(yaml.safe_load(text), str)
    except yaml.YAMLError:
        return True


def ros_arguments(parameters: Mapping[str, Any] | None = None, params_files: Sequence[Path | str] = (),
                  extra: Sequence[str] = ()) -> list[str]:
    """``--ros-args`` with ``--params-file FILE`` for each file, then ``-p name:=value`` (which win)."""
    args = ["--ros-args"]
    for path in params_files:
        args += ["--params-file", str(path)]
    for name, value in (parameters or {}).items():
        args += ["-p", f"{name}:={_ros_value(value)}"]
    return args + list(extra)


# --------------------------------------------------------------------------- one process
_PR_SET_PDEATHSIG = 1


def _resolve_prctl() -> Any:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None  # not Linux: the Rig's own stop() is then the only clean-up


# Resolved here, in the parent: between fork and exec the child must not dlopen (another thread of
# a ROS process may hold the loader's lock at the fork).
_PRCTL = _resolve_prctl()


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent dies, so a crashed orchestrator leaves no node.

    PDEATHSIG survives the bootstrap's execve (same pid); it is tied to the thread that started the
    child, so start nodes from a thread that outlives them (the main thread).
    """
    if _PRCTL is not None:
        _PRCTL(_PR_SET_PDEATHSIG, int(signal_module.SIGTERM), 0, 0, 0)


class NodeProcess:
    """One node process with its output in files: ``<run_dir>/<name>.stdout`` and ``.stderr``.

    Parameters
    ----------
    name : str
        Label of the process (file names, messages).
    command : sequence of str
        The full command line.
    env : mapping
        Its environment (see :func:`ros_environment`).
    run_dir : path
        Directory of the output files (created).
    die_with_parent : bool
        Ask the kernel to SIGTERM the node when this process dies (Linux).

    Attributes
    ----------
    hung : bool
        :meth:`stop` had to kill it after the timeout.
    stop_seconds : float or None
        Wall time from the stop signal to the exit (s).
    shm_segments : set of str
        Fast DDS shared-memory files it mapped, as last seen (for the clean-up after a SIGKILL).
    """

    def __init__(self, name: str, command: Sequence[str], env: Mapping[str, str], run_dir: Path | str, *,
                 die_with_parent: bool = True) -> None:
        self.name = name
        self.command = list(command)
        self.env = dict(env)
        self.run_dir = Path(run_dir)
        self.stdout_path = self.run_dir / f"{name}.stdout"
        self.stderr_path = self.run_dir / f"{name}.stderr"
        self.die_with_parent = die_with_parent
        self.hung = False
        self.stop_seconds: float | None = None
        self.shm_segments: set[str] = set()
        self._popen: subprocess.Popen | None = None
        self.started_at: float | None = None

    def start(self) -> NodeProcess:
        """Start the process (once); returns self."""
        if self._popen is not None:
            raise RuntimeError(f"{self.name}: already started")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            # A session of its own: a Ctrl-C at the terminal reaches the orchestrator only, which
            # then stops the nodes in order instead of all of them racing each other.
            self._popen = subprocess.Popen(
                self.command, env=self.env, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                start_new_session=True, preexec_fn=_die_with_parent if self.die_with_parent else None)
        self.started_at = time.monotonic()
        return self

    @property
    def pid(self) -> int:
        if self._popen is None:
            raise RuntimeError(f"{self.name}: not started")
        return self._popen.pid

    @property
    def alive(self) -> bool:
        """Started and not yet exited."""
        return self._popen is not None and self._popen.poll() is None

    @property
    def returncode(self) -> int | None:
        """Exit status (negative: killed by that signal), None while running or before start."""
        return None if self._popen is None else self._popen.poll()

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait up to ``timeout`` s for the exit; the exit status, or None if it still runs."""
        if self._popen is None:
            raise RuntimeError(f"{self.name}: not started")
        try:
            return self._popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def send_signal(self, sig: int) -> None:
        if self.alive:
            self._popen.send_signal(sig)

    def stop(self, signal: int = signal_module.SIGINT, timeout: float = 2.0) -> int:
        """Send ``signal``, wait ``timeout`` s, then SIGKILL it (``hung`` is set and a warning logged).

        Returns
        -------
        int
            The exit status (``-9`` when it had to be killed); that of the earlier exit if it had
            already ended.
        """
        if self._popen is None:
            raise RuntimeError(f"{self.name}: not started")
        if not self.alive:
            return self._popen.returncode
        self._note_shm_segments()
        start = time.monotonic()
        self._popen.send_signal(signal)
        code = self.wait(timeout)
        if code is None:
            self.hung = True
            self._note_shm_segments()
            _log.warning("%s (pid %d) did not exit within %.1f s of %s: killed; last output:\n%s",
                         self.name, self.pid, timeout, signal_module.Signals(signal).name, self.tail(10))
            self._popen.kill()
            code = self._popen.wait()
        self.stop_seconds = time.monotonic() - start
        return code

    def tail(self, n: int = 20, stream: str = "stderr") -> str:
        """The last ``n`` lines of its ``stderr`` (ROS log lines go there) or ``stdout``."""
        path = {"stderr": self.stderr_path, "stdout": self.stdout_path}[stream]
        try:
            lines = path.read_text(errors="replace").splitlines()
        except FileNotFoundError:
            return ""
        return "\n".join(lines[-n:])

    def _note_shm_segments(self) -> None:
        self.shm_segments |= _mapped_fastdds_files(self.pid)

    def cpu_seconds(self) -> float | None:
        """user + system CPU time used so far (s), from /proc/<pid>/stat; None once it exited."""
        return process_cpu_seconds(self.pid) if self.alive else None

    def __repr__(self) -> str:
        state = "not started" if self._popen is None else (
            f"pid {self.pid}, " + ("running" if self.alive else f"exit {self.returncode}"))
        return f"NodeProcess({self.name!r}, {state})"


def process_cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process from /proc/<pid>/stat (s), None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) may hold spaces and parentheses: split after its closing one.
    fields = text[text.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# --------------------------------------------------------------------------- Fast DDS leftovers
_SHM = Path("/dev/shm")


def _mapped_fastdds_files(pid: int) -> set[str]:
    """Names of the /dev/shm/fastrtps_* files a live process has mapped."""
    try:
        maps = Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return set()
    return {Path(line.split(None, 5)[5]).name for line in maps.splitlines()
            if line.count(" ") >= 5 and "/dev/shm/fastrtps_" in line}


def _files_mapped_by_live_processes(names: set[str]) -> set[str]:
    """Those of ``names`` that some live process on this machine (that we may read) maps."""
    used: set[str] = set()
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            used |= _mapped_fastdds_files(int(proc.name)) & names
    return used


def remove_fastdds_leftovers(processes: Iterable[NodeProcess]) -> list[str]:
    """Remove the Fast DDS shared-memory files of killed processes that no live process maps.

    A node that exits normally removes its segments; a SIGKILLed one leaves its own segment
    (``fastrtps_<hex>``) and the port segments it was the last to use (``fastrtps_port<n>``: the
    domain's RTPS ports, and ports numbered from 7000 that participants of every domain share), each
    with its lock (``_el``) and semaphore (``sem.<name>_mutex``). A stale port lock makes later
    participants log "Failed init_port ... open_and_lock_file failed". Only files the processes were
    seen mapping are candidates, and one that any live process still maps stays.

    Returns
    -------
    list of str
        The names removed from /dev/shm.
    """
    procs = [p for p in processes if p.shm_segments and not p.alive]
    candidates = set().union(*(p.shm_segments for p in procs)) if procs else set()
    candidates -= _files_mapped_by_live_processes(candidates)
    removed = []
    for name in sorted(candidates):
        for leftover in (name, f"{name}_el", f"{name}_sl", f"sem.{name}_mutex"):
            with contextlib.suppress(FileNotFoundError, PermissionError):
                (_SHM / leftover).unlink()
                removed.append(leftover)
    return removed


# --------------------------------------------------------------------------- a set of nodes
@dataclass
class NodeSpec:
    """One node of a :class:`Rig`.

    Attributes
    ----------
    name : str
        Label (output file names, ``rig[name]``); for an ``ehb-hil`` node, its executable by default.
    command : sequence of str
        Command before the ROS arguments; default :func:`node_command` of ``name``.
    parameters : mapping
        ``-p name:=value`` arguments (after the params files, so they win).
    params_files : sequence of path
        ``--params-file`` arguments.
    extra_args : sequence of str
        Further ROS arguments, appended.
    """

    name: str
    command: Sequence[str] | None = None
    parameters: Mapping[str, Any] = field(default_factory=dict)
    params_files: Sequence[Path | str] = ()
    extra_args: Sequence[str] = ()

    def command_line(self) -> list[str]:
        prefix = list(self.command) if self.command is not None else node_command(self.name)
        return prefix + ros_arguments(self.parameters, self.params_files, self.extra_args)


class NodeHung(EhbHilError, RuntimeError):
    """A node did not exit within the stop timeout and was killed."""


class Rig:
    """Start a set of node processes; stop them in order (and clean up) when the block ends.

    Parameters
    ----------
    nodes : sequence of NodeSpec
        Started in this order, stopped in this order (put the clock owner, the plant, first: the
        others then stop on a quiet graph).
    run_dir : path
        Output files of the nodes and their ROS logs (``run_dir/ros_log``).
    domain_id : int, optional
        The ROS domain; reserved with :func:`reserve_domain_id` for the rig's lifetime if omitted.
    stop_signal, stop_timeout : int, float
        How each node is stopped at exit (:meth:`NodeProcess.stop`).
    raise_on_hang : bool
        At a normal exit of the block, raise :class:`NodeHung` if a node had to be killed.
    env : mapping, optional
        Base environment for :func:`ros_environment`.

    Examples
    --------
    >>> with Rig([NodeSpec("plant", parameters={"run_duration": 2.0}), NodeSpec("controller"),
    ...           NodeSpec("reference")], run_dir=tmp) as rig:   # doctest: +SKIP
    ...     rig["plant"].wait(10)
    """

    def __init__(self, nodes: Sequence[NodeSpec], run_dir: Path | str, *, domain_id: int | None = None,
                 stop_signal: int = signal_module.SIGINT, stop_timeout: float = 2.0,
                 raise_on_hang: bool = True, env: Mapping[str, str] | None = None) -> None:
        names = [spec.name for spec in nodes]
        if len(set(names)) != len(names):
            raise ValueError(f"Rig: node names must be unique, got {names}")
        self.specs = list(nodes)
        self.run_dir = Path(run_dir)
        self.stop_signal = stop_signal
        self.stop_timeout = stop_timeout
        self.raise_on_hang = raise_on_hang
        self._base_env = env
        self._requested_domain = domain_id
        self._reservation: contextlib.ExitStack | None = None
        self.domain_id: int | None = domain_id
        self.processes: dict[str, NodeProcess] = {}
        self.exit_codes: dict[str, int] = {}
        self.removed_shm: list[str] = []

    @property
    def env(self) -> dict[str, str]:
        if self.domain_id is None:
            raise RuntimeError("Rig: no domain id before start()")
        return ros_environment(self.domain_id, self.run_dir / "ros_log", self._base_env)

    def start(self) -> Rig:
        """Reserve the domain (if needed) and start every node, in order."""
        self._reservation = contextlib.ExitStack()
        try:
            if self._requested_domain is None:
                self.domain_id = self._reservation.enter_context(reserve_domain_id())
            for spec in self.specs:
                self._start_node(spec)
        except BaseException:
            self.stop()
            raise
        return self

    def start_node(self, spec: NodeSpec) -> NodeProcess:
        """Start one more node on the rig's domain (e.g. once an observer is matched); stopped last."""
        if self._reservation is None:
            raise RuntimeError("Rig.start_node: the rig is not started")
        if spec.name in self.processes:
            raise ValueError(f"Rig.start_node: a node named {spec.name!r} is already in the rig")
        self.specs.append(spec)
        return self._start_node(spec)

    def _start_node(self, spec: NodeSpec) -> NodeProcess:
        process = NodeProcess(spec.name, spec.command_line(), self.env, self.run_dir)
        self.processes[spec.name] = process  # registered first: stop() then covers a failed start
        return process.start()

    def __getitem__(self, name: str) -> NodeProcess:
        return self.processes[name]

    def __enter__(self) -> Rig:
        return self.start()

    def stop(self) -> dict[str, int]:
        """Stop the nodes in order, remove what killed ones left in /dev/shm, release the domain.

        Returns
        -------
        dict
            Node name -> exit status.
        """
        try:
            for name, process in self.processes.items():
                if name not in self.exit_codes:
                    self.exit_codes[name] = process.stop(self.stop_signal, self.stop_timeout)
            self.removed_shm = remove_fastdds_leftovers(self.processes.values())
        finally:
            if self._reservation is not None:
                self._reservation.close()
                self._reservation = None
        return dict(self.exit_codes)

    @property
    def hung(self) -> list[str]:
        """Names of the nodes that had to be killed."""
        return [name for name, p in self.processes.items() if p.hung]

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
        if exc_type is None and self.raise_on_hang and self.hung:
            details = "\n".join(f"--- {n} (last lines of stderr)\n{self[n].tail(10)}" for n in self.hung)
            raise NodeHung(f"node(s) {', '.join(self.hung)} did not exit within {self.stop_timeout} s of "
                           f"{signal_module.Signals(self.stop_signal).name} and were killed\n{details}")

    def describe(self) -> str:
        """One line per node: state and the tail of its stderr (for assertion messages)."""
        return "\n".join(f"--- {p!r}\n{p.tail(15)}" for p in self.processes.values())


# --------------------------------------------------------------------------- a probe in this process
@contextlib.contextmanager
def probe_context(domain_id: int) -> Iterator[Any]:
    """An rclpy Context of its own on ``domain_id`` with localhost discovery, for probe nodes here.

    The orchestrating process observes the nodes through it (tests, benchmarks) without touching
    rclpy's default context. It installs no signal handlers, so a Ctrl-C still raises
    KeyboardInterrupt here and the :class:`Rig` stops its nodes in order.

    Yields
    ------
    rclpy.context.Context
        Initialised; shut down when the block ends.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    # The RMW reads these when the context creates its participant, i.e. in init(): they must match
    # the nodes' (ros_environment) for discovery, whatever this process was started with.
    wanted = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
              "FASTRTPS_DEFAULT_PROFILES_FILE": os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE",
                                                               str(FASTDDS_PROFILES))}
    saved = {name: os.environ.get(name) for name in wanted}
    os.environ.update(wanted)
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    context = rclpy.Context()
    try:
        rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
