"""``ehb-hil replay BAG``: republish a bag's topics with their recorded timing.

The bag's messages are read once as raw CDR bytes (rosbags' ``AnyReader`` raw iteration, the same
reader as :func:`~ehb_hil.bag.reader.read_run`) and published unchanged, byte for byte, through
rclpy's raw publish (``Publisher.publish(bytes)``), one publisher per topic with the topic's type
and a reliable, volatile, keep-last QoS (:data:`~ehb_hil.nodes.common.RIG_QOS` with a deeper
history, ``--qos-depth``, so a burst at a high ``--rate`` is not overwritten before a subscriber
takes it). Message k is published at wall time ``start + (log_k − log_0) / rate`` (log time =
the recorder's receive time; monotonic clock); when the publisher falls behind it publishes as
fast as it can and never drops a message, and the summary line gives the rate achieved.

``--clock`` publishes ``rosgraph_msgs/Clock`` at the control rate (``--clock-rate``, 1 kHz by
default, in sample time), each stamped with the header stamp of the ``/ehb/truth`` sample just
replayed, so sim-time users follow the recorded sample time (not rosbag2's 40 Hz wall-clock
ticks); the bag's own ``/clock`` is then not replayed. A bag without ``/ehb/truth`` is clocked by
the log times instead. Bad input ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import math
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehb_hil.bag import TRUTH_TOPIC, BagError

__all__ = ["BagMessages", "ReplayStats", "load_bag", "replay", "main"]

#: Longest wait (s) at the end of a replay for the subscribers to acknowledge what was published.
_ACK_TIMEOUT_S = 5.0

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
CLOCK_TOPIC = "/clock"
_NS = 1_000_000_000
#: Wall time (s) between the subscribers being matched and the first message: the subscriber's side
#: of the discovery may finish a little after the publisher's (a reliable volatile reader that has
#: not yet matched the writer ignores its first samples).
SETTLE_S = 0.3
#: Longest sleep between two checks of the stop flag (s): SIGINT ends a replay within about this.
_SLICE_S = 0.05


@dataclass
class BagMessages:
    """A bag's messages in log-time order, as raw CDR.

    Attributes
    ----------
    path : Path
        The bag directory.
    types : dict[str, str]
        Topic -> ROS type (``sensor_msgs/msg/JointState``).
    log_ns : list[int]
        Log (receive) times (ns), non-decreasing.
    topics : list[str]
        Topic of each message.
    data : list[bytes]
        Serialised message (CDR with its 4-byte encapsulation header).
    counts : dict[str, int]
        Messages per topic.
    """

    path: Path
    types: dict[str, str]
    log_ns: list[int] = field(default_factory=list)
    topics: list[str] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def span_s(self) -> float:
        """Log time from the first to the last message (s)."""
        return (self.log_ns[-1] - self.log_ns[0]) / 1e9 if self.log_ns else 0.0


@dataclass
class ReplayStats:
    """What one replay did.

    Attributes
    ----------
    published : dict[str, int]
        Messages published per topic (``/clock`` included with ``--clock``).
    passes : int
        Passes over the bag started (more than 1 with ``--loop``).
    bag_seconds : float
        Log time replayed (s), all passes.
    wall_seconds : float
        Wall time from the first to the last message (s).
    max_lag_s : float
        Largest delay of a message behind its schedule (s).
    interrupted : bool
        Ended by SIGINT/SIGTERM.
    """

    published: dict[str, int] = field(default_factory=dict)
    passes: int = 0
    bag_seconds: float = 0.0
    wall_seconds: float = 0.0
    max_lag_s: float = 0.0
    interrupted: bool = False

    @property
    def achieved_rate(self) -> float | None:
        """Bag seconds replayed per wall second (None for a replay of no duration)."""
        return self.bag_seconds / self.wall_seconds if self.wall_seconds > 0 else None


# ------------------------------------------------------------------------------------ reading
def load_bag(bag_dir: str | Path) -> BagMessages:
    """Read every message of a bag as raw bytes, sorted by log time.

    Parameters
    ----------
    bag_dir : str or Path
        The rosbag2 directory (metadata.yaml + .mcap).

    Returns
    -------
    BagMessages

    Raises
    ------
    BagError
        Missing path, not a bag, a truncated or damaged recording (one line, with the repair hint).
    """
    from rosbags.highlevel import AnyReader

    from ehb_hil.bag.reader import _REPAIR_HINT, _check_bag_path, _typestore

    path = Path(bag_dir)
    _check_bag_path(path)
    rows: list[tuple[int, int, str, bytes]] = []
    types: dict[str, str] = {}
    try:
        with AnyReader([path], default_typestore=_typestore()) as reader:
            for conn in reader.connections:
                types[conn.topic] = conn.msgtype
            for i, (conn, log_ns, data) in enumerate(reader.messages()):
                rows.append((int(log_ns), i, conn.topic, bytes(data)))
    except Exception as exc:  # rosbags' AnyReaderError and friends, OSError, yaml errors
        text = " ".join(str(exc).split())
        if any(word in text.lower() for word in ("magic", "truncat", "unexpected end", "footer", "crc")):
            raise BagError(f"{path}: the MCAP file is truncated or damaged ({text}); "
                           + _REPAIR_HINT.format(path=path)) from None
        raise BagError(f"{path}: cannot read the bag: {text}; if it was cut short, "
                       + _REPAIR_HINT.format(path=path)) from None
    rows.sort(key=lambda row: (row[0], row[1]))
    bag = BagMessages(path=path, types=types)
    for log_ns, _, topic, data in rows:
        bag.log_ns.append(log_ns)
        bag.topics.append(topic)
        bag.data.append(data)
        bag.counts[topic] = bag.counts.get(topic, 0) + 1
    return bag


def select_topics(bag: BagMessages, topics: Sequence[str] | None, *, clock: bool) -> list[str]:
    """The topics to replay: `topics` (checked against the bag) or all, minus ``/clock`` if `clock`.

    Raises
    ------
    BagError
        A topic of `topics` is not in the bag, or the selection holds no message.
    """
    available = sorted(t for t, n in bag.counts.items() if n)
    if topics:
        unknown = [t for t in topics if t not in bag.types]
        if unknown:
            raise BagError(f"{bag.path}: no topic {', '.join(unknown)} in the bag "
                           f"(topics: {', '.join(available) or 'none'})")
        chosen = list(dict.fromkeys(topics))
    else:
        chosen = available
    if clock:
        chosen = [t for t in chosen if t != CLOCK_TOPIC]
    if not any(bag.counts.get(t, 0) for t in chosen):
        raise BagError(f"{bag.path}: nothing to replay (no messages on {', '.join(chosen) or 'the selection'})")
    return chosen


def message_class(msgtype: str) -> type:
    """The rclpy message class of a ROS type name (``sensor_msgs/msg/JointState``).

    Raises
    ------
    BagError
        The type's Python package is not installed.
    """
    try:
        package, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ValueError, ImportError, AttributeError):
        raise BagError(f"message type {msgtype} is not available in this environment") from None


def header_stamp_ns(data: bytes) -> int | None:
    """The ``header.stamp`` (ns) of a little-endian CDR message that starts with a std_msgs/Header."""
    if len(data) < 12 or data[:2] != b"\x00\x01":
        return None
    sec = int.from_bytes(data[4:8], "little", signed=True)
    nanosec = int.from_bytes(data[8:12], "little")
    return sec * _NS + nanosec


# ------------------------------------------------------------------------------------ replaying
def _clock_bytes(ns: int) -> bytes:
    """Serialised ``rosgraph_msgs/Clock`` at `ns` (little-endian CDR: sec int32, nanosec uint32)."""
    return (b"\x00\x01\x00\x00" + int(ns // _NS).to_bytes(4, "little", signed=True)
            + int(ns % _NS).to_bytes(4, "little"))


def replay(bag: BagMessages, topics: Sequence[str], *, rate: float = 1.0, clock: bool = False,
           clock_rate: float = 1000.0, loop: bool = False, wait_subscribers: int = 0,
           wait_timeout: float = 10.0, qos_depth: int = 1000, domain_id: int | None = None,
           stop: dict[str, Any] | None = None, echo: bool = True) -> ReplayStats:
    """Publish the messages of `topics` with their log-time spacing divided by `rate`.

    Parameters
    ----------
    bag : BagMessages
        From :func:`load_bag`.
    topics : sequence of str
        Topics to publish (from :func:`select_topics`).
    rate : float, keyword-only
        Replay speed (bag seconds per wall second), > 0.
    clock : bool, keyword-only
        Publish ``/clock`` stamped with the replayed ``/ehb/truth`` header stamps.
    clock_rate : float, keyword-only
        Clock messages per second of sample time (Hz), > 0.
    loop : bool, keyword-only
        Start over at the end until stopped.
    wait_subscribers : int, keyword-only
        Before the first message, wait until every replayed topic's publisher has this many
        subscribers (0: do not wait), then :data:`SETTLE_S`.
    wait_timeout : float, keyword-only
        Longest wait for the subscribers (s).
    qos_depth : int, keyword-only
        History depth of the reliable publishers (messages).
    domain_id : int, optional, keyword-only
        ROS domain (default: ``ROS_DOMAIN_ID``).
    stop : dict, optional, keyword-only
        ``stop["signal"]`` set (by a signal handler) ends the replay at the next message or slice.
    echo : bool, keyword-only
        Print the wait and a summary line on stdout.

    Returns
    -------
    ReplayStats

    Raises
    ------
    TimeoutError
        The subscribers did not appear within `wait_timeout`.
    """
    import rclpy
    from rclpy.qos import QoSProfile
    from rclpy.signals import SignalHandlerOptions

    from ehb_hil.nodes.common import RIG_QOS

    stop = {"signal": None} if stop is None else stop
    qos = QoSProfile(history=RIG_QOS.history, depth=int(qos_depth), reliability=RIG_QOS.reliability,
                     durability=RIG_QOS.durability)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    stats = ReplayStats(published={t: 0 for t in topics})
    try:
        node = rclpy.create_node("ehb_replay", context=context, start_parameter_services=False,
                                 enable_rosout=False)
        publishers = {t: node.create_publisher(message_class(bag.types[t]), t, qos) for t in topics}
        clock_pub = None
        if clock:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, qos)
            stats.published[CLOCK_TOPIC] = 0
        if wait_subscribers > 0:
            _wait_for_subscribers(publishers, wait_subscribers, wait_timeout, stop, echo)
            _sleep_until(time.monotonic() + SETTLE_S, stop)
        selected = [publishers.get(t) for t in bag.topics]  # None: not replayed
        has_truth = bool(bag.counts.get(TRUTH_TOPIC))
        clock_period_ns = _NS / clock_rate
        first_wall: float | None = None
        last_wall = 0.0
        while stop["signal"] is None:
            stats.passes += 1
            start = time.monotonic()
            first_wall = start if first_wall is None else first_wall
            log0 = bag.log_ns[0]
            last_clock: float | None = None
            done_ns = log0
            for k, log_ns in enumerate(bag.log_ns):
                due = start + (log_ns - log0) / 1e9 / rate
                now = time.monotonic()
                if due > now:
                    if not _sleep_until(due, stop):
                        break
                    now = time.monotonic()
                else:
                    stats.max_lag_s = max(stats.max_lag_s, now - due)
                    if stop["signal"] is not None:
                        break
                topic = bag.topics[k]
                publisher = selected[k]
                if publisher is not None:
                    publisher.publish(bag.data[k])
                    stats.published[topic] += 1
                if clock_pub is not None:
                    stamp = None
                    if topic == TRUTH_TOPIC:
                        stamp = header_stamp_ns(bag.data[k])
                    elif not has_truth:
                        stamp = log_ns
                    # 1 % slack: the stamps are k·dt rounded to ns.
                    if stamp is not None and (last_clock is None or stamp - last_clock >= 0.99 * clock_period_ns):
                        clock_pub.publish(_clock_bytes(stamp))
                        stats.published[CLOCK_TOPIC] += 1
                        last_clock = stamp
                last_wall = time.monotonic()
                done_ns = log_ns
            else:
                stats.bag_seconds += bag.span_s
                if not loop:
                    break
                continue
            stats.bag_seconds += (done_ns - log0) / 1e9
            break
        stats.interrupted = stop["signal"] is not None
        if first_wall is not None and last_wall > first_wall:
            stats.wall_seconds = last_wall - first_wall
        if not stats.interrupted:
            # Reliable messages still in flight are lost when their writer is destroyed: let the
            # subscribers acknowledge them first (bounded, so a vanished subscriber cannot hang us).
            from rclpy.duration import Duration

            for publisher in {id(p): p for p in [*selected, clock_pub] if p is not None}.values():
                publisher.wait_for_all_acked(Duration(seconds=_ACK_TIMEOUT_S))
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    if echo:
        achieved = stats.achieved_rate
        total = sum(stats.published.values())
        print(f"replayed {total} messages ({', '.join(f'{t} {n}' for t, n in stats.published.items())}) "
              f"in {stats.passes} pass(es): {stats.bag_seconds:.3f} bag s in {stats.wall_seconds:.3f} wall s, "
              f"rate {'-' if achieved is None else f'{achieved:.3g}'} (requested {rate:g}), "
              f"max lag {stats.max_lag_s * 1e3:.1f} ms" + (", interrupted" if stats.interrupted else ""),
              flush=True)
    return stats


def _sleep_until(deadline: float, stop: dict[str, Any]) -> bool:
    """Sleep until the monotonic `deadline` in slices; False if stopped first."""
    while stop["signal"] is None:
        left = deadline - time.monotonic()
        if left <= 0:
            return True
        time.sleep(min(left, _SLICE_S))
    return False


def _wait_for_subscribers(publishers: dict[str, Any], count: int, timeout: float, stop: dict[str, Any],
                          echo: bool) -> None:
    """Until every publisher has `count` subscribers; TimeoutError naming the short ones."""
    if echo:
        print(f"waiting for {count} subscriber(s) on {', '.join(publishers)}", flush=True)
    deadline = time.monotonic() + timeout
    while stop["signal"] is None:
        short = {t: p.get_subscription_count() for t, p in publishers.items()}
        short = {t: n for t, n in short.items() if n < count}
        if not short:
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {count} subscriber(s): "
                               + ", ".join(f"{t} has {n}" for t, n in short.items()))
        time.sleep(0.02)


# ------------------------------------------------------------------------------------ command line
def _positive(kind: type, what: str):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
        if not (value > 0 and math.isfinite(value)):
            raise argparse.ArgumentTypeError(f"{what} must be > 0, got {text}")
        return value
    return parse


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _parser(prog: str) -> argparse.ArgumentParser:
    from ehb_hil.bag.score import OneLineParser

    p = OneLineParser(prog=prog, description="Republish a bag's topics (raw CDR, reliable QoS) with their "
                      "recorded timing. Exit status 0 done or interrupted, 1 no subscribers in time, 2 bad input.")
    p.add_argument("bag", help="bag directory (metadata.yaml + .mcap)")
    p.add_argument("--rate", type=_positive(float, "--rate"), default=1.0,
                   help="replay speed, bag seconds per wall second (default 1)")
    p.add_argument("--clock", action="store_true",
                   help="publish /clock stamped with the replayed /ehb/truth sample time (the bag's /clock is skipped)")
    p.add_argument("--clock-rate", type=_positive(float, "--clock-rate"), default=1000.0, metavar="HZ",
                   help="clock messages per second of sample time (default 1000)")
    p.add_argument("--topics", nargs="+", metavar="T", help="replay only these topics (default: all)")
    p.add_argument("--loop", action="store_true", help="start over at the end until interrupted")
    p.add_argument("--wait-subscribers", type=_non_negative_int, default=0, metavar="N",
                   help="wait until each replayed topic has N subscribers before starting (default 0: no wait)")
    p.add_argument("--wait-timeout", type=_positive(float, "--wait-timeout"), default=10.0, metavar="S",
                   help="longest wait for the subscribers, s (default 10)")
    p.add_argument("--qos-depth", type=_positive(int, "--qos-depth"), default=1000, metavar="N",
                   help="history depth of the reliable publishers (default 1000)")
    return p


def main(argv: Sequence[str] | None = None, *, prog: str = "ehb-hil replay") -> int:
    """``ehb-hil replay BAG [--rate R] [--clock] [--clock-rate HZ] [--topics T ...] [--loop]
    [--wait-subscribers N] [--wait-timeout S] [--qos-depth N]``.

    Returns
    -------
    int
        0 when the replay ended or was interrupted (SIGINT/SIGTERM), 1 if the subscribers did not
        appear in time, 2 for bad input (one line on stderr).
    """
    from ehb_hil.bag.score import parse_or_exit

    args = parse_or_exit(_parser(prog), argv)
    if isinstance(args, int):
        return args
    try:
        bag = load_bag(args.bag)
        topics = select_topics(bag, args.topics, clock=args.clock)
        for topic in topics:
            message_class(bag.types[topic])
    except BagError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    stop: dict[str, Any] = {"signal": None}

    def request_stop(signum: int, _frame: Any) -> None:
        stop["signal"] = signum

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        replay(bag, topics, rate=args.rate, clock=args.clock, clock_rate=args.clock_rate, loop=args.loop,
               wait_subscribers=args.wait_subscribers, wait_timeout=args.wait_timeout,
               qos_depth=args.qos_depth, stop=stop)
    except TimeoutError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
