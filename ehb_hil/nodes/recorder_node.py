"""The ``recorder`` node: every rig topic into a Jazzy rosbag2 (MCAP) bag, exact CDR bytes, crash tolerant.

ROS parameters (its own, not in the schema):

``output`` (string, required)
    Bag directory to create; an existing one is refused unless ``force``.
``topics`` (string array)
    Topics to record; default :data:`ehb_hil.bag.DEFAULT_TOPICS`. Any other ``/ehb/**`` topic that
    appears in the graph is added (the graph is checked every second).
``force`` (bool, default false)
    Replace an existing ``output``.
``test_name``, ``clock_mode`` (string)
    Run metadata stored in ``run.yaml`` and the MCAP metadata.
``flush_period`` (double, s, default 0.2)
    Longest wall time between flushes of the MCAP file.

Subscriptions are ``raw=True`` (the exact wire bytes are stored), reliable, volatile, keep-last
10,000 deep so that lockstep bursts are queued by the middleware rather than lost. Their queues are
taken every :data:`POLL_PERIOD` (5 ms) rather than dispatched message by message by the executor (at
7 messages per lockstep step the dispatch cost more than the writing). The log time is the receive
time (the middleware's reception timestamp, wall clock, ns since the epoch: rosbag2's convention);
each message's header keeps its sample time. SIGINT/SIGTERM close the bag cleanly (``metadata.yaml``,
``run.yaml``, MCAP summary) and print the per-topic counts; after a SIGKILL, ``ehb-hil bag repair``
rebuilds the bag.

What a SIGKILL can lose
    Only what is not yet on disk: the messages received since the last flush and those still queued
    in the middleware. The file is flushed whenever a topic's latest message taken is
    :data:`~ehb_hil.nodes.logic.recorder.PROGRESS_QUANTUM` of sample time past the last flush (or
    ``flush_period`` of wall time has passed). After each flush the recorder publishes, on ``/recorder/written``
    (sensor_msgs/JointState: ``name`` the recorded topics, ``position`` the header stamp of each
    one's latest message on disk in s, -1 for none yet; ``header.stamp`` that of ``/ehb/truth``).
    A lockstep plant with ``wait_for_recorder`` paces itself on it (docs/bags.md): a SIGKILL
    loses at most ``recorder_max_lead`` (0.25 s) of sample time of any per-sample topic. In realtime
    the rig cannot wait: the backlog (messages received but not on disk, and the age of the oldest)
    is published on ``/diagnostics`` (``ehb_hil/recorder``, WARN above
    :data:`~ehb_hil.nodes.logic.recorder.BACKLOG_WARN` s), logged as a warning, and its maximum kept
    in ``run.yaml``. The bookkeeping is
    :class:`ehb_hil.nodes.logic.recorder.RecorderLogic`'s, which this node class inherits.
"""

from __future__ import annotations

import json
import time
from typing import Any, Iterator, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from ehb_hil.bag import BagError, DEFAULT_TOPICS, DISCOVERED_PREFIX, TRUTH_TOPIC
from ehb_hil.bag.run_info import git_revision, write_run_yaml
from ehb_hil.bag.writer import BagWriter, TopicRecord, dump_offered_qos, qos_profile_dict
from ehb_hil.nodes.common import (RIG_QOS, TOPIC_DIAGNOSTICS, TOPIC_RECORDER_WRITTEN, StartupError,
                                  diagnostic_status, message_class, run_node, stamp_from_ns)
from ehb_hil.nodes.logic.recorder import Polled, RecorderLogic
from ehb_hil.topics import RECORDER_NODE, TOPIC_FAULTS
from ehb_hil.wire import header_stamp_ns

__all__ = ["RecorderNode", "RECORDER_QOS", "KNOWN_TYPES", "main"]

#: Reliable like the rig, but deep: the middleware queues a burst while the callbacks catch up.
RECORDER_QOS = QoSProfile(history=RIG_QOS.history, depth=10_000, reliability=RIG_QOS.reliability,
                          durability=RIG_QOS.durability)
#: Types of the README's topics: these are subscribed at once, before their publishers exist.
KNOWN_TYPES: dict[str, str] = {
    "/ehb/reference": "trajectory_msgs/msg/JointTrajectory",
    "/ehb/sensors/hall": "sensor_msgs/msg/JointState",
    "/ehb/sensors/push_rod": "sensor_msgs/msg/JointState",
    "/ehb/command": "sensor_msgs/msg/JointState",
    "/ehb/truth": "sensor_msgs/msg/JointState",
    "/ehb/controller/state": "sensor_msgs/msg/JointState",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/clock": "rosgraph_msgs/msg/Clock",
    TOPIC_FAULTS: "diagnostic_msgs/msg/DiagnosticArray",
}
DISCOVERY_PERIOD = 1.0  # s
PARAMETER_POLL_PERIOD = 0.1  # s, until every rig node's parameters are captured
PARAMETER_RETRY = 1.0  # s without an answer before a parameter request is sent again
#: How often the recorded topics' queues are taken (s of wall time); they hold 10,000 messages each.
POLL_PERIOD = 0.005
#: Messages one poll takes at most: an unbounded poll of queues filling faster than it writes would
#: never hand the executor back (a missed stop signal). 2,000 per 5 ms is 400,000 messages/s.
POLL_LIMIT = 2_000
DIAGNOSTICS_PERIOD = 1.0  # s of wall time
STATUS_NAME = "ehb_hil/recorder"


