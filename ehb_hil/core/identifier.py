"""Identification of the gear drive from the rig's own sensors: the ``identifying`` adaptation law.

The paper's gradient laws estimate 17 coefficients of eq. 6 as independent unknowns, although the
plant has seven physical constants (a2 = i·a1, b1 = i·b2, the D's follow from the dead zone): the
laws cannot converge, and the leakage that keeps them bounded pulls them back to the prior. This
identifier estimates the physical combinations the rig's signals determine instead, by recursive
least squares (RLS) on filtered regressors (docs/adaptation.md):

* the motor's torque balance, the load's reaction included (exact, no dead zone in it)
  u = J_m·θm'' + C_m·θm' + (J_l/i)·θl'' + (C_l/i)·θl', which gives J_m and C_m;
* the load's equation θl'' = a1·D(θ)/k_d − a3·θl' with θ = θm − i·θl, which gives a1 = i·k_d/J_l,
  a3 = C_l/J_l and the products a1·β_r, a1·β_l of the dead zone.

Both sides of each equation pass through the same filter ω²/(s + ω)², so no signal is differentiated:
the filter's states give F[x], s·F[x] and s²·F[x] of the raw Hall angle, push-rod angle and torque.
The regressions use the raw measurements, not the observer's estimate: the observer predicts with the
model being identified, and its estimate is biased towards that model (measured: the motor inertia
came out 3-20 % off through the observer, 0.1-2 % from the raw signals).

The estimates start at the prior with a variance that says how far off it may be, forget old data
only while the data is informative (at rest the covariance does not grow), and are projected onto
[prior / bound, prior · bound]. J_l and k_d only appear as their ratio on the load side and J_l/i²
is 0.6 % of the motor's inertia: the separate values are not identifiable on this rig, so the prior's
k_d is kept and J_l follows from a1.

Everything per step is a plain function of floats and a flat state (a list here, a numpy array in the
compiled batch engine, :mod:`ehb_hil.core.batch`), as the observer and the law are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ehb_hil.core.observer import _expm
from ehb_hil.core.plant import PlantParams

__all__ = ["IDENTIFIED", "IdentifierSettings", "PlantIdentifier", "identifier_update", "identified_values",
           "law_estimates", "observer_model", "filter_coefficients", "true_identified"]

#: What the identifier estimates, in the order of :meth:`PlantIdentifier.identified` (SI units):
#: J_m (kg·m²), C_m (N·m·s/rad), a1 = i·k_d/J_l (1/s²), a3 = C_l/J_l (1/s), β_r, β_l (rad).
IDENTIFIED = ("J_m", "C_m", "a1", "a3", "beta_r", "beta_l")

# The flat state (see PlantIdentifier): bookkeeping, filters, then the two RLS problems.
_STARTED, _T_LAST, _HAS_LAST = 0, 1, 2
_LAST = 3          # the previous aligned sample: x1, x3, θ outside the gap, in contact +, in contact −
_LOAD_FILTERS = 8  # (p, v) of x1, θ_out, contact +, contact −
_MOTOR_FILTERS = 16  # (p, v) of x1, x3, u
_MOTOR_THETA, _MOTOR_P = 22, 24      # 2 relative estimates, 2×2 covariance
_LOAD_THETA, _LOAD_P = 28, 32        # 4 relative estimates, 4×4 covariance
_SCRATCH = 48                        # 4 entries: P·φ
_DELAY = 52                          # ring of (hall, u) over the push-rod delay, oldest first (last)

# The constants (PlantIdentifier.constants), by position.
_C_DT, _C_RATIO, _C_DELAY, _C_BETA_R, _C_BETA_L = 0, 1, 2, 3, 4
_C_LOAD_FILTER, _C_MOTOR_FILTER = 5, 15  # 10 each (filter_coefficients)
# The prior: J_m, C_m, a1, a3, a1·β_r, a1·β_l, k_d.
_C_J_M, _C_C_M, _C_A1, _C_A3, _C_A1_BETA_R, _C_A1_BETA_L, _C_K_D = 25, 26, 27, 28, 29, 30, 31
_C_FORGET, _C_LOW, _C_HIGH = 32, 33, 34
_C_TORQUE_VAR, _C_ACCEL_VAR, _C_MOTOR_CAP, _C_LOAD_CAP = 35, 36, 37, 38
_C_WIDTH, _C_MIN_SPEED = 39, 40


@dataclass(frozen=True, kw_only=True)
class IdentifierSettings:
    """Tuning of :class:`PlantIdentifier` (``controller`` parameters ``identifier.*``).

    Attributes
    ----------
    load_bandwidth, motor_bandwidth : float
        ω of the regressor filter ω²/(s + ω)² of the load and the motor equation (rad/s). The motor
        one is lower: s²·F of the Hall angle amplifies its 0.26 rad sectors by ω².
    forgetting_time : float
        Memory of the RLS while the data is informative (s); a drifting plant is followed with
        about this lag.
    inertia_std, friction_std : float
        Relative standard deviation of the prior of J_m and a1, and of C_m, a3 and the dead zone.
    torque_noise, load_accel_noise : float
        Standard deviation of the equation error of the motor (N·m) and the load (rad/s²) regression.
    bound : float
        Each estimate stays within [prior / bound, prior · bound] (> 1).
    """

    load_bandwidth: float = 30.0
    motor_bandwidth: float = 10.0
    forgetting_time: float = 4.0
    inertia_std: float = 0.2
    friction_std: float = 0.1
    torque_noise: float = 1.0
    load_accel_noise: float = 1.0
    bound: float = 2.0
    min_motor_speed: float = 0.0

    def __post_init__(self) -> None:
        for name in ("load_bandwidth", "motor_bandwidth", "forgetting_time", "inertia_std", "friction_std",
                     "torque_noise", "load_accel_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"identifier.{name} must be > 0, got {value!r}")
        if not (math.isfinite(self.min_motor_speed) and self.min_motor_speed >= 0.0):
            raise ValueError(f"identifier.min_motor_speed must be ≥ 0, got {self.min_motor_speed!r}")
        if not (math.isfinite(self.bound) and self.bound > 1.0):
            raise ValueError(f"identifier.bound must be > 1, got {self.bound!r}")


def filter_coefficients(bandwidth: float, dt: float) -> tuple[float, ...]:
    """The filter ω²/(s + ω)² over one period dt, exact for an input linear over the period.

    Returns (Φ00, Φ01, Φ10, Φ11, G0_p, G0_v, G1_p, G1_v, ω², 2ω): the states (p, v) = (F, s·F) go
    to Φ·(p, v) + G0·x_start + G1·x_end.
    """
    w = float(bandwidth)
    augmented = np.zeros((4, 4))
    augmented[:2, :2] = [[0.0, 1.0], [-w * w, -2.0 * w]]
    augmented[1, 2] = w * w
    augmented[2, 3] = 1.0  # the input's slope, (x_end − x_start)/dt, is constant over the period
    e = _expm(augmented * dt)
    g_slope = e[:2, 3] / dt
    g0 = e[:2, 2] - g_slope
    return (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]), float(g0[0]), float(g0[1]),
            float(g_slope[0]), float(g_slope[1]), w * w, 2.0 * w)


def _filter(s, offset: int, x_start: float, x_end: float, c, k: int) -> tuple[float, float, float]:
    """Advance the filter whose (p, v) are at ``s[offset]``, its :func:`filter_coefficients` at ``c[k]``
    on; return (F, s·F, s²·F) at the period's end."""
    p = s[offset]
    v = s[offset + 1]
    p_new = c[k] * p + c[k + 1] * v + c[k + 4] * x_start + c[k + 6] * x_end
    v_new = c[k + 2] * p + c[k + 3] * v + c[k + 5] * x_start + c[k + 7] * x_end
    s[offset] = p_new
    s[offset + 1] = v_new
    return p_new, v_new, c[k + 8] * (x_end - p_new) - c[k + 9] * v_new


