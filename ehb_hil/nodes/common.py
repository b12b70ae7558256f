"""What every ehb_hil node shares: topic names, QoS, message builders, parameters, the main loop.

Topics carry SI units (REP 103) and every message is stamped with its sample time. Every float array
of a published message is filled (NaN where a value is not measured): rclpy serialises an empty
float64 sequence with 4 junk bytes that strict bag readers reject (docs/development.md#pitfalls-of-rclpy-on-jazzy).
"""

from __future__ import annotations

import gc
import importlib
import math
import sys
import time
from array import array
from typing import Any, Callable, Iterable, Mapping, Sequence

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from ehb_hil.errors import EXIT_USAGE, EhbHilError
from ehb_hil.bag import BagError
from ehb_hil.params import SCHEMA, ParamError, validate
from ehb_hil.topics import (TOPIC_CLOCK, TOPIC_COMMAND, TOPIC_CONTROLLER_STATE, TOPIC_DIAGNOSTICS, TOPIC_HALL,
                            TOPIC_PUSH_ROD, TOPIC_RECORDER_WRITTEN, TOPIC_REFERENCE, TOPIC_TRUTH)
from ehb_hil.wire import CdrTemplate, ns_from_seconds, sentinel_double, sentinel_stamp

__all__ = [
    "TOPIC_REFERENCE", "TOPIC_HALL", "TOPIC_PUSH_ROD", "TOPIC_COMMAND", "TOPIC_TRUTH", "TOPIC_CONTROLLER_STATE",
    "TOPIC_DIAGNOSTICS", "TOPIC_CLOCK", "RIG_QOS", "NAN",
    "stamp_from_ns", "stamp_to_ns", "ns_from_seconds", "joint_state", "diagnostic_status",
    "declare_schema_parameters", "run_node", "run_nodes", "StartupError", "RawPublisher", "TOPIC_RECORDER_WRITTEN",
    "cdr_template", "joint_state_template", "node_clock_reader", "message_class",
]


# Reliable, and deep enough that no sample is lost to a subscriber that falls behind for a while: a
# reliable KEEP_LAST writer drops its oldest unacknowledged sample when its history is full, and a
# recorder starved of CPU (several campaigns on 2 cores) lagged 800 samples behind; 10 s at 1 kHz.
RIG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
NAN = float("nan")


class StartupError(EhbHilError):
    """A node cannot start (bad parameter or configuration); reported as one line, exit status 2."""


# --------------------------------------------------------------------------- time and messages
def stamp_from_ns(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_to_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class RawPublisher:
    """A publisher of serialised messages (bytes) for the per-sample hot paths.

    ``publish(data)`` is the rcl publisher's own ``publish_raw``, bound once: rclpy's
    ``Publisher.publish`` adds a context manager on the handle and two type checks per call. The
    nodes are single-threaded and destroy their publishers only after spinning, so nothing can
    destroy the handle during a publish. Anything else (``get_subscription_count``, ...) is the
    rclpy publisher's.

    Parameters
    ----------
    publisher : rclpy.publisher.Publisher
        The publisher to wrap.
    """

    __slots__ = ("publisher", "publish")

    def __init__(self, publisher: Any) -> None:
        self.publisher = publisher
        self.publish: Callable[[bytes], None] = publisher.handle.publish_raw

    def __getattr__(self, name: str) -> Any:
        return getattr(self.publisher, name)


def joint_state(stamp: Time, names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float] | None = None, effort: Sequence[float] | None = None) -> JointState:
    """A JointState with all three arrays filled (NaN where not given)."""
    n = len(names)
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity] if velocity is not None else [NAN] * n
    msg.effort = [float(v) for v in effort] if effort is not None else [NAN] * n
    return msg


def cdr_template(msg: Any, stamps: Sequence[Any] = (), slots: Sequence[tuple[array, int]] = ()) -> CdrTemplate:
    """``msg`` serialised once by rclpy, as a :class:`~ehb_hil.wire.CdrTemplate` patching its stamps and values.

    Parameters
    ----------
    msg : ROS message
        The message, complete except for the patched fields (names, other arrays filled).
    stamps : sequence of builtin_interfaces Time or Duration
        The stamp-like fields of ``msg`` (objects reachable from it) to patch, in index order.
    slots : sequence of (array.array, int)
        The float64 elements of ``msg`` to patch (its array and the index), in slot order.

    Notes
    -----
    The patched fields start at 0 s and NaN, in the template and in ``msg``.
    """
    for i, stamp in enumerate(stamps):
        stamp.sec, stamp.nanosec = sentinel_stamp(i)
    for i, (values, index) in enumerate(slots):
        values[index] = sentinel_double(i)
    data = serialize_message(msg)
    template = CdrTemplate(data, len(stamps), len(slots), padding=_cdr_padding(msg, len(data) - 4))
    for stamp in stamps:
        stamp.sec = stamp.nanosec = 0
    for values, index in slots:
        values[index] = NAN
    return template


