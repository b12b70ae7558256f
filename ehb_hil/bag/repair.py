"""Repair a bag whose recorder was killed: rebuild a readable ``.mcap`` and ``metadata.yaml`` from the cut file.

The recorder flushes whole MCAP chunks (:mod:`ehb_hil.bag.writer`), so a killed one leaves a file that
ends somewhere in a chunk, without summary or footer. ``mcap``'s ``NonSeekingReader`` streams it
record by record (``log_time_order=False``, CRCs validated so that the cut chunk is dropped whole
rather than yielding corrupt messages) up to the cut; every complete message is copied, unchanged
and in file order, into a new MCAP with the same schemas and channels, the original is kept as
``<name>.mcap.truncated``, and ``metadata.yaml`` is written from what was recovered.

Command line (``ehb-hil bag repair BAG [--force]``): exit status 0 when repaired (or nothing to
repair), 2 for a user error (one line on stderr).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import yaml
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from ehb_hil.bag import RUN_METADATA_FILE, TRUNCATED_SUFFIX, BagError
from ehb_hil.bag.writer import DEFAULT_CHUNK_SIZE, TopicRecord, write_metadata_yaml

__all__ = ["RepairReport", "repair", "main"]

_MAGIC = b"\x89MCAP0\r\n"  # an MCAP file starts and ends with it


@dataclass
class RepairReport:
    """What :func:`repair` did.

    Attributes
    ----------
    bag_dir : Path
        The bag.
    repaired : bool
        A new ``.mcap`` was written (False: the bag was complete; nothing changed).
    counts : dict
        Topic -> messages in the (repaired) bag.
    truncated_path : Path or None
        Where the original cut file was kept.
    cut_reason : str
        How reading the original ended ('' if it ended with a footer).
    start_ns, end_ns : int
        First and last log time recovered (ns since the epoch; 0 if none).
    """

    bag_dir: Path
    repaired: bool
    counts: dict[str, int] = field(default_factory=dict)
    truncated_path: Path | None = None
    cut_reason: str = ""
    start_ns: int = 0
    end_ns: int = 0

    @property
    def total(self) -> int:
        """Messages recovered over all topics."""
        return sum(self.counts.values())

    def summary(self) -> str:
        """One line per topic after a headline."""
        head = (f"{self.bag_dir}: repaired, {self.total} messages recovered" if self.repaired
                else f"{self.bag_dir}: complete, nothing to repair ({self.total} messages)")
        if self.cut_reason:
            head += f" (original cut: {self.cut_reason})"
        return "\n".join([head] + [f"  {topic}: {n}" for topic, n in self.counts.items()])


def _find_mcap(bag_dir: Path) -> Path:
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: not a bag directory")
    files = sorted(bag_dir.glob("*.mcap"))
    if len(files) != 1:
        truncated = sorted(bag_dir.glob(f"*.mcap{TRUNCATED_SUFFIX}"))
        if not files and truncated:
            raise BagError(f"{bag_dir}: has only {truncated[0].name} (already repaired and its .mcap removed?)")
        raise BagError(f"{bag_dir}: expected one .mcap file, found {len(files)}")
    return files[0]


def _scan(path: Path, copy_to: Writer | None) -> tuple[dict[int, TopicRecord], str, int, int, bool]:
    """Stream ``path`` up to its end or cut; copy schemas, channels and messages to ``copy_to``.

    Returns
    -------
    tuple
        (channel id -> TopicRecord with counts, cut reason, first log time, last log time, has footer)
    """
    topics: dict[int, TopicRecord] = {}
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    start, end = 2**63 - 1, 0
    reason = ""
    footer = False
    with open(path, "rb") as stream:
        # CRCs validated: mcap 1.6 reads a chunk cut short without complaint and yields corrupt
        # messages from it; its CRC check rejects the whole cut chunk instead.
        reader = NonSeekingReader(stream, validate_crcs=True)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                record = topics.get(channel.id)
                if record is None:
                    msgtype = schema.name if schema is not None else ""
                    record = topics[channel.id] = TopicRecord(
                        channel.topic, msgtype, channel.metadata.get("offered_qos_profiles", ""),
                        type_hash=channel.metadata.get("topic_type_hash", ""))
                    if copy_to is not None:
                        if schema is not None and schema.id not in schema_ids:
                            schema_ids[schema.id] = copy_to.register_schema(schema.name, schema.encoding,
                                                                            schema.data)
                        channel_ids[channel.id] = copy_to.register_channel(
                            channel.topic, channel.message_encoding,
                            schema_ids.get(schema.id, 0) if schema is not None else 0, dict(channel.metadata))
                record.count += 1
                start = min(start, message.log_time)
                end = max(end, message.log_time)
                if copy_to is not None:
                    copy_to.add_message(channel_ids[channel.id], message.log_time, message.data,
                                        message.publish_time, message.sequence)
            footer = True
        except Exception as exc:  # the cut: EndOfFile, a short record, a bad magic, ...
            reason = f"{type(exc).__name__}: {exc}".strip().rstrip(":")
    if footer:
        # iter_messages stops at the DataEnd/footer; check a Footer really is there.
        with open(path, "rb") as stream:
            size = stream.seek(0, 2)
            footer = size >= 8 and stream.seek(size - 8) >= 0 and stream.read(8) == _MAGIC
        if not footer and not reason:
            reason = "no footer"
    return topics, reason, (start if end else 0), end, footer


def repair(bag_dir: Path | str, *, force: bool = False) -> RepairReport:
    """Rebuild the ``.mcap`` and ``metadata.yaml`` of a bag whose recording was cut.

    Parameters
    ----------
    bag_dir : path
        The bag directory (one ``.mcap`` inside).
    force : bool
        Rebuild even a complete bag; with an earlier ``.mcap.truncated``, rebuild from that original.

    Returns
    -------
    RepairReport
        Messages recovered per topic.

    Raises
    ------
    BagError
        Not a bag, no messages at all, or an earlier ``.truncated`` file in the way (without ``force``).
    """
    bag_dir = Path(bag_dir)
    source = _find_mcap(bag_dir)
    try:
        topics, reason, start, end, footer = _scan(source, None)
    except OSError as exc:
        raise BagError(f"cannot read {source}: {exc.strerror}") from None
    counts = {t.name: t.count for t in topics.values()}
    if footer and (bag_dir / "metadata.yaml").is_file() and not force:
        return RepairReport(bag_dir, False, counts, None, "", start, end)
    if not topics and source.stat().st_size <= 8:
        raise BagError(f"{source}: empty file, nothing to recover")
    kept = source.with_name(source.name + TRUNCATED_SUFFIX)
    if kept.exists() and not force:
        raise BagError(f"{kept} already exists (use --force to rebuild from it)")
    try:
        if kept.exists():
            source.unlink()  # forced: rebuild from the original cut file kept by an earlier repair
        else:
            source.replace(kept)
        with open(source, "xb") as stream:
            writer = Writer(stream, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.NONE)
            writer.start(profile="ros2", library="ehb_hil repair")
            topics, reason, start, end, _ = _scan(kept, writer)
            records = list(topics.values())
            info = write_metadata_yaml(bag_dir, source.name, records, start, end,
                                       custom_data={"repaired_from": kept.name})
            writer.add_metadata("rosbag2", {"serialized_metadata": info})
            writer.finish()
    except OSError as exc:
        raise BagError(f"cannot repair {source}: {exc.strerror}") from None
    report = RepairReport(bag_dir, True, {t.name: t.count for t in records}, kept, reason, start, end)
    _note_in_run_yaml(bag_dir, report)
    return report


def _note_in_run_yaml(bag_dir: Path, report: RepairReport) -> None:
    """Record the repair in the recorder's ``run.yaml`` (if there is one)."""
    path = bag_dir / RUN_METADATA_FILE
    try:
        meta = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError):
        return
    meta["status"] = "repaired"
    meta["repair"] = {"message_counts": dict(report.counts), "cut": report.cut_reason,
                      "truncated_file": report.truncated_path.name if report.truncated_path else None}
    path.write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    """``ehb-hil bag repair BAG [--force]``: 0 done, 2 user error (one line on stderr)."""
    parser = argparse.ArgumentParser(prog="ehb-hil bag repair",
                                     description="Rebuild a bag cut by a killed recorder.")
    parser.add_argument("bag", type=Path, help="bag directory")
    parser.add_argument("--force", action="store_true",
                        help="rebuild even a complete bag; rebuild from an earlier .mcap.truncated")
    args = parser.parse_args(argv)
    try:
        report = repair(args.bag, force=args.force)
    except BagError as exc:
        print(f"ehb-hil bag repair: error: {exc}", file=sys.stderr)
        return 2
    print(report.summary())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
