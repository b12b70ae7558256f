"""The compiled batch engine (ehb_hil.core.batch) against the offline runner, run for run.

The batch compiles the functions the offline runner runs as Python, so each run must follow the
offline run of its configuration: x1 within 1e-9 rad at every sample (two code paths: a tolerance,
never bit-for-bit), the same length and the same early stop, for every law, plants drawn at random.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehb_hil.bag.score import Thresholds
from ehb_hil.core.batch import batch_supported, group_key, run_batch
from ehb_hil.core.build import build_rig
from ehb_hil.core.offline import run_closed_loop
from ehb_hil.params import load_rig_config, merge_layers
from ehb_hil.sweep.evaluate import METRIC_COLUMNS, evaluate_chunk, evaluate_chunk_batch

#: The seven parameters of Table 1 a user varies (the gear ratio is fixed by the mechanism).
TABLE_1 = ("J_l", "J_m", "C_l", "C_m", "k_d", "beta_l", "beta_r")
SHORT = {"reference": {"duration": 1.0, "amplitude": 6.0}}


def random_plants(count: int, seed: int) -> list[dict[str, float]]:
    """Plants with each Table 1 parameter drawn within ±30 %, and their own push-rod noise seeds."""
    base = load_rig_config()["plant"]
    rng = np.random.default_rng(seed)
    plants = []
    for i in range(count):
        plant = {name: float(base[name]) * rng.uniform(0.7, 1.3) for name in TABLE_1}
        plant["push_rod.seed"] = int(rng.integers(0, 1000))
        plants.append(plant)
    return plants


def configs_for(kind: str, plants: list[dict[str, float]]) -> list[dict]:
    # "ftac_identifying": the FTAC with the identifying adaptation (its identifier compiled too).
    controller = ({"controller_type": "ftac", "adaptation": "identifying"} if kind == "ftac_identifying"
                  else {"controller_type": kind})
    return [load_rig_config(extra={**SHORT, "controller": controller, "plant": plant}) for plant in plants]


@pytest.mark.parametrize("kind", ["ftac", "adaptive", "pid", "ftac_identifying"])
def test_every_batch_run_follows_its_offline_run_within_1e_9_rad(kind: str) -> None:
    plants = [{}] + random_plants(3, seed={"ftac": 1, "adaptive": 2, "pid": 3, "ftac_identifying": 4}[kind])
    # Both plant hot loops: a sinusoidal disturbance, and a torque limit that clips.
    plants.append({"disturbance.kind": "sinusoidal", "disturbance.load_amplitude": 0.5,
                   "disturbance.motor_amplitude": 0.2, "disturbance.frequency": 7.0, "torque_limit": 40.0})
    configs = configs_for(kind, plants)
    assert len({group_key(c) for c in configs}) == 1 and all(batch_supported(c) for c in configs)
    runs = run_batch(configs)
    for config, run in zip(configs, runs):
        record = run_closed_loop(build_rig(config))
        assert run.t.size == record.t.size and run.stopped_early == record.stopped_early
        error = np.max(np.abs(run.x[:, 0] - record.x[:, 0]))
        assert error <= 1e-9, f"{kind}: batch x1 off the offline run by {error:.3g} rad"
        assert np.allclose(run.x, record.x, rtol=1e-9, atol=1e-9)
        assert np.allclose(run.u, record.u, rtol=1e-7, atol=1e-7)
        assert np.allclose(run.x1_measured, record.x1_measured, rtol=0, atol=1e-12)
        if kind == "ftac_identifying":
            assert np.allclose(run.identified, record.identified, rtol=1e-7, atol=0)
        else:
            assert run.identified is None and record.identified is None
    # The plants differ, so the runs do (the batch does not run one plant N times).
    assert len({round(float(r.x[-1, 0]), 9) for r in runs}) == len(runs)


def test_a_diverging_run_stops_at_the_sample_the_offline_run_stops() -> None:
    # A PID ten thousand times too stiff on a plant with a tenth of the load inertia runs away.
    config = load_rig_config(extra={**SHORT, "controller": {"controller_type": "pid", "pid.kp": 1e7},
                                    "plant": {"J_l": 2.6e-4}})
    (run,) = run_batch([config])
    with np.errstate(all="ignore"):
        record = run_closed_loop(build_rig(config))
    assert record.stopped_early and run.stopped_early
    assert run.t.size == record.t.size < len(build_rig(config).reference)
    finite = np.isfinite(record.x[:, 0]) & (np.abs(record.x[:, 0]) < 1e3)
    assert np.allclose(run.x[finite, 0], record.x[finite, 0], rtol=1e-9, atol=1e-9)


def test_batch_rows_equal_the_offline_rows_and_faulty_runs_go_offline() -> None:
    base = load_rig_config(extra=SHORT)
    thresholds = Thresholds(e_ideal_small=0.1, e_ideal_large=0.2, measured_limits={"max_abs_z1": 0.18})
    overrides = [{"plant": plant} for plant in random_plants(2, seed=5)]
    overrides.append({"plant": {"fault.hall_freeze_start": 0.4, "fault.hall_freeze_end": 0.45}})  # offline
    overrides.append({"plant": {"J_l": -1.0}})  # invalid: an error row in both
    assert not batch_supported(merge_layers(base, overrides[2]))
    batch = evaluate_chunk_batch(base, overrides, thresholds)
    offline = evaluate_chunk(base, overrides, thresholds)
    assert [r["passed"] for r in batch] == [r["passed"] for r in offline]
    assert batch[3]["failed_checks"] == offline[3]["failed_checks"] and batch[3]["failed_checks"].startswith("error:")
    assert batch[2] == offline[2]  # the faulty run went through the offline runner: the same row
    for b, o in zip(batch[:2], offline[:2]):
        assert b["failed_checks"] == o["failed_checks"]
        for column in METRIC_COLUMNS:
            if isinstance(o[column], float):
                assert math.isclose(b[column], o[column], rel_tol=1e-7, abs_tol=1e-9), column
            else:
                assert b[column] == o[column], column