def _rls(s, theta: int, cov: int, n: int, phi, y: float, noise: float, forget: float, cap: float,
         low: float, high: float) -> None:
    """One RLS step of the estimates at ``s[theta:theta+n]`` (covariance row-major at ``s[cov]``).

    The covariance is divided by ``forget`` only when φᵀPφ exceeds the noise (informative data), and
    its trace is kept at most ``cap`` (the prior's): a long rest cannot blow it up.
    """
    q = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += s[cov + i * n + j] * phi[j]
        s[_SCRATCH + i] = acc
        q += phi[i] * acc
    residual = y
    for i in range(n):
        residual -= phi[i] * s[theta + i]
    denominator = noise + q
    for i in range(n):
        value = s[theta + i] + s[_SCRATCH + i] * residual / denominator
        s[theta + i] = low if value < low else (high if value > high else value)
    scale = 1.0 / forget if q > noise else 1.0
    trace = 0.0
    for i in range(n):
        for j in range(n):
            k = cov + i * n + j
            s[k] = (s[k] - s[_SCRATCH + i] * s[_SCRATCH + j] / denominator) * scale
        trace += s[cov + i * n + i]
    if trace > cap:
        shrink = cap / trace
        for k in range(cov, cov + n * n):
            s[k] *= shrink