def joint_state_template(names: Sequence[str], position: int = 0, velocity: int = 0, effort: int = 0) -> CdrTemplate:
    """A JointState template, every array filled with NaN.

    Its slots: the first ``position`` positions, then the first ``velocity`` velocities and
    ``effort`` efforts.
    """
    msg = joint_state(Time(), names, [NAN] * len(names))
    slots = ([(msg.position, i) for i in range(position)] + [(msg.velocity, i) for i in range(velocity)]
             + [(msg.effort, i) for i in range(effort)])
    return cdr_template(msg, stamps=[msg.header.stamp], slots=slots)


_PRIMITIVE_SIZES = {"boolean": 1, "octet": 1, "char": 1, "uint8": 1, "int8": 1, "uint16": 2, "int16": 2,
                    "uint32": 4, "int32": 4, "float": 4, "uint64": 8, "int64": 8, "double": 8}


def _cdr_padding(msg: Any, body_length: int) -> list[int]:
    """Body offsets of the alignment padding of ``msg`` in classic CDR (as rclpy serialises it).

    rclpy leaves the padding uninitialised (heap garbage), so two runs would publish different bytes
    for the same values; the padding is located by walking ``msg``'s fields in CDR order. Supports
    what the rig's messages use: primitives, strings, nested messages, sequences and arrays of those.
    Raises RuntimeError when the walk does not end at ``body_length`` (e.g. an empty float64
    sequence, which rclpy pads anyway, docs/development.md#pitfalls-of-rclpy-on-jazzy).
    """
    from rosidl_parser.definition import AbstractSequence, AbstractString, Array, BasicType, NamespacedType

    padding: list[int] = []
    pos = 0

    def align(size: int) -> None:
        nonlocal pos
        aligned = -(-pos // size) * size
        padding.extend(range(pos, aligned))
        pos = aligned

    def walk(value: Any, slot_type: Any) -> None:
        nonlocal pos
        if isinstance(slot_type, BasicType):
            size = _PRIMITIVE_SIZES[slot_type.typename]
            align(size)
            pos += size
        elif isinstance(slot_type, AbstractString):
            align(4)
            pos += 4 + len(value.encode()) + 1
        elif isinstance(slot_type, NamespacedType):
            for name, field_type in zip(type(value).get_fields_and_field_types(), type(value).SLOT_TYPES):
                walk(getattr(value, name), field_type)
        elif isinstance(slot_type, (AbstractSequence, Array)):
            if isinstance(slot_type, AbstractSequence):
                align(4)
                pos += 4
            for item in value:
                walk(item, slot_type.value_type)
        else:
            raise RuntimeError(f"unsupported field type {slot_type!r}")

    for name, field_type in zip(type(msg).get_fields_and_field_types(), type(msg).SLOT_TYPES):
        walk(getattr(msg, name), field_type)
    if pos != body_length:
        raise RuntimeError(f"CDR walk of {type(msg).__name__} ends at {pos}, the payload at {body_length}")
    return padding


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


def node_clock_reader(node: Node) -> Callable[[], int]:
    """A function returning the node clock's time in integer ns, for the realtime hot paths.

    Without use_sim_time the node clock (ROS time) is the system clock, which ``time.time_ns``
    reads for a fraction of ``Clock.now()``'s cost (it builds an rclpy Time object); with
    use_sim_time the node clock itself is read.
    """
    if node.get_parameter("use_sim_time").value:
        clock = node.get_clock()
        return lambda: clock.now().nanoseconds
    return time.time_ns


_LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR,
           "STALE": DiagnosticStatus.STALE}


def diagnostic_status(name: str, level: str, message: str, values: Mapping[str, Any],
                      hardware_id: str = "ehb_hil") -> DiagnosticStatus:
    """One node's health: level OK/WARN/ERROR/STALE, a message, and key/value figures."""
    status = DiagnosticStatus()
    status.level = _LEVELS[level]
    status.name = name
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=k, value=_format_value(v)) for k, v in values.items()]
    return status


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return str(value)


