"""A PID on the driven-gear angle: the weak baseline (docs/model.md#dynamics-a-lightly-damped-mode: it cannot damp the 16 rad/s mode)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

from ehb_hil.core.controllers.base import integration_interval

__all__ = ["PidGains", "LoadAnglePid", "pid_step"]


@dataclass(frozen=True, kw_only=True)
class PidGains:
    """PID gains on e = x_d − x̂1.

    Attributes
    ----------
    kp : float
        Proportional gain (N·m/rad).
    ki : float
        Integral gain (N·m/(rad·s)).
    kd : float
        Derivative gain on ė = x_d' − x̂2 (N·m·s/rad); the observer's velocity, not a differentiated
        measurement.
    integral_limit : float
        Anti-windup clamp on ∫e (rad·s).
    """

    # The best of a grid search on the 2 rad half-sine (kp 2-300, kd 0-100, ki 0-10): max |z1| 0.73 rad.
    # No PID damps the 16 rad/s load mode through the soft mesh, so this is the weak baseline.
    kp: float = 100.0
    ki: float = 10.0
    kd: float = 2.0
    integral_limit: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or value < 0.0 or (f.name == "integral_limit" and value == 0.0):
                raise ValueError(f"{f.name} must be {'> 0' if f.name == 'integral_limit' else '≥ 0'}, "
                                 f"got {value!r}")


def pid_step(t: float, has_last: bool, t_last: float, integral: float, x1: float, x2: float, xd0: float,
             xd1: float, constants: tuple[float, float, float, float, float]) -> tuple[float, float, float]:
    """One PID cycle on the load angle: (torque N·m, new integral rad·s, error rad).

    Plain floats, for :class:`LoadAnglePid` and the compiled batch engine (:mod:`ehb_hil.core.batch`);
    the integral is clamped to ±integral_limit and integrated over at most max_step.
    """
    kp, ki, kd, limit, max_step = constants
    error = xd0 - x1
    if has_last:
        integral = min(max(integral + integration_interval(t, t_last, max_step) * error, -limit), limit)
    return kp * error + ki * integral + kd * (xd1 - x2), integral, error


class LoadAnglePid:
    """PID on the driven-gear angle with a clamped integrator."""

    name = "pid"
    telemetry_labels = ("error", "integral")

    def __init__(self, gains: PidGains, *, max_step: float = 0.01) -> None:
        self.gains = gains
        self.max_step = max_step
        self._constants = (gains.kp, gains.ki, gains.kd, gains.integral_limit, max_step)
        self.reset()

    @property
    def kernel_constants(self) -> tuple[float, float, float, float, float]:
        """(kp, ki, kd, integral_limit, max_step) for :func:`pid_step`."""
        return self._constants

    def reset(self) -> None:
        self._integral = 0.0
        self._error = 0.0
        self._t_last: float | None = None

    def step(self, t: float, x: Sequence[float], xd: Sequence[float]) -> float:
        t_last = self._t_last
        u, self._integral, self._error = pid_step(t, t_last is not None, 0.0 if t_last is None else t_last,
                                                  self._integral, x[0], x[1], xd[0], xd[1], self._constants)
        self._t_last = t
        return u

    @property
    def errors(self) -> tuple[float, float, float, float]:
        return (-self._error, 0.0, 0.0, 0.0)

    def telemetry(self) -> tuple[float, ...]:
        return (self._error, self._integral)
