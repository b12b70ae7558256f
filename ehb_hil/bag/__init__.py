"""Rosbag2 (MCAP) bags of the rig: the recorder's writer, repair of a truncated bag, shared constants.

Bags use the Jazzy rosbag2 layout (docs/bags.md#the-bag-format): a directory with ``metadata.yaml`` (version 8) and one
``.mcap`` file (ros2msg schemas, cdr encoding). Log time is the receive time (rosbag2's convention);
each message's sample time stays in its header. Values are SI units.

The modules, each importing only those before it (and none rclpy): ``typestore`` (rosbags' typestore,
opening a bag), ``writer``, ``repair``, ``reader``, ``settings`` (lead and profile start of a run),
``plots`` (a run's figures), ``report``, ``score`` (``ehb-hil score``), ``compare`` (``ehb-hil
compare``), ``export`` (``ehb-hil export``: a run as one CSV or Parquet table), ``synth`` (bags from
offline runs).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ehb_hil.errors import EhbHilError
from ehb_hil.topics import RIG_TOPICS, TOPIC_TRUTH

__all__ = ["BagError", "DEFAULT_TOPICS", "DISCOVERED_PREFIX", "TRUTH_TOPIC", "RUN_METADATA_FILE",
           "TRUNCATED_SUFFIX", "format_value", "refuse_to_overwrite"]


class BagError(EhbHilError):
    """A bag cannot be written, read or repaired; the message is one line for the user."""


#: The rig's topics (README topics table), recorded by default; other ``/ehb/**`` topics are added
#: when they appear in the graph.
DEFAULT_TOPICS: tuple[str, ...] = RIG_TOPICS
#: Prefix of the topics the recorder discovers from the graph.
DISCOVERED_PREFIX = "/ehb/"
#: The plant's ground truth, one message per control instant: gaps in its stamps are drops.
TRUTH_TOPIC = TOPIC_TRUTH
#: Sidecar with the run's metadata in a bag directory.
RUN_METADATA_FILE = "run.yaml"
#: Suffix given to the original of a repaired truncated ``.mcap``.
TRUNCATED_SUFFIX = ".truncated"


def refuse_to_overwrite(path: Path, *, force: bool, what: str) -> None:
    """Raise BagError if ``path`` holds something (a file, or a non-empty directory) and not ``force``."""
    if force or not path.exists():
        return
    if path.is_dir() and not any(path.iterdir()):
        return
    raise BagError(f"{path}: {what} exists (use --force to overwrite it)")


def format_value(value: Any, digits: int = 6) -> str:
    """A metric or figure for a table or a report line: '-' for none, yes/no, ``digits`` significant."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)
