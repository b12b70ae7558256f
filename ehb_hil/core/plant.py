"""The EHB gear-drive servo: two inertias coupled through a dead-zone spring (paper eq. 1-8, Table 1).

State x = (x1, x2, x3, x4) = (θl, θl', θm, θm') in rad and rad/s; input u is the motor torque (N·m)::

    J_l·θl'' + C_l·θl' = i·D[θ] + τ_l
    J_m·θm'' + C_m·θm' = u − D[θ] + τ_m,      θ = θm − i·θl

τ_l, τ_m are external disturbance torques (N·m) from a disturbance model. :func:`dynamics` is the
readable reference; :class:`Plant` integrates the same equations with an unrolled, inlined RK4 because it
runs inside a 1 kHz closed loop in pure Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Protocol, Sequence, runtime_checkable

from ehb_hil.core.checks import require_finite as _require_finite
from ehb_hil.core.checks import require_positive as _require_positive
from ehb_hil.core.deadzone import dead_zone_energy, dead_zone_torque

__all__ = [
    "PlantParams",
    "Disturbance",
    "NoDisturbance",
    "SinusoidalDisturbance",
    "ProportionalDisturbance",
    "make_disturbance",
    "dynamics",
    "total_energy",
    "rk4_held_torque",
    "rk4_held_torque_sinusoidal",
    "Plant",
]

State = tuple[float, float, float, float]


_PARAM_UNITS = {
    "J_l": "kg·m²",
    "J_m": "kg·m²",
    "C_l": "N·m·s/rad",
    "C_m": "N·m·s/rad",
    "k_d": "N·m/rad",
    "beta_l": "rad",
    "beta_r": "rad",
    "gear_ratio": "dimensionless",
}


@dataclass(frozen=True)
class PlantParams:
    """Physical constants of the gear-drive servo (Table 1; i = 20 per docs/model.md#table-1-and-the-transmission-ratio).

    Parameters
    ----------
    J_l, J_m : float
        Driven-side (load) and driving-side (motor) moments of inertia (kg·m²).
    C_l, C_m : float
        Viscous friction coefficients (N·m·s/rad).
    k_d : float
        Dead-zone contact stiffness (N·m/rad).
    beta_l, beta_r : float
        Left and right break points of the gap (rad).
    gear_ratio : float
        Transmission ratio i (motor rad per load rad).
    """

    J_l: float = 0.52
    J_m: float = 0.21
    C_l: float = 0.124
    C_m: float = 0.11
    k_d: float = 0.33
    beta_l: float = 0.062
    beta_r: float = 0.051
    gear_ratio: float = 20.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = _require_positive(f.name, getattr(self, f.name), _PARAM_UNITS[f.name])
            object.__setattr__(self, f.name, value)

    @property
    def beta_bar(self) -> float:
        """β̄ = max(βl, βr) (rad), the bound in eq. 5."""
        return max(self.beta_l, self.beta_r)

    @property
    def a1(self) -> float:
        """i·kd/J_l (1/s²)."""
        return self.gear_ratio * self.k_d / self.J_l

    @property
    def a2(self) -> float:
        """i²·kd/J_l (1/s²)."""
        return self.gear_ratio**2 * self.k_d / self.J_l

    @property
    def a3(self) -> float:
        """C_l/J_l (1/s)."""
        return self.C_l / self.J_l

    @property
    def b1(self) -> float:
        """i·kd/J_m (1/s²)."""
        return self.gear_ratio * self.k_d / self.J_m

    @property
    def b2(self) -> float:
        """kd/J_m (1/s²)."""
        return self.k_d / self.J_m

    @property
    def b3(self) -> float:
        """C_m/J_m (1/s)."""
        return self.C_m / self.J_m

    @property
    def b4(self) -> float:
        """1/J_m (1/(kg·m²))."""
        return 1.0 / self.J_m

    @property
    def tau1(self) -> float:
        """1/a1 (s²)."""
        return 1.0 / self.a1

    @property
    def tau2(self) -> float:
        """1/b4 = J_m (kg·m²)."""
        return 1.0 / self.b4

    @property
    def D1(self) -> float:
        """i·kd·β̄/J_l (rad/s²), bound on |d1| (eq. 7)."""
        return self.gear_ratio * self.k_d * self.beta_bar / self.J_l

    @property
    def D2(self) -> float:
        """kd·β̄/J_m (rad/s²), bound on |d2| (eq. 8)."""
        return self.k_d * self.beta_bar / self.J_m

    def state_form_coefficients(self) -> dict[str, float]:
        """Coefficients of the state form eq. 6 and the bounds eq. 7-8.

        Returns
        -------
        dict[str, float]
            Keys a1, a2, a3, b1, b2, b3, b4, tau1, tau2, D1, D2 (SI units, see the properties).
        """
        names = ("a1", "a2", "a3", "b1", "b2", "b3", "b4", "tau1", "tau2", "D1", "D2")
        return {name: getattr(self, name) for name in names}


# --------------------------------------------------------------------------------------------------
# Disturbance models


@runtime_checkable
class Disturbance(Protocol):
    """External torques (τ_l on the load, τ_m on the motor, N·m) as a function of time and state."""

    def torques(self, t: float, x1: float, x2: float, x3: float, x4: float) -> tuple[float, float]:
        ...


@dataclass(frozen=True)
class NoDisturbance:
    """No external torque."""

    def torques(self, t: float, x1: float, x2: float, x3: float, x4: float) -> tuple[float, float]:
        """Return (τ_l, τ_m) = (0, 0) N·m."""
        return 0.0, 0.0


@dataclass(frozen=True, kw_only=True)
class SinusoidalDisturbance:
    """τ_l = load_amplitude·sin(ωt), τ_m = motor_amplitude·sin(ωt) (docs/model.md#equations-of-motion-eq-1-2, experiment 1).

    Parameters
    ----------
    load_amplitude, motor_amplitude : float
        Torque amplitudes (N·m).
    frequency : float
        Angular frequency ω (rad/s).
    """

    load_amplitude: float = 0.10
    motor_amplitude: float = 0.05
    frequency: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "load_amplitude", _require_finite("load_amplitude", self.load_amplitude, "N·m"))
        object.__setattr__(
            self, "motor_amplitude", _require_finite("motor_amplitude", self.motor_amplitude, "N·m")
        )
        object.__setattr__(self, "frequency", _require_finite("frequency", self.frequency, "rad/s"))

    def torques(self, t: float, x1: float, x2: float, x3: float, x4: float) -> tuple[float, float]:
        """Return (τ_l, τ_m) in N·m at time t (s)."""
        s = math.sin(self.frequency * t)
        return self.load_amplitude * s, self.motor_amplitude * s


@dataclass(frozen=True, kw_only=True)
class ProportionalDisturbance:
    """τ_l = −k_p·x1 − k_v·x2, τ_m = −k_m·x4 (docs/model.md#equations-of-motion-eq-1-2, experiment 2).

    Parameters
    ----------
    load_position_gain : float
        k_p (N·m/rad).
    load_velocity_gain : float
        k_v (N·m·s/rad).
    motor_velocity_gain : float
        k_m (N·m·s/rad).
    """

    load_position_gain: float = 0.5
    load_velocity_gain: float = 0.1
    motor_velocity_gain: float = 0.04

    def __post_init__(self) -> None:
        for name, unit in (
            ("load_position_gain", "N·m/rad"),
            ("load_velocity_gain", "N·m·s/rad"),
            ("motor_velocity_gain", "N·m·s/rad"),
        ):
            object.__setattr__(self, name, _require_finite(name, getattr(self, name), unit))

    def torques(self, t: float, x1: float, x2: float, x3: float, x4: float) -> tuple[float, float]:
        """Return (τ_l, τ_m) in N·m for the state (rad, rad/s)."""
        return (
            -self.load_position_gain * x1 - self.load_velocity_gain * x2,
            -self.motor_velocity_gain * x4,
        )


_DISTURBANCE_KINDS: dict[str, type] = {
    "none": NoDisturbance,
    "sinusoidal": SinusoidalDisturbance,
    "proportional": ProportionalDisturbance,
}


def make_disturbance(kind: str, **params: float) -> Disturbance:
    """Build a disturbance model by name (for config files).

    Parameters
    ----------
    kind : str
        One of "none", "sinusoidal", "proportional".
    **params : float
        Fields of the chosen dataclass (e.g. ``load_amplitude=0.1``).

    Returns
    -------
    Disturbance

    Raises
    ------
    ValueError
        Unknown kind or parameter (the message lists the valid ones).
    """
    cls = _DISTURBANCE_KINDS.get(kind)
    if cls is None:
        raise ValueError(f"kind must be one of {sorted(_DISTURBANCE_KINDS)}, got {kind!r}")
    valid = [f.name for f in fields(cls)]
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} for kind {kind!r}; valid: {valid}")
    return cls(**params)


# --------------------------------------------------------------------------------------------------
# Dynamics


def dynamics(
    t: float,
    x: Sequence[float],
    u: float,
    params: PlantParams,
    disturbance: Disturbance | None = None,
) -> State:
    """Right-hand side of eq. 1 with external torques.

    Parameters
    ----------
    t : float
        Time (s); only the disturbance may depend on it.
    x : sequence of 4 float
        (θl rad, θl' rad/s, θm rad, θm' rad/s).
    u : float
        Motor torque (N·m).
    params : PlantParams
    disturbance : Disturbance or None
        External torques; None means none.

    Returns
    -------
    tuple of 4 float
        (θl', θl'', θm', θm'') in rad/s and rad/s².
    """
    x1, x2, x3, x4 = x
    p = params
    transmitted = dead_zone_torque(x3 - p.gear_ratio * x1, p.k_d, p.beta_l, p.beta_r)
    tau_l, tau_m = (0.0, 0.0) if disturbance is None else disturbance.torques(t, x1, x2, x3, x4)
    x2_dot = (p.gear_ratio * transmitted - p.C_l * x2 + tau_l) / p.J_l
    x4_dot = (u - transmitted - p.C_m * x4 + tau_m) / p.J_m
    return x2, x2_dot, x4, x4_dot


def total_energy(x: Sequence[float], params: PlantParams) -> float:
    """Kinetic energy of both inertias plus the dead-zone spring energy (J).

    With u = 0 and no disturbance it can only decrease (dE/dt = −C_l·x2² − C_m·x4²).
    """
    x1, x2, x3, x4 = x
    p = params
    return (
        0.5 * p.J_l * x2 * x2
        + 0.5 * p.J_m * x4 * x4
        + dead_zone_energy(x3 - p.gear_ratio * x1, p.k_d, p.beta_l, p.beta_r)
    )


def rk4_held_torque(x1: float, x2: float, x3: float, x4: float, drive: float, h: float, n: int,
                    ratio: float, beta_l: float, beta_r: float, c1: float, c2: float, kl: float, c4: float,
                    km: float) -> State:
    """n RK4 sub-steps of h (s) of eq. 1 with the torque held, no time forcing: the plant's hot loop.

    Plain floats only, so that :class:`Plant` runs it as Python and the batch engine
    (:mod:`ehb_hil.core.batch`) compiles this very function with numba. ``drive`` is u/J_m (rad/s²);
    the coefficients are per unit inertia (:meth:`Plant.kernel`), a proportional disturbance folded in.

    Returns
    -------
    tuple of 4 float
        The state after n·h (rad, rad/s, rad, rad/s).
    """
    # RK4 unrolled over plain floats, dead zone and eq. 1 inlined. x1' = x2 and x3' = x4, so those
    # stage derivatives are the stage velocities themselves.
    neg_beta_l = -beta_l
    h2 = 0.5 * h
    h6 = h / 6.0
    for _ in range(n):
        th = x3 - ratio * x1
        if th >= beta_r:
            pen = th - beta_r
        elif th <= neg_beta_l:
            pen = th + beta_l
        else:
            pen = 0.0
        a2 = kl * pen - c2 * x2 - c1 * x1
        a4 = drive - km * pen - c4 * x4

        y1 = x1 + h2 * x2
        y2 = x2 + h2 * a2
        y3 = x3 + h2 * x4
        y4 = x4 + h2 * a4
        th = y3 - ratio * y1
        if th >= beta_r:
            pen = th - beta_r
        elif th <= neg_beta_l:
            pen = th + beta_l
        else:
            pen = 0.0
        b2 = kl * pen - c2 * y2 - c1 * y1
        b4 = drive - km * pen - c4 * y4

        z1 = x1 + h2 * y2
        z2 = x2 + h2 * b2
        z3 = x3 + h2 * y4
        z4 = x4 + h2 * b4
        th = z3 - ratio * z1
        if th >= beta_r:
            pen = th - beta_r
        elif th <= neg_beta_l:
            pen = th + beta_l
        else:
            pen = 0.0
        e2 = kl * pen - c2 * z2 - c1 * z1
        e4 = drive - km * pen - c4 * z4

        w1 = x1 + h * z2
        w2 = x2 + h * e2
        w3 = x3 + h * z4
        w4 = x4 + h * e4
        th = w3 - ratio * w1
        if th >= beta_r:
            pen = th - beta_r
        elif th <= neg_beta_l:
            pen = th + beta_l
        else:
            pen = 0.0
        f2 = kl * pen - c2 * w2 - c1 * w1
        f4 = drive - km * pen - c4 * w4

        x1 += h6 * (x2 + 2.0 * (y2 + z2) + w2)
        x2 += h6 * (a2 + 2.0 * (b2 + e2) + f2)
        x3 += h6 * (x4 + 2.0 * (y4 + z4) + w4)
        x4 += h6 * (a4 + 2.0 * (b4 + e4) + f4)
    return x1, x2, x3, x4


def rk4_held_torque_sinusoidal(x1: float, x2: float, x3: float, x4: float, drive: float, h: float, n: int,
                               t0: float, ratio: float, beta_l: float, beta_r: float, c2: float, kl: float,
                               c4: float, km: float, fl: float, fm: float, omega: float) -> State:
    """As :func:`rk4_held_torque` from time t0 (s) with the sinusoidal disturbance's forcing:
    fl·sin(ω·t) on the load, fm·sin(ω·t) on the motor (rad/s², per unit inertia).

    sin is evaluated once per distinct stage time (start, midpoint, end), and the end value is
    reused as the next sub-step's start.
    """
    sin = math.sin
    neg_beta_l = -beta_l
    h2 = 0.5 * h
    h6 = h / 6.0
    s_start = sin(omega * t0)
    for k in range(n):
        tk = t0 + k * h
        s_mid = sin(omega * (tk + h2))
        s_end = sin(omega * (tk + h))

        th = x3 - ratio * x1
        if th >= beta_r:
            pen = th - beta_r
        elif th <= neg_beta_l:
            pen = th + beta_l
        else:
            pen = 0.0
        a2 = kl * pen - c2 * x2 + fl * s_start
        a4 = drive - km * pen - c4 * x4 + fm * s_start

        y1 = x1 + h2 * x2
        y2 = x2 + h2 * a2
        y3 = x3 + h2 * x4
        y4 = x4 + h2 * a4
        th = y3 - ratio * y1
        if th >= beta_r:
            pen = th - beta_r
        elif th <= neg_beta_l:
            pen = th + beta_l
        else:
            pen = 0.0
        b2 = kl * pen - c2 * y2 + fl * s_mid
        b4 = drive - km * pen - c4 * y4 + fm * s_mid

        z1 = x1 + h2 * y2
        z2 = x2 + h2 * b2
        z3 = x3 + h2 * y4
        z4 = x4 + h2 * b4
        th = z3 - ratio * z1
        if th >= beta_r:
            pen = th - beta_r
        elif th <= neg_beta_l:
            pen = th + beta_l
        else:
            pen = 0.0
        e2 = kl * pen - c2 * z2 + fl * s_mid
        e4 = drive - km * pen - c4 * z4 + fm * s_mid

        w1 = x1 + h * z2
        w2 = x2 + h * e2
        w3 = x3 + h * z4
        w4 = x4 + h * e4
        th = w3 - ratio * w1
        if th >= beta_r:
            pen = th - beta_r
        elif th <= neg_beta_l:
            pen = th + beta_l
        else:
            pen = 0.0
        f2 = kl * pen - c2 * w2 + fl * s_end
        f4 = drive - km * pen - c4 * w4 + fm * s_end

        x1 += h6 * (x2 + 2.0 * (y2 + z2) + w2)
        x2 += h6 * (a2 + 2.0 * (b2 + e2) + f2)
        x3 += h6 * (x4 + 2.0 * (y4 + z4) + w4)
        x4 += h6 * (a4 + 2.0 * (b4 + e4) + f4)
        s_start = s_end
    return x1, x2, x3, x4


class Plant:
    """The rig's mechanics, advanced with the motor torque held over each control period.

    Parameters
    ----------
    params : PlantParams
    integration_rate : float, keyword-only
        RK4 sub-steps per second (Hz); a step of dt uses max(1, round(dt·rate)) sub-steps.
    disturbance : Disturbance or None, keyword-only
        External torques; None means none.
    torque_limit : float or None, keyword-only
        Symmetric actuator limit |u| ≤ torque_limit (N·m); None disables it.
    x0 : sequence of 4 float, keyword-only
        Initial state (rad, rad/s, rad, rad/s).
    t0 : float, keyword-only
        Initial time (s).
    """

    def __init__(
        self,
        params: PlantParams = PlantParams(),
        *,
        integration_rate: float = 10000.0,
        disturbance: Disturbance | None = None,
        torque_limit: float | None = None,
        x0: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
        t0: float = 0.0,
    ) -> None:
        if not isinstance(params, PlantParams):
            raise ValueError(f"params must be a PlantParams, got {type(params).__name__}")
        self._params = params
        self._integration_rate = _require_positive("integration_rate", integration_rate, "Hz")
        if disturbance is not None and not callable(getattr(disturbance, "torques", None)):
            raise ValueError(
                f"disturbance must have a torques(t, x1, x2, x3, x4) method or be None, got {disturbance!r}"
            )
        self._disturbance = disturbance
        self._torque_limit = (
            None if torque_limit is None else _require_positive("torque_limit", torque_limit, "N·m")
        )
        self._x0 = self._check_state(x0)
        self._t0 = _require_finite("t0", t0, "s")
        self._configure_fast_path()
        self.reset(self._x0, self._t0)

    # -- configuration ------------------------------------------------------------------------

    @staticmethod
    def _check_state(x0: Sequence[float]) -> State:
        try:
            values = tuple(float(v) for v in x0)
        except (TypeError, ValueError):
            raise ValueError(f"x0 must be 4 finite numbers (rad, rad/s, rad, rad/s), got {x0!r}") from None
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"x0 must be 4 finite numbers (rad, rad/s, rad, rad/s), got {x0!r}")
        return values  # type: ignore[return-value]

    def _configure_fast_path(self) -> None:
        # Exact type checks: a subclass may override torques(), so it takes the generic path.
        d = self._disturbance
        p = self._params
        load_pos = load_vel = motor_vel = 0.0
        self._sin_load = self._sin_motor = self._sin_omega = 0.0
        if d is None or type(d) is NoDisturbance:
            self._advance = self._advance_autonomous
        elif type(d) is ProportionalDisturbance:
            load_pos, load_vel, motor_vel = d.load_position_gain, d.load_velocity_gain, d.motor_velocity_gain
            self._advance = self._advance_autonomous
        elif type(d) is SinusoidalDisturbance:
            self._sin_load = d.load_amplitude / p.J_l
            self._sin_motor = d.motor_amplitude / p.J_m
            self._sin_omega = d.frequency
            self._advance = self._advance_sinusoidal
        else:
            self._advance = self._advance_generic
        # Per-unit-inertia coefficients so the hot loop multiplies instead of divides; the
        # proportional disturbance is linear in the state, so it folds into them.
        self._c_x1_load = load_pos / p.J_l
        self._c_x2_load = (p.C_l + load_vel) / p.J_l
        self._c_x4_motor = (p.C_m + motor_vel) / p.J_m
        self._k_load = p.gear_ratio * p.k_d / p.J_l  # load accel per rad of flank penetration
        self._k_motor = p.k_d / p.J_m
        self._inv_jl = 1.0 / p.J_l
        self._inv_jm = 1.0 / p.J_m
        self._autonomous_coefficients = (p.gear_ratio, p.beta_l, p.beta_r, self._c_x1_load, self._c_x2_load,
                                         self._k_load, self._c_x4_motor, self._k_motor)
        self._sinusoidal_coefficients = (p.gear_ratio, p.beta_l, p.beta_r, self._c_x2_load, self._k_load,
                                         self._c_x4_motor, self._k_motor, self._sin_load, self._sin_motor,
                                         self._sin_omega)

    # -- state --------------------------------------------------------------------------------

    def reset(self, x0: Sequence[float] | None = None, t0: float = 0.0) -> None:
        """Restart from x0 (the constructor's x0 if None) at time t0 (s); the held torque becomes 0."""
        state = self._x0 if x0 is None else self._check_state(x0)
        self._x1, self._x2, self._x3, self._x4 = state
        self._t = _require_finite("t0", t0, "s")
        self._u = 0.0

    @property
    def params(self) -> PlantParams:
        """The physical constants."""
        return self._params

    @property
    def disturbance(self) -> Disturbance | None:
        """The external torque model (None: none)."""
        return self._disturbance

    @property
    def torque_limit(self) -> float | None:
        """Symmetric actuator limit (N·m), None if off; settable (a fault switches it at run time)."""
        return self._torque_limit

    @torque_limit.setter
    def torque_limit(self, limit: float | None) -> None:
        self._torque_limit = None if limit is None else _require_positive("torque_limit", limit, "N·m")

    def set_params(self, params: PlantParams) -> None:
        """Replace the physical constants from the next step on, keeping the state (a parameter drift).

        Raises
        ------
        ValueError
            ``params`` is not a PlantParams.
        """
        if not isinstance(params, PlantParams):
            raise ValueError(f"params must be a PlantParams, got {type(params).__name__}")
        self._params = params
        self._configure_fast_path()

    @property
    def integration_rate(self) -> float:
        """RK4 sub-steps per second (Hz)."""
        return self._integration_rate

    @property
    def t(self) -> float:
        """Current time (s)."""
        return self._t

    @property
    def x(self) -> State:
        """Current state (θl rad, θl' rad/s, θm rad, θm' rad/s)."""
        return (self._x1, self._x2, self._x3, self._x4)

    @property
    def twist(self) -> float:
        """θ = θm − i·θl (rad)."""
        return self._x3 - self._params.gear_ratio * self._x1

    @property
    def transmitted_torque(self) -> float:
        """D[θ] at the current state (N·m)."""
        p = self._params
        return dead_zone_torque(self.twist, p.k_d, p.beta_l, p.beta_r)

    @property
    def applied_torque(self) -> float:
        """The motor torque held over the last step, after the limit (N·m)."""
        return self._u

    def energy(self) -> float:
        """Total mechanical energy at the current state (J), see :func:`total_energy`."""
        return total_energy(self.x, self._params)

    # -- integration --------------------------------------------------------------------------

    def step(self, u: float, dt: float) -> None:
        """Hold the motor torque u (N·m) over dt (s) and advance the state.

        Uses n = max(1, round(dt·integration_rate)) fixed RK4 sub-steps of dt/n.

        Raises
        ------
        ValueError
            u not finite, or dt not a finite number > 0.
        """
        u = float(u)
        if not math.isfinite(u):
            raise ValueError(f"u must be finite (N·m), got {u!r}")
        if not dt > 0.0 or dt == math.inf:
            raise ValueError(f"dt must be a finite number > 0 (s), got {dt!r}")
        limit = self._torque_limit
        if limit is not None:
            if u > limit:
                u = limit
            elif u < -limit:
                u = -limit
        self._u = u
        n = round(dt * self._integration_rate)
        if n < 1:
            n = 1
        self._advance(u, dt / n, n)
        self._t += dt

    def kernel(self) -> tuple[str, tuple[float, ...]] | None:
        """The hot loop this plant runs and its coefficients, for a compiled batch of runs.

        Returns
        -------
        (name, coefficients) or None
            ``("autonomous", (ratio, beta_l, beta_r, c1, c2, kl, c4, km, 1/J_m))`` for
            :func:`rk4_held_torque`, ``("sinusoidal", (ratio, beta_l, beta_r, c2, kl, c4, km, fl, fm,
            ω, 1/J_m))`` for :func:`rk4_held_torque_sinusoidal`; None for a disturbance model of
            another type (it runs Python code per stage).
        """
        if self._advance == self._advance_autonomous:
            return "autonomous", self._autonomous_coefficients + (self._inv_jm,)
        if self._advance == self._advance_sinusoidal:
            return "sinusoidal", self._sinusoidal_coefficients + (self._inv_jm,)
        return None

    def _advance_autonomous(self, u: float, h: float, n: int) -> None:
        self._x1, self._x2, self._x3, self._x4 = rk4_held_torque(
            self._x1, self._x2, self._x3, self._x4, u * self._inv_jm, h, n, *self._autonomous_coefficients)

    def _advance_sinusoidal(self, u: float, h: float, n: int) -> None:
        self._x1, self._x2, self._x3, self._x4 = rk4_held_torque_sinusoidal(
            self._x1, self._x2, self._x3, self._x4, u * self._inv_jm, h, n, self._t,
            *self._sinusoidal_coefficients)

    def _advance_generic(self, u: float, h: float, n: int) -> None:
        # Any object with torques(): slower (four calls per sub-step) but exact to the model.
        p = self._params
        torques = self._disturbance.torques  # type: ignore[union-attr]
        ratio = p.gear_ratio
        beta_l = p.beta_l
        beta_r = p.beta_r
        neg_beta_l = -beta_l
        inv_jl = self._inv_jl
        inv_jm = self._inv_jm
        c2 = self._c_x2_load
        kl = self._k_load
        c4 = self._c_x4_motor
        km = self._k_motor
        drive = u * self._inv_jm
        h2 = 0.5 * h
        h6 = h / 6.0
        t0 = self._t
        x1, x2, x3, x4 = self._x1, self._x2, self._x3, self._x4
        for k in range(n):
            tk = t0 + k * h
            tm = tk + h2

            th = x3 - ratio * x1
            pen = th - beta_r if th >= beta_r else (th + beta_l if th <= neg_beta_l else 0.0)
            tl, tq = torques(tk, x1, x2, x3, x4)
            a2 = kl * pen - c2 * x2 + tl * inv_jl
            a4 = drive - km * pen - c4 * x4 + tq * inv_jm

            y1 = x1 + h2 * x2
            y2 = x2 + h2 * a2
            y3 = x3 + h2 * x4
            y4 = x4 + h2 * a4
            th = y3 - ratio * y1
            pen = th - beta_r if th >= beta_r else (th + beta_l if th <= neg_beta_l else 0.0)
            tl, tq = torques(tm, y1, y2, y3, y4)
            b2 = kl * pen - c2 * y2 + tl * inv_jl
            b4 = drive - km * pen - c4 * y4 + tq * inv_jm

            z1 = x1 + h2 * y2
            z2 = x2 + h2 * b2
            z3 = x3 + h2 * y4
            z4 = x4 + h2 * b4
            th = z3 - ratio * z1
            pen = th - beta_r if th >= beta_r else (th + beta_l if th <= neg_beta_l else 0.0)
            tl, tq = torques(tm, z1, z2, z3, z4)
            e2 = kl * pen - c2 * z2 + tl * inv_jl
            e4 = drive - km * pen - c4 * z4 + tq * inv_jm

            w1 = x1 + h * z2
            w2 = x2 + h * e2
            w3 = x3 + h * z4
            w4 = x4 + h * e4
            th = w3 - ratio * w1
            pen = th - beta_r if th >= beta_r else (th + beta_l if th <= neg_beta_l else 0.0)
            tl, tq = torques(tk + h, w1, w2, w3, w4)
            f2 = kl * pen - c2 * w2 + tl * inv_jl
            f4 = drive - km * pen - c4 * w4 + tq * inv_jm

            x1 += h6 * (x2 + 2.0 * (y2 + z2) + w2)
            x2 += h6 * (a2 + 2.0 * (b2 + e2) + f2)
            x3 += h6 * (x4 + 2.0 * (y4 + z4) + w4)
            x4 += h6 * (a4 + 2.0 * (b4 + e4) + f4)
        self._x1, self._x2, self._x3, self._x4 = x1, x2, x3, x4