def identifier_update(s, t: float, u_prev: float, hall: float, x1m: float, c) -> None:
    """One sample of :class:`PlantIdentifier` (``s`` its state, ``c`` its :attr:`~PlantIdentifier.constants`).

    ``u_prev`` is the torque held over the period that just ended, ``hall`` and ``x1m`` the Hall
    angle and the push-rod angle of this sample (rad). A sample later than 1.5 periods after the
    previous one (a gap: the rig held zero torque) restarts the filters; the estimates stay.
    """
    dt, ratio, delay = c[_C_DT], c[_C_RATIO], int(c[_C_DELAY])
    if s[_STARTED] != 0.0 and t - s[_T_LAST] > 1.5 * dt:
        s[_STARTED] = 0.0
    s[_T_LAST] = t
    # The push rod shows x1 of `delay` samples ago: pair it with the Hall angle and the torque of then.
    ring = _DELAY
    if s[_STARTED] == 0.0:
        for k in range(delay):
            s[ring + 2 * k] = hall
            s[ring + 2 * k + 1] = 0.0
        s[_STARTED] = 1.0
        s[_HAS_LAST] = 0.0
    x3 = hall
    u = u_prev
    if delay > 0:
        x3 = s[ring]
        u = s[ring + 1]
        for k in range(delay - 1):
            s[ring + 2 * k] = s[ring + 2 * k + 2]
            s[ring + 2 * k + 1] = s[ring + 2 * k + 3]
        s[ring + 2 * delay - 2] = hall
        s[ring + 2 * delay - 1] = u_prev
    x1 = x1m
    beta_r, beta_l = c[_C_BETA_R], c[_C_BETA_L]
    twist = x3 - ratio * x1
    plus = 1.0 if twist > beta_r else 0.0
    minus = 1.0 if twist < -beta_l else 0.0
    outside = twist * (plus + minus)
    if s[_HAS_LAST] == 0.0:
        # The filters start at rest at the first aligned sample.
        values = (x1, outside, plus, minus)
        for k in range(4):
            s[_LOAD_FILTERS + 2 * k] = values[k]
            s[_LOAD_FILTERS + 2 * k + 1] = 0.0
        for k, value in enumerate((x1, x3, 0.0)):
            s[_MOTOR_FILTERS + 2 * k] = value
            s[_MOTOR_FILTERS + 2 * k + 1] = 0.0
        s[_LAST], s[_LAST + 1], s[_LAST + 2], s[_LAST + 3], s[_LAST + 4] = x1, x3, outside, plus, minus
        s[_HAS_LAST] = 1.0
        return
    _, ds1, dds1 = _filter(s, _LOAD_FILTERS, s[_LAST], x1, c, _C_LOAD_FILTER)
    f_out, _, _ = _filter(s, _LOAD_FILTERS + 2, s[_LAST + 2], outside, c, _C_LOAD_FILTER)
    f_plus, _, _ = _filter(s, _LOAD_FILTERS + 4, s[_LAST + 3], plus, c, _C_LOAD_FILTER)
    f_minus, _, _ = _filter(s, _LOAD_FILTERS + 6, s[_LAST + 4], minus, c, _C_LOAD_FILTER)
    _, m_ds1, m_dds1 = _filter(s, _MOTOR_FILTERS, s[_LAST], x1, c, _C_MOTOR_FILTER)
    _, m_ds3, m_dds3 = _filter(s, _MOTOR_FILTERS + 2, s[_LAST + 1], x3, c, _C_MOTOR_FILTER)
    m_fu, _, _ = _filter(s, _MOTOR_FILTERS + 4, u, u, c, _C_MOTOR_FILTER)  # the torque is held over the period
    s[_LAST], s[_LAST + 1], s[_LAST + 2], s[_LAST + 3], s[_LAST + 4] = x1, x3, outside, plus, minus

    j_m0, c_m0, a1_0, a3_0 = c[_C_J_M], c[_C_C_M], c[_C_A1], c[_C_A3]
    a1_beta_r0, a1_beta_l0, k_d0 = c[_C_A1_BETA_R], c[_C_A1_BETA_L], c[_C_K_D]
    forget, low, high = c[_C_FORGET], c[_C_LOW], c[_C_HIGH]
    torque_var, accel_var, motor_cap, load_cap = c[_C_TORQUE_VAR], c[_C_ACCEL_VAR], c[_C_MOTOR_CAP], c[_C_LOAD_CAP]
    a1 = s[_LOAD_THETA] * a1_0
    a3 = s[_LOAD_THETA + 3] * a3_0
    # The load's reaction on the motor, (J_l/i)·(θl'' + a3·θl'), with J_l = i·k_d/a1 (k_d at its prior).
    reaction = (k_d0 / a1) * (m_dds1 + a3 * m_ds1)
    if abs(m_ds3) < c[_C_MIN_SPEED]:
        # A slow motor crosses few Hall sectors per filter time: the angle is then the sector's, not the
        # motor's, and both regressions (the twist comes from it too) would fit the quantisation.
        return
    _rls(s, _MOTOR_THETA, _MOTOR_P, 2, (j_m0 * m_dds3, c_m0 * m_ds3), m_fu - reaction, torque_var, forget,
         motor_cap, low, high)
    _rls(s, _LOAD_THETA, _LOAD_P, 4, (a1_0 * f_out, -a1_beta_r0 * f_plus, a1_beta_l0 * f_minus, -a3_0 * ds1),
         dds1, accel_var, forget, load_cap, low, high)


