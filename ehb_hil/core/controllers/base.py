"""The small interface every control law implements, and the switch function the laws share."""

from __future__ import annotations

import math
from typing import Protocol, Sequence

import numpy as np

State = tuple[float, float, float, float]
ReferenceDerivatives = tuple[float, float, float, float, float]


class ControlLaw(Protocol):
    """A control law: torque from the time, a state estimate and the reference derivatives.

    ``step`` is called once per control instant with non-decreasing ``t`` (s), the state estimate
    ``x`` = (θl, θl', θm, θm') (rad, rad/s) and ``xd`` = (x_d, x_d', …, x_d'''') (rad, rad/s^k). It
    returns the motor torque (N·m) to hold until the next instant. ``telemetry`` labels the law's
    internal signals (tracking errors, parameter estimates) for logging.
    """

    name: str

    def reset(self) -> None: ...

    def step(self, t: float, x: Sequence[float], xd: Sequence[float]) -> float: ...

    @property
    def telemetry_labels(self) -> tuple[str, ...]: ...

    def telemetry(self) -> tuple[float, ...]: ...


class SigSwitch:
    """Singularity-free switch for sig^q(z) = sign(z)·|z|^q, 0 < q < 1, with three derivatives.

    The virtual controls differentiate sig^q, whose derivative is unbounded at z = 0 (DESIGN §8).
    Inside |z| < φ the switch is the odd polynomial c1·z + c3·z³ + c5·z⁵ + c7·z⁷ that matches the
    value and the first three derivatives of sig^q at ±φ, so the law stays three times
    continuously differentiable, as the chain rule of the backstepping design needs.

    Parameters
    ----------
    q : float
        Power, 0 < q < 1 (q = 2β − 1 in the paper's notation).
    phi : float
        Half-width of the polynomial region (> 0), in the unit of the argument.
    """

    def __init__(self, q: float, phi: float) -> None:
        if not 0.0 < q < 1.0:
            raise ValueError(f"q must be in (0, 1), got {q!r}")
        if not (math.isfinite(phi) and phi > 0.0):
            raise ValueError(f"phi must be > 0, got {phi!r}")
        self.q = q
        self.phi = phi
        powers = np.array([1, 3, 5, 7], dtype=float)
        rows = [
            phi ** powers,
            powers * phi ** (powers - 1),
            powers * (powers - 1) * phi ** (powers - 2),
            powers * (powers - 1) * (powers - 2) * phi ** (powers - 3),
        ]
        rhs = [phi**q, q * phi ** (q - 1), q * (q - 1) * phi ** (q - 2), q * (q - 1) * (q - 2) * phi ** (q - 3)]
        self.c1, self.c3, self.c5, self.c7 = (float(c) for c in np.linalg.solve(np.array(rows), rhs))
        # Bound methods looked up once: the law calls these ~20 times per control step.
        self.functions = (self.value, self.d1, self.d2, self.d3)

    def value(self, z: float) -> float:
        if z >= self.phi:
            return z**self.q
        if z <= -self.phi:
            return -((-z) ** self.q)
        z2 = z * z
        return z * (self.c1 + z2 * (self.c3 + z2 * (self.c5 + z2 * self.c7)))

    def d1(self, z: float) -> float:
        a = abs(z)
        if a >= self.phi:
            return self.q * a ** (self.q - 1.0)
        z2 = z * z
        return self.c1 + z2 * (3.0 * self.c3 + z2 * (5.0 * self.c5 + z2 * 7.0 * self.c7))

    def d2(self, z: float) -> float:
        a = abs(z)
        if a >= self.phi:
            s = self.q * (self.q - 1.0) * a ** (self.q - 2.0)
            return s if z > 0 else -s
        z2 = z * z
        return z * (6.0 * self.c3 + z2 * (20.0 * self.c5 + z2 * 42.0 * self.c7))

    def d3(self, z: float) -> float:
        a = abs(z)
        if a >= self.phi:
            return self.q * (self.q - 1.0) * (self.q - 2.0) * a ** (self.q - 3.0)
        z2 = z * z
        return 6.0 * self.c3 + z2 * (60.0 * self.c5 + z2 * 210.0 * self.c7)
