"""Tests for ehb_hil.core.metrics on hand-made signals whose scores are known in closed form."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ehb_hil.core.metrics import METRIC_NAMES, compute_metrics

DT = 1e-3
T = np.arange(0, 5001) * DT  # 0..5 s


def plain(result):
    assert list(result) == list(METRIC_NAMES)
    for key, value in result.items():
        assert value is None or type(value) in (float, bool), (key, type(value))
    assert type(result["diverged"]) is bool
    json.dumps(result, allow_nan=False)
    return result


def test_tracking_with_a_small_sinusoidal_error():
    x_d = 2.0 * np.abs(np.sin(T))
    z1 = 0.05 * np.sin(2 * math.pi * T)  # whole periods over [1, 5] s
    x1 = x_d + z1
    r = x_d + 0.02
    u = 3.0 * np.sin(2 * math.pi * T)
    m = plain(compute_metrics(T, x1, x_d, r, u, profile_start=1.0))
    assert m["max_abs_z1"] == pytest.approx(0.05, rel=1e-6)
    assert m["max_abs_z1_settled"] == pytest.approx(0.05, rel=1e-6)
    # RMS of a sine over whole periods is amplitude/√2; one extra endpoint sample changes it by < 1e-4.
    assert m["rms_z1"] == pytest.approx(0.05 / math.sqrt(2), rel=1e-3)
    assert m["max_abs_e_ideal"] == pytest.approx(0.07, rel=1e-3)
    expected_overshoot = max(0.0, float(np.max(x1)) - float(np.max(r)))
    assert m["overshoot"] == pytest.approx(expected_overshoot, abs=1e-12)
    assert m["time_in_band_0p1"] == 0.0
    assert m["peak_abs_u"] == pytest.approx(3.0, rel=1e-6)
    assert m["rms_u"] == pytest.approx(3.0 / math.sqrt(2), rel=1e-3)
    assert m["diverged"] is False


def test_overshoot_of_a_step_response():
    r = np.where(T >= 1.0, 1.0, 0.0)
    x1 = np.where(T >= 1.0, 1.0 + 0.2 * np.exp(-(T - 1.5) ** 2 / 0.01), 0.0)
    m = plain(compute_metrics(T, x1, r, r, np.zeros_like(T)))
    assert m["overshoot"] == pytest.approx(0.2, rel=1e-9)
    assert m["max_abs_e_ideal"] == pytest.approx(0.2, rel=1e-9)
    assert m["peak_abs_u"] == 0.0 and m["rms_u"] == 0.0


def test_no_overshoot_when_staying_below_the_ideal_peak():
    r = np.full_like(T, 1.0)
    m = plain(compute_metrics(T, 0.5 * r, r, r, r))
    assert m["overshoot"] == 0.0


def test_settled_window_and_rms_window_exclude_the_transient():
    x_d = np.zeros_like(T)
    # 0.3 rad error until 1.0 s into the profile, then 0.02 rad; profile starts at 0.5 s.
    x1 = np.where(T < 1.5, 0.3, 0.02)
    m = plain(compute_metrics(T, x1, x_d, x_d, x_d, profile_start=0.5, settle_time=1.0))
    assert m["max_abs_z1"] == pytest.approx(0.3)
    assert m["max_abs_z1_settled"] == pytest.approx(0.02)
    # Over t ≥ 0.5 s: 1.0 s at 0.3 rad then 3.5 s at 0.02 rad (sample counts 1000 and 3501).
    expected_rms = math.sqrt((1000 * 0.3**2 + 3501 * 0.02**2) / 4501)
    assert m["rms_z1"] == pytest.approx(expected_rms, rel=1e-12)
    # |z1| > 0.1 until the sample before 1.5 s, in band from 1.5 s on.
    assert m["time_in_band_0p1"] == pytest.approx(1.5 - 0.5, abs=1e-12)


def test_leaving_the_band_at_the_end_gives_none():
    x_d = np.zeros_like(T)
    x1 = np.where(T > 4.9, 0.2, 0.0)
    m = plain(compute_metrics(T, x1, x_d, x_d, x_d))
    assert m["time_in_band_0p1"] is None
    assert m["diverged"] is False


def test_band_width_is_an_option():
    x_d = np.zeros_like(T)
    x1 = 0.15 * np.exp(-T)  # |z1| ≤ 0.1 from t = ln(1.5)
    m = plain(compute_metrics(T, x1, x_d, x_d, x_d))
    first_in = math.ceil(math.log(1.5) / DT) * DT
    assert m["time_in_band_0p1"] == pytest.approx(first_in, abs=1e-9)
    wide = plain(compute_metrics(T, x1, x_d, x_d, x_d, band=0.2))
    assert wide["time_in_band_0p1"] == 0.0


def test_nan_input_is_diverged_without_raising():
    x_d = np.sin(T)
    x1 = x_d + 0.01
    x1[3000:] = np.nan
    u = np.ones_like(T)
    m = plain(compute_metrics(T, x1, x_d, x_d, u))
    assert m["diverged"] is True
    assert m["max_abs_z1"] == pytest.approx(0.01)  # over the finite part
    assert m["time_in_band_0p1"] is None  # NaN at the end counts as out of band
    assert m["peak_abs_u"] == 1.0


@pytest.mark.parametrize("name", ["x_d", "u"])
def test_infinite_input_is_diverged(name):
    signals = {"x1": np.zeros_like(T), "x_d": np.zeros_like(T), "r": np.zeros_like(T), "u": np.zeros_like(T)}
    signals[name][10] = np.inf
    m = plain(compute_metrics(T, **signals))
    assert m["diverged"] is True
    assert m["max_abs_z1"] == 0.0


def test_all_nan_gives_none_everywhere():
    nan = np.full_like(T, np.nan)
    m = plain(compute_metrics(T, nan, nan, nan, nan))
    assert m["diverged"] is True
    assert all(m[key] is None for key in METRIC_NAMES if key != "diverged")


def test_large_error_is_diverged():
    x_d = np.zeros_like(T)
    m = plain(compute_metrics(T, x_d + 11.0, x_d, x_d, x_d))
    assert m["diverged"] is True
    m = plain(compute_metrics(T, x_d + 11.0, x_d, x_d, x_d, divergence_threshold=20.0))
    assert m["diverged"] is False


def test_overflowing_statistics_are_none_not_inf():
    big = np.full(10, 1e200)
    zeros = np.zeros(10)
    m = plain(compute_metrics(np.arange(10.0), zeros, zeros, zeros, big))
    assert m["peak_abs_u"] == 1e200
    assert m["rms_u"] is None
    assert m["diverged"] is True


def test_no_samples_after_profile_start():
    zeros = np.zeros(5)
    m = plain(compute_metrics(np.arange(5.0), zeros, zeros, zeros, zeros, profile_start=10.0))
    assert m["rms_z1"] is None and m["max_abs_z1_settled"] is None and m["time_in_band_0p1"] is None
    assert m["max_abs_z1"] == 0.0


def test_metric_names_are_the_keys_in_order():
    zeros = np.zeros(3)
    assert tuple(compute_metrics(np.arange(3.0), zeros, zeros, zeros, zeros)) == METRIC_NAMES
    assert len(set(METRIC_NAMES)) == 9


def test_lists_are_accepted():
    m = plain(compute_metrics([0.0, 1.0], [0.0, 0.05], [0.0, 0.0], [0.0, 0.0], [1.0, -2.0]))
    assert m["max_abs_z1"] == 0.05 and m["peak_abs_u"] == 2.0


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"x1": np.zeros(4)}, "x1"),
        ({"u": np.zeros(6)}, "u"),
        ({"r": np.zeros((5, 1))}, "r"),
        ({"x_d": ["a"] * 5}, "x_d"),
        ({"t": np.zeros(0), "x1": np.zeros(0), "x_d": np.zeros(0), "r": np.zeros(0), "u": np.zeros(0)}, "t"),
        ({"band": 0.0}, "band"),
        ({"settle_time": -1.0}, "settle_time"),
        ({"divergence_threshold": math.nan}, "divergence_threshold"),
        ({"profile_start": math.inf}, "profile_start"),
    ],
)
def test_bad_arguments_raise(kwargs, fragment):
    args = {"t": np.arange(5.0), "x1": np.zeros(5), "x_d": np.zeros(5), "r": np.zeros(5), "u": np.zeros(5)}
    args.update(kwargs)
    with pytest.raises(ValueError) as info:
        compute_metrics(**args)
    assert str(info.value).startswith(fragment)
