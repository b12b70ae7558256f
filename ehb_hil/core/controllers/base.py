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


def integration_interval(t: float, t_last: float, max_step: float) -> float:
    """The interval (s) a law integrates its states over at ``t``: the time since its last call,
    never negative and at most ``max_step`` (a stalled caller must not make them jump)."""
    return min(max(t - t_last, 0.0), max_step)


class SigSwitch:
    """Singularity-free switch for sig^q(z) = sign(z)·|z|^q, 0 < q < 1, with three derivatives.

    The virtual controls differentiate sig^q, whose derivative is unbounded at z = 0 (docs/model.md#finite-time-powers-and-the-singularity-free-switch).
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
        c1, c3, c5, c7 = (float(c) for c in np.linalg.solve(np.array(rows), rhs))
        self.c1, self.c3, self.c5, self.c7 = c1, c3, c5, c7
        d3c3, d3c5, d3c7 = 6.0 * c3, 60.0 * c5, 210.0 * c7
        d2c3, d2c5, d2c7 = 6.0 * c3, 20.0 * c5, 42.0 * c7
        d1c3, d1c5, d1c7 = 3.0 * c3, 5.0 * c5, 7.0 * c7
        q1, q2, q3 = q, q * (q - 1.0), q * (q - 1.0) * (q - 2.0)
        e1, e2, e3 = q - 1.0, q - 2.0, q - 3.0
        #: The constants :func:`sig` and its derivatives take (the generated law passes them on).
        self.kernel: SwitchConstants = (phi, q, c1, c3, c5, c7, d1c3, d1c5, d1c7, d2c3, d2c5, d2c7,
                                        d3c3, d3c5, d3c7, q1, q2, q3, e1, e2, e3)
        kernel = self.kernel

        def value(z: float) -> float:
            return sig(z, kernel)

        def d1(z: float) -> float:
            return sig_d1(z, kernel)

        def d2(z: float) -> float:
            return sig_d2(z, kernel)

        def d3(z: float) -> float:
            return sig_d3(z, kernel)

        self.value, self.d1, self.d2, self.d3 = value, d1, d2, d3
        self.functions = (value, d1, d2, d3)


#: :attr:`SigSwitch.kernel`: (φ, q, c1, c3, c5, c7, then the derivatives' coefficients and powers).
SwitchConstants = tuple[float, ...]


# The switch as plain functions of (z, constants): the generated law calls them ~30 times per step,
# as Python and compiled by the batch engine (ehb_hil.core.batch), so the same code runs in both.
def sig(z: float, k: SwitchConstants) -> float:
    """The switch sig^q(z) (:class:`SigSwitch`); ``k`` is :attr:`SigSwitch.kernel`."""
    phi = k[0]
    if -phi < z < phi:
        z2 = z * z
        return z * (k[2] + z2 * (k[3] + z2 * (k[4] + z2 * k[5])))
    q = k[1]
    return z**q if z > 0.0 else -((-z) ** q)


def sig_d1(z: float, k: SwitchConstants) -> float:
    """First derivative of :func:`sig`."""
    phi = k[0]
    if -phi < z < phi:
        z2 = z * z
        return k[2] + z2 * (k[6] + z2 * (k[7] + z2 * k[8]))
    return k[15] * abs(z) ** k[18]


def sig_d2(z: float, k: SwitchConstants) -> float:
    """Second derivative of :func:`sig`."""
    phi = k[0]
    if -phi < z < phi:
        z2 = z * z
        return z * (k[9] + z2 * (k[10] + z2 * k[11]))
    return k[16] * z ** k[19] if z > 0.0 else -k[16] * (-z) ** k[19]


def sig_d3(z: float, k: SwitchConstants) -> float:
    """Third derivative of :func:`sig`."""
    phi = k[0]
    if -phi < z < phi:
        z2 = z * z
        return k[12] + z2 * (k[13] + z2 * k[14])
    return k[17] * abs(z) ** k[20]