def _never_called(_data: bytes) -> None:
    """The recorded subscriptions' callback: :meth:`RecorderNode._poll` takes their messages instead."""


RIG_NODES = ("plant", "controller", "reference")  # whose parameters go into the run metadata


class RecorderNode(RecorderLogic, Node):
    """Record topics into a bag (see the module docstring for the parameters).

    Raises
    ------
    StartupError
        ``output`` is missing or exists (without ``force``), or a parameter is bad.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(RECORDER_NODE, **kwargs)
        try:
            output, topics, force, flush_period = self._declare_parameters()
        except (InvalidParameterTypeException, InvalidParameterValueException, ParameterException) as exc:
            raise StartupError("recorder: " + " ".join(str(exc).split())) from None
        if not output:
            raise StartupError("recorder.output: required (the bag directory to create)")
        if not flush_period > 0:
            raise StartupError(f"recorder.flush_period: expected a float > 0 (s), got {flush_period}")
        bad = [t for t in topics if not t.startswith("/")]
        if bad:
            raise StartupError(f"recorder.topics: expected absolute topic names, got {bad}")
        self.requested = list(dict.fromkeys(topics))
        try:
            self.writer = BagWriter(output, force=bool(force), flush_period=float(flush_period),
                                    custom_data={"test_name": self.test_name, "clock_mode": self.clock_mode})
        except BagError as exc:
            raise StartupError(f"recorder.output: {exc}") from None
        self.start_wall = time.time()
        self.git_revision = git_revision()
        self._init_progress()
        self._recorded: dict[str, Any] = {}
        # The full parameter set of each rig node, read from its parameter services once it is up.
        self.node_parameters: dict[str, dict[str, Any]] = {}
        self._parameter_clients: dict[str, Any] = {}
        # node name -> monotonic time of the request: rmw_fastrtps drops a service response when the
        # client's reader is not yet matched at the server ("failed to send response"), so a request
        # unanswered for PARAMETER_RETRY s is asked again.
        self._parameters_pending: dict[str, float] = {}
        self._closed = False
        # Before the subscriptions: a lockstep plant waits for this publisher as for them.
        self._written_pub = self.create_publisher(JointState, TOPIC_RECORDER_WRITTEN, RIG_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, RIG_QOS)
        # /diagnostics last: a publisher that delivered one knows the earlier subscriptions (test_nodes.Probe).
        # /ehb/faults at once, not at the first discovery tick: its start-up message can come sooner.
        order = sorted([*self.requested, *([TOPIC_FAULTS] if TOPIC_FAULTS not in self.requested else [])],
                       key=lambda t: t == "/diagnostics")
        for topic in order:
            if topic in KNOWN_TYPES:
                self._subscribe(topic, KNOWN_TYPES[topic])
        self._write_run_yaml("recording")
        self._discover()
        self.create_timer(DISCOVERY_PERIOD, self._discover)
        # The rig nodes' parameters are asked for as soon as their services appear (a lockstep test can
        # be over within a second, before the next discovery tick); the timer stops once all are in.
        self._parameter_timer = self.create_timer(PARAMETER_POLL_PERIOD, self._poll_parameters)
        self.create_timer(POLL_PERIOD, self._poll)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics, clock=steady)
        self.get_logger().info(f"recording {len(self._recorded)} topic(s) to {self.writer.path}")

    def _declare_parameters(self) -> tuple[str, list[str], bool, float]:
        """Declare the recorder's own parameters; returns (output, topics, force, flush_period in s)."""
        string = ParameterDescriptor(type=ParameterType.PARAMETER_STRING)
        output = self.declare_parameter("output", "", string).value
        topics = self.declare_parameter(
            "topics", list(DEFAULT_TOPICS),
            ParameterDescriptor(type=ParameterType.PARAMETER_STRING_ARRAY)).value
        force = self.declare_parameter("force", False, ParameterDescriptor(type=ParameterType.PARAMETER_BOOL)).value
        self.test_name = str(self.declare_parameter("test_name", "", string).value)
        self.clock_mode = str(self.declare_parameter("clock_mode", "lockstep", string).value)
        flush_period = self.declare_parameter(  # an int (-p flush_period:=1) is fine too
            "flush_period", 0.2, ParameterDescriptor(dynamic_typing=True)).value
        if isinstance(flush_period, bool) or not isinstance(flush_period, (int, float)):
            raise StartupError(f"recorder.flush_period: expected a float > 0 (s), got {flush_period!r}")
        return str(output), list(topics), bool(force), float(flush_period)

    # ----------------------------------------------------------------------- subscriptions
    def _subscribe(self, topic: str, msgtype: str) -> None:
        try:
            msg_class = message_class(msgtype)
            record = self.writer.add_topic(topic, msgtype)
        except (ImportError, AttributeError, ValueError, BagError) as exc:
            self.get_logger().warning(f"cannot record {topic} ({msgtype}): {exc}")
            self._recorded[topic] = None
            return
        subscription = self._recorded[topic] = self.create_subscription(
            msg_class, topic, _never_called, RECORDER_QOS, raw=True,
            event_callbacks=SubscriptionEventCallbacks(
                matched=lambda info: self.get_logger().info(f"{topic}: {info.current_count} publisher(s) matched")))
        entry = Polled(subscription, record, None, self._truth_heads.extend if topic == TRUTH_TOPIC else None)
        # Truth first in each poll: what the rig published before a truth sample is then taken in
        # the same poll or an earlier one, so the written progress never runs ahead of another topic.
        self._polled.insert(0 if topic == TRUTH_TOPIC else len(self._polled), entry)

    @property
    def subscriptions(self) -> Iterator[Any]:
        """The subscriptions the executor dispatches: not the recorded ones, which :meth:`_poll` takes."""
        polled = {entry.subscription for entry in getattr(self, "_polled", ())}
        return (s for s in super().subscriptions if s not in polled)

    def _poll(self, limit: int = POLL_LIMIT) -> int:
        """Write what the middleware queues for the recorded topics (at most ``limit``, shared), flush when due.

        Taking a topic's queue in one go costs a fraction of the executor's per-message dispatch
        (a wake-up of this thread, a Python callback and ~10 attribute lookups per message). The log
        time is the middleware's receive time of each message (``received_timestamp``, ns since the
        epoch), so polling does not delay it.

        Returns
        -------
        int
            Messages taken.
        """
        self._pass_oldest_ns = 0
        taken = 0
        # An even share per topic: a deep backlog of one topic must not hold the others back.
        share = max(1, limit // max(1, len(self._polled)))
        for entry in self._polled:
            taken += self._take(entry, share)
        if self._count_taken(taken):
            self._flush()
        return taken

    def _flush(self) -> None:
        """Put everything taken on disk, then publish what each topic now has on disk."""
        self.writer.flush()
        progress = JointState()
        progress.name, progress.position = self._flushed()
        progress.velocity = progress.effort = [float("nan")] * len(progress.name)
        progress.header.stamp = stamp_from_ns(max(self._written_ns, 0))
        self._written_pub.publish(progress)

    def _publish_diagnostics(self) -> None:
        """/diagnostics ``ehb_hil/recorder``: progress and the largest backlog since the last report."""
        level, text, values = self._status()
        array = DiagnosticArray()
        # The node's own time base: in lockstep the sample time it has written (the rig's clock),
        # in realtime its node clock.
        array.header.stamp = (stamp_from_ns(max(self._written_ns, 0)) if self.clock_mode == "lockstep"
                              else self.get_clock().now().to_msg())
        array.status = [diagnostic_status(STATUS_NAME, level, text, values)]
        try:
            self._diag_pub.publish(array)
        except Exception:  # the context is going away
            pass

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=1.0)

    def _take(self, entry: Polled, limit: int) -> int:
        """Write up to ``limit`` queued messages of one recorded topic; returns how many."""
        subscription = entry.subscription
        handle = subscription.handle
        take, msg_type, write, keep_head = handle.take_message, subscription.msg_type, entry.write, entry.keep_head
        taken = 0
        with handle:
            while taken < limit:
                got = take(msg_type, True)
                if got is None:
                    break
                if write is None:
                    # The first message: the publishers' QoS is known now, and goes into the MCAP
                    # channel, which is registered with it (rosbags matches it with metadata.yaml).
                    self._update_qos(entry.record)
                    write = entry.write = self.writer.message_writer(entry.record)
                data = got[0]
                received = got[1].get("received_timestamp") or time.time_ns()
                if not taken:  # a queue is in order: its first is its oldest
                    self._note_oldest(received, header_stamp_ns(data) if self.clock_mode == "realtime" else None)
                write(data, received)
                if keep_head is not None and len(data) >= 12:
                    keep_head(data[:12])  # encapsulation + header.stamp, decoded by truth_stamps()
                taken += 1
        if taken:
            stamp = header_stamp_ns(data)
            if stamp is not None:
                entry.taken_ns = stamp
        return taken

    def _update_qos(self, record: TopicRecord) -> None:
        """Store the QoS the topic's publishers offer (as rosbag2 does), once they are known."""
        try:
            infos = self.get_publishers_info_by_topic(record.name)
        except Exception:  # a graph query during shutdown
            return
        if infos:
            record.offered_qos = dump_offered_qos([qos_profile_dict(i.qos_profile) for i in infos])

    def _capture_parameters(self) -> None:
        """Ask each rig node that has come up for all its parameters (asynchronously, once)."""
        from rclpy.parameter_client import AsyncParameterClient

        for name in RIG_NODES:
            asked = self._parameters_pending.get(name)
            if name in self.node_parameters or (asked is not None and time.monotonic() - asked < PARAMETER_RETRY):
                continue
            client = self._parameter_clients.setdefault(name, AsyncParameterClient(self, name))
            if not client.services_are_ready():
                continue
            self._parameters_pending[name] = time.monotonic()
            client.list_parameters().add_done_callback(
                lambda future, name=name, client=client: self._on_parameter_names(name, client, future))

    def _on_parameter_names(self, name: str, client: Any, future: Any) -> None:
        names = sorted(future.result().result.names)
        client.get_parameters(names).add_done_callback(
            lambda values, name=name, names=names: self._on_parameter_values(name, names, values))

    def _on_parameter_values(self, name: str, names: list[str], future: Any) -> None:
        from rclpy.parameter import parameter_value_to_python

        values = [parameter_value_to_python(v) for v in future.result().values]
        self.node_parameters[name] = {n: (list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v)
                                      for n, v in zip(names, values)}
        self._parameters_pending.pop(name, None)
        self._write_run_yaml("recording")

    def _poll_parameters(self) -> None:
        if all(name in self.node_parameters for name in RIG_NODES):
            self._parameter_timer.cancel()
            return
        self._capture_parameters()

    def _discover(self) -> None:
        """Subscribe to requested topics of unknown type and to new ``/ehb/**`` topics, once they exist."""
        self._capture_parameters()
        try:
            graph = self.get_topic_names_and_types()
        except Exception:
            return
        for topic, types in graph:
            if topic in self._recorded or not types:
                continue
            if topic in self.requested or topic.startswith(DISCOVERED_PREFIX):
                if len(types) > 1:
                    self.get_logger().warning(f"{topic} has several types {types}: recording {types[0]}")
                self._subscribe(topic, types[0])
                self.get_logger().info(f"recording {topic} ({types[0]}) found in the graph")

    def _drain(self) -> int:
        """Write what the middleware still queues for the subscriptions (the executor no longer runs).

        At most one queue's depth per topic (what was queued at the stop): a publisher still running
        would otherwise keep the drain, and the exit, going.

        Returns
        -------
        int
            Messages taken.
        """
        taken = 0
        for entry in self._polled:
            try:
                taken += self._take(entry, RECORDER_QOS.depth)
            except Exception as exc:  # the context is going away: keep what was written
                self.get_logger().warning(f"draining {entry.record.name} at close: {exc}")
        return taken

    # ----------------------------------------------------------------------- end
    def _write_run_yaml(self, status: str) -> dict[str, Any]:
        meta = self.run_metadata(status)
        write_run_yaml(self.writer.path, meta)
        return meta

    def close(self) -> None:
        """Finish the bag (called by :func:`run_node` on SIGINT/SIGTERM) and print the counts."""
        if self._closed:
            return
        self._closed = True
        drained = self._drain()
        if drained:
            self.get_logger().info(f"{drained} queued message(s) written at close")
        for record in self.writer.topics.values():
            if not record.offered_qos:
                self._update_qos(record)
        meta = self.run_metadata("complete")
        # MCAP metadata values are strings: JSON for the non-string ones.
        mcap_meta = {"ehb_hil_run": {k: v if isinstance(v, str) else json.dumps(v) for k, v in meta.items()}}
        try:
            self.writer.close(metadata=mcap_meta)
        except BagError as exc:
            self.get_logger().error(str(exc))
        self._write_run_yaml("complete")
        drops = meta["truth_drops"]
        counts = ", ".join(f"{t} {n}" for t, n in meta["message_counts"].items())
        summary = (f"bag {self.writer.path} closed: {sum(meta['message_counts'].values())} messages ({counts}); "
                   f"{TRUTH_TOPIC}: {drops['gaps']} gap(s), {drops['missing']} missing")
        self.get_logger().info(summary)
        print(summary, flush=True)


def main(args: Sequence[str] | None = None) -> int:
    """``ehb-hil recorder --ros-args -p output:=BAG [-p force:=true] ...``; exit status 2 for a bad parameter."""
    return run_node(RecorderNode, args, prog="recorder")


if __name__ == "__main__":
    raise SystemExit(main())
