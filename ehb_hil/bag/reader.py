"""Read a rig bag into numpy arrays, one per signal, aligned by header stamp.

:func:`read_run` iterates the bag's raw CDR messages with rosbags' ``AnyReader`` and decodes the
``sensor_msgs/JointState`` and ``trajectory_msgs/JointTrajectory`` messages a whole topic at a time
into numpy columns (:func:`ehb_hil.wire.decode_columns`: the layout parsed once per message length,
every row checked against it). Rows that do not match (another layout) are decoded with rosbags'
``deserialize_cdr``.
``/diagnostics`` (about 1 Hz) is always decoded by rosbags, and so is ``/ehb/faults`` (the plant's
fault injections, a few messages a run), which becomes :attr:`RunData.faults`: one
:class:`FaultInterval` per activation, built from the activation and deactivation statuses.

The time base is the stamps of ``/ehb/truth`` (one per control instant); every other signal is
placed on it by its header stamp, NaN where it has no sample. Values are SI units.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml
from numpy.typing import NDArray

from ehb_hil.bag import RUN_METADATA_FILE, TRUTH_TOPIC, BagError
from ehb_hil.bag.typestore import REPAIR_HINT as _REPAIR_HINT
from ehb_hil.bag.typestore import open_reader
from ehb_hil.bag.typestore import typestore as _typestore
from ehb_hil.topics import FAULT_STATUS_PREFIX, TOPIC_FAULTS
from ehb_hil.wire import decode_columns, joint_state_columns, trajectory_columns

__all__ = ["DiagnosticRecord", "FAULTS_TOPIC", "FAULT_STATUS_PREFIX", "FaultInterval", "RunData",
           "REQUIRED_TOPICS", "decode_faults", "decode_joint_states", "decode_trajectories",
           "fault_windows", "faults_from_parameters", "plant_parameters", "read_benchmark", "read_faults", "read_run"]

#: Topics without which a bag cannot be scored.
REQUIRED_TOPICS: tuple[str, ...] = (TRUTH_TOPIC, "/ehb/reference")
#: The plant's fault record (:data:`ehb_hil.topics.TOPIC_FAULTS`), its statuses ``ehb_hil/fault/<kind>``.
FAULTS_TOPIC = TOPIC_FAULTS

_JOINT_STATE = "sensor_msgs/msg/JointState"
_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
_DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
_NS = 1_000_000_000

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DiagnosticRecord:
    """One node's status in one ``/diagnostics`` message.

    Attributes
    ----------
    stamp_ns : int
        Header stamp of the array (ns; wall time on the rig).
    level : int
        0 OK, 1 WARN, 2 ERROR, 3 STALE.
    message : str
        The status message.
    values : dict[str, str]
        Key/value figures as published (strings; see :meth:`number`).
    """

    stamp_ns: int
    level: int
    message: str
    values: dict[str, str]

    def number(self, key: str) -> float | None:
        """The value of `key` as a float, None if absent or not a number."""
        try:
            return float(self.values[key])
        except (KeyError, ValueError):
            return None


class FaultInterval(NamedTuple):
    """One activation of an injected fault, on the bag's time base.

    A tuple ``(kind, start_s, end_s, values)``, also readable by attribute.

    Attributes
    ----------
    kind : str
        The fault kind (``push_rod_dropout``, ``hall_freeze``, ...).
    start_s : float
        Sample time at which it became active (s, the header stamp of the activation, the same
        time base as :attr:`RunData.t`).
    end_s : float or None
        Sample time at which it became inactive again (s); None if it was still active at the end
        of the record. The fault holds on ``start_s <= t < end_s``.
    values : dict[str, str]
        The key/values of the activation status as published (strings: ``kind``, ``start``,
        ``end``, ``active`` and the fault's value parameters), or from the parameters.
    """

    kind: str
    start_s: float
    end_s: float | None
    values: dict[str, str]

    @property
    def parameters(self) -> dict[str, str]:
        """The fault's value parameters: :attr:`values` without kind, start, end and active."""
        return {k: v for k, v in self.values.items() if k not in _FAULT_BOOKKEEPING}


_FAULT_BOOKKEEPING = frozenset({"kind", "start", "end", "active"})


@dataclass
class RunData:
    """The signals of one bag on the time base of ``/ehb/truth`` (SI units, NaN = no sample).

    Attributes
    ----------
    path : Path
        The bag directory.
    stamp_ns : numpy.ndarray of int64
        Truth header stamps, increasing, unique (ns).
    t : numpy.ndarray
        The same in seconds (s).
    x1, x2, x3, x4 : numpy.ndarray
        True driven-gear angle (rad), its rate (rad/s), motor angle (rad), its rate (rad/s).
    D, u_applied : numpy.ndarray
        Mesh torque and the torque the plant applied from the sample on (N·m).
    hall : numpy.ndarray
        Hall-quantised motor angle (rad).
    push_rod, duty : numpy.ndarray
        Decoded push-rod displacement (m) and the PWM duty it came from (0..1).
    x_d, x_d1, x_d2, x_d3, x_d4 : numpy.ndarray
        Smoothed reference and its four derivatives (rad, rad/s, ..., rad/s⁴).
    r : numpy.ndarray
        Ideal profile (rad).
    u_command : numpy.ndarray
        Controller's torque command stamped with the sample it was computed from (N·m).
    state : dict[str, numpy.ndarray]
        ``/ehb/controller/state`` columns by name (``x1_hat``, ``z1``, ``est_tau1``, ...).
    diagnostics : dict[str, list[DiagnosticRecord]]
        ``/diagnostics`` statuses by node name (``ehb_hil/controller``, ...), in bag order.
    faults : list[FaultInterval]
        The fault intervals recorded on ``/ehb/faults``, ordered by start (then kind); empty when
        the topic is absent or holds nothing usable (see :func:`decode_faults`). For bags from
        before that topic, :func:`fault_windows` falls back to the plant's fault parameters.
    topic_stamps_ns : dict[str, numpy.ndarray]
        Every topic's header stamps as recorded, before alignment (ns).
    message_counts : dict[str, int]
        Messages per topic.
    meta : dict
        The bag's ``run.yaml`` (empty if it has none).
    """

    path: Path
    stamp_ns: NDArray[np.int64]
    t: FloatArray
    x1: FloatArray
    x2: FloatArray
    x3: FloatArray
    x4: FloatArray
    D: FloatArray
    u_applied: FloatArray
    hall: FloatArray
    push_rod: FloatArray
    duty: FloatArray
    x_d: FloatArray
    x_d1: FloatArray
    x_d2: FloatArray
    x_d3: FloatArray
    x_d4: FloatArray
    r: FloatArray
    u_command: FloatArray
    state: dict[str, FloatArray] = field(default_factory=dict)
    diagnostics: dict[str, list[DiagnosticRecord]] = field(default_factory=dict)
    faults: list[FaultInterval] = field(default_factory=list)
    topic_stamps_ns: dict[str, NDArray[np.int64]] = field(default_factory=dict)
    message_counts: dict[str, int] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def message_total(self) -> int:
        """Messages read from the bag, all topics."""
        return sum(self.message_counts.values())


def _padded(rows: list[list[float]], count: int) -> FloatArray:
    width = max((len(r) for r in rows), default=0)
    out = np.full((count, width), np.nan)
    for i, values in enumerate(rows):
        out[i, :len(values)] = values
    return out


def _slow_joint_states(raw: list[bytes]):
    store = _typestore()
    stamps, cols, names = [], [[], [], []], ()
    for i, data in enumerate(raw):
        msg = store.deserialize_cdr(data, _JOINT_STATE)
        stamps.append(msg.header.stamp.sec * _NS + msg.header.stamp.nanosec)
        if i == 0:
            names = tuple(msg.name)
        for j, values in enumerate((msg.position, msg.velocity, msg.effort)):
            cols[j].append(list(values))
    return np.array(stamps, dtype=np.int64), [_padded(c, len(raw)) for c in cols], names


def _slow_trajectories(raw: list[bytes]):
    store = _typestore()
    stamps, cols, names = [], [[], [], [], []], ()
    for i, data in enumerate(raw):
        msg = store.deserialize_cdr(data, _TRAJECTORY)
        stamps.append(msg.header.stamp.sec * _NS + msg.header.stamp.nanosec)
        if i == 0:
            names = tuple(msg.joint_names)
        point = msg.points[0] if msg.points else None
        fields = ((point.positions, point.velocities, point.accelerations, point.effort) if point
                  else ((), (), (), ()))
        for j, values in enumerate(fields):
            cols[j].append(list(values))
    return np.array(stamps, dtype=np.int64), [_padded(c, len(raw)) for c in cols], names


def decode_joint_states(raw: list[bytes]) -> tuple[NDArray[np.int64], list[FloatArray], tuple[str, ...]]:
    """Decode CDR ``sensor_msgs/JointState`` messages of one topic.

    Parameters
    ----------
    raw : list of bytes
        Serialised messages (CDR with its 4-byte encapsulation header).

    Returns
    -------
    stamps : numpy.ndarray of int64
        Header stamps (ns).
    arrays : list of numpy.ndarray
        position, velocity, effort: one (messages × names) matrix each.
    names : tuple of str
        The joint names of the first layout.
    """
    return decode_columns(raw, joint_state_columns, _slow_joint_states)


def decode_trajectories(raw: list[bytes]) -> tuple[NDArray[np.int64], list[FloatArray], tuple[str, ...]]:
    """Decode CDR one-point ``trajectory_msgs/JointTrajectory`` messages of one topic.

    Returns
    -------
    stamps, arrays, names
        As :func:`decode_joint_states`; arrays are positions, velocities, accelerations, effort.
    """
    return decode_columns(raw, trajectory_columns, _slow_trajectories)


# ------------------------------------------------------------------------------------ reading
def _check_bag_path(path: Path) -> None:
    if not path.exists():
        raise BagError(f"{path}: no such bag (expected a rosbag2 directory with metadata.yaml)")
    if not path.is_dir():
        raise BagError(f"{path}: not a bag directory (give the directory holding metadata.yaml and the .mcap)")
    if not (path / "metadata.yaml").is_file():
        if any(path.glob("*.mcap")) or any(path.glob("*.mcap" + ".truncated")):
            raise BagError(f"{path}: no metadata.yaml, the recording did not finish; "
                           + _REPAIR_HINT.format(path=path))
        raise BagError(f"{path}: not a rosbag2 bag (no metadata.yaml)")


def _read_meta(path: Path) -> dict[str, Any]:
    sidecar = path / RUN_METADATA_FILE
    if not sidecar.is_file():
        return {}
    try:
        meta = yaml.safe_load(sidecar.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"{sidecar}: unreadable run metadata: {exc}".replace("\n", " ")) from None
    return meta if isinstance(meta, dict) else {}


def _raw_messages(path: Path) -> tuple[dict[str, list[bytes]], dict[str, str]]:
    """Raw CDR bytes per topic and the topic types, in bag order."""
    by_topic: dict[str, list[bytes]] = {}
    types: dict[str, str] = {}
    with open_reader(path) as reader:
        appenders = {}
        for conn in reader.connections:
            types[conn.topic] = conn.msgtype
            by_topic.setdefault(conn.topic, [])
            appenders[conn.id] = by_topic[conn.topic].append
        for conn, _, data in reader.messages():
            appenders[conn.id](data)
    return by_topic, types


def _place(base: NDArray[np.int64], stamps: NDArray[np.int64], values: FloatArray) -> FloatArray:
    """Values on the base stamps (NaN where absent; the last of duplicate stamps wins)."""
    out = np.full((base.size,) + values.shape[1:], np.nan)
    if not stamps.size or not base.size:
        return out
    idx = np.searchsorted(base, stamps)
    idx_clipped = np.minimum(idx, base.size - 1)
    hit = (idx < base.size) & (base[idx_clipped] == stamps)
    out[idx_clipped[hit]] = values[hit]
    return out


def _hold(base: NDArray[np.int64], stamps: NDArray[np.int64], values: FloatArray) -> FloatArray:
    """Values on the base stamps, each the latest at or before it (zero-order hold; NaN before the first)."""
    out = np.full((base.size,) + values.shape[1:], np.nan)
    if not stamps.size or not base.size:
        return out
    order = np.argsort(stamps, kind="stable")
    stamps, values = stamps[order], values[order]
    idx = np.searchsorted(stamps, base, side="right") - 1
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


def _diagnostics(raw: list[bytes]) -> dict[str, list[DiagnosticRecord]]:
    store = _typestore()
    result: dict[str, list[DiagnosticRecord]] = {}
    for data in raw:
        try:
            msg = store.deserialize_cdr(data, _DIAGNOSTICS)
        except Exception:  # a damaged diagnostics message is not worth failing the read
            continue
        ns = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
        for status in msg.status:
            result.setdefault(status.name, []).append(DiagnosticRecord(
                ns, int(status.level), status.message, {kv.key: kv.value for kv in status.values}))
    return result


_ACTIVE_WORDS = {"true": True, "1": True, "yes": True, "on": True,
                 "false": False, "0": False, "no": False, "off": False}


def _fault_active(level: Any, message: Any, values: Mapping[str, str]) -> bool | None:
    """Whether one fault status says active: its ``active`` value, else its message, else its level.

    None when none of them is readable (the status is skipped).
    """
    word = values.get("active")
    if isinstance(word, str) and word.strip().lower() in _ACTIVE_WORDS:
        return _ACTIVE_WORDS[word.strip().lower()]
    if isinstance(message, str) and message.strip().lower() in ("active", "inactive"):
        return message.strip().lower() == "active"
    if isinstance(level, bytes):
        level = level[0] if len(level) == 1 else None
    if isinstance(level, int) and level in (0, 1):
        return level == 1
    return None


def decode_faults(raw: Sequence[bytes]) -> list[FaultInterval]:
    """The fault intervals of ``/ehb/faults`` messages (raw CDR ``DiagnosticArray``).

    Each status named ``ehb_hil/fault/<kind>`` gives that fault's state at the array's header stamp
    (the sample time of the change): its ``active`` value (``true``/``false``), else its message
    (``active``/``inactive``), else its level (WARN active, OK inactive). Taken in stamp order (bag
    order among equal stamps), an inactive → active change opens an interval, the next active →
    inactive change closes it; repeated states (the start-up report, parameter changes) change
    nothing. An interval still open at the last message has ``end_s`` None.

    Never raises on bad content: a message that does not deserialise, a status of another name or
    without a readable state, a deactivation without an activation, and an interval of zero length
    are skipped.

    Parameters
    ----------
    raw : sequence of bytes
        The serialised messages, in bag order.

    Returns
    -------
    list[FaultInterval]
        Ordered by start time, then kind.
    """
    if not raw:
        return []
    store = _typestore()
    changes: list[tuple[int, int, str, bool, dict[str, str]]] = []
    for index, data in enumerate(raw):
        try:
            msg = store.deserialize_cdr(bytes(data), _DIAGNOSTICS)
            ns = int(msg.header.stamp.sec) * _NS + int(msg.header.stamp.nanosec)
            statuses = list(msg.status)
        except Exception:  # a damaged message is skipped, the rest still counts
            continue
        for status in statuses:
            try:
                name = status.name
                if not isinstance(name, str) or not name.startswith(FAULT_STATUS_PREFIX):
                    continue
                kind = name[len(FAULT_STATUS_PREFIX):].strip()
                if not kind:
                    continue
                values = {str(kv.key): str(kv.value) for kv in status.values}
                active = _fault_active(status.level, status.message, values)
            except Exception:
                continue
            if active is not None:
                changes.append((ns, index, kind, active, values))
    changes.sort(key=lambda c: (c[0], c[1]))
    open_faults: dict[str, tuple[int, dict[str, str]]] = {}
    intervals: list[tuple[int, str, int | None, dict[str, str]]] = []
    for ns, _, kind, active, values in changes:
        if active and kind not in open_faults:
            open_faults[kind] = (ns, values)
        elif not active and kind in open_faults:
            start, start_values = open_faults.pop(kind)
            if ns > start:
                intervals.append((start, kind, ns, start_values))
    intervals += [(start, kind, None, values) for kind, (start, values) in open_faults.items()]
    intervals.sort(key=lambda i: (i[0], i[1]))
    return [FaultInterval(kind, start / 1e9, None if end is None else end / 1e9, values)
            for start, kind, end, values in intervals]


def _read_fault_messages(path: Path) -> list[bytes]:
    with open_reader(path, repair_hint=False) as reader:
        conns = [c for c in reader.connections if c.topic == FAULTS_TOPIC and c.msgtype == _DIAGNOSTICS]
        return [bytes(data) for _, _, data in reader.messages(connections=conns)] if conns else []


def read_faults(bag_dir: str | Path, *, fallback: bool = True) -> tuple[list[FaultInterval], str]:
    """The fault intervals of a bag without reading all of it: what :func:`fault_windows` gives.

    Only the MCAP chunks holding ``/ehb/faults`` messages are read. A bag without that topic whose
    ``run.yaml`` configures plant faults is read whole (:func:`read_run`) to place the configured
    windows on its samples.

    Parameters
    ----------
    bag_dir : str or Path
        The bag directory.
    fallback : bool, keyword-only
        Use the plant's fault parameters when the bag has no ``/ehb/faults`` messages.

    Returns
    -------
    (list[FaultInterval], str)
        The intervals and where they come from: ``"topic"`` (``/ehb/faults``), ``"parameters"``
        (``run.yaml``) or ``"none"``.

    Raises
    ------
    BagError
        Not a bag, or it cannot be read.
    """
    path = Path(bag_dir)
    _check_bag_path(path)
    raw = _read_fault_messages(path)
    if raw:
        return decode_faults(raw), "topic"
    if fallback:
        parameters = plant_parameters(_read_meta(path))
        if parameters and faults_from_parameters(parameters):
            return fault_windows(read_run(path)), "parameters"
    return [], "none"


def _flat_parameters(values: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(values, Mapping):
        for key, item in values.items():
            if isinstance(item, Mapping):
                out.update(_flat_parameters(item, f"{prefix}{key}."))
            else:
                out[f"{prefix}{key}"] = item
    return out


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _text(value: Any) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def faults_from_parameters(parameters: Mapping[str, Any] | None, *, t: Any = None,
                           origin_s: float = 0.0) -> list[FaultInterval]:
    """The fault windows the plant's parameters configure (for bags without ``/ehb/faults``).

    Each ``fault.<kind>_start`` ≥ 0 configures a fault active on run time ``start <= t < end``
    (``fault.<kind>_end`` < 0: it never ends; an end ≤ start: it is never active; ``torque_limit``
    also needs the plant's ``torque_limit`` > 0), the plant's rule. Its values are those the plant
    records: ``kind``, ``start``, ``end``, ``active`` and its own parameters by full name (the
    other ``fault.<kind>_*`` parameters; ``torque_limit`` for the torque limit).

    Parameters
    ----------
    parameters : Mapping or None
        The plant's parameters (flat dotted names or nested maps); bad entries are skipped.
    t : array-like, optional, keyword-only
        The run's sample times on the bag's time base (s): the window is moved to the first sample
        at or after each edge, a start after the last sample drops the fault, and an end after it
        gives ``end_s`` None. Without it, the times are the parameters' (plus `origin_s`).
    origin_s : float, keyword-only
        Bag time of run time 0 (s): 0 in lockstep (stamps are the simulated time), the first
        sample's stamp in realtime.

    Returns
    -------
    list[FaultInterval]
        Ordered by start, then kind.
    """
    flat = _flat_parameters(parameters or {})
    kinds = sorted(key[len("fault."):-len("_start")] for key in flat
                   if isinstance(key, str) and key.startswith("fault.") and key.endswith("_start")
                   and len(key) > len("fault._start"))
    grid = None
    if t is not None:
        grid = np.asarray(t, dtype=float)
        grid = grid[np.isfinite(grid)]
    eps = 1e-9
    intervals: list[FaultInterval] = []
    for kind in kinds:
        start = _number(flat.get(f"fault.{kind}_start"))
        end = _number(flat.get(f"fault.{kind}_end"))
        if start is None or start < 0:
            continue
        if kind == "torque_limit" and not (_number(flat.get("torque_limit")) or 0.0) > 0:
            continue  # the plant's rule: the torque-limit window needs torque_limit > 0
        if end is not None and 0 <= end <= start:
            continue
        start_s = start + origin_s
        end_s = None if end is None or end < 0 else end + origin_s
        if grid is not None:
            if not grid.size:
                continue
            k = int(np.searchsorted(grid, start_s - eps))
            if k >= grid.size:
                continue  # starts after the record
            start_s = float(grid[k])
            if end_s is not None:
                j = int(np.searchsorted(grid, end_s - eps))
                end_s = float(grid[j]) if j < grid.size else None
                if end_s is not None and end_s <= start_s:
                    continue
        values = {"kind": kind, "start": repr(start), "end": repr(end) if end is not None else "-1.0",
                  "active": "true"}
        prefix = f"fault.{kind}_"
        for key, value in flat.items():
            if not isinstance(key, str) or not key.startswith(prefix) or key in (prefix + "start", prefix + "end"):
                continue
            # a parameter of a longer kind sharing this prefix (fault.a_b_start vs fault.a_start) is not ours
            if any(other != kind and len(other) > len(kind) and key.startswith(f"fault.{other}_")
                   for other in kinds):
                continue
            values[key] = _text(value)
        if kind == "torque_limit":
            values["torque_limit"] = _text(flat.get("torque_limit"))
        intervals.append(FaultInterval(kind, start_s, end_s, values))
    intervals.sort(key=lambda i: (i.start_s, i.kind))
    return intervals


def plant_parameters(meta: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The ``plant`` node's parameters a run's ``run.yaml`` recorded (None if it did not)."""
    for key in ("parameters", "config"):  # run.yaml of the recorder, of an offline bag (synth)
        nodes = meta.get(key)
        if isinstance(nodes, Mapping) and isinstance(nodes.get("plant"), Mapping):
            return nodes["plant"]
    return None


def fault_windows(data: RunData) -> list[FaultInterval]:
    """The fault intervals of a run: ``/ehb/faults`` if the bag has it, else the plant's parameters.

    A bag with ``/ehb/faults`` messages gives :attr:`RunData.faults` (empty if no fault was ever
    active); one without (recorded before the plant published its faults) gives
    :func:`faults_from_parameters` of the plant's parameters in ``run.yaml`` (``parameters.plant``,
    or ``config.plant`` of an offline bag), run time 0 at the first truth sample.
    """
    if data.faults or data.message_counts.get(FAULTS_TOPIC, 0):
        return list(data.faults)
    parameters = plant_parameters(data.meta) if isinstance(data.meta, Mapping) else None
    if not parameters:
        return []
    origin = float(data.t[0]) if data.t.size else 0.0
    return faults_from_parameters(parameters, t=data.t, origin_s=origin)


def read_run(bag_dir: str | Path) -> RunData:
    """Read a rig bag into aligned numpy arrays.

    Parameters
    ----------
    bag_dir : str or Path
        The rosbag2 directory (metadata.yaml + .mcap).

    Returns
    -------
    RunData

    Raises
    ------
    BagError
        Missing path, not a bag, a truncated or unfinished recording (the message says to run
        ``ehb-hil bag repair BAG``), or a bag without ``/ehb/truth`` or ``/ehb/reference`` messages.
    """
    path = Path(bag_dir)
    _check_bag_path(path)
    by_topic, types = _raw_messages(path)
    for topic in REQUIRED_TOPICS:
        if not by_topic.get(topic):
            have = ", ".join(sorted(t for t, msgs in by_topic.items() if msgs)) or "none"
            raise BagError(f"{path}: no {topic} messages (topics with messages: {have}); "
                           f"a scorable bag needs {', '.join(REQUIRED_TOPICS)}")
    for topic, expected in ((TRUTH_TOPIC, _JOINT_STATE), ("/ehb/reference", _TRAJECTORY)):
        if types.get(topic) != expected:
            raise BagError(f"{path}: {topic} has type {types.get(topic)}, expected {expected}")

    return run_data_from_messages(by_topic, types=types, path=path, meta=_read_meta(path))


def run_data_from_messages(by_topic: dict[str, list[bytes]], *, types: dict[str, str] | None = None,
                           path: str | Path = "live", meta: dict[str, Any] | None = None) -> RunData:
    """Align raw CDR messages by topic into a :class:`RunData` (what :func:`read_run` returns).

    Parameters
    ----------
    by_topic : dict
        Topic -> raw CDR messages (``/ehb/truth`` and ``/ehb/reference`` required).
    types : dict, optional, keyword-only
        Topic -> message type; a topic whose type is not the README's is left out. None: the
        README's types (a live subscriber that chose its topics).
    path : str or Path, keyword-only
        Label stored as ``RunData.path``.
    meta : dict, optional, keyword-only
        The run metadata (``run.yaml``).

    Raises
    ------
    BagError
        No truth or no reference message.
    """
    path = Path(path)
    for topic in REQUIRED_TOPICS:
        if not by_topic.get(topic):
            raise BagError(f"{path}: no {topic} messages")

    def typed(topic: str) -> bool:
        return types is None or types.get(topic) == _JOINT_STATE

    stamps_by_topic: dict[str, NDArray[np.int64]] = {}
    truth_ns, (t_pos, t_vel, t_eff), _ = decode_joint_states(by_topic[TRUTH_TOPIC])
    stamps_by_topic[TRUTH_TOPIC] = truth_ns
    base = np.unique(truth_ns)
    ref_ns, ref_arrays, _ = decode_trajectories(by_topic["/ehb/reference"])
    stamps_by_topic["/ehb/reference"] = ref_ns
    realtime = (meta or {}).get("clock_mode") == "realtime"
    origin = 0
    if realtime and ref_ns.size:
        # Wall-clock stamps: every node ticks on its own timer. The run starts with the reference's
        # first sample (its run time 0); each instant gets the latest reference sample, as the
        # controller had it.
        origin = int(ref_ns.min())
        base = base[base >= origin]
        if not base.size:
            raise BagError(f"{path}: no {TRUTH_TOPIC} sample after the first reference sample")

    def joint(topic: str) -> tuple[list[FloatArray], tuple[str, ...]] | None:
        msgs = by_topic.get(topic)
        if not msgs or not typed(topic):
            return None
        ns, arrays, names = decode_joint_states(msgs)
        stamps_by_topic[topic] = ns
        return [_place(base, ns, a) for a in arrays], names

    def column(arrays: FloatArray, j: int) -> FloatArray:
        return arrays[:, j].copy() if arrays.shape[1] > j else np.full(base.size, np.nan)

    nan = np.full(base.size, np.nan)
    pos, vel, eff = (_place(base, truth_ns, a) for a in (t_pos, t_vel, t_eff))
    hall = joint("/ehb/sensors/hall")
    push = joint("/ehb/sensors/push_rod")
    command = joint("/ehb/command")
    state_msgs = joint("/ehb/controller/state")
    place_reference = _hold if realtime else _place
    ref_p, ref_v, ref_a, ref_e = (place_reference(base, ref_ns, a) for a in ref_arrays)
    state = {}
    if state_msgs is not None:
        (s_pos, _, _), names = state_msgs
        state = {name: column(s_pos, j) for j, name in enumerate(names)}
    return RunData(
        path=path, stamp_ns=base, t=(base - origin) / 1e9,
        x1=column(pos, 0), x2=column(vel, 0), x3=column(pos, 1), x4=column(vel, 1),
        D=column(eff, 0), u_applied=column(eff, 1),
        hall=column(hall[0][0], 0) if hall else nan.copy(),
        push_rod=column(push[0][0], 0) if push else nan.copy(),
        duty=column(push[0][0], 1) if push else nan.copy(),
        x_d=column(ref_p, 0), x_d1=column(ref_v, 0), x_d2=column(ref_a, 0),
        x_d3=column(ref_e, 0), x_d4=column(ref_e, 1), r=column(ref_e, 2),
        u_command=column(command[0][2], 0) if command else nan.copy(),
        state=state,
        diagnostics=_diagnostics(by_topic.get("/diagnostics", [])),
        faults=(decode_faults(by_topic.get(FAULTS_TOPIC) or [])
                if types is None or types.get(FAULTS_TOPIC, _DIAGNOSTICS) == _DIAGNOSTICS else []),
        topic_stamps_ns=stamps_by_topic,
        message_counts={topic: len(msgs) for topic, msgs in by_topic.items()},
        meta=dict(meta or {}),
    )


def read_benchmark(bag_dir: str | Path, *, repeat: int = 3, echo: bool = True) -> dict[str, float]:
    """Messages per second of :func:`read_run` against rosbags' raw iteration of the same bag.

    Parameters
    ----------
    bag_dir : str or Path
        The bag.
    repeat : int, keyword-only
        Timed repetitions of each; the best is kept.
    echo : bool, keyword-only
        Print one line with the figures.

    Returns
    -------
    dict
        ``messages``, ``read_run_s``, ``read_run_msg_per_s``, ``raw_iteration_s``,
        ``raw_iteration_msg_per_s``, ``deserialize_msg_per_s`` (rosbags' ``deserialize_cdr`` of the
        JointState/JointTrajectory messages, for comparison).
    """
    path = Path(bag_dir)
    _check_bag_path(path)
    best_read = best_raw = best_deser = math.inf
    messages = 0
    for _ in range(max(1, repeat)):
        start = time.perf_counter()
        data = read_run(path)
        best_read = min(best_read, time.perf_counter() - start)
        messages = data.message_total
        start = time.perf_counter()
        with open_reader(path) as reader:
            count = sum(1 for _ in reader.messages())
        best_raw = min(best_raw, time.perf_counter() - start)
    store = _typestore()
    with open_reader(path) as reader:
        raws = [(c.msgtype, d) for c, _, d in reader.messages()
                if c.msgtype in (_JOINT_STATE, _TRAJECTORY)]
    start = time.perf_counter()
    for msgtype, raw in raws:
        store.deserialize_cdr(raw, msgtype)
    best_deser = time.perf_counter() - start
    result = {
        "messages": float(messages), "read_run_s": best_read, "read_run_msg_per_s": messages / best_read,
        "raw_iteration_s": best_raw, "raw_iteration_msg_per_s": count / best_raw,
        "deserialize_msg_per_s": len(raws) / best_deser if best_deser > 0 else math.inf,
    }
    if echo:
        print(f"{path}: {messages} messages; read_run {result['read_run_msg_per_s']:,.0f} msg/s "
              f"({best_read * 1e3:.1f} ms), rosbags raw iteration {result['raw_iteration_msg_per_s']:,.0f} "
              f"msg/s ({best_raw * 1e3:.1f} ms), rosbags deserialize_cdr "
              f"{result['deserialize_msg_per_s']:,.0f} msg/s")
    return result