def identified_values(s, c) -> tuple[float, float, float, float, float, float]:
    """The estimates of the state ``s``: (J_m, C_m, a1, a3, β_r, β_l), SI units (:data:`IDENTIFIED`).

    The one place the relative estimates become physical ones: the law's and the observer's mappings
    start from it."""
    a1 = s[_LOAD_THETA] * c[_C_A1]
    return (s[_MOTOR_THETA] * c[_C_J_M], s[_MOTOR_THETA + 1] * c[_C_C_M], a1, s[_LOAD_THETA + 3] * c[_C_A3],
            s[_LOAD_THETA + 1] * c[_C_A1_BETA_R] / a1, s[_LOAD_THETA + 2] * c[_C_A1_BETA_L] / a1)


def law_estimates(s, c, estimates) -> None:
    """Write the law's 17 estimates (ESTIMATES order) implied by the identified plant into ``estimates``.

    k_d and the dead zone's width in the bounds D stay at the prior (module notes).
    """
    j_m, c_m, a1, a3, _, _ = identified_values(s, c)
    ratio, k_d, width = c[_C_RATIO], c[_C_K_D], c[_C_WIDTH]
    a2 = ratio * a1
    d1 = a1 * width
    # The law's ESTIMATES order: tau1 a2 a3 D1 | a1 a21 a31 D11 | tau2 b1 b2 b3 D2 a11 a22 a32 D12
    # (test_identifier checks the mapping against the names).
    values = (1.0 / a1, a2, a3, d1, a1, a2, a3, d1, j_m, ratio * k_d / j_m, k_d / j_m, c_m / j_m,
              k_d * width / j_m, a1, a2, a3, d1)
    for i in range(17):
        estimates[i] = values[i]


def observer_model(s, c, model) -> tuple[float, ...]:
    """The observer's model tuple (:func:`~ehb_hil.core.observer.observer_update`) with the identified
    load gain i/J_l = a1/k_d, load damping a3, 1/J_m and C_m/J_m (``model`` gives the rest)."""
    j_m, c_m, a1, a3, _, _ = identified_values(s, c)
    return (model[0], model[1], model[2], model[3], model[4], a1 / c[_C_K_D], a3, 1.0 / j_m, c_m / j_m)


