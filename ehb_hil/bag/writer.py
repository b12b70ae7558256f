"""A crash-tolerant writer of Jazzy rosbag2 bags (one MCAP file plus ``metadata.yaml``).

The MCAP file is written with the ``mcap`` Writer directly, in small uncompressed chunks that are
closed and flushed to the file at least every ``flush_period`` seconds: a process killed with SIGKILL
leaves a truncated file holding everything up to the last flush, which :func:`ehb_hil.bag.repair.repair`
turns back into a readable bag. ``metadata.yaml`` (rosbag2 version 8) and the MCAP summary are written
at :meth:`BagWriter.close`.

Messages are stored as the exact CDR bytes received (``raw=True`` subscriptions); the log time is the
receive time (ns since the Unix epoch, rosbag2's convention), the sample time stays in each header.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import TracebackType
from typing import Any, Mapping, Sequence

import yaml
from mcap.writer import CompressionType, Writer

from ehb_hil.bag import BagError

__all__ = ["BagWriter", "TopicRecord", "message_definition", "write_metadata_yaml", "qos_profile_dict",
           "dump_offered_qos", "prepare_output", "mcap_name", "ROSBAG2_VERSION", "DEFAULT_CHUNK_SIZE"]

ROSBAG2_VERSION = 8
DEFAULT_CHUNK_SIZE = 32 * 1024  # bytes: a SIGKILL loses at most one open chunk
_INFINITE = {"sec": 2147483647, "nsec": 4294967295}  # rmw's "infinite" duration as rosbag2 writes it


@lru_cache(maxsize=None)
def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=None)
def message_definition(msgtype: str) -> tuple[str, str]:
    """The ros2msg definition text of a type (with its dependencies) and its RIHS01 type hash.

    Parameters
    ----------
    msgtype : str
        ``pkg/msg/Name``.

    Raises
    ------
    BagError
        The type is not in rosbags' Jazzy typestore.
    """
    store = _typestore()
    try:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
        return text, store.hash_rihs01(msgtype)
    except Exception as exc:  # rosbags raises its own TypesysError / KeyError
        raise BagError(f"no message definition for {msgtype}: {exc}") from None


def _duration(ns: int) -> dict[str, int]:
    if ns <= 0:
        return {"sec": 0, "nsec": 0}
    if ns >= 2147483647 * 1_000_000_000:
        return dict(_INFINITE)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_profile_dict(qos: Any) -> dict[str, Any]:
    """An rclpy ``QoSProfile`` as one entry of rosbag2's (version 8) ``offered_qos_profiles``."""
    return {
        "history": int(qos.history.value),
        "depth": int(qos.depth),
        "reliability": int(qos.reliability.value),
        "durability": int(qos.durability.value),
        "deadline": _duration(qos.deadline.nanoseconds),
        "lifespan": _duration(qos.lifespan.nanoseconds),
        "liveliness": int(qos.liveliness.value),
        "liveliness_lease_duration": _duration(qos.liveliness_lease_duration.nanoseconds),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def dump_offered_qos(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The version-8 string form of ``offered_qos_profiles`` (a YAML list in a string; '' if none)."""
    if not profiles:
        return ""
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False, sort_keys=False).strip()


@dataclass
class TopicRecord:
    """One topic of a bag.

    Attributes
    ----------
    name, msgtype : str
        Topic name and ``pkg/msg/Name`` type.
    offered_qos : str
        The publishers' QoS in rosbag2's version-8 string form ('' when unknown).
    count : int
        Messages written.
    channel_id : int or None
        MCAP channel, once registered.
    """

    name: str
    msgtype: str
    offered_qos: str = ""
    count: int = 0
    channel_id: int | None = None
    type_hash: str = ""


def mcap_name(bag_dir: Path) -> str:
    """The MCAP file name inside a bag directory (``<dir name>_0.mcap``, as ``ros2 bag record``)."""
    return f"{bag_dir.name}_0.mcap"


def prepare_output(bag_dir: Path | str, *, force: bool) -> Path:
    """Create an empty bag directory; refuse an existing one unless ``force`` (then it is replaced).

    Raises
    ------
    BagError
        The path exists and ``force`` is false, or it cannot be created.
    """
    path = Path(bag_dir)
    if path.exists() or path.is_symlink():
        if not force:
            raise BagError(f"{path} already exists (use force to overwrite it)")
        try:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
        except OSError as exc:
            raise BagError(f"cannot remove {path}: {exc.strerror}") from None
    try:
        path.mkdir(parents=True)
    except OSError as exc:
        raise BagError(f"cannot create {path}: {exc.strerror}") from None
    return path


def write_metadata_yaml(bag_dir: Path, file_name: str, topics: Sequence[TopicRecord], start_ns: int,
                        end_ns: int, *, custom_data: Mapping[str, str] | None = None) -> str:
    """Write ``bag_dir/metadata.yaml`` (rosbag2 version 8) atomically; returns the bagfile information YAML.

    Parameters
    ----------
    bag_dir : Path
        The bag directory.
    file_name : str
        The MCAP file's name in it.
    topics : sequence of TopicRecord
        Every topic with its message count and offered QoS.
    start_ns, end_ns : int
        Earliest and latest log time (ns since the epoch); equal (duration 0) for an empty bag.
    custom_data : mapping, optional
        rosbag2's ``custom_data`` (string to string).
    """
    count = sum(t.count for t in topics)
    duration = max(0, end_ns - start_ns)
    info = {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": t.offered_qos, "type_description_hash": t.type_hash},
             "message_count": t.count}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start_ns},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": "jazzy",
    }
    text = yaml.safe_dump({"rosbag2_bagfile_information": info}, default_flow_style=False, sort_keys=False)
    target = bag_dir / "metadata.yaml"
    tmp = target.with_suffix(".yaml.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(target)
    except OSError as exc:
        raise BagError(f"cannot write {target}: {exc.strerror}") from None
    return yaml.safe_dump(info, default_flow_style=False, sort_keys=False).strip()


@dataclass
class _Times:
    start: int = 2**63 - 1
    end: int = 0
    last_flush: float = field(default_factory=time.monotonic)


class BagWriter:
    """Write one rosbag2 (MCAP) bag; use as a context manager (``close()`` at the end of the block).

    Parameters
    ----------
    bag_dir : path
        The bag directory to create.
    force : bool
        Replace an existing ``bag_dir`` (otherwise :class:`BagError`).
    flush_period : float
        Longest time between two flushes of the MCAP file to the OS (s); a SIGKILL loses about this
        much. ``write`` flushes when it is due; call :meth:`flush_if_due` from a timer for quiet periods.
    chunk_size : int
        MCAP chunk size (bytes); a chunk is also closed at each flush.
    custom_data : mapping, optional
        rosbag2 ``custom_data`` in ``metadata.yaml``.

    Raises
    ------
    BagError
        The directory exists (without ``force``) or cannot be written.
    """

    def __init__(self, bag_dir: Path | str, *, force: bool = False, flush_period: float = 0.2,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, custom_data: Mapping[str, str] | None = None) -> None:
        if not flush_period > 0:
            raise BagError(f"flush_period must be > 0 s, got {flush_period}")
        self.path = prepare_output(bag_dir, force=force)
        self.file_name = mcap_name(self.path)
        self.flush_period = float(flush_period)
        self.custom_data = dict(custom_data or {})
        self.topics: dict[str, TopicRecord] = {}
        self._schemas: dict[str, int] = {}
        self._times = _Times()
        self._closed = False
        try:
            self._stream = open(self.path / self.file_name, "xb")
        except OSError as exc:
            raise BagError(f"cannot create {self.path / self.file_name}: {exc.strerror}") from None
        self._mcap = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._mcap.start(profile="ros2", library="ehb_hil")
        self._mcap.flush()

    # ----------------------------------------------------------------------- topics and messages
    def add_topic(self, name: str, msgtype: str, *, offered_qos: str = "") -> TopicRecord:
        """Declare a topic (listed in ``metadata.yaml`` even without messages); idempotent per name."""
        record = self.topics.get(name)
        if record is None:
            _, type_hash = message_definition(msgtype)
            record = self.topics[name] = TopicRecord(name, msgtype, offered_qos, type_hash=type_hash)
        elif offered_qos:
            record.offered_qos = offered_qos
        return record

    def register(self, record: TopicRecord) -> int:
        """Write the schema and channel records of a topic (once); returns the channel id."""
        if record.channel_id is None:
            schema_id = self._schemas.get(record.msgtype)
            if schema_id is None:
                text, _ = message_definition(record.msgtype)
                schema_id = self._mcap.register_schema(record.msgtype, "ros2msg", text.encode())
                self._schemas[record.msgtype] = schema_id
            record.channel_id = self._mcap.register_channel(
                record.name, "cdr", schema_id,
                {"offered_qos_profiles": record.offered_qos, "topic_type_hash": record.type_hash})
        return record.channel_id

    def write(self, record: TopicRecord, log_time_ns: int, data: bytes) -> None:
        """Append one message (exact CDR bytes) at ``log_time_ns`` (ns since the epoch)."""
        channel = record.channel_id if record.channel_id is not None else self.register(record)
        self._mcap.add_message(channel, log_time_ns, data, log_time_ns, record.count)
        record.count += 1
        times = self._times
        if log_time_ns < times.start:
            times.start = log_time_ns
        if log_time_ns > times.end:
            times.end = log_time_ns
        if time.monotonic() - times.last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (survives a SIGKILL of this process)."""
        self._mcap.flush()
        self._times.last_flush = time.monotonic()

    def flush_if_due(self) -> None:
        """:meth:`flush` if the last one is older than ``flush_period``."""
        if not self._closed and time.monotonic() - self._times.last_flush >= self.flush_period:
            self.flush()

    @property
    def counts(self) -> dict[str, int]:
        """Topic -> messages written."""
        return {name: t.count for name, t in self.topics.items()}

    @property
    def closed(self) -> bool:
        return self._closed

    # ----------------------------------------------------------------------- end
    def close(self, *, metadata: Mapping[str, Mapping[str, str]] | None = None) -> None:
        """Finish the MCAP (summary, ``rosbag2`` metadata record) and write ``metadata.yaml``; idempotent.

        Parameters
        ----------
        metadata : mapping, optional
            Extra MCAP metadata records: name -> {key: value} (strings).
        """
        if self._closed:
            return
        self._closed = True
        try:
            for record in self.topics.values():
                self.register(record)
            start, end = (self._times.start, self._times.end) if self._times.end else (0, 0)
            info = write_metadata_yaml(self.path, self.file_name, list(self.topics.values()), start, end,
                                       custom_data=self.custom_data)
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": info})
            for name, values in (metadata or {}).items():
                self._mcap.add_metadata(name, {str(k): str(v) for k, v in values.items()})
            self._mcap.finish()
        except OSError as exc:
            raise BagError(f"cannot finish {self.path / self.file_name}: {exc.strerror}") from None
        finally:
            self._stream.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
