"""The closed loop in one process at fixed rates: the offline runner behind ``ehb-hil simulate``.

At each control instant t_k = k·dt the rig samples its sensors (Hall on the motor, PWM push rod on
the driven gear), the observer turns them into a state estimate, the law computes a torque from it
and the reference sample, and the plant holds that torque until t_{k+1}. This is the same data flow
the ROS nodes of the rig implement across processes, with no transport in between.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ehb_hil.core.controllers.base import ControlLaw
from ehb_hil.core.guard import ControlGuard, Fault
from ehb_hil.core.metrics import compute_metrics
from ehb_hil.core.observer import TwoMassObserver
from ehb_hil.core.plant import Plant
from ehb_hil.core.reference import ReferenceTable
from ehb_hil.core.sensors import HallSensor, PwmPushRodSensor, push_rod_to_angle

__all__ = ["Rig", "RunRecord", "run_closed_loop", "run_metrics"]


@dataclass
class Rig:
    """Everything one closed-loop run needs, already built.

    Attributes
    ----------
    plant, hall, push_rod : Plant, HallSensor, PwmPushRodSensor
        The emulated hardware.
    observer : TwoMassObserver
        The controller's state estimator.
    law : ControlLaw
        The control law.
    reference : ReferenceTable
        The reference sampled on the control grid (its dt is the control period).
    push_rod_lead : float
        Ball-screw lead the controller uses to turn the push-rod displacement into x1 (m).
    """

    plant: Plant
    hall: HallSensor
    push_rod: PwmPushRodSensor
    observer: TwoMassObserver
    law: ControlLaw
    reference: ReferenceTable
    push_rod_lead: float
    profile_start: float = 0.0


@dataclass
class RunRecord:
    """Signals of one run, one row per control instant (SI units).

    ``x`` is the true state (θl, θl', θm, θm'), ``x_hat`` the observer's estimate, ``xd`` the reference
    derivatives, ``r`` the ideal profile, ``u`` the torque held from that instant on, ``hall`` the
    Hall angle (rad), ``push_rod`` the decoded displacement (m) and ``x1_measured`` the angle the
    controller derives from it, ``transmitted`` the mesh torque D (N·m) and ``telemetry`` the law's
    internal signals (columns named by ``telemetry_labels``). A diverged run stops early.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    x_hat: NDArray[np.float64]
    xd: NDArray[np.float64]
    r: NDArray[np.float64]
    u: NDArray[np.float64]
    hall: NDArray[np.float64]
    push_rod: NDArray[np.float64]
    x1_measured: NDArray[np.float64]
    transmitted: NDArray[np.float64]
    telemetry: NDArray[np.float64]
    telemetry_labels: tuple[str, ...]
    profile_start: float
    stopped_early: bool
    #: The identifying adaptation's estimates at the end (:data:`~ehb_hil.core.identifier.IDENTIFIED`
    #: order, SI), None for the other laws.
    identified: tuple[float, ...] | None = None

    def metrics(self, **options) -> dict[str, dict[str, float | bool | None]]:
        """The run metrics for the true x1 and for the x1 the rig measures (push rod)."""
        return run_metrics(self.t, self.x[:, 0], self.x1_measured, self.xd[:, 0], self.r, self.u,
                           profile_start=self.profile_start, stopped_early=self.stopped_early, **options)


def run_metrics(t: NDArray[np.float64], x1: NDArray[np.float64], x1_measured: NDArray[np.float64],
                x_d: NDArray[np.float64], r: NDArray[np.float64], u: NDArray[np.float64], *,
                profile_start: float, stopped_early: bool, **options) -> dict[str, dict[str, float | bool | None]]:
    """:func:`~ehb_hil.core.metrics.compute_metrics` of a run's true x1 (``"true"``) and measured x1
    (``"measured"``); a run stopped early counts as diverged."""
    result = {}
    for key, angle in (("true", x1), ("measured", x1_measured)):
        m = compute_metrics(t, angle, x_d, r, u, profile_start=profile_start, **options)
        if stopped_early:
            m["diverged"] = True
        result[key] = m
    return result


def run_closed_loop(rig: Rig, *, divergence_angle: float = 1.0e3) -> RunRecord:
    """Run the whole reference table in closed loop.

    Parameters
    ----------
    rig : Rig
        The parts; they are reset first, so a Rig can be run again with the same result.
    divergence_angle : float, optional
        The run stops (``stopped_early``) once |x1| exceeds this (rad) or the controller's guard
        (:class:`~ehb_hil.core.guard.ControlGuard`, the node's) finds a measurement, the estimate
        or the torque not finite; the row of that instant holds the guard's 0 N·m.

    Returns
    -------
    RunRecord
    """
    table = rig.reference
    dt = table.dt
    n = len(table)
    plant, hall, push_rod, observer, law = rig.plant, rig.hall, rig.push_rod, rig.observer, rig.law
    plant.reset()
    push_rod.reset()
    guard = ControlGuard(observer, law, dt)
    guard.reset()
    lead = rig.push_rod_lead
    labels = tuple(law.telemetry_labels)
    identifier = getattr(law, "identifier", None)

    rows = []
    faults: list[Fault] = []  # no transport here: any entry is a divergence
    stopped = False
    for k in range(n):
        t = k * dt
        x = plant.x
        hall_angle = hall.measure(x[2])
        reading = push_rod.measure(t, x[0])
        x1_measured = push_rod_to_angle(reading.displacement, lead)
        sample = table.sample(k)
        u, x_hat = guard.step(t, hall_angle, True, x1_measured, True, sample[:5], faults)
        rows.append((t, *x, *x_hat, *sample, u, hall_angle, reading.displacement, x1_measured,
                     plant.transmitted_torque, *law.telemetry()))
        if faults or abs(x[0]) > divergence_angle:
            stopped = True
            break
        plant.step(u, dt)

    data = np.array(rows, dtype=float).reshape(len(rows), 20 + len(labels))
    return RunRecord(
        t=data[:, 0], x=data[:, 1:5], x_hat=data[:, 5:9], xd=data[:, 9:14], r=data[:, 14],
        u=data[:, 15], hall=data[:, 16], push_rod=data[:, 17], x1_measured=data[:, 18],
        transmitted=data[:, 19], telemetry=data[:, 20:], telemetry_labels=labels,
        profile_start=rig.profile_start, stopped_early=stopped,
        identified=identifier.identified() if identifier is not None else None)
