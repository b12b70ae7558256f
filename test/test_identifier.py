"""The identifying adaptation (ehb_hil.core.identifier): its filter, its RLS, and what it identifies.

The filter is checked against the closed-form step response of ω²/(s + ω)² (an independent
reference); the identification against the true plant of closed-loop runs with the rig's sensors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehb_hil.core.build import build_rig, nominal_params, plant_params
from ehb_hil.core.controllers.ftac import ESTIMATES
from ehb_hil.core.identifier import (
    IDENTIFIED, IdentifierSettings, PlantIdentifier, _filter, filter_coefficients, true_identified,
)
from ehb_hil.core.offline import run_closed_loop
from ehb_hil.core.plant import PlantParams
from ehb_hil.params import load_rig_config

#: A plant 20 % off Table 1 where the paper's law breaks the 6 rad limit (config/scenarios/adaptation.yaml).
OFF_PLANT = {"J_m": 0.252, "k_d": 0.396, "J_l": 0.416}
EXCITED = ("J_m", "C_m", "a1", "a3")
#: a3 = C_l/J_l is the weakest: its term a3·θl' is a tenth of θl'' on the 2 rad test.
TOLERANCE = {"J_m": 0.05, "C_m": 0.05, "a1": 0.05, "a3": 0.1}


def identifying_config(amplitude: float, plant: dict, **controller) -> dict:
    return load_rig_config(extra={
        "reference": {"profile": "half_sine", "amplitude": amplitude},
        "controller": {"controller_type": "ftac", "adaptation": "identifying", **controller},
        "plant": plant})


def test_the_filter_follows_the_closed_form_step_response() -> None:
    w, dt = 30.0, 1e-3
    c = filter_coefficients(w, dt)
    state = [0.0, 0.0]
    for k in range(1, 301):
        f, df, ddf = _filter(state, 0, 1.0, 1.0, c, 0)
        t = k * dt
        assert f == pytest.approx(1.0 - math.exp(-w * t) * (1.0 + w * t), abs=1e-12)
        assert df == pytest.approx(w * w * t * math.exp(-w * t), abs=1e-10)
        assert ddf == pytest.approx(w * w * math.exp(-w * t) * (1.0 - w * t), abs=1e-8)


def test_the_filter_is_exact_for_a_ramp_input() -> None:
    # Input x = t: F[x] = t − 2/ω + e^(−ωt)·(2/ω + t) from rest (inverse Laplace of ω²/(s²(s+ω)²)).
    w, dt = 10.0, 1e-3
    c = filter_coefficients(w, dt)
    state = [0.0, 0.0]
    for k in range(1, 501):
        f, _, _ = _filter(state, 0, (k - 1) * dt, k * dt, c, 0)
        t = k * dt
        assert f == pytest.approx(t - 2.0 / w + math.exp(-w * t) * (2.0 / w + t), abs=1e-12)


def test_at_rest_nothing_is_learnt_and_the_covariance_does_not_grow() -> None:
    identifier = PlantIdentifier(PlantParams(), 1e-3, 1)
    start = list(identifier.state)
    for k in range(5000):
        identifier.update(k * 1e-3, 0.0, 0.0, 0.0)
    assert identifier.identified() == pytest.approx(PlantIdentifier(PlantParams(), 1e-3, 1).identified(), rel=1e-12)
    # the covariances (diagonals at the same places) did not grow
    covariance = [i for i, v in enumerate(start) if v not in (0.0, 1.0)]
    assert covariance and all(identifier.state[i] <= start[i] for i in covariance)


@pytest.mark.parametrize("amplitude", [2.0, 6.0])
def test_the_half_sine_identifies_the_excited_quantities_from_the_sensors(amplitude: float) -> None:
    config = identifying_config(amplitude, OFF_PLANT)
    record = run_closed_loop(build_rig(config))
    truth = true_identified(plant_params(config["plant"]))
    prior = true_identified(nominal_params(config["controller"]))
    found = dict(zip(IDENTIFIED, record.identified))
    for name in EXCITED:
        error = abs(found[name] / truth[name] - 1.0)
        assert error < TOLERANCE[name], f"{name}: {found[name]:.4g} against the true {truth[name]:.4g}"
        prior_error = abs(prior[name] / truth[name] - 1.0)
        if prior_error > TOLERANCE[name]:  # where the prior is far off, the estimate has moved towards the truth
            assert error < prior_error / 3.0, name
    assert record.metrics()["true"]["max_abs_e_ideal"] < (0.1 if amplitude <= 2.0 else 0.2)


def test_the_estimates_stay_within_the_bound() -> None:
    config = identifying_config(6.0, {"J_m": 0.21 * 1.3, "J_l": 0.52 * 0.75}, **{"identifier.bound": 1.05})
    rig = build_rig(config)
    estimates = []
    law = rig.law
    step = law.step

    def recording_step(t, x, xd):
        estimates.append(law.identifier.identified())
        return step(t, x, xd)

    law.step = recording_step
    run_closed_loop(rig)
    prior = true_identified(nominal_params(config["controller"]))
    values = np.array(estimates)
    for j, name in enumerate(EXCITED):
        assert np.all(values[:, j] >= prior[name] / 1.05 * (1 - 1e-12)), name
        assert np.all(values[:, j] <= prior[name] * 1.05 * (1 + 1e-12)), name
    # the true J_m (+30 %) is outside the bound: the estimate sits at its edge
    assert values[-1, 0] == pytest.approx(prior["J_m"] * 1.05, rel=1e-9)


def test_the_guard_hands_the_identified_plant_to_the_observer_and_a_reset_restores_the_nominal() -> None:
    config = identifying_config(6.0, OFF_PLANT)
    config["reference"]["duration"] = 1.0
    rig = build_rig(config)
    run_closed_loop(rig)
    observer, identifier = rig.observer, rig.law.identifier
    j_m, c_m, a1, a3 = identifier.identified()[:4]
    model = observer.model
    assert model != observer.nominal_model
    assert model[7] == pytest.approx(1.0 / j_m) and model[8] == pytest.approx(c_m / j_m)
    assert model[5] * model[2] == pytest.approx(a1) and model[6] == pytest.approx(a3)
    # the law's 17 estimates are the identified plant's (k_d at the prior)
    nominal = nominal_params(config["controller"])
    k_d, width, i = nominal.k_d, max(nominal.beta_l, nominal.beta_r), nominal.gear_ratio
    expected = {"tau1": 1.0 / a1, "a2": i * a1, "a3": a3, "D1": a1 * width, "a1": a1, "a21": i * a1,
                "a31": a3, "D11": a1 * width, "tau2": j_m, "b1": i * k_d / j_m, "b2": k_d / j_m, "b3": c_m / j_m,
                "D2": k_d * width / j_m, "a11": a1, "a22": i * a1, "a32": a3, "D12": a1 * width}
    assert dict(zip(ESTIMATES, rig.law.estimates)) == pytest.approx(expected, rel=1e-12)
    observer.reset()
    rig.law.reset()
    assert observer.model == observer.nominal_model
    assert identifier.identified() == PlantIdentifier(nominal_params(config["controller"]), 1e-3, 1).identified()


def test_a_gap_restarts_the_filters_without_moving_the_estimates() -> None:
    identifier = PlantIdentifier(PlantParams(), 1e-3, 1)
    rng = np.random.default_rng(3)
    for k in range(200):  # some motion, so the estimates move
        identifier.update(k * 1e-3, 50.0 * math.sin(k * 0.05), 0.3 * k * 1e-1 + rng.normal(0, 0.01),
                          0.015 * k * 1e-1)
    before = identifier.identified()
    # 10 ms later, far from where the filters were: a restart, not a jump of 1e4 rad/s²
    identifier.update(0.21, 0.0, 500.0, 25.0)
    assert identifier.identified() == before


def test_the_paper_adaptation_stays_the_default_and_identifying_turns_the_gradient_laws_off() -> None:
    paper = build_rig(load_rig_config()).law
    assert paper.adaptation == "paper" and paper.identifier is None
    assert any(paper.gains.gamma.values()) and paper.gains.leakage_sigma > 0.0
    identifying = build_rig(identifying_config(2.0, {})).law
    assert identifying.adaptation == "identifying"
    assert not any(identifying.gains.gamma.values())
    assert identifying.gains.leakage_sigma == 0.0 and identifying.gains.leakage_lambda == 0.0
    assert identifying.gains.beta == paper.gains.beta and identifying.gains.lambda1 == paper.gains.lambda1


@pytest.mark.parametrize("name, value", [("load_bandwidth", 0.0), ("forgetting_time", -1.0),
                                         ("bound", 1.0), ("min_motor_speed", math.nan)])
def test_bad_settings_name_the_parameter(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"identifier.{name}"):
        IdentifierSettings(**{name: value})
