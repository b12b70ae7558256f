"""The gear backlash as a dead-zone spring (paper eq. 2-5).

The transmitted torque is zero while the teeth float inside the gap (−βl, βr) and grows linearly with
stiffness k_d once they touch on either flank.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["dead_zone_torque", "dead_zone_torque_array", "dead_zone_energy"]


def dead_zone_torque(theta: float, k_d: float, beta_l: float, beta_r: float) -> float:
    """Torque transmitted through the dead zone, eq. 2.

    Parameters
    ----------
    theta : float
        Twist θ = θm − i·θl between the gear flanks (rad).
    k_d : float
        Contact stiffness (N·m/rad).
    beta_l, beta_r : float
        Left and right break points, both > 0 (rad); the gap is (−beta_l, beta_r).

    Returns
    -------
    float
        D[θ] (N·m): k_d(θ − βr) for θ ≥ βr, 0 inside the gap, k_d(θ + βl) for θ ≤ −βl.
    """
    if theta >= beta_r:
        return k_d * (theta - beta_r)
    if theta <= -beta_l:
        return k_d * (theta + beta_l)
    return 0.0


def dead_zone_torque_array(
    theta: ArrayLike, k_d: float, beta_l: float, beta_r: float
) -> NDArray[np.float64]:
    """Vectorised :func:`dead_zone_torque`: k_d·(θ − clip(θ, −βl, βr)) elementwise.

    Parameters
    ----------
    theta : array_like
        Twist values (rad).
    k_d : float
        Contact stiffness (N·m/rad).
    beta_l, beta_r : float
        Break points (rad).

    Returns
    -------
    numpy.ndarray
        D[θ] (N·m), same shape as `theta`.
    """
    theta = np.asarray(theta, dtype=float)
    return k_d * (theta - np.clip(theta, -beta_l, beta_r))


def dead_zone_energy(theta: float, k_d: float, beta_l: float, beta_r: float) -> float:
    """Potential energy stored in the dead-zone spring, the integral of D from 0 to θ (J).

    Parameters
    ----------
    theta : float
        Twist (rad).
    k_d : float
        Contact stiffness (N·m/rad).
    beta_l, beta_r : float
        Break points (rad).

    Returns
    -------
    float
        ½·k_d·(θ − βr)² beyond βr, ½·k_d·(θ + βl)² beyond −βl, 0 inside the gap.
    """
    penetration = theta - min(max(theta, -beta_l), beta_r)
    return 0.5 * k_d * penetration * penetration
