"""Steady-state Kalman observer for the two-mass gear drive, with the push-rod delay in its state.

The rig measures only the motor angle (Hall sectors, 2π/(6p) rad) and the driven-gear angle (PWM push
rod, fine but one PWM period late); the backstepping law needs all of x1 = θl, x2 = θl', x3 = θm,
x4 = θm'. Differentiating those signals is too noisy (docs/model.md#sensors), so this observer predicts with the
*nominal* nonlinear model (dead zone included, RK4 with the held torque) and corrects with a constant
gain. The gain comes from the model linearised in contact, D ≈ k_d·θ (paper eq. 3 treats the rest as
a bounded disturbance), and is computed once at construction from the discrete Riccati equation.

The state is augmented with the delay chain x1(k−1), …, x1(k−n): the push rod read at sample k shows
x1(k−n), and correcting x1(k) with it directly would pull the estimate ~n ms behind. An optional
random-walk state d_m, the motor acceleration the nominal model misses, absorbs the J_m mismatch times
the commanded torque (hundreds of N·m), which white process noise alone covers only by trusting the
coarse Hall sensor more.

One gain serves both contact and gap: a second gain for the uncoupled model (``gap_gain=True``)
changed no RMS error by more than 1 % on the rig, because each sensor mostly corrects its own
inertia and the cross terms through the soft coupling are small.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from ehb_hil.core.plant import PlantParams

__all__ = ["ObserverDesign", "TwoMassObserver", "two_mass_state_matrix", "discretise", "observer_update"]

_HALL_RESOLUTION_P4 = 2.0 * math.pi / 24.0


def two_mass_state_matrix(params: PlantParams, *, coupled: bool = True) -> NDArray[np.float64]:
    """Continuous state matrix of eq. 6 for x = (θl, θl', θm, θm').

    Parameters
    ----------
    params : PlantParams
        Plant parameters (SI).
    coupled : bool, optional
        True: teeth in contact, D ≈ k_d·θ (the eq. 3 linearisation). False: inside the gap, D = 0.

    Returns
    -------
    numpy.ndarray
        4×4 matrix A (1/s, 1/s²) with x' = A·x + B·u.
    """
    ratio = params.gear_ratio
    stiffness = params.k_d if coupled else 0.0
    return np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-ratio * ratio * stiffness / params.J_l, -params.C_l / params.J_l,
             ratio * stiffness / params.J_l, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [ratio * stiffness / params.J_m, 0.0, -stiffness / params.J_m, -params.C_m / params.J_m],
        ]
    )


def _expm(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matrix exponential by scaling and squaring of a Taylor series (no scipy at runtime)."""
    norm = float(np.max(np.sum(np.abs(matrix), axis=1)))
    squarings = max(0, int(math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0)
    scaled = matrix / (2.0**squarings)
    result = np.eye(matrix.shape[0])
    term = np.eye(matrix.shape[0])
    # ‖scaled‖ ≤ 1/4: 20 terms put the truncation far below double precision.
    for order in range(1, 21):
        term = term @ scaled / order
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def discretise(
    state_matrix: NDArray[np.float64], noise_density: NDArray[np.float64], dt: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact zero-order-hold transition and process-noise covariance (Van Loan's method).

    Parameters
    ----------
    state_matrix : numpy.ndarray
        Continuous A (n×n).
    noise_density : numpy.ndarray
        Spectral density Qc of the continuous white process noise (n×n, state units²/s).
    dt : float
        Sample period (s).

    Returns
    -------
    transition : numpy.ndarray
        Φ = exp(A·dt).
    process_noise : numpy.ndarray
        Qd = ∫₀^dt exp(A·s)·Qc·exp(A·s)ᵀ ds, symmetrised.
    """
    size = state_matrix.shape[0]
    block = np.zeros((2 * size, 2 * size))
    block[:size, :size] = -state_matrix
    block[:size, size:] = noise_density
    block[size:, size:] = state_matrix.T
    exponential = _expm(block * dt)
    transition = exponential[size:, size:].T
    process_noise = transition @ exponential[:size, size:]
    return transition, 0.5 * (process_noise + process_noise.T)


def _solve_filter_riccati(
    transition: NDArray[np.float64],
    measurement: NDArray[np.float64],
    process_noise: NDArray[np.float64],
    measurement_noise: NDArray[np.float64],
) -> NDArray[np.float64]:
    """A-priori covariance P of P = F·P·Fᵀ − F·P·Hᵀ(H·P·Hᵀ + R)⁻¹H·P·Fᵀ + Q.

    This is the Riccati iteration from P = 0, doubled: after k steps of the structure-preserving
    doubling algorithm h_k is the 2^k-th iterate, so ~10 steps replace the ~650 the plain recursion
    needs with the default noise (it creeps at the rate of the slowest filter pole, and more slowly
    still for smaller noise). A few plain iterations then polish the result.
    """
    a_k = transition.T.copy()
    g_k = measurement.T @ np.linalg.solve(measurement_noise, measurement)
    h_k = process_noise.copy()
    identity = np.eye(transition.shape[0])
    for _ in range(100):
        w_inv = np.linalg.inv(identity + g_k @ h_k)
        a_next = a_k @ w_inv @ a_k
        g_next = g_k + a_k @ w_inv @ g_k @ a_k.T
        h_next = h_k + a_k.T @ h_k @ w_inv @ a_k
        change = np.max(np.abs(h_next - h_k)) / max(1.0, float(np.max(np.abs(h_next))))
        a_k, g_k, h_k = a_next, 0.5 * (g_next + g_next.T), 0.5 * (h_next + h_next.T)
        if change < 1e-15:
            break
    covariance = h_k
    for _ in range(5):
        covariance = _riccati_step(covariance, transition, measurement, process_noise, measurement_noise)
    return covariance


def _riccati_step(
    covariance: NDArray[np.float64],
    transition: NDArray[np.float64],
    measurement: NDArray[np.float64],
    process_noise: NDArray[np.float64],
    measurement_noise: NDArray[np.float64],
) -> NDArray[np.float64]:
    """One step of the filter Riccati recursion in Joseph form (keeps P symmetric positive)."""
    innovation_cov = measurement @ covariance @ measurement.T + measurement_noise
    gain = np.linalg.solve(innovation_cov, measurement @ covariance).T
    identity = np.eye(covariance.shape[0])
    corrected = (identity - gain @ measurement) @ covariance @ (identity - gain @ measurement).T
    corrected = corrected + gain @ measurement_noise @ gain.T
    predicted = transition @ corrected @ transition.T + process_noise
    return 0.5 * (predicted + predicted.T)


@dataclass(frozen=True)
class ObserverDesign:
    """The linear design behind one steady-state gain (all in the augmented state).

    The augmented state is (x1, x2, x3, x4[, d_m], x1(k−1), …, x1(k−n)), d_m the unmodelled motor
    acceleration when that state is enabled; the measurements are (Hall angle, push-rod angle).

    Attributes
    ----------
    transition : numpy.ndarray
        F, one control period of the linearised model plus the delay shift.
    process_noise : numpy.ndarray
        Q, per-period process-noise covariance.
    measurement : numpy.ndarray
        H (2×n): Hall reads x3(k), the push rod reads x1(k−n).
    measurement_noise : numpy.ndarray
        R (2×2, rad²): quantisation res²/12 plus sensor noise variance.
    prior_covariance : numpy.ndarray
        P, the steady-state a-priori covariance solving the Riccati equation.
    gain : numpy.ndarray
        K = P·Hᵀ(H·P·Hᵀ + R)⁻¹ (n×2), the correction x⁺ = x⁻ + K·(y − H·x⁻).
    """

    transition: NDArray[np.float64]
    process_noise: NDArray[np.float64]
    measurement: NDArray[np.float64]
    measurement_noise: NDArray[np.float64]
    prior_covariance: NDArray[np.float64]
    gain: NDArray[np.float64]

    def riccati_residual(self) -> float:
        """Relative residual of the steady-state Riccati equation, ‖P − Ric(P)‖∞ / ‖P‖∞."""
        step = _riccati_step(
            self.prior_covariance, self.transition, self.measurement, self.process_noise,
            self.measurement_noise,
        )
        return float(np.max(np.abs(step - self.prior_covariance)) / np.max(np.abs(self.prior_covariance)))


def _check_positive(name: str, value: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a real number > 0 ({unit}), got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0 ({unit}), got {value!r}")
    return value


def _check_non_negative(name: str, value: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a real number ≥ 0 ({unit}), got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be finite and ≥ 0 ({unit}), got {value!r}")
    return value


class TwoMassObserver:
    """Steady-state Kalman observer of (θl, θl', θm, θm') from Hall and delayed push-rod angles.

    Parameters
    ----------
    nominal : PlantParams
        The controller's belief about the plant (SI). Only J_l, J_m, C_l, C_m, k_d, beta_l, beta_r
        and gear_ratio are used.
    dt : float, optional
        Control / sample period (s).
    hall_resolution : float, optional
        Hall sector width in motor angle (rad); 2π/(6p), p = 4 by default.
    push_rod_angle_resolution : float, optional
        Push-rod quantisation step expressed in driven-gear angle (rad).
    push_rod_angle_noise_std : float, optional
        Push-rod noise standard deviation in driven-gear angle (rad).
    push_rod_delay_steps : int, optional
        The push rod read at sample k shows x1(k − push_rod_delay_steps); 0 means no delay.
    load_accel_noise : float, optional
        Standard deviation (rad/s²) of the unmodelled load acceleration, white at the sample rate
        (spectral density load_accel_noise²·dt), > 0. Covers the model error of the load side.
    motor_accel_noise : float, optional
        Same for the motor acceleration (rad/s²), > 0: the fast part of the motor-side model error.
    motor_disturbance_drift : float, optional
        Standard deviation (rad/s³) of the rate of change of an unmodelled motor acceleration d_m,
        estimated as an extra random-walk state (spectral density drift²·dt). It absorbs the J_m
        mismatch times the commanded torque, which is nearly constant over tens of ms; 0 removes the
        state (and then motor_accel_noise alone must cover that error).
    prediction_substeps : int, optional
        RK4 sub-steps per period in the prediction.
    gap_gain : bool, optional
        If True, a second gain designed for the uncoupled model is used while the predicted twist is
        inside the nominal gap. Off by default: measured no better (see the module notes).

    Notes
    -----
    Call :meth:`update` once per sample with the torque held over the previous period. The first
    call after construction or :meth:`reset` only corrects: the reset state is the prior of that
    first sample.

    The noise defaults were tuned on Table 1 rig runs (real plant and sensors, nominal model off by
    10-20 %, 20-220 N·m peaks): motor_accel_noise 30-100 changes the x4 error by < 5 %;
    motor_disturbance_drift trades slow motion (2000: −15 % x4 error) against high torque (5000:
    −12 %); load_accel_noise 1 doubles the x1 error at high torque, 10 doubles the x2 error at low.
    """

    def __init__(
        self,
        nominal: PlantParams,
        *,
        dt: float = 1e-3,
        hall_resolution: float = _HALL_RESOLUTION_P4,
        push_rod_angle_resolution: float = 3.07e-3,
        push_rod_angle_noise_std: float = 2.5e-3,
        push_rod_delay_steps: int = 1,
        load_accel_noise: float = 3.0,
        motor_accel_noise: float = 50.0,
        motor_disturbance_drift: float = 3000.0,
        prediction_substeps: int = 1,
        gap_gain: bool = False,
    ) -> None:
        for field, unit in (("J_l", "kg·m²"), ("J_m", "kg·m²"), ("k_d", "N·m/rad"),
                            ("beta_l", "rad"), ("beta_r", "rad"), ("gear_ratio", "-")):
            _check_positive(f"nominal.{field}", getattr(nominal, field, None), unit)
        for field in ("C_l", "C_m"):
            _check_non_negative(f"nominal.{field}", getattr(nominal, field, None), "N·m·s/rad")
        self._dt = _check_positive("dt", dt, "s")
        hall_resolution = _check_positive("hall_resolution", hall_resolution, "rad")
        push_rod_angle_resolution = _check_non_negative(
            "push_rod_angle_resolution", push_rod_angle_resolution, "rad")
        push_rod_angle_noise_std = _check_non_negative(
            "push_rod_angle_noise_std", push_rod_angle_noise_std, "rad")
        if push_rod_angle_resolution == 0.0 and push_rod_angle_noise_std == 0.0:
            raise ValueError(
                "push_rod_angle_resolution and push_rod_angle_noise_std must not both be 0 (rad): "
                "the push-rod measurement needs a non-zero variance")
        if isinstance(push_rod_delay_steps, bool) or not isinstance(push_rod_delay_steps, (int, np.integer)) \
                or not 0 <= push_rod_delay_steps <= 20:
            raise ValueError(f"push_rod_delay_steps must be an integer in 0..20, got {push_rod_delay_steps!r}")
        # Both > 0: with no noise on one inertia its integrator is not stabilisable in the gap model
        # (the Riccati solution is then only marginally stable).
        self._load_accel_noise = _check_positive("load_accel_noise", load_accel_noise, "rad/s²")
        self._motor_accel_noise = _check_positive("motor_accel_noise", motor_accel_noise, "rad/s²")
        self._motor_disturbance_drift = _check_non_negative(
            "motor_disturbance_drift", motor_disturbance_drift, "rad/s³")
        self._has_disturbance = self._motor_disturbance_drift > 0.0
        if isinstance(prediction_substeps, bool) or not isinstance(prediction_substeps, (int, np.integer)) \
                or not 1 <= prediction_substeps <= 100:
            raise ValueError(f"prediction_substeps must be an integer in 1..100, got {prediction_substeps!r}")
        if not isinstance(gap_gain, bool):
            raise ValueError(f"gap_gain must be a bool, got {gap_gain!r}")

        self._nominal = nominal
        self._delay_steps = int(push_rod_delay_steps)
        self._substeps = int(prediction_substeps)
        self._measurement_noise = np.diag([
            hall_resolution**2 / 12.0,
            push_rod_angle_resolution**2 / 12.0 + push_rod_angle_noise_std**2,
        ])
        self._contact_design = self._design(coupled=True)
        self._gap_design = self._design(coupled=False) if gap_gain else None

        # Per-step constants as plain floats: numpy scalars would cost ~10× in the hot loop.
        ratio = float(nominal.gear_ratio)
        self._ratio = ratio
        self._k_d = float(nominal.k_d)
        self._beta_l = float(nominal.beta_l)
        self._beta_r = float(nominal.beta_r)
        self._load_torque_gain = ratio / float(nominal.J_l)
        self._load_damping = float(nominal.C_l) / float(nominal.J_l)
        self._motor_inv_inertia = 1.0 / float(nominal.J_m)
        self._motor_damping = float(nominal.C_m) / float(nominal.J_m)
        self._contact_gain = self._gain_rows(self._contact_design)
        self._nominal_model = (self._dt, ratio, self._k_d, self._beta_l, self._beta_r, self._load_torque_gain,
                               self._load_damping, self._motor_inv_inertia, self._motor_damping)
        self._model = self._nominal_model
        self._gap_gain = self._gain_rows(self._gap_design) if self._gap_design is not None else None
        self.reset()

    # ------------------------------------------------------------------ design
    def _design(self, *, coupled: bool) -> ObserverDesign:
        n_model = 5 if self._has_disturbance else 4
        n_delay = self._delay_steps
        size = n_model + n_delay
        state_matrix = np.zeros((n_model, n_model))
        state_matrix[:4, :4] = two_mass_state_matrix(self._nominal, coupled=coupled)
        densities = [0.0, self._load_accel_noise**2, 0.0, self._motor_accel_noise**2]
        if self._has_disturbance:
            state_matrix[3, 4] = 1.0
            densities.append(self._motor_disturbance_drift**2)
        model_transition, model_noise = discretise(state_matrix, np.diag(densities) * self._dt, self._dt)
        transition = np.zeros((size, size))
        transition[:n_model, :n_model] = model_transition
        if n_delay:
            transition[n_model, 0] = 1.0
            for lag in range(1, n_delay):
                transition[n_model + lag, n_model + lag - 1] = 1.0
        process_noise = np.zeros((size, size))
        process_noise[:n_model, :n_model] = model_noise
        measurement = np.zeros((2, size))
        measurement[0, 2] = 1.0
        measurement[1, size - 1 if n_delay else 0] = 1.0
        covariance = _solve_filter_riccati(transition, measurement, process_noise, self._measurement_noise)
        innovation_cov = measurement @ covariance @ measurement.T + self._measurement_noise
        gain = np.linalg.solve(innovation_cov, measurement @ covariance).T
        matrices = (transition, process_noise, measurement, self._measurement_noise.copy(), covariance, gain)
        for matrix in matrices:
            # The per-step gain is a copy taken at construction; editing these would silently not apply.
            matrix.setflags(write=False)
        design = ObserverDesign(*matrices)
        residual = design.riccati_residual() if np.all(np.isfinite(covariance)) else math.nan
        if not residual <= 1e-9:
            raise ValueError(
                f"load_accel_noise/motor_accel_noise/motor_disturbance_drift give no steady-state gain "
                f"(Riccati residual {residual:.3g}); choose values of the order of the defaults")
        return design

    def _gain_rows(self, design: ObserverDesign) -> tuple[tuple[float, float], ...]:
        # Always five model rows (x1..x4, d_m) then the chain, so update() has one code path.
        rows = [(float(row[0]), float(row[1])) for row in design.gain]
        if not self._has_disturbance:
            rows.insert(4, (0.0, 0.0))
        return tuple(rows)

    # ------------------------------------------------------------------ properties
    @property
    def nominal(self) -> PlantParams:
        """The nominal plant parameters the observer believes."""
        return self._nominal

    @property
    def dt(self) -> float:
        """Sample period (s)."""
        return self._dt

    @property
    def push_rod_delay_steps(self) -> int:
        """Samples of push-rod delay modelled in the state."""
        return self._delay_steps

    @property
    def has_motor_disturbance(self) -> bool:
        """Whether the unmodelled motor acceleration d_m is a state (motor_disturbance_drift > 0)."""
        return self._has_disturbance

    @property
    def contact_design(self) -> ObserverDesign:
        """The Riccati design for the teeth in contact (the gain used by default)."""
        return self._contact_design

    @property
    def gap_design(self) -> ObserverDesign | None:
        """The design for the uncoupled gap, or None unless ``gap_gain=True``."""
        return self._gap_design

    def kernel_constants(self) -> tuple[Any, ...]:
        """The constants :func:`observer_update` takes after the inputs, then the chain's length:
        (model, substeps, gain, gap gain, use_gap, push_rod_delay_steps)."""
        gap = self._gap_gain
        return (self._nominal_model, self._substeps, self._contact_gain, self._contact_gain if gap is None else gap,
                gap is not None, self._delay_steps)

    @property
    def nominal_model(self) -> tuple[float, ...]:
        """The prediction model of the nominal plant: (dt, i, k_d, β_l, β_r, i/J_l, C_l/J_l, 1/J_m, C_m/J_m)."""
        return self._nominal_model

    @property
    def model(self) -> tuple[float, ...]:
        """The prediction model in use (:attr:`nominal_model`'s layout)."""
        return self._model

    def set_model(self, model: tuple[float, ...]) -> None:
        """Predict with ``model`` (an identified plant, :attr:`nominal_model`'s layout) from the next
        update on; the gain stays the nominal design's. :meth:`reset` goes back to the nominal model."""
        if len(model) != len(self._nominal_model) or model[0] != self._dt or model[1] != self._ratio:
            raise ValueError(f"set_model needs (dt, i, ...) of this observer's layout, got {model!r}")
        self._model = model

    @property
    def estimate(self) -> tuple[float, float, float, float]:
        """Current estimate (θl rad, θl' rad/s, θm rad, θm' rad/s)."""
        return (self._x1, self._x2, self._x3, self._x4)

    @property
    def motor_disturbance(self) -> float:
        """Estimated unmodelled motor acceleration d_m (rad/s²); 0 without that state.

        J_m·d_m is the torque the nominal model misses on the motor side (N·m).
        """
        return self._disturbance

    @property
    def delayed_load_angles(self) -> tuple[float, ...]:
        """Estimates of x1(k−1), …, x1(k−n) (rad)."""
        return tuple(self._chain)

    # ------------------------------------------------------------------ per-step
    def reset(self, x0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> None:
        """Restart from the state `x0` (rad, rad/s, rad, rad/s), the prior of the next sample.

        The delay chain starts at rest at x0[0] and d_m at 0. The next :meth:`update` corrects
        without predicting.
        """
        try:
            values = tuple(float(v) for v in x0)
        except (TypeError, ValueError):
            raise ValueError(f"x0 must be 4 finite numbers (rad, rad/s, rad, rad/s), got {x0!r}") from None
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"x0 must be 4 finite numbers (rad, rad/s, rad, rad/s), got {x0!r}")
        self._x1, self._x2, self._x3, self._x4 = values
        self._disturbance = 0.0
        self._chain = [values[0]] * self._delay_steps
        self._predict_next = False
        self._model = self._nominal_model

    def update(self, u_prev: float, hall_angle: float, push_rod_angle: float) -> tuple[float, float, float, float]:
        """Advance one sample: predict over the last period with `u_prev` held, then correct.

        Parameters
        ----------
        u_prev : float
            Motor torque commanded for the period that just ended (N·m).
        hall_angle : float
            Motor angle from the Hall sectors at this sample (rad).
        push_rod_angle : float
            Driven-gear angle from the push rod at this sample (rad), i.e. x1 of
            `push_rod_delay_steps` samples ago plus quantisation and noise.

        Returns
        -------
        tuple of float
            Estimate of x(k): (θl rad, θl' rad/s, θm rad, θm' rad/s).

        Raises
        ------
        ValueError
            If any input is not finite.
        """
        # x − x is 0.0 only for finite x (inf − inf and nan give nan); cheaper than three isfinite calls.
        if (u_prev - u_prev) + (hall_angle - hall_angle) + (push_rod_angle - push_rod_angle) != 0.0:
            raise ValueError(
                f"update inputs must be finite, got u_prev={u_prev!r}, hall_angle={hall_angle!r}, "
                f"push_rod_angle={push_rod_angle!r}")
        gap = self._gap_gain
        x1, x2, x3, x4, self._disturbance = observer_update(
            self._x1, self._x2, self._x3, self._x4, self._disturbance, self._chain, self._predict_next,
            u_prev, hall_angle, push_rod_angle, self._model, self._substeps, self._contact_gain,
            self._contact_gain if gap is None else gap, gap is not None)
        self._predict_next = True
        self._x1 = x1
        self._x2 = x2
        self._x3 = x3
        self._x4 = x4
        return (x1, x2, x3, x4)


def observer_update(x1: float, x2: float, x3: float, x4: float, disturbance: float, chain, predict: bool,
                    u_prev: float, hall_angle: float, push_rod_angle: float, model: tuple[float, ...],
                    substeps: int, gain: tuple[tuple[float, float], ...], gap_gain: tuple[tuple[float, float], ...],
                    use_gap: bool) -> tuple[float, float, float, float, float]:
    """One step of :class:`TwoMassObserver`: predict over the last period with ``u_prev`` held, correct.

    Written once for the observer (``chain`` a list) and the compiled batch engine
    (:mod:`ehb_hil.core.batch`, ``chain`` a numpy array): plain floats and tuples.

    Parameters
    ----------
    x1, x2, x3, x4, disturbance : float
        The estimate before the step (rad, rad/s, rad, rad/s) and d_m (rad/s²).
    chain : list or array of float
        The delayed load angles x1(k−1), …, x1(k−n) (rad); updated in place.
    predict : bool
        False for the first step after a reset (correct only).
    u_prev, hall_angle, push_rod_angle : float
        The torque held over the last period (N·m) and the two measurements (rad).
    model : tuple
        (dt, i, k_d, β_l, β_r, i/J_l, C_l/J_l, 1/J_m, C_m/J_m) of the nominal plant.
    substeps : int
        RK4 sub-steps of the prediction.
    gain, gap_gain : tuple of (float, float)
        Steady-state gain rows (x1..x4, d_m, then the chain) in contact and in the gap.
    use_gap : bool
        Whether the gap gain applies inside the dead zone.

    Returns
    -------
    tuple of 5 float
        The corrected estimate and d_m.
    """
    n = len(chain)
    if predict:
        for i in range(n - 1, 0, -1):
            chain[i] = chain[i - 1]
        if n:
            chain[0] = x1
        dt, ratio, k_d, beta_l, beta_r, load_gain, load_damping, motor_gain, motor_damping = model
        # d_m is a random walk: its best prediction is itself, held like the torque.
        motor_drive = motor_gain * u_prev + disturbance
        h = dt / substeps
        half = 0.5 * h
        sixth = h / 6.0
        for _ in range(substeps):
            # Dead-zone torque inlined: a function call per stage would be a quarter of the budget.
            twist = x3 - ratio * x1
            torque = k_d * (twist - beta_r) if twist > beta_r else (
                k_d * (twist + beta_l) if twist < -beta_l else 0.0)
            a1 = load_gain * torque - load_damping * x2
            m1 = motor_drive - motor_gain * torque - motor_damping * x4

            y1 = x1 + half * x2
            y2 = x2 + half * a1
            y3 = x3 + half * x4
            y4 = x4 + half * m1
            twist = y3 - ratio * y1
            torque = k_d * (twist - beta_r) if twist > beta_r else (
                k_d * (twist + beta_l) if twist < -beta_l else 0.0)
            a2 = load_gain * torque - load_damping * y2
            m2 = motor_drive - motor_gain * torque - motor_damping * y4

            z1 = x1 + half * y2
            z2 = x2 + half * a2
            z3 = x3 + half * y4
            z4 = x4 + half * m2
            twist = z3 - ratio * z1
            torque = k_d * (twist - beta_r) if twist > beta_r else (
                k_d * (twist + beta_l) if twist < -beta_l else 0.0)
            a3 = load_gain * torque - load_damping * z2
            m3 = motor_drive - motor_gain * torque - motor_damping * z4

            w1 = x1 + h * z2
            w2 = x2 + h * a3
            w3 = x3 + h * z4
            w4 = x4 + h * m3
            twist = w3 - ratio * w1
            torque = k_d * (twist - beta_r) if twist > beta_r else (
                k_d * (twist + beta_l) if twist < -beta_l else 0.0)
            a4 = load_gain * torque - load_damping * w2
            m4 = motor_drive - motor_gain * torque - motor_damping * w4

            x1 += sixth * (x2 + 2.0 * (y2 + z2) + w2)
            x2 += sixth * (a1 + 2.0 * (a2 + a3) + a4)
            x3 += sixth * (x4 + 2.0 * (y4 + z4) + w4)
            x4 += sixth * (m1 + 2.0 * (m2 + m3) + m4)

    rows = gain
    if use_gap:
        twist = x3 - model[1] * x1
        if -model[3] < twist < model[4]:
            rows = gap_gain
    hall_residual = hall_angle - x3
    push_residual = push_rod_angle - (chain[n - 1] if n else x1)
    x1 += rows[0][0] * hall_residual + rows[0][1] * push_residual
    x2 += rows[1][0] * hall_residual + rows[1][1] * push_residual
    x3 += rows[2][0] * hall_residual + rows[2][1] * push_residual
    x4 += rows[3][0] * hall_residual + rows[3][1] * push_residual
    disturbance += rows[4][0] * hall_residual + rows[4][1] * push_residual
    for i in range(n):
        chain[i] = chain[i] + rows[5 + i][0] * hall_residual + rows[5 + i][1] * push_residual
    return x1, x2, x3, x4, disturbance
