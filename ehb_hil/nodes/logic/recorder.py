"""The recorder's bookkeeping without ROS: what is on disk, the backlog, and the run metadata."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any, Callable

from ehb_hil.bag.run_info import truth_drops, wall_iso
from ehb_hil.wire import header_stamp_ns

__all__ = ["RecorderLogic", "Polled", "BACKLOG_WARN", "PROGRESS_QUANTUM"]

#: Sample time the truth taken may advance past the last flush before the file is flushed again (s):
#: the granularity of the /recorder/written progress that a lockstep plant paces itself on.
PROGRESS_QUANTUM = 0.05
#: Backlog (age of the oldest message not yet on disk, s of wall time) above which the recorder warns.
BACKLOG_WARN = 0.5
_QUANTUM_NS = int(PROGRESS_QUANTUM * 1e9)
#: Realtime: a stamp older than its receipt by this much is not a publish time (another clock).
_STAMP_AGE_LIMIT_NS = 60 * 1_000_000_000


@dataclass
class Polled:
    """A recorded topic: its subscription, bag topic, the writer's function for it, the truth tap."""

    subscription: Any
    record: Any  # ehb_hil.bag.writer.TopicRecord
    write: Callable[[bytes, int], None] | None  # BagWriter.message_writer, from the first message on
    keep_head: Callable[[bytes], None] | None
    taken_ns: int = -1    # header stamp of the latest message taken (ns), -1 before the first
    written_ns: int = -1  # ... of the latest one on disk