# --------------------------------------------------------------------------- parameters
def declare_schema_parameters(node: Node, schema_node: str, *, settable: Iterable[str] = (),
                              on_change: Callable[[str, Any], None] | None = None) -> dict[str, Any]:
    """Declare every parameter of ``SCHEMA[schema_node]`` on ``node`` and validate it on set.

    Values from ``--params-file`` and ``-p`` are validated (and converted, e.g. an int given for a
    float) by the same schema the offline runner uses; a bad one raises :class:`StartupError` with
    the schema's one-line message. After start-up only the names in ``settable`` may change; each
    accepted change is passed to ``on_change(name, value)``.

    Returns
    -------
    dict
        name -> validated value.
    """
    specs = SCHEMA[schema_node]
    settable = frozenset(settable)
    values: dict[str, Any] = {}
    state = {"started": False}

    def check(params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name not in specs:
                continue  # rclpy's own (use_sim_time, ...)
            if state["started"] and p.name not in settable:
                return SetParametersResult(successful=False,
                                           reason=f"{schema_node}.{p.name} cannot change while the node runs")
            try:
                validate(schema_node, p.name, p.value)
            except ParamError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def apply(params: list[Parameter]) -> None:
        for p in params:
            if p.name in specs:
                values[p.name] = validate(schema_node, p.name, p.value)
                if state["started"] and on_change is not None:
                    on_change(p.name, values[p.name])

    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(apply)
    for name, spec in specs.items():
        descriptor = ParameterDescriptor(
            name=name, description=spec.description, additional_constraints=spec.constraint,
            # The schema converts and checks types itself (an int for a float is fine, as offline).
            dynamic_typing=True)
        try:
            value = node.declare_parameter(name, spec.default, descriptor).value
        except InvalidParameterValueException as exc:
            raise StartupError(_reason(exc, name)) from None
        except (InvalidParameterTypeException, ParameterException) as exc:
            raise StartupError(f"{schema_node}.{name}: {exc}") from None
        try:
            values[name] = validate(schema_node, name, value)
        except ParamError as exc:
            raise StartupError(str(exc)) from None
    state["started"] = True
    return values


def _reason(exc: InvalidParameterValueException, name: str) -> str:
    """The schema's message out of rclpy's wrapping ("... Reason: <ours>: <name>")."""
    text = str(exc)
    marker = "Reason: "
    if marker in text:
        text = text[text.index(marker) + len(marker):]
    return text.removesuffix(f": {name}")


# --------------------------------------------------------------------------- main
def run_node(factory: Callable[[], Node], args: Sequence[str] | None, prog: str) -> int:
    """Create the node, spin it on an EventsExecutor until SIGINT/SIGTERM, then shut down cleanly.

    One node of :func:`run_nodes` (see there).
    """
    return run_nodes([factory], args, prog)


def run_nodes(factories: Sequence[Callable[[], Node]], args: Sequence[str] | None, prog: str) -> int:
    """Create the nodes in order, spin them on one EventsExecutor until SIGINT/SIGTERM, then shut down cleanly.

    rclpy's own signal handling shuts the context down from its handler thread, after which
    ``EventsExecutor.spin()`` (rclpy 7.1.6) neither returns nor idles, and a publish in flight
    raises. So the signals only set a flag here; the executor spins in short slices until it is set,
    and each node's ``close()`` (final summary; the recorder's drain and bag close) runs while the
    context is still valid, in the reverse order of ``factories`` (a recorder created first closes
    last, when the others have published everything). A :class:`StartupError` or
    :class:`ParamError` ends with one line on stderr and exit status 2 (the nodes created before are
    destroyed).

    A slice is ``spin_until_future_complete`` on a future that never completes, i.e. every event
    of 0.1 s in one call into the executor: ``spin_once`` returns after each single event, and its
    Python loop around it (the call, ``context.ok()`` with its lock) cost several µs per message,
    at up to 7 messages per lockstep step. The flag is set by the Python signal handler, which
    runs in a callback or when the slice ends, so a signal is noticed within 0.1 s as before.
    """
    import signal

    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.task import Future

    stop: dict[str, Any] = {"signal": None, "slice": None}

    def request_stop(signum, _frame):
        stop["signal"] = signum
        # End the current slice now: a self-sustaining lockstep (a composed rig at full speed) never
        # leaves the executor idle, and the slice's timeout alone would not end it.
        current = stop["slice"]
        if current is not None and not current.done():
            current.set_result(None)

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    context = rclpy.get_default_context()
    nodes: list[Node] = []
    try:
        try:
            for factory in factories:
                nodes.append(factory())
        except (StartupError, ParamError) as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        executor = EventsExecutor()
        for node in nodes:
            executor.add_node(node)
        # Everything built so far (rclpy, numpy, the nodes) lives as long as the process: out of the
        # cyclic collector's reach, a collection scans only what the run allocates. It cut the CPU
        # per lockstep step by 10-15 % and takes the long pauses of full collections out of a
        # realtime loop.
        gc.collect()
        gc.freeze()
        while stop["signal"] is None and context.ok():
            try:
                # A new future each slice: rclpy 7.1 never removes the done callback it adds.
                stop["slice"] = Future()
                executor.spin_until_future_complete(stop["slice"], timeout_sec=0.1)
            except (KeyboardInterrupt, ExternalShutdownException):
                break
        return 0
    finally:
        for node in reversed(nodes):
            close = getattr(node, "close", None)
            if close is not None:
                close()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
