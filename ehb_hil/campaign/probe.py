"""A probe node in the orchestrating process: it hears some of the rig's topics, with receipt times.

The campaign watches each test through one (``/diagnostics``, and ``/clock`` when faults are timed in
simulated time); the benchmarks collect ``/ehb/truth`` and ``/diagnostics`` with it. Subscriptions are
raw by default (the exact wire bytes, a few µs per message) and use the rig's QoS with a history
deep enough that a process short of CPU loses nothing (Fast DDS fills it from its own threads).

Each topic's messages are either kept, ``probe.messages[topic]`` = [(receipt time, message)], or
handed to a callback ``callback(receipt time, message)`` (:class:`ProbeTopic`). Receipt times are
``time.monotonic()``.

This module imports rclpy: import it where a ROS context is about to be used (the runner does so
inside :class:`~ehb_hil.campaign.runner._TestRun`), not at the top of a planning module.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Union

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile

from ehb_hil.nodes.common import RIG_QOS

__all__ = ["Probe", "ProbeTopic", "subscription_qos"]

#: Wall time of one spin_once at most (s): the longest a deadline can be overrun by.
_SPIN_STEP = 0.05


@dataclass(frozen=True)
class ProbeTopic:
    """How the probe hears one topic.

    Attributes
    ----------
    msg_type : type
        The message class (e.g. ``diagnostic_msgs.msg.DiagnosticArray``).
    raw : bool
        Subscribe raw: the messages are the serialised bytes (rclpy deserialises otherwise).
    depth : int
        History depth of the subscription (the rig's QoS otherwise); 1 where only the latest counts.
    callback : callable, optional
        ``callback(receipt time, message)`` for each message instead of keeping them.
    """

    msg_type: type
    raw: bool = True
    depth: int = RIG_QOS.depth
    callback: Callable[[float, Any], None] | None = None


def subscription_qos(depth: int) -> QoSProfile:
    """The rig's QoS with a history of ``depth`` messages."""
    return QoSProfile(history=RIG_QOS.history, depth=depth, reliability=RIG_QOS.reliability,
                      durability=RIG_QOS.durability)


class Probe:
    """A node of this process with subscriptions to ``topics`` and its own executor.

    Parameters
    ----------
    context : rclpy.context.Context
        From :func:`ehb_hil.campaign.processes.probe_context` (its own, on the rig's domain).
    name : str
        The node's name.
    topics : mapping
        Topic -> message type (a raw subscription whose messages are kept) or :class:`ProbeTopic`;
        subscribed in this order.
    executor : str
        ``"single"`` (rclpy's SingleThreadedExecutor) or ``"events"`` (the EventsExecutor of the rig's
        nodes: less overhead per message).
    rosout : bool
        Whether the node publishes its log on /rosout.
    publishers : mapping
        Topic -> message type: a publisher each (``publisher_qos``), made before the subscriptions.

    Attributes
    ----------
    node : rclpy.node.Node
    executor : rclpy executor
    messages : dict
        Topic -> [(receipt time, message or bytes)] of each topic without a callback, in receipt order.
    publishers : dict
        Topic -> publisher.
    """

    def __init__(self, context: Any, name: str, topics: Mapping[str, Union[type, ProbeTopic]], *,
                 executor: str = "single", rosout: bool = False, publishers: Mapping[str, type] = {},
                 publisher_qos: QoSProfile = RIG_QOS) -> None:
        if executor not in ("single", "events"):
            raise ValueError(f"Probe: executor must be 'single' or 'events', got {executor!r}")
        self.node = rclpy.create_node(name, context=context, start_parameter_services=False, enable_rosout=rosout)
        self.messages: dict[str, list[tuple[float, Any]]] = {}
        self._closed = False
        # Before the subscriptions, and all before the executor: rclpy 7.1.6's EventsExecutor hands a
        # raw subscription made after add_node() bytes whose tail is not the message's.
        self.publishers = {topic: self.node.create_publisher(msg_type, topic, publisher_qos)
                           for topic, msg_type in publishers.items()}
        for topic, spec in topics.items():
            self.hear(topic, spec if isinstance(spec, ProbeTopic) else ProbeTopic(spec))
        self.executor = (EventsExecutor(context=context) if executor == "events"
                         else SingleThreadedExecutor(context=context))
        self.executor.add_node(self.node)

    def hear(self, topic: str, spec: ProbeTopic) -> None:
        """Hear one more topic (also after the executor spins: it picks the subscription up)."""
        if spec.callback is None:
            box = self.messages.setdefault(topic, [])

            def keep(message: Any, box: list = box) -> None:
                box.append((time.monotonic(), message))

            on_message = keep
        else:
            def forward(message: Any, callback: Callable[[float, Any], None] = spec.callback) -> None:
                callback(time.monotonic(), message)

            on_message = forward
        self.node.create_subscription(spec.msg_type, topic, on_message, subscription_qos(spec.depth), raw=spec.raw)

    def spin(self, seconds: float, *, poll: float = _SPIN_STEP) -> None:
        """Handle the callbacks that come within the next ``seconds`` of wall time (at least one
        ``spin_once``, each waiting at most ``poll`` s)."""
        end = time.monotonic() + seconds
        # spin(0) still waits up to ``poll`` for one callback: a wait loop that checks after every
        # message must not turn into a busy loop.
        self.executor.spin_once(timeout_sec=min(seconds, poll) if seconds > 0.0 else poll)
        while (left := end - time.monotonic()) > 0.0:
            self.executor.spin_once(timeout_sec=min(left, poll))

    def spin_until(self, condition: Callable[[], bool], timeout: float, *, every: float = 0.02,
                   poll: float = _SPIN_STEP, check: Callable[[], None] | None = None) -> bool:
        """Spin until ``condition()`` holds (checked every ``every`` s of spinning); False after ``timeout`` s.

        ``check()`` is called before each spin: it may raise (e.g. when a node process has exited).
        ``poll`` is the longest wait of one ``spin_once`` (:meth:`spin`).
        """
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                return False
            if check is not None:
                check()
            self.spin(every, poll=poll)
        return True

    def close(self) -> None:
        """Shut the executor down and destroy the node (once; later calls do nothing)."""
        if self._closed:
            return
        self._closed = True
        self.executor.shutdown()
        self.node.destroy_node()

    def __enter__(self) -> Probe:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