class PlantIdentifier:
    """RLS identification of J_m, C_m, a1 = i·k_d/J_l, a3 = C_l/J_l and the dead zone (module notes).

    Parameters
    ----------
    prior : PlantParams
        The controller's nominal plant: the estimates start there, k_d stays there.
    dt : float
        Sample period (s).
    push_rod_delay_steps : int
        Samples by which the push rod lags x1 (as the observer's).
    settings : IdentifierSettings, optional
        Tuning.

    Notes
    -----
    Call :meth:`update` once per sample with both measurements; a sample with a missing channel is not
    passed (the filters restart at the next one).
    """

    def __init__(self, prior: PlantParams, dt: float, push_rod_delay_steps: int, *,
                 settings: IdentifierSettings | None = None) -> None:
        settings = settings or IdentifierSettings()
        delay = int(push_rod_delay_steps)
        ratio = float(prior.gear_ratio)
        a1 = ratio * prior.k_d / prior.J_l
        a3 = prior.C_l / prior.J_l
        inertia_var = settings.inertia_std**2
        friction_var = settings.friction_std**2
        self._motor_variances = (inertia_var, friction_var)
        self._load_variances = (inertia_var, friction_var, friction_var, friction_var)
        #: The constants :func:`identifier_update` and the mappings take (a flat tuple of floats, in the
        #: positions ``_C_*``).
        self.constants: tuple[float, ...] = (
            float(dt), ratio, float(delay), float(prior.beta_r), float(prior.beta_l),
            *filter_coefficients(settings.load_bandwidth, dt), *filter_coefficients(settings.motor_bandwidth, dt),
            float(prior.J_m), float(prior.C_m), a1, a3, a1 * prior.beta_r, a1 * prior.beta_l, float(prior.k_d),
            1.0 - dt / settings.forgetting_time, 1.0 / settings.bound, settings.bound,
            settings.torque_noise**2, settings.load_accel_noise**2, inertia_var + friction_var,
            inertia_var + 3.0 * friction_var, float(max(prior.beta_l, prior.beta_r)), settings.min_motor_speed,
        )
        self.state_size = _DELAY + 2 * max(delay, 1)
        self.reset()

    def initial_state(self) -> list[float]:
        """The state at the prior: estimates 1 (relative), covariances the prior's variances."""
        s = [0.0] * self.state_size
        s[_MOTOR_THETA] = s[_MOTOR_THETA + 1] = 1.0
        for i in range(4):
            s[_LOAD_THETA + i] = 1.0
        for i, var in enumerate(self._motor_variances):
            s[_MOTOR_P + 3 * i] = var
        for i, var in enumerate(self._load_variances):
            s[_LOAD_P + 5 * i] = var
        return s

    def reset(self) -> None:
        """Back to the prior, filters at rest."""
        self.state = self.initial_state()

    def update(self, t: float, u_prev: float, hall: float, x1m: float) -> None:
        """One sample at ``t`` (s): torque held over the last period (N·m), Hall and push-rod angle (rad)."""
        identifier_update(self.state, t, u_prev, hall, x1m, self.constants)

    def identified(self) -> tuple[float, float, float, float, float, float]:
        """Current estimates (J_m, C_m, a1, a3, β_r, β_l), SI (:data:`IDENTIFIED`)."""
        return identified_values(self.state, self.constants)

    def fill_law_estimates(self, estimates: list[float]) -> None:
        """The law's 17 estimates implied by the identified plant, written into ``estimates``."""
        law_estimates(self.state, self.constants, estimates)

    def observer_model(self, model: Sequence[float]) -> tuple[float, ...]:
        """``model`` (the observer's nominal model tuple) with the identified coefficients."""
        return observer_model(self.state, self.constants, model)


def true_identified(params: PlantParams) -> dict[str, float]:
    """The true value of each :data:`IDENTIFIED` quantity of a plant (SI units)."""
    ratio = params.gear_ratio
    return {"J_m": params.J_m, "C_m": params.C_m, "a1": ratio * params.k_d / params.J_l,
            "a3": params.C_l / params.J_l, "beta_r": params.beta_r, "beta_l": params.beta_l}
