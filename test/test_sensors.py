"""Hall sensor and PWM push-rod sensor (paper Section 5, docs/model.md#sensors)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ehb_hil.core.sensors import (
    HallSensor,
    PushRodReading,
    PwmPushRodSensor,
    angle_to_push_rod,
    push_rod_to_angle,
)

# ---------------------------------------------------------------------------------------------
# Hall sensor


def test_hall_resolution_for_four_pole_pairs():
    assert HallSensor().resolution == pytest.approx(0.2618, abs=1e-4)
    assert HallSensor(pole_pairs=1).resolution == pytest.approx(math.pi / 3)


@pytest.mark.parametrize("pole_pairs, offset", [(1, 0.0), (4, 0.0), (4, 0.1), (7, -2.0)])
def test_hall_gives_6p_levels_per_revolution(pole_pairs, offset):
    sensor = HallSensor(pole_pairs=pole_pairs, offset=offset)
    # One revolution starting on a sector boundary covers exactly 6p sectors.
    theta = offset + 1e-9 + np.linspace(0.0, 2 * np.pi, 20000, endpoint=False)
    outputs = {round(sensor.measure(float(v)), 12) for v in theta}
    assert len(outputs) == 6 * pole_pairs
    sectors = {sensor.sector(float(v)) for v in theta}
    assert len(sectors) == 6 * pole_pairs


@given(theta=st.floats(-200.0, 200.0), offset=st.floats(-3.0, 3.0), pole_pairs=st.integers(1, 12))
def test_hall_error_within_half_a_sector(theta, offset, pole_pairs):
    sensor = HallSensor(pole_pairs=pole_pairs, offset=offset)
    half = math.pi / (6 * pole_pairs)
    assert abs(sensor.measure(theta) - theta) <= half * (1 + 1e-9)


def test_hall_sectors_start_at_offset_and_measurement_is_unbiased():
    res = 2 * math.pi / 24
    sensor = HallSensor(pole_pairs=4, offset=0.05)
    assert sensor.sector(0.05 + 1e-9) == 0
    assert sensor.sector(0.05 - 1e-9) == -1
    assert sensor.sector(0.05 + 3 * res + 1e-9) == 3
    assert sensor.measure(0.05 + 3 * res + 1e-9) == pytest.approx(0.05 + 3.5 * res)
    theta = np.random.default_rng(1).uniform(-30.0, 30.0, 20000)
    errors = np.array([sensor.measure(float(v)) for v in theta]) - theta
    assert abs(errors.mean()) < res / 50
    assert errors.std() == pytest.approx(res / math.sqrt(12), rel=0.03)  # uniform on ±res/2


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(pole_pairs=0), "pole_pairs"),
        (dict(pole_pairs=2.5), "pole_pairs"),
        (dict(pole_pairs=True), "pole_pairs"),
        (dict(pole_pairs="4"), "pole_pairs"),
        (dict(offset=math.nan), "offset"),
    ],
)
def test_hall_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        HallSensor(**kwargs)


# ---------------------------------------------------------------------------------------------
# Ball screw


def test_two_radians_is_1_59_mm():
    assert angle_to_push_rod(2.0) == pytest.approx(1.5915e-3, rel=1e-4)
    assert push_rod_to_angle(1.5915494e-3) == pytest.approx(2.0, rel=1e-7)
    # Fig. 15: 40 rad on the motor at i = 20 is 2 rad at the load, ~1.6 mm at the push rod
    assert angle_to_push_rod(40.0 / 20.0) == pytest.approx(1.6e-3, rel=0.01)


@given(x1=st.floats(-100.0, 100.0), lead=st.floats(1e-4, 0.1))
def test_push_rod_round_trip(x1, lead):
    assert push_rod_to_angle(angle_to_push_rod(x1, lead), lead) == pytest.approx(x1, rel=1e-12, abs=1e-12)
    assert angle_to_push_rod(x1, lead) == pytest.approx(lead * x1 / (2 * math.pi), rel=1e-12, abs=1e-15)


def test_ball_screw_helpers_accept_arrays_and_check_lead():
    x1 = np.array([0.0, 1.0, 2.0])
    np.testing.assert_allclose(push_rod_to_angle(angle_to_push_rod(x1)), x1)
    for bad in (0.0, -0.005, math.nan):
        with pytest.raises(ValueError, match="lead"):
            angle_to_push_rod(1.0, lead=bad)
        with pytest.raises(ValueError, match="lead"):
            push_rod_to_angle(1.0, lead=bad)


# ---------------------------------------------------------------------------------------------
# PWM push-rod sensor


def run(sensor, x1_of_step, n, dt=1e-3):
    """Call the sensor at t accumulated as k·dt in floats, as the loop does."""
    t, readings = 0.0, []
    for k in range(n):
        readings.append(sensor.measure(t, x1_of_step(k)))
        t += dt
    return readings


def test_resolution_figures():
    sensor = PwmPushRodSensor()
    assert sensor.resolution == pytest.approx(2.442e-6, rel=1e-3)
    assert sensor.angle_resolution == pytest.approx(3.07e-3, rel=1e-3)
    assert isinstance(sensor.measure(0.0, 0.0), PushRodReading)


@pytest.mark.parametrize("bits", [4, 8, 12])
def test_decoded_levels_are_multiples_of_one_code(bits):
    span, range_min = 0.010, -0.001
    code = span / (2**bits - 1)
    sensor = PwmPushRodSensor(bits=bits, noise_std=0.0, delay_periods=0)
    x1_values = np.linspace(-1.2, 11.0, 3001)  # y from −0.95 mm to 8.75 mm: inside the span
    readings = run(sensor, lambda k: float(x1_values[k]), len(x1_values))
    decoded = np.array([r.displacement for r in readings])
    duty = np.array([r.duty for r in readings])
    levels = (decoded - range_min) / code
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-6)
    np.testing.assert_allclose(duty, (decoded - range_min) / span, atol=1e-12)
    true_y = 0.005 / (2 * np.pi) * x1_values
    assert np.max(np.abs(decoded - true_y)) <= code / 2 * (1 + 1e-9)
    assert len(np.unique(np.round(levels))) > min(2**bits - 1, 3000) * 0.5


def test_clips_at_the_span_ends():
    sensor = PwmPushRodSensor(noise_std=0.0, delay_periods=0)
    high = sensor.measure(0.0, push_rod_to_angle(0.5))
    low = sensor.measure(1e-3, push_rod_to_angle(-0.5))
    assert (high.duty, high.displacement) == (1.0, pytest.approx(0.009))
    assert (low.duty, low.displacement) == (0.0, pytest.approx(-0.001))


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_a_step_shows_up_exactly_delay_periods_later(delay):
    sensor = PwmPushRodSensor(noise_std=0.0, delay_periods=delay)
    step_at = 10
    readings = run(sensor, lambda k: 2.0 if k >= step_at else 0.0, 30)
    changed = [k for k, r in enumerate(readings) if r.displacement > 1e-3]
    assert changed[0] == step_at + delay
    assert changed == list(range(step_at + delay, 30))


def test_reading_at_sample_k_is_x1_of_sample_k_minus_1_over_a_long_run():
    # A ramp makes every sample distinct; 100 s of floats accumulated in 1 ms steps must neither skip
    # nor double a capture. 32 bits make quantisation negligible against the 1 µrad ramp step.
    sensor = PwmPushRodSensor(noise_std=0.0, bits=32, span=0.2, range_min=-0.1)
    n = 100_000
    readings = run(sensor, lambda k: k * 1e-5, n)
    capture_periods = np.round(np.array([r.capture_time for r in readings]) * 1000.0).astype(int)
    expected = np.maximum(np.arange(n) - 1, 0)
    np.testing.assert_array_equal(capture_periods, expected)
    decoded_x1 = push_rod_to_angle(np.array([r.displacement for r in readings]))
    np.testing.assert_allclose(decoded_x1, expected * 1e-5, atol=1e-7)


def test_before_the_delay_has_elapsed_the_first_capture_is_returned():
    sensor = PwmPushRodSensor(noise_std=0.0, delay_periods=3)
    readings = run(sensor, lambda k: 1.0 + k, 6)
    first = readings[0]
    assert first.capture_time == 0.0
    assert readings[1] == first and readings[2] == first and readings[3] == first
    assert readings[4].capture_time == pytest.approx(1e-3)
    assert push_rod_to_angle(readings[4].displacement) == pytest.approx(2.0, abs=2e-3)


def test_slower_pwm_than_calls_updates_every_other_call():
    sensor = PwmPushRodSensor(noise_std=0.0, bits=32, pwm_frequency=500.0, delay_periods=1)
    readings = run(sensor, lambda k: 0.1 * k, 12)  # calls at 1 kHz, captures at 0, 2, 4, ... ms
    for k, reading in enumerate(readings):
        period = max(k // 2 - 1, 0)
        assert reading.capture_time == pytest.approx(period * 2e-3)
        assert push_rod_to_angle(reading.displacement) == pytest.approx(0.1 * 2 * period, abs=1e-6)


def test_sparse_calls_hold_the_latest_x1():
    # Calls every 3 ms, PWM at 1 kHz: the capture at 3k−1 ms saw the x1 given at 3k−3 ms.
    sensor = PwmPushRodSensor(noise_std=0.0, bits=32, delay_periods=1)
    readings = run(sensor, lambda k: 0.5 * k, 6, dt=3e-3)
    for k, reading in enumerate(readings[1:], start=1):
        assert reading.capture_time == pytest.approx((3 * k - 1) * 1e-3)
        assert push_rod_to_angle(reading.displacement) == pytest.approx(0.5 * (k - 1), abs=1e-6)


def test_call_between_periods_does_not_capture():
    sensor = PwmPushRodSensor(noise_std=0.0, bits=32, delay_periods=0)
    a = sensor.measure(0.0, 1.0)
    b = sensor.measure(0.0004, 2.0)  # inside period 0: still period 0's capture
    c = sensor.measure(0.001, 3.0)
    assert a == b
    assert push_rod_to_angle(c.displacement) == pytest.approx(3.0, abs=1e-6)
    # Skipping past the 2 ms boundary: the 2 ms capture saw the x1 held since 1 ms, not today's.
    d = sensor.measure(0.0025, 4.0)
    assert d.capture_time == pytest.approx(2e-3)
    assert push_rod_to_angle(d.displacement) == pytest.approx(3.0, abs=1e-6)


@pytest.mark.parametrize("bits, expected_sigma", [(32, 2e-6), (12, math.hypot(2e-6, 0.010 / 4095 / math.sqrt(12)))])
def test_noise_statistics(bits, expected_sigma):
    sensor = PwmPushRodSensor(noise_std=2e-6, bits=bits, delay_periods=0, seed=3)
    true_x1 = np.random.default_rng(7).uniform(0.0, 10.0, 5000)
    readings = run(sensor, lambda k: float(true_x1[k]), len(true_x1))
    error = np.array([r.displacement for r in readings]) - angle_to_push_rod(true_x1)
    assert abs(error.mean()) < 0.1 * expected_sigma
    assert error.std() == pytest.approx(expected_sigma, rel=0.05)


def test_noise_is_reproducible_by_seed_and_after_reset():
    def sequence(sensor):
        return [r.displacement for r in run(sensor, lambda k: 3.0 + 1e-3 * k, 3000)]

    a = PwmPushRodSensor(seed=11)
    first = sequence(a)
    assert sequence(PwmPushRodSensor(seed=11)) == first
    assert sequence(PwmPushRodSensor(seed=12)) != first
    a.reset()
    assert sequence(a) == first
    unseeded = PwmPushRodSensor(seed=None)
    run_1 = sequence(unseeded)
    unseeded.reset()
    assert sequence(unseeded) == run_1


def test_time_must_not_go_backwards():
    sensor = PwmPushRodSensor()
    sensor.measure(0.002, 0.0)
    with pytest.raises(ValueError, match="t must be non-decreasing"):
        sensor.measure(0.001, 0.0)
    sensor.reset()
    sensor.measure(0.0, 0.0)  # reset forgets the past


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(lead=0.0), "lead"),
        (dict(span=0.0), "span"),
        (dict(span=-0.01), "span"),
        (dict(range_min=math.inf), "range_min"),
        (dict(bits=0), "bits"),
        (dict(bits=33), "bits"),
        (dict(bits=12.0), "bits"),
        (dict(noise_std=-1e-6), "noise_std"),
        (dict(noise_std=math.nan), "noise_std"),
        (dict(delay_periods=-1), "delay_periods"),
        (dict(delay_periods=1.5), "delay_periods"),
        (dict(pwm_frequency=0.0), "pwm_frequency"),
        (dict(seed=-1), "seed"),
        (dict(seed="x"), "seed"),
    ],
)
def test_push_rod_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PwmPushRodSensor(**kwargs)


def test_push_rod_noise_buffer_stays_bounded_and_keeps_the_stream() -> None:
    """A realtime plant reads the push rod for hours: used noise values are dropped, and the readings
    still follow the sensor's whole noise stream (recomputed here from noise_sequence)."""
    sensor = PwmPushRodSensor(noise_std=2e-6, delay_periods=3, seed=4)
    n = 20_000
    readings = np.array([sensor.measure(k / 1000.0, 0.3).displacement for k in range(n)])
    assert len(sensor._noise_values) <= 2 * 1024
    _, _, metres_per_rad, range_min, span, levels, _, resolution = sensor.kernel_constants()
    noise = sensor.noise_sequence(n)
    capture = np.maximum(np.arange(n) - 3, 0)  # each read returns the capture 3 periods before
    codes = np.floor((0.3 * metres_per_rad + noise[capture] - range_min) / span * levels + 0.5)
    # Within half a code: a value off the stream would be a whole code (or more) away.
    assert np.allclose(readings, range_min + codes * resolution, rtol=0.0, atol=0.5 * resolution)
    assert len(set(readings.tolist())) > 3  # noisy: the stream is what is compared