class RecorderLogic:
    """The recorder node's progress, backlog and run metadata: a mixin of its node class.

    "Written" is on disk (handed to the OS: it survives a SIGKILL).
    :class:`~ehb_hil.nodes.recorder_node.RecorderNode` provides ``writer``
    (:class:`~ehb_hil.bag.writer.BagWriter`), ``test_name``, ``clock_mode``, ``git_revision``,
    ``start_wall`` (s since the epoch), ``node_parameters`` and the method ``_warn(text)`` (a throttled
    warning).
    """

    writer: Any
    test_name: str
    clock_mode: str
    git_revision: str | None
    start_wall: float
    node_parameters: dict[str, dict[str, Any]]

    def _init_progress(self) -> None:
        # The first 12 bytes (encapsulation + header.stamp) of every /ehb/truth message received.
        self._truth_heads = bytearray()
        self._polled: list[Polled] = []
        self._written_ns = -1            # latest /ehb/truth sample time written (ns), -1: none yet
        self._last_flush = time.monotonic()
        self._unflushed = 0              # messages taken since the last flush
        self._unflushed_oldest_ns = 0    # receive time of the oldest of them (ns since the epoch)
        self._backlog = (0, 0.0)         # (messages, s) at the latest poll
        self._backlog_window_max = (0, 0.0)
        self._backlog_max = {"messages": 0, "seconds": 0.0}
        self._backlog_warnings = 0       # polls whose backlog exceeded BACKLOG_WARN
        self._flushes = 0
        self._pass_oldest_ns = 0         # receive time of the oldest message of the current poll

    def _count_taken(self, taken: int) -> bool:
        """Account for the ``taken`` messages of this poll; whether the file is due for a flush."""
        if taken:
            if not self._unflushed:
                self._unflushed_oldest_ns = self._pass_oldest_ns
            self._unflushed += taken
        self._note_backlog()
        return bool(self._unflushed) and (
            any(e.taken_ns - e.written_ns >= _QUANTUM_NS for e in self._polled)
            or time.monotonic() - self._last_flush >= self.writer.flush_period)

    def _flushed(self) -> tuple[list[str], list[float]]:
        """Everything taken is on disk now: the recorded topics, and the sample time each has on disk.

        Returns
        -------
        names : list of str
            The recorded topics, in polling order.
        seconds : list of float
            Header stamp of each one's latest message on disk (s), -1 for none yet.
        """
        self._flushes += 1
        self._last_flush = time.monotonic()
        self._unflushed = 0
        names, seconds = [], []
        for entry in self._polled:
            entry.written_ns = entry.taken_ns
            names.append(entry.record.name)
            seconds.append(entry.written_ns * 1e-9 if entry.written_ns >= 0 else -1.0)
            if entry.keep_head is not None:
                self._written_ns = entry.written_ns
        return names, seconds

    def _note_oldest(self, received_ns: int, stamp_ns: int | None) -> None:
        """A poll took its first message of a topic, received at ``received_ns``: the oldest so far?

        Realtime (``stamp_ns`` given): its age counts from its stamp, the publish time on the same
        clock, not from its receipt: a stalled recorder's middleware receives late too (lost
        datagrams, repaired later), and from receipt a 2 s stall measured 0.5-0.8 s.
        """
        oldest = received_ns
        if stamp_ns is not None and 0 < received_ns - stamp_ns < _STAMP_AGE_LIMIT_NS:
            oldest = stamp_ns
        if not self._pass_oldest_ns or oldest < self._pass_oldest_ns:
            self._pass_oldest_ns = oldest

    def _note_backlog(self) -> None:
        """The backlog at this poll: messages not on disk, and how long ago the oldest was received."""
        messages = self._unflushed
        seconds = (time.time_ns() - self._unflushed_oldest_ns) * 1e-9 if messages else 0.0
        seconds = max(seconds, 0.0)
        self._backlog = (messages, seconds)
        window = self._backlog_window_max
        self._backlog_window_max = (max(window[0], messages), max(window[1], seconds))
        overall = self._backlog_max
        overall["messages"] = max(overall["messages"], messages)
        overall["seconds"] = max(overall["seconds"], round(seconds, 4))
        if seconds > BACKLOG_WARN:
            self._backlog_warnings += 1
            self._warn(f"recorder backlog {seconds:.2f} s ({messages} messages) > {BACKLOG_WARN:g} s: "
                       "a SIGKILL now would lose them")

    def _status(self) -> tuple[str, str, dict[str, Any]]:
        """(level, message, values) of /diagnostics ``ehb_hil/recorder``; a new backlog window starts."""
        messages, seconds = self._backlog_window_max
        self._backlog_window_max = self._backlog
        level, text = (("WARN", f"backlog {seconds:.2f} s > {BACKLOG_WARN:g} s") if seconds > BACKLOG_WARN
                       else ("OK", "recording"))
        values = {
            "messages_written": sum(self.writer.counts.values()),
            "backlog_messages": messages,
            "backlog_s": seconds,
            "max_backlog_messages": self._backlog_max["messages"],
            "max_backlog_s": self._backlog_max["seconds"],
            "backlog_warnings": self._backlog_warnings,
            "written_sim_time": self._written_ns * 1e-9 if self._written_ns >= 0 else float("nan"),
            "flushes": self._flushes,
        }
        return level, text, values

    def truth_stamps(self) -> list[int]:
        """``header.stamp`` (ns) of each /ehb/truth message received, in order (unreadable ones left out)."""
        heads = self._truth_heads
        stamps = (header_stamp_ns(bytes(heads[i:i + 12])) for i in range(0, len(heads) - 11, 12))
        return [s for s in stamps if s is not None]

    def run_metadata(self, status: str) -> dict[str, Any]:
        """What ``run.yaml`` holds: test, clock mode, git revision, wall times, counts, drops."""
        end = time.time()
        return {
            "status": status,
            "test_name": self.test_name,
            "clock_mode": self.clock_mode,
            "git_revision": self.git_revision,
            "start_wall_time": wall_iso(self.start_wall),
            "end_wall_time": None if status == "recording" else wall_iso(end),
            "duration_wall_s": None if status == "recording" else round(end - self.start_wall, 3),
            "bag": self.writer.file_name,
            "message_counts": self.writer.counts,
            "truth_drops": truth_drops(self.truth_stamps()) if status != "recording" else None,
            "written_sim_time": self._written_ns * 1e-9 if self._written_ns >= 0 else None,
            "backlog": {"max_messages": self._backlog_max["messages"], "max_s": self._backlog_max["seconds"],
                        "warn_s": BACKLOG_WARN, "warnings": self._backlog_warnings},
            "parameters": self.node_parameters,
            "pid": os.getpid(),
        }

    def _warn(self, text: str) -> None:
        raise NotImplementedError
