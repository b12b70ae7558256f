"""The rig's position sensors (paper Section 5, docs/model.md#sensors).

Drive side: three Hall sensors on the PMSM give the motor angle x3 to one sector, 2π/(6p) rad.
Driven side: the master-cylinder push rod (y = lead/(2π)·x1 through the ball screw) read from a digital
sensor's PWM duty cycle, quantised, noisy and one PWM period late.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ehb_hil.core.checks import require_finite as _finite
from ehb_hil.core.checks import require_integer as _integer
from ehb_hil.core.checks import require_positive as _positive

__all__ = [
    "HallSensor",
    "hall_measure",
    "PushRodReading",
    "PwmPushRodSensor",
    "angle_to_push_rod",
    "push_rod_to_angle",
    "displacement_to_angle",
    "push_rod_displacement",
    "push_rod_initial_state",
    "push_rod_measure",
]

_TWO_PI = 2.0 * math.pi
_NOISE_BLOCK = 1024
# Fraction of a PWM period within which a call time counts as on a period boundary; absorbs the
# drift of t accumulated as k·dt in floats (far below any real timing jitter).
_BOUNDARY_TOLERANCE = 1e-3


def angle_to_push_rod(x1: float, lead: float = 0.005) -> float:
    """Push-rod displacement from the driven-gear angle, y = lead/(2π)·x1.

    Parameters
    ----------
    x1 : float or numpy.ndarray
        Driven-side gear angle (rad).
    lead : float
        Ball-screw lead (m per revolution), > 0.

    Returns
    -------
    float or numpy.ndarray
        Displacement y (m); 2 rad gives 1.5915 mm with the default lead.
    """
    lead = _positive("lead", lead, "m")
    return x1 * (lead / _TWO_PI)


def push_rod_to_angle(y: float, lead: float = 0.005) -> float:
    """Driven-gear angle from the push-rod displacement, x1 = 2π·y/lead.

    Parameters
    ----------
    y : float or numpy.ndarray
        Push-rod displacement (m).
    lead : float
        Ball-screw lead (m per revolution), > 0.

    Returns
    -------
    float or numpy.ndarray
        x1 (rad).
    """
    return displacement_to_angle(y, _positive("lead", lead, "m"))


def displacement_to_angle(y: float, lead: float) -> float:
    """:func:`push_rod_to_angle` without the check of ``lead`` (the batch engine compiles it)."""
    return y * (_TWO_PI / lead)


class HallSensor:
    """Motor angle from three Hall sensors: 6 sectors per electrical revolution.

    Parameters
    ----------
    pole_pairs : int
        PMSM pole pairs p ≥ 1; the mechanical resolution is 2π/(6p) rad (0.2618 rad for p = 4).
    offset : float
        Mechanical angle where sector 0 starts (rad).

    Notes
    -----
    Sectors are counted without wrapping (the rig counts Hall transitions), so `sector` is an
    unbounded integer and `measure` the centre of that sector: unbiased, error within ±resolution/2.
    """

    def __init__(self, pole_pairs: int = 4, offset: float = 0.0) -> None:
        self._pole_pairs = _integer("pole_pairs", pole_pairs, 1)
        self._offset = _finite("offset", offset, "rad")
        self._resolution = _TWO_PI / (6 * self._pole_pairs)
        self._per_resolution = 1.0 / self._resolution
        self._first_centre = self._offset + 0.5 * self._resolution
        self._kernel = self.kernel_constants()

    @property
    def pole_pairs(self) -> int:
        """Pole pairs p."""
        return self._pole_pairs

    @property
    def offset(self) -> float:
        """Start of sector 0 (rad)."""
        return self._offset

    @property
    def resolution(self) -> float:
        """Sector width 2π/(6p) (rad)."""
        return self._resolution

    def sector(self, theta_m: float) -> int:
        """Index of the sector holding theta_m (rad); sector k spans [offset + k·res, offset + (k+1)·res)."""
        return math.floor((theta_m - self._offset) * self._per_resolution)

    def kernel_constants(self) -> tuple[float, float, float, float]:
        """The constants of :func:`hall_measure` for this sensor (rad, 1/rad, rad, rad)."""
        return (self._offset, self._per_resolution, self._resolution, self._first_centre)

    def measure(self, theta_m: float) -> float:
        """Centre of the sector holding theta_m (rad)."""
        return hall_measure(theta_m, self._kernel)


def hall_measure(theta_m: float, constants: tuple[float, float, float, float]) -> float:
    """Centre of the Hall sector holding theta_m (rad); ``constants`` from
    :meth:`HallSensor.kernel_constants` (also compiled by the batch engine, :mod:`ehb_hil.core.batch`)."""
    offset, per_resolution, resolution, first_centre = constants
    return first_centre + math.floor((theta_m - offset) * per_resolution) * resolution


@dataclass(frozen=True, slots=True)
class PushRodReading:
    """One decoded push-rod sample.

    Attributes
    ----------
    displacement : float
        Decoded push-rod displacement (m).
    duty : float
        Decoded duty cycle, 0..1.
    capture_time : float
        When the value was captured (s), a whole number of PWM periods.
    """

    displacement: float
    duty: float
    capture_time: float


class PwmPushRodSensor:
    """Push-rod displacement read from a PWM duty cycle: quantised, noisy, delayed.

    Parameters
    ----------
    lead : float
        Ball-screw lead (m per revolution); y = lead/(2π)·x1.
    span : float
        Displacement covered by duty 0..1 (m).
    range_min : float
        Displacement at duty 0 (m).
    bits : int
        Decoder resolution, 1..32; one code is span/(2^bits − 1).
    noise_std : float
        Standard deviation of the displacement noise added before encoding (m), ≥ 0.
    delay_periods : int
        Whole PWM periods between capture and availability, ≥ 0.
    pwm_frequency : float
        PWM frequency (Hz); a value is captured at each t = k/pwm_frequency.
    seed : int or None
        Seed of the noise generator; `reset` replays the same noise.

    Notes
    -----
    The capture for period k uses the x1 of the latest call at or before k/pwm_frequency (sample and
    hold), or the very first x1 if no call came earlier. A call reads the capture made
    `delay_periods` periods before its own period, or the first capture while none that old exists.
    """

    def __init__(
        self,
        lead: float = 0.005,
        span: float = 0.010,
        range_min: float = -0.001,
        bits: int = 12,
        noise_std: float = 2e-6,
        delay_periods: int = 1,
        pwm_frequency: float = 1000.0,
        seed: int | None = 0,
    ) -> None:
        self._lead = _positive("lead", lead, "m")
        self._span = _positive("span", span, "m")
        self._range_min = _finite("range_min", range_min, "m")
        self._bits = _integer("bits", bits, 1, 32)
        self._noise_std = _finite("noise_std", noise_std, "m")
        if self._noise_std < 0.0:
            raise ValueError(f"noise_std must be >= 0 (m), got {noise_std!r}")
        self._delay_periods = _integer("delay_periods", delay_periods, 0)
        self._pwm_frequency = _positive("pwm_frequency", pwm_frequency, "Hz")
        if seed is not None:
            seed = _integer("seed", seed, 0)
        self._seed = seed
        # Keep the seed sequence so reset() replays the same stream even when seed is None.
        self._seed_sequence = np.random.SeedSequence(seed)
        # The noise-burst fault's generator: a stream of its own, so the sensor's noise is unchanged.
        self._burst_sequence = np.random.SeedSequence(self._seed_sequence.entropy, spawn_key=(1,))
        self._extra_noise_std = 0.0
        self._levels = (1 << self._bits) - 1
        self._resolution = self._span / self._levels
        self._metres_per_rad = self._lead / _TWO_PI
        self._kernel = (self._pwm_frequency, float(self._delay_periods), self._metres_per_rad, self._range_min,
                        self._span, float(self._levels), self._noise_std, self._resolution)
        self.reset()

    @property
    def resolution(self) -> float:
        """One decoder code in displacement (m)."""
        return self._resolution

    @property
    def angle_resolution(self) -> float:
        """One decoder code in x1 (rad)."""
        return self._resolution / self._metres_per_rad

    @property
    def period(self) -> float:
        """PWM period (s)."""
        return 1.0 / self._pwm_frequency

    @property
    def delay_periods(self) -> int:
        """Delay in whole PWM periods."""
        return self._delay_periods

    @property
    def lead(self) -> float:
        """Ball-screw lead (m per revolution)."""
        return self._lead

    @property
    def extra_noise_std(self) -> float:
        """Std of extra displacement noise added at each capture (m), 0 = none (the noise-burst fault).

        Drawn from a generator of its own (seeded from ``seed``), so the regular noise sequence is
        the same with or without it; ``reset`` restarts it too but keeps this value.
        """
        return self._extra_noise_std

    @extra_noise_std.setter
    def extra_noise_std(self, std: float) -> None:
        std = _finite("extra_noise_std", std, "m")
        if std < 0.0:
            raise ValueError(f"extra_noise_std must be >= 0 (m), got {std!r}")
        self._extra_noise_std = std

    def reading_for_duty(self, duty: float, capture_time: float) -> PushRodReading:
        """The decoded reading of a PWM duty (0..1, quantised to the decoder's codes), e.g. a stuck duty."""
        duty = _finite("duty", duty, "")
        code = 0 if duty <= 0.0 else (self._levels if duty >= 1.0 else int(duty * self._levels + 0.5))
        return PushRodReading(displacement=self._range_min + code * self._resolution, duty=code / self._levels,
                              capture_time=capture_time)

    def reset(self) -> None:
        """Forget all captures and restart the noise generators from their seed."""
        self._rng = np.random.Generator(np.random.PCG64(self._seed_sequence))
        self._burst_rng = np.random.Generator(np.random.PCG64(self._burst_sequence))
        # Noise drawn ahead in blocks (one stream: a block's values follow the previous block's).
        self._noise_values: list[float] = []
        self._burst_values: list[float] = []
        # push_rod_measure's state and its ring of the last delay + 1 captures (codes, periods).
        self._state = push_rod_initial_state()
        self._codes = [0.0] * (self._delay_periods + 1)
        self._periods = [0.0] * (self._delay_periods + 1)

    def kernel_constants(self) -> tuple[float, ...]:
        """The constants of :func:`push_rod_measure` for this sensor: (PWM frequency Hz, delay periods,
        m/rad, range_min m, span m, codes, noise std m, resolution m)."""
        return self._kernel

    def noise_sequence(self, count: int) -> np.ndarray:
        """The first ``count`` values of the displacement noise after a reset (m), in capture order."""
        rng = np.random.Generator(np.random.PCG64(self._seed_sequence))
        if self._noise_std == 0.0:
            return np.zeros(0)
        blocks = -(-count // _NOISE_BLOCK)
        return np.concatenate([self._noise_std * rng.standard_normal(_NOISE_BLOCK) for _ in range(blocks)]
                              or [np.zeros(0)])[:count]

    def _draw_ahead(self) -> None:
        # A call captures at most delay + 1 periods: keep that many values ahead of the cursor, and
        # drop the used ones (a realtime plant runs for hours).
        need = self._delay_periods + 1
        if self._noise_std != 0.0:
            self._noise_values = self._ahead(self._noise_values, _NOISE_INDEX, need,
                                             lambda: (self._noise_std * self._rng.standard_normal(_NOISE_BLOCK)))
        if self._extra_noise_std > 0.0:
            self._burst_values = self._ahead(self._burst_values, _BURST_INDEX, need,
                                             lambda: self._burst_rng.standard_normal(_NOISE_BLOCK))

    def _ahead(self, values: list[float], cursor: int, need: int, block: Callable[[], np.ndarray]) -> list[float]:
        """``values`` with at least ``need`` left from ``state[cursor]`` on, the used ones dropped."""
        state = self._state
        used = int(state[cursor])
        if len(values) - used >= need:
            return values
        values = values[used:]
        state[cursor] = 0.0
        while len(values) < need:
            values.extend(block().tolist())
        return values

    def measure(self, t: float, x1: float) -> PushRodReading:
        """Read the sensor at time t (s) while the driven gear is at x1 (rad).

        Parameters
        ----------
        t : float
            Current time (s), non-decreasing from call to call.
        x1 : float
            Driven-side gear angle now (rad).

        Returns
        -------
        PushRodReading
            The capture made `delay_periods` PWM periods before t's period.

        Raises
        ------
        ValueError
            t earlier than the previous call's.
        """
        state = self._state
        if t < state[_LAST_T]:
            raise ValueError(f"t must be non-decreasing (s), got {t!r} after {state[_LAST_T]!r}")
        self._draw_ahead()
        code, period = push_rod_measure(t, x1, state, self._codes, self._periods, self._noise_values,
                                        self._burst_values, self._extra_noise_std, self._kernel)
        return PushRodReading(displacement=push_rod_displacement(code, self._kernel),
                              duty=code / self._levels, capture_time=period / self._pwm_frequency)


# push_rod_measure's state vector: the next period to capture (valid once HAS_NEXT is 1), the x1 held
# since the last call (rad), the last call's t (s), the ring's oldest entry and fill, the noise cursors.
_NEXT, _HAS_NEXT, _HELD_X1, _LAST_T, _HEAD, _COUNT, _NOISE_INDEX, _BURST_INDEX = range(8)


def push_rod_initial_state() -> list[float]:
    """The state of :func:`push_rod_measure` of a sensor that has made no capture."""
    return [0.0, 0.0, 0.0, -math.inf, 0.0, 0.0, 0.0, 0.0]


def _push_rod_capture(period: float, x1: float, state, codes, periods, noise, burst, extra_std: float,
                      constants: tuple[float, ...]) -> None:
    """Quantise one capture (x1 in rad plus noise, as a PWM code) into the ring of the last ones."""
    metres_per_rad, range_min, span, levels, noise_std = (constants[2], constants[3], constants[4],
                                                          constants[5], constants[6])
    displacement = x1 * metres_per_rad
    if noise_std != 0.0:
        i = int(state[_NOISE_INDEX])
        displacement += noise[i]
        state[_NOISE_INDEX] = i + 1
    if extra_std > 0.0:
        i = int(state[_BURST_INDEX])
        displacement += extra_std * burst[i]
        state[_BURST_INDEX] = i + 1
    duty = (displacement - range_min) / span
    if duty <= 0.0:
        code = 0.0
    elif duty >= 1.0:
        code = levels
    else:
        code = float(int(duty * levels + 0.5))
    size = len(codes)
    head, count = int(state[_HEAD]), int(state[_COUNT])
    if count < size:
        slot = (head + count) % size
        state[_COUNT] = count + 1
    else:  # full: the newest overwrites the oldest
        slot = head
        state[_HEAD] = (head + 1) % size
    codes[slot] = code
    periods[slot] = period


def push_rod_displacement(code: float, constants: tuple[float, ...]) -> float:
    """The displacement (m) a PWM code decodes to (``constants``: :meth:`PwmPushRodSensor.kernel_constants`)."""
    return constants[3] + code * constants[7]


def push_rod_measure(t: float, x1: float, state, codes, periods, noise, burst, extra_std: float,
                     constants: tuple[float, ...]) -> tuple[float, float]:
    """One read of the PWM push rod: the captures due by t, and the reading available at t.

    Written once for :class:`PwmPushRodSensor` (Python lists) and the compiled batch engine
    (:mod:`ehb_hil.core.batch`, numpy arrays): plain floats, indexable state, no objects.

    Parameters
    ----------
    t : float
        Call time (s), not earlier than the previous call's.
    x1 : float
        Driven-gear angle now (rad).
    state : list or array of 8 float
        See :func:`push_rod_initial_state`; updated in place.
    codes, periods : list or array of delay + 1 float
        The ring of the last captures: PWM code and period index; updated in place.
    noise, burst : sequence of float
        The displacement noise (m) and the noise burst's unit normals, in capture order, far enough
        ahead of the cursors in ``state`` (a call captures at most delay + 1 periods).
    extra_std : float
        The noise burst's standard deviation (m), 0 for none.
    constants : tuple
        :meth:`PwmPushRodSensor.kernel_constants`.

    Returns
    -------
    (code, period) : float, float
        The decoded PWM code of the capture made ``delay_periods`` periods before t's period (the
        oldest kept), and that capture's period index.

    Notes
    -----
    A call on a period boundary captures that period with its own x1; the first call, a call inside a
    period or one after skipped periods captures them with the x1 held since the previous call (only
    the last delay + 1 are kept, so older ones are not made).
    """
    frequency, delay = constants[0], constants[1]
    state[_LAST_T] = t
    cycles = t * frequency
    current = math.floor(cycles + _BOUNDARY_TOLERANCE)
    on_boundary = cycles - current <= _BOUNDARY_TOLERANCE
    has_next = state[_HAS_NEXT] != 0.0
    if has_next and current == state[_NEXT] and on_boundary:
        _push_rod_capture(float(current), x1, state, codes, periods, noise, burst, extra_std, constants)
        state[_NEXT] = current + 1.0
    elif not has_next or current >= state[_NEXT]:
        if not has_next:
            state[_NEXT] = float(current)
            state[_HAS_NEXT] = 1.0
            state[_HELD_X1] = x1
        held = state[_HELD_X1]
        first = max(state[_NEXT], current - delay)
        period = first
        while period < current:
            _push_rod_capture(period, held, state, codes, periods, noise, burst, extra_std, constants)
            period += 1.0
        _push_rod_capture(float(current), x1 if on_boundary else held, state, codes, periods, noise, burst,
                          extra_std, constants)
        state[_NEXT] = current + 1.0
    state[_HELD_X1] = x1
    oldest = int(state[_HEAD])
    return codes[oldest], periods[oldest]
