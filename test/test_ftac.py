"""The FTAC law: switch function, exact derivative identities, the adaptive baseline, the generator."""

from __future__ import annotations

import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from ehb_hil.core.controllers._ftac_law import OUTPUTS
from ehb_hil.core.controllers.base import SigSwitch
from ehb_hil.core.controllers.ftac import (ESTIMATES, FiniteTimeAdaptiveController, FtacGains,
                                           nominal_prior)
from ehb_hil.core.plant import PlantParams, dynamics

REPO = pathlib.Path(__file__).resolve().parents[1]
IDX = {name: i for i, name in enumerate(OUTPUTS)}
RATES = slice(IDX["rate_tau1"], IDX["rate_D12"] + 1)


@pytest.mark.parametrize("q", [0.2, 0.34, 0.4])
@pytest.mark.parametrize("phi", [0.05, 0.25, 1.0])
def test_switch_matches_sig_outside_and_is_c3_at_phi(q, phi):
    s = SigSwitch(q, phi)
    for z in (phi * 1.5, phi * 4.0, -phi * 2.0):
        assert s.value(z) == pytest.approx(math.copysign(abs(z) ** q, z), rel=1e-12)
    funcs = s.functions
    for k, f in enumerate(funcs):
        inside, outside = f(phi * (1 - 1e-9)), f(phi * (1 + 1e-9))
        scale = abs(q * phi ** (q - k)) + 1e-300
        assert abs(inside - outside) <= 1e-6 * scale, f"derivative {k} jumps at phi"
    # Odd function, and each function is the derivative of the previous one (central differences).
    for z in np.linspace(-3 * phi, 3 * phi, 37):
        if abs(abs(z) - phi) < 1e-3 * phi:
            continue
        assert s.value(-z) == pytest.approx(-s.value(z), abs=1e-15)
        h = 1e-6 * phi
        for lower, upper in zip(funcs, funcs[1:]):
            fd = (lower(z + h) - lower(z - h)) / (2 * h)
            assert fd == pytest.approx(upper(z), rel=1e-5, abs=1e-6 * abs(q * phi ** (q - 3)))


def test_switch_rejects_bad_arguments():
    with pytest.raises(ValueError, match="q"):
        SigSwitch(1.0, 0.25)
    with pytest.raises(ValueError, match="phi"):
        SigSwitch(0.34, 0.0)


def _law(gamma_scale: float, *, finite_time: bool = True, **gains) -> FiniteTimeAdaptiveController:
    nominal = PlantParams(J_l=0.47, J_m=0.25, C_l=0.14, C_m=0.10, k_d=0.30, beta_l=0.068, beta_r=0.056)
    # Large adaptation gains so the estimate-derivative terms of H1/H2 weigh in the identity.
    gamma = dict.fromkeys(ESTIMATES, gamma_scale)
    return FiniteTimeAdaptiveController(FtacGains(gamma=gamma, **gains),
                                        nominal_prior(nominal.state_form_coefficients()),
                                        finite_time=finite_time)


def _trajectory_points():
    """States along a rough closed loop: the true plant driven by the law with true state feedback."""
    from ehb_hil.core.plant import Plant
    from ehb_hil.core.reference import Reference, ReferenceSpec

    ref = Reference(ReferenceSpec(profile="half_sine", amplitude=4.0, duration=3.5))
    table = ref.table(1e-3)
    law = _law(1e-6)
    plant = Plant(PlantParams())
    points = []
    for k in range(len(table)):
        sample = table.sample(k)
        u = law.step(k * 1e-3, plant.x, sample[:5])
        if k % 250 == 0 or abs(k * 1e-3 - ref.profile_start - math.pi) < 0.02 and k % 5 == 0:
            points.append((plant.x, sample[:5], tuple(law.estimates), u))
        plant.step(u, 1e-3)
    return points


POINTS = _trajectory_points()


@pytest.mark.parametrize("finite_time", [True, False])
def test_virtual_control_derivatives_match_the_chain_rule(finite_time):
    """dα2/dt = P2·x2' + H1 and dα3/dt = P3·x2' + H2 along the closed loop (eq. 32-33, 42-43)."""
    law = _law(1e-2, finite_time=finite_time)
    truth = PlantParams()
    checked = 0
    for x, xd, est, u in POINTS:
        out = law.evaluate(x, xd, est)
        xdot = dynamics(0.0, x, u, truth)
        # Direction of motion of everything α2, α3 depend on: states, reference, estimates.
        direction_x = (x[1], xdot[1], x[3], xdot[3])
        direction_xd = (xd[1], xd[2], xd[3], xd[4], 0.0)
        direction_est = out[RATES]
        scale = max(abs(v) for v in direction_x + direction_xd)
        h = 1e-5 / max(scale, 1.0)

        def at(sign):
            xs = tuple(a + sign * h * b for a, b in zip(x, direction_x))
            xds = tuple(a + sign * h * b for a, b in zip(xd, direction_xd))
            ests = tuple(a + sign * h * b for a, b in zip(est, direction_est))
            return law.evaluate(xs, xds, ests)

        plus, minus = at(+1), at(-1)
        for alpha, p, h_term in (("alpha2", "P2", "H1"), ("alpha3", "P3", "H2")):
            numeric = (plus[IDX[alpha]] - minus[IDX[alpha]]) / (2 * h)
            chain = out[IDX[p]] * xdot[1] + out[IDX[h_term]]
            assert numeric == pytest.approx(chain, rel=1e-4, abs=1e-4 * abs(out[IDX[h_term]]) + 1e-9), alpha
        checked += 1
    assert checked >= 15


def test_adaptive_is_ftac_with_every_lambda_zero():
    zero = dict(lambda1=0.0, lambda2=0.0, lambda7=0.0, lambda12=0.0, leakage_lambda=0.0)
    adaptive = _law(1e-3, finite_time=False)
    ftac_zero = _law(1e-3, **zero)
    ftac = _law(1e-3)
    assert adaptive.name == "adaptive" and ftac.name == "ftac"
    differs = False
    for x, xd, est, _ in POINTS:
        a, b, c = adaptive.evaluate(x, xd, est), ftac_zero.evaluate(x, xd, est), ftac.evaluate(x, xd, est)
        assert a == b
        differs |= a[0] != c[0]
    assert differs, "the finite-time terms must change the torque"


def test_estimates_follow_their_update_laws_and_reset():
    law = _law(1e-3)
    x, xd, est, _ = POINTS[5]
    law.step(0.0, x, xd)
    rates = law.last_output[RATES]
    law.step(1e-3, x, xd)
    expected = [p + 1e-3 * r for p, r in zip(law.prior, rates)]
    assert law.estimates == pytest.approx(expected, rel=1e-12)
    assert law.estimates != list(law.prior)
    law.reset()
    assert law.estimates == list(law.prior)
    assert len(law.telemetry()) == len(law.telemetry_labels) == 4 + 17


def test_gains_are_validated():
    with pytest.raises(ValueError, match="beta"):
        FtacGains(beta=1.5)
    with pytest.raises(ValueError, match="s1"):
        FtacGains(s1=0.0)
    with pytest.raises(ValueError, match="gamma"):
        FtacGains(gamma={"tau1": 1.0})


def test_generated_law_is_up_to_date():
    result = subprocess.run([sys.executable, str(REPO / "tools" / "gen_ftac.py"), "--check"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
