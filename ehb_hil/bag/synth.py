"""A bag from an offline run: what a lockstep run of the rig's nodes records, without ROS.

:func:`write_run_bag` turns a :class:`~ehb_hil.core.offline.RunRecord` into a Jazzy rosbag2 bag
(metadata.yaml version 8, one MCAP file) with the README's topics: ``/ehb/truth``,
``/ehb/sensors/hall``, ``/ehb/sensors/push_rod``, ``/ehb/command``, ``/ehb/reference``,
``/ehb/controller/state`` and (optionally) ``/diagnostics``. Header stamps and log times are the
sample time; every float array is filled (NaN where a value is not measured); values are SI units.
The bag's ``run.yaml`` sidecar records the test name, profile start, push-rod lead and, if given,
the parameters. Used by the scoring tests and to score offline runs with the bag tools.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ehb_hil.bag import RUN_METADATA_FILE, BagError
from ehb_hil.core.offline import RunRecord

__all__ = ["TOPIC_TYPES", "write_run_bag"]

#: Topic -> ROS message type of the bags :func:`write_run_bag` writes (README topics table).
TOPIC_TYPES: dict[str, str] = {
    "/ehb/truth": "sensor_msgs/msg/JointState",
    "/ehb/sensors/hall": "sensor_msgs/msg/JointState",
    "/ehb/sensors/push_rod": "sensor_msgs/msg/JointState",
    "/ehb/command": "sensor_msgs/msg/JointState",
    "/ehb/reference": "trajectory_msgs/msg/JointTrajectory",
    "/ehb/controller/state": "sensor_msgs/msg/JointState",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}

_NAN = math.nan
_STATE_NAMES = ("x1_hat", "x2_hat", "x3_hat", "x4_hat")


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def write_run_bag(
    record: RunRecord,
    path: str | Path,
    *,
    test_name: str = "offline",
    push_rod_lead: float = 0.005,
    duty: np.ndarray | None = None,
    config: Mapping[str, Any] | None = None,
    diagnostics: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path:
    """Write the bag a lockstep run of the nodes would record for `record`.

    Parameters
    ----------
    record : RunRecord
        The offline run (one row per control instant, SI units).
    path : str or Path
        Bag directory to create; it must not exist yet.
    test_name : str, keyword-only
        Name stored in ``run.yaml``.
    push_rod_lead : float, keyword-only
        Ball-screw lead the controller used to turn the push-rod displacement into x1 (m); stored in
        ``run.yaml`` for the scorer.
    duty : numpy.ndarray, optional, keyword-only
        Decoded PWM duty (0..1) per sample for ``/ehb/sensors/push_rod`` ``position[1]``; NaN if
        not given (the offline record does not keep it).
    config : Mapping, optional, keyword-only
        The run's parameters by node (``{"plant": {...}, ...}``), stored in ``run.yaml``.
    diagnostics : Mapping, optional, keyword-only
        ``{"ehb_hil/controller": {key: value, ...}, ...}``: one ``/diagnostics`` message stamped with
        the last sample time, all statuses OK, values formatted with ``str``.

    Returns
    -------
    Path
        The bag directory.

    Raises
    ------
    BagError
        The directory exists or the bag cannot be written.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = Path(path)
    if path.exists():
        raise BagError(f"{path}: already exists; choose a new bag directory")
    store = _typestore()
    types = store.types
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    JointState = types["sensor_msgs/msg/JointState"]
    JointTrajectory = types["trajectory_msgs/msg/JointTrajectory"]
    Point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    Duration = types["builtin_interfaces/msg/Duration"]
    n = record.t.size
    duty_values = np.full(n, _NAN) if duty is None else np.asarray(duty, dtype=float)
    state_names = list(_STATE_NAMES) + list(record.telemetry_labels)
    serialize = store.serialize_cdr

    def joint_state(stamp, names, position, velocity=None, effort=None) -> bytes:
        """A serialised JointState, NaN in the arrays not given."""
        k = len(names)
        arrays = [np.full(k, _NAN) if v is None else np.asarray(v, dtype=np.float64)
                  for v in (position, velocity, effort)]
        msg = JointState(header=Header(stamp=stamp, frame_id=""), name=list(names),
                         position=arrays[0], velocity=arrays[1], effort=arrays[2])
        return bytes(serialize(msg, JointState.__msgtype__))

    try:
        with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
            conns = {topic: writer.add_connection(topic, msgtype, typestore=store)
                     for topic, msgtype in TOPIC_TYPES.items() if topic != "/diagnostics" or diagnostics}
            ns_all = np.rint(record.t * 1e9).astype(np.int64)
            for k in range(n):
                ns = int(ns_all[k])
                stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
                x = record.x[k]
                xd = record.xd[k]
                messages = (
                    ("/ehb/sensors/hall", joint_state(stamp, ["drive_gear"], [record.hall[k]])),
                    ("/ehb/sensors/push_rod", joint_state(stamp, ["push_rod", "pwm_duty"],
                                                          [record.push_rod[k], duty_values[k]])),
                    ("/ehb/reference", bytes(serialize(JointTrajectory(
                        header=Header(stamp=stamp, frame_id=""), joint_names=["driven_gear"],
                        points=[Point(positions=np.array([xd[0]]), velocities=np.array([xd[1]]),
                                      accelerations=np.array([xd[2]]),
                                      effort=np.array([xd[3], xd[4], record.r[k]]),
                                      time_from_start=Duration(sec=stamp.sec, nanosec=stamp.nanosec))]),
                        JointTrajectory.__msgtype__))),
                    ("/ehb/controller/state", joint_state(
                        stamp, state_names, np.concatenate([record.x_hat[k], record.telemetry[k]]))),
                    ("/ehb/command", joint_state(stamp, ["motor"], [_NAN], effort=[record.u[k]])),
                    ("/ehb/truth", joint_state(stamp, ["driven_gear", "drive_gear"], [x[0], x[2]],
                                               [x[1], x[3]], [record.transmitted[k], record.u[k]])),
                )
                for topic, data in messages:
                    writer.write(conns[topic], ns, data)
            if diagnostics:
                ns = int(ns_all[-1]) if n else 0
                DiagnosticArray = types["diagnostic_msgs/msg/DiagnosticArray"]
                Status, KeyValue = types["diagnostic_msgs/msg/DiagnosticStatus"], types["diagnostic_msgs/msg/KeyValue"]
                statuses = [Status(level=0, name=name, message="ok", hardware_id="ehb_hil",
                                   values=[KeyValue(key=str(key), value=str(value))
                                           for key, value in values.items()])
                            for name, values in diagnostics.items()]
                msg = DiagnosticArray(header=Header(stamp=Time(sec=ns // 1_000_000_000,
                                                               nanosec=ns % 1_000_000_000), frame_id=""),
                                      status=statuses)
                writer.write(conns["/diagnostics"], ns, bytes(serialize(msg, DiagnosticArray.__msgtype__)))
    except BagError:
        raise
    except Exception as exc:  # rosbags' WriterError, OSError, ...
        raise BagError(f"{path}: cannot write the bag: {exc}".replace("\n", " ")) from None
    meta: dict[str, Any] = {"test_name": test_name, "source": "offline",
                            "profile_start": float(record.profile_start),
                            "push_rod_lead": float(push_rod_lead), "stopped_early": bool(record.stopped_early)}
    if config is not None:
        meta["config"] = {node: dict(values) for node, values in config.items()}
    (path / RUN_METADATA_FILE).write_text(yaml.safe_dump(meta, sort_keys=False))
    return path
