"""Dead-zone torque, paper eq. 2-5."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ehb_hil.core.deadzone import dead_zone_energy, dead_zone_torque, dead_zone_torque_array

K_D, BETA_L, BETA_R = 0.33, 0.062, 0.051  # Table 1

angles = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
positive = st.floats(min_value=1e-3, max_value=10.0)


def test_right_contact_piece():
    # θ = 0.151 is 0.1 rad past βr: D = 0.33·0.1
    assert dead_zone_torque(0.151, K_D, BETA_L, BETA_R) == pytest.approx(0.033, rel=1e-12)


def test_left_contact_piece():
    # θ = −0.162 is 0.1 rad past −βl: D = −0.33·0.1
    assert dead_zone_torque(-0.162, K_D, BETA_L, BETA_R) == pytest.approx(-0.033, rel=1e-12)


@pytest.mark.parametrize("theta", [-0.0619, -0.03, 0.0, 0.02, 0.0509])
def test_inside_gap_transmits_nothing(theta):
    assert dead_zone_torque(theta, K_D, BETA_L, BETA_R) == 0.0


@pytest.mark.parametrize("break_point", [BETA_R, -BETA_L])
def test_continuous_at_break_points(break_point):
    eps = 1e-9
    left = dead_zone_torque(break_point - eps, K_D, BETA_L, BETA_R)
    at = dead_zone_torque(break_point, K_D, BETA_L, BETA_R)
    right = dead_zone_torque(break_point + eps, K_D, BETA_L, BETA_R)
    assert at == pytest.approx(0.0, abs=1e-15)
    assert abs(left - at) <= K_D * eps * 1.01
    assert abs(right - at) <= K_D * eps * 1.01


@given(theta=angles, k_d=positive, beta=positive)
def test_symmetric_dead_zone_is_odd(theta, k_d, beta):
    assert dead_zone_torque(-theta, k_d, beta, beta) == pytest.approx(
        -dead_zone_torque(theta, k_d, beta, beta), abs=1e-12
    )


@given(theta=angles, k_d=positive, beta_l=positive, beta_r=positive)
def test_matches_piecewise_definition(theta, k_d, beta_l, beta_r):
    if theta >= beta_r:
        expected = k_d * (theta - beta_r)
    elif theta <= -beta_l:
        expected = k_d * (theta + beta_l)
    else:
        expected = 0.0
    assert dead_zone_torque(theta, k_d, beta_l, beta_r) == pytest.approx(expected, abs=1e-12)


@given(theta=angles, k_d=positive, beta_l=positive, beta_r=positive)
def test_linear_plus_bounded_remainder(theta, k_d, beta_l, beta_r):
    # eq. 3-5: D = k_d·θ + Δd with |Δd| ≤ k_d·max(βl, βr); eq. 4 gives Δd piecewise.
    delta = dead_zone_torque(theta, k_d, beta_l, beta_r) - k_d * theta
    assert abs(delta) <= k_d * max(beta_l, beta_r) * (1 + 1e-12) + 1e-12
    if theta >= beta_r:
        assert delta == pytest.approx(-k_d * beta_r, abs=1e-12)
    elif theta <= -beta_l:
        assert delta == pytest.approx(k_d * beta_l, abs=1e-12)
    else:
        assert delta == pytest.approx(-k_d * theta, abs=1e-12)


def test_array_variant_matches_scalar():
    theta = np.linspace(-0.5, 0.5, 2001)
    vectorised = dead_zone_torque_array(theta, K_D, BETA_L, BETA_R)
    scalar = np.array([dead_zone_torque(float(v), K_D, BETA_L, BETA_R) for v in theta])
    assert vectorised.shape == theta.shape
    np.testing.assert_allclose(vectorised, scalar, rtol=0, atol=1e-15)


def test_energy_is_the_integral_of_the_torque():
    from scipy.integrate import quad

    for theta in (-0.4, -0.07, -0.01, 0.03, 0.06, 0.3):
        kinks = [b for b in (-BETA_L, BETA_R) if min(0.0, theta) < b < max(0.0, theta)] or None
        integral, _ = quad(lambda s: dead_zone_torque(s, K_D, BETA_L, BETA_R), 0.0, theta, points=kinks)
        assert dead_zone_energy(theta, K_D, BETA_L, BETA_R) == pytest.approx(integral, abs=1e-12)
