"""Scoring listener: score a run live from the topics, as ``ehb-hil score`` scores its bag.

The node subscribes (raw CDR, reliable) to ``/ehb/truth``, ``/ehb/reference``,
``/ehb/sensors/push_rod`` and ``/ehb/command`` and keeps every message's bytes. When the run ends
(no message for ``idle_timeout`` s after the first one, or ``expected_truth`` truth samples
received) it builds the :class:`~ehb_hil.bag.reader.RunData` that
:func:`~ehb_hil.bag.reader.read_run` would build from a bag of those messages (same decoders,
same alignment on the truth stamps), calls :func:`~ehb_hil.bag.score.score_run`, prints the score
as one JSON line on stdout, writes it to ``output`` if given, and exits (status 0; 1 if the
messages cannot be scored). Parameters: ``output`` (path, '' = stdout only), ``idle_timeout`` (s),
``expected_truth`` (samples, 0 = idle only), ``push_rod_lead`` (m) and ``profile_start`` (s)
(NaN = the scorer's defaults, as for a bag without ``run.yaml``), ``test_name``.

``ehb-hil``-style command line: ``python -m ehb_hil.nodes.score_listener --ros-args -p output:=FILE``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ehb_hil.bag import BagError
from ehb_hil.nodes.common import (RIG_QOS, TOPIC_COMMAND, TOPIC_PUSH_ROD, TOPIC_REFERENCE, TOPIC_TRUTH,
                                  StartupError, run_node)

__all__ = ["SCORED_TOPICS", "ScoreListener", "run_data_from_raw", "main"]

#: Topic -> message class the listener subscribes to.
SCORED_TOPICS: dict[str, type] = {TOPIC_TRUTH: JointState, TOPIC_REFERENCE: JointTrajectory,
                                  TOPIC_PUSH_ROD: JointState, TOPIC_COMMAND: JointState}
#: Subscriber history (messages): deep enough for a whole short run replayed fast.
LISTENER_DEPTH = 10_000


def run_data_from_raw(by_topic: Mapping[str, Sequence[bytes]], *, path: str | Path = "live",
                      meta: Mapping[str, Any] | None = None):
    """The :class:`~ehb_hil.bag.reader.RunData` that ``read_run`` builds from these messages."""
    from ehb_hil.bag.reader import run_data_from_messages

    return run_data_from_messages({t: list(m) for t, m in by_topic.items()}, path=path, meta=dict(meta or {}))


class ScoreListener(Node):
    """Collects the scored topics and scores the run when it ends (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__("score_listener")
        self.output = str(self.declare_parameter("output", "").value)
        self.idle_timeout = float(self.declare_parameter("idle_timeout", 1.0).value)
        self.expected_truth = int(self.declare_parameter("expected_truth", 0).value)
        lead = float(self.declare_parameter("push_rod_lead", math.nan).value)
        start = float(self.declare_parameter("profile_start", math.nan).value)
        test_name = str(self.declare_parameter("test_name", "live").value)
        if not (self.idle_timeout > 0 and math.isfinite(self.idle_timeout)):
            raise StartupError(f"score_listener.idle_timeout: expected a float > 0 (s), got {self.idle_timeout}")
        if self.expected_truth < 0:
            raise StartupError(f"score_listener.expected_truth: expected an int >= 0, got {self.expected_truth}")
        self.meta: dict[str, Any] = {"test_name": test_name}
        if math.isfinite(lead):
            self.meta["push_rod_lead"] = lead
        if math.isfinite(start):
            self.meta["profile_start"] = start
        self.messages: dict[str, list[bytes]] = {t: [] for t in SCORED_TOPICS}
        self.last_receipt: float | None = None
        self.done = False
        self.exit_code = 0
        qos = QoSProfile(history=RIG_QOS.history, depth=LISTENER_DEPTH, reliability=RIG_QOS.reliability,
                         durability=RIG_QOS.durability)
        for topic, msg_type in SCORED_TOPICS.items():
            self.create_subscription(msg_type, topic, self._receiver(topic), qos, raw=True)
        self.create_timer(0.1, self._check_end)
        self.get_logger().info(f"listening on {', '.join(SCORED_TOPICS)}")

    def _receiver(self, topic: str):
        box = self.messages[topic]

        def receive(data: bytes) -> None:
            box.append(data)
            self.last_receipt = time.monotonic()
            if (self.expected_truth and topic == TOPIC_TRUTH and len(box) >= self.expected_truth
                    and not self.done):
                self._finish("count reached")
        return receive

    def _check_end(self) -> None:
        if self.done or self.last_receipt is None:
            return
        if time.monotonic() - self.last_receipt >= self.idle_timeout:
            self._finish(f"no message for {self.idle_timeout:g} s")

    def _finish(self, why: str) -> None:
        """Score what was received, report it and end the node (SIGINT to itself, see run_node)."""
        from ehb_hil.bag.score import _json_default, score_run

        self.done = True
        counts = {t: len(m) for t, m in self.messages.items()}
        try:
            score = score_run(run_data_from_raw(self.messages, path="live", meta=self.meta))
            result: dict[str, Any] = {"counts": counts, "score": score}
        except BagError as exc:
            self.get_logger().error(str(exc))
            result = {"counts": counts, "error": str(exc)}
            self.exit_code = 1
        text = json.dumps(result, allow_nan=True, default=_json_default)
        if self.output:
            tmp = Path(self.output + ".tmp")
            tmp.write_text(text)
            os.replace(tmp, self.output)
        print(text, flush=True)
        self.get_logger().info(f"scored after {why}: {counts}")
        signal.raise_signal(signal.SIGINT)


def main(args: Sequence[str] | None = None) -> int:
    """``python -m ehb_hil.nodes.score_listener --ros-args -p output:=FILE ...``; 2 for a bad parameter."""
    holder: dict[str, ScoreListener] = {}

    def factory() -> ScoreListener:
        holder["node"] = ScoreListener()
        return holder["node"]

    code = run_node(factory, args, prog="score_listener")
    node = holder.get("node")
    return code if code or node is None else node.exit_code


if __name__ == "__main__":
    raise SystemExit(main())
