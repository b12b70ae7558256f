"""The parameter schema, params-file loading and validation (ehb_hil.params)."""

from __future__ import annotations

import inspect
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehb_hil import params
from ehb_hil.params import (
    FTAC_ESTIMATES,
    FTAC_GAMMA_DEFAULTS,
    SCHEMA,
    ParamError,
    ParamSpec,
    RigConfig,
    check_consistency,
    defaults,
    dump_yaml,
    load_config,
    load_yaml,
    merge,
    validate,
)
from ehb_hil.core.observer import TwoMassObserver
from ehb_hil.core.plant import PlantParams, make_disturbance
from ehb_hil.core.reference import PROFILES, ReferenceSpec
from ehb_hil.core.sensors import HallSensor, PwmPushRodSensor

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"
NODES = ("plant", "controller", "reference")
PHYSICAL = ("J_l", "J_m", "C_l", "C_m", "k_d", "beta_l", "beta_r", "gear_ratio")
# The paper's order of the 17 estimates (steps 2, 3, 4), written out independently of params.py.
ESTIMATE_ORDER = ("tau1", "a2", "a3", "D1", "a1", "a21", "a31", "D11",
                  "tau2", "b1", "b2", "b3", "D2", "a11", "a22", "a32", "D12")


def assert_one_line_error(excinfo: pytest.ExceptionInfo, *fragments: str) -> str:
    message = str(excinfo.value)
    assert type(excinfo.value) is ParamError
    assert len(message.splitlines()) == 1, message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    return message


def write(tmp_path: Path, text: str, name: str = "params.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------------
# The schema


def test_schema_holds_exactly_the_rig_parameters():
    plant = {*PHYSICAL, "integration_rate", "sample_rate", "torque_limit",
             "disturbance.kind", "disturbance.load_amplitude", "disturbance.motor_amplitude",
             "disturbance.frequency", "disturbance.load_position_gain", "disturbance.load_velocity_gain",
             "disturbance.motor_velocity_gain", "hall.pole_pairs", "hall.offset",
             "push_rod.lead", "push_rod.span", "push_rod.range_min", "push_rod.bits", "push_rod.noise_std",
             "push_rod.delay_periods", "push_rod.pwm_frequency", "push_rod.seed",
             "clock_mode", "run_duration", "command_timeout", "lockstep_resend_period", "wait_for_recorder", "clock_observers",
             "recorder_max_lead",
             *(f"fault.{kind}_{edge}" for kind in ("hall_freeze", "push_rod_freeze", "hall_dropout",
                                                    "push_rod_dropout", "noise_burst", "push_rod_delay",
                                                    "pwm_stuck", "kd_drift", "deadzone_drift", "command_loss",
                                                    "torque_limit") for edge in ("start", "end")),
             "fault.noise_burst_sigma", "fault.push_rod_delay_samples", "fault.pwm_stuck_duty",
             "fault.kd_drift_rate", "fault.deadzone_drift_rate"}
    controller = {"controller_type", "control_rate", "beta",
                  *(f"ftac.{g}" for g in ("s1", "s2", "s7", "s12", "lambda1", "lambda2", "lambda7", "lambda12",
                                          "phi", "eps1", "eps2", "eps3", "eps4", "leakage_sigma",
                                          "leakage_lambda")),
                  *(f"ftac.gamma.{name}" for name in ESTIMATE_ORDER),
                  *(f"nominal.{name}" for name in PHYSICAL),
                  *(f"observer.{name}" for name in ("load_accel_noise", "motor_accel_noise",
                                                    "motor_disturbance_drift", "push_rod_delay_steps",
                                                    "hall_pole_pairs", "push_rod_lead", "push_rod_span",
                                                    "push_rod_bits", "push_rod_noise_std")),
                  "pid.kp", "pid.ki", "pid.kd", "pid.integral_limit",
                  "adaptation",
                  *(f"identifier.{name}" for name in ("load_bandwidth", "motor_bandwidth", "forgetting_time",
                                                      "inertia_std", "friction_std", "torque_noise",
                                                      "load_accel_noise", "bound", "min_motor_speed")),
                  "clock_mode", "sensor_timeout", "diagnostics_period", "wait_for_recorder"}
    reference = {"profile", "amplitude", "period", "start", "slope", "final", "smoothing_sigma", "lead_in",
                 "duration", "clock_mode", "publish_rate", "wait_for_recorder"}
    assert tuple(SCHEMA) == NODES == params.NODES
    assert set(SCHEMA["plant"]) == plant
    assert set(SCHEMA["controller"]) == controller
    assert set(SCHEMA["reference"]) == reference
    for node, specs in SCHEMA.items():
        for name, spec in specs.items():
            assert (spec.node, spec.name) == (node, name)


def test_estimates_and_their_gains_are_in_the_paper_order():
    assert FTAC_ESTIMATES == ESTIMATE_ORDER
    assert tuple(FTAC_GAMMA_DEFAULTS) == ESTIMATE_ORDER
    gains = [name for name in SCHEMA["controller"] if name.startswith("ftac.gamma.")]
    assert gains == [f"ftac.gamma.{name}" for name in ESTIMATE_ORDER]
    assert all(defaults("controller")[f"ftac.gamma.{name}"] == FTAC_GAMMA_DEFAULTS[name] > 0.0
               for name in ESTIMATE_ORDER)
    from ehb_hil.core.controllers._ftac_law import ESTIMATES as LAW_ORDER
    assert FTAC_ESTIMATES == LAW_ORDER


def test_defaults_match_the_core_classes():
    """The schema's defaults are those of the classes they feed (drift between them fails here)."""
    plant, controller, reference = defaults("plant"), defaults("controller"), defaults("reference")
    table1 = PlantParams()
    for name in PHYSICAL:
        assert plant[name] == getattr(table1, name)
        # The controller's belief is off by 10-20 %, except the ratio it knows from the gearbox.
        error = abs(controller[f"nominal.{name}"] / plant[name] - 1.0)
        assert (error == 0.0) if name == "gear_ratio" else (0.05 <= error <= 0.2 + 1e-12), name
    sensor = inspect.signature(PwmPushRodSensor.__init__).parameters
    for name in ("lead", "span", "range_min", "bits", "noise_std", "delay_periods", "pwm_frequency", "seed"):
        assert plant[f"push_rod.{name}"] == sensor[name].default, name
    hall = inspect.signature(HallSensor.__init__).parameters
    assert (plant["hall.pole_pairs"], plant["hall.offset"]) == (hall["pole_pairs"].default, hall["offset"].default)
    spec = ReferenceSpec()
    for name in ("profile", "amplitude", "period", "slope", "final", "smoothing_sigma", "lead_in", "duration"):
        assert reference[name] == getattr(spec, name), name
    assert reference["duration"] == 3.0 * math.pi


def test_choices_are_what_the_core_accepts():
    assert set(SCHEMA["reference"]["profile"].choices) == set(PROFILES)
    for kind in SCHEMA["plant"]["disturbance.kind"].choices:
        make_disturbance(kind)  # raises for a kind the plant does not know
    with pytest.raises(ValueError):
        make_disturbance("cosine")


def test_the_observer_defaults_and_nominal_model_are_the_observers():
    controller = defaults("controller")
    nominal = PlantParams(**{name: controller[f"nominal.{name}"] for name in PHYSICAL})
    observer = inspect.signature(TwoMassObserver.__init__).parameters
    for name in ("load_accel_noise", "motor_accel_noise", "motor_disturbance_drift", "push_rod_delay_steps"):
        assert controller[f"observer.{name}"] == observer[name].default, name
    TwoMassObserver(nominal, push_rod_delay_steps=SCHEMA["controller"]["observer.push_rod_delay_steps"].maximum)
    plant = defaults("plant")
    for name in ("lead", "span", "bits", "noise_std"):
        assert controller[f"observer.push_rod_{name}"] == plant[f"push_rod.{name}"], name
    assert controller["observer.hall_pole_pairs"] == plant["hall.pole_pairs"]


def test_every_default_validates_to_itself_with_its_type():
    for node, specs in SCHEMA.items():
        for name, spec in specs.items():
            value = validate(node, name, spec.default)
            assert value == spec.default and type(value) is type(spec.default) is spec.value_type
            assert len(spec.description.splitlines()) == 1
            assert not spec.unit or f"({spec.unit})" in spec.description


def test_defaults_returns_a_fresh_dict_and_accepts_the_ros_full_name():
    first = defaults("plant")
    first["J_l"] = 99.0
    assert defaults("/plant")["J_l"] == 0.52


@pytest.mark.parametrize(
    ("node", "name", "value", "expected"),
    [
        pytest.param("plant", "J_l", "heavy", "plant.J_l: expected a float > 0 (kg·m²), got 'heavy' (string)",
                     id="string-for-float"),
        pytest.param("plant", "J_l", None, "plant.J_l: expected a float > 0 (kg·m²), got None (null)",
                     id="null-for-float"),
        pytest.param("plant", "J_l", [0.5], "got [0.5] (list)", id="list-for-float"),
        pytest.param("plant", "J_l", {"value": 1}, "(mapping)", id="mapping-for-float"),
        pytest.param("plant", "J_l", -0.1, "plant.J_l: expected a float > 0 (kg·m²), got -0.1", id="negative"),
        pytest.param("plant", "J_l", 0.0, "expected a float > 0", id="exclusive-minimum"),
        pytest.param("plant", "J_l", 0, "expected a float > 0", id="int-zero-for-positive-float"),
        pytest.param("controller", "beta", 1.5, "controller.beta: expected a float in (0.5, 1), got 1.5",
                     id="above-open-interval"),
        pytest.param("controller", "beta", 1.0, "controller.beta: expected a float in (0.5, 1), got 1.0",
                     id="open-upper-bound"),
        pytest.param("controller", "beta", 0.5, "in (0.5, 1)", id="open-lower-bound"),
        pytest.param("plant", "k_d", math.nan, "plant.k_d: expected a finite float > 0 (N·m/rad), got nan",
                     id="nan"),
        pytest.param("plant", "k_d", math.inf, "expected a finite float", id="inf"),
        pytest.param("reference", "slope", -math.inf, "reference.slope: expected a finite float (rad/s)",
                     id="unbounded-minus-inf"),
        pytest.param("plant", "J_l", 10**400, "expected a finite float", id="int-beyond-float-range"),
        pytest.param("plant", "sample_rate", "1e3", "write 1.0e+3", id="yaml11-exponent-string"),
        pytest.param("controller", "control_rate", True, "got True (bool)", id="bool-for-float"),
        pytest.param("plant", "disturbance.kind", "cosine",
                     "plant.disturbance.kind: expected one of 'none', 'sinusoidal', 'proportional', got 'cosine'",
                     id="unknown-choice"),
        pytest.param("reference", "profile", "HALF_SINE", "got 'HALF_SINE'", id="choice-is-case-sensitive"),
        pytest.param("controller", "controller_type", 1, "got 1 (int)", id="int-for-string"),
        pytest.param("plant", "push_rod.bits", True,
                     "plant.push_rod.bits: expected an int in [1, 32], got True (bool)", id="bool-for-int"),
        pytest.param("plant", "push_rod.bits", 1.5, "expected an int in [1, 32], got 1.5 (float)",
                     id="fraction-for-int"),
        pytest.param("plant", "push_rod.bits", 12.0, "got 12.0 (float)", id="whole-float-for-int"),
        pytest.param("plant", "push_rod.bits", 33, "expected an int in [1, 32], got 33", id="int-above-maximum"),
        pytest.param("plant", "push_rod.bits", 0, "got 0", id="int-below-minimum"),
        pytest.param("plant", "hall.pole_pairs", 0, "plant.hall.pole_pairs: expected an int >= 1, got 0",
                     id="pole-pairs-zero"),
        pytest.param("plant", "push_rod.seed", 2**63, "expected a 64-bit int >= 0", id="beyond-int64"),
        pytest.param("controller", "observer.push_rod_delay_steps", 21, "in [0, 20]", id="observer-delay-limit"),
        pytest.param("controller", "observer.motor_accel_noise", 0.0, "expected a float > 0 (rad/s²)",
                     id="accel-noise-zero"),
        pytest.param("controller", "nominal.C_l", 0.0, "controller.nominal.C_l: expected a float > 0",
                     id="nominal-like-plant"),
        pytest.param("plant", "torque_limit", -1.0, "expected a float >= 0 (N·m)", id="negative-torque-limit"),
        pytest.param("reference", "lead_in", -0.1, "reference.lead_in: expected a float >= 0 (s)",
                     id="negative-lead-in"),
    ],
)
def test_a_bad_value_is_a_one_line_error_naming_node_and_parameter(node, name, value, expected):
    with pytest.raises(ParamError) as excinfo:
        validate(node, name, value)
    message = assert_one_line_error(excinfo, expected)
    assert message.startswith(f"{node}.{name}: expected ")


def test_float_parameters_accept_ints_and_numpy_scalars_and_convert():
    assert validate("plant", "J_l", 1) == 1.0 and type(validate("plant", "J_l", 1)) is float
    assert type(validate("plant", "J_l", np.float32(0.5))) is float
    assert validate("plant", "J_l", Fraction(1, 4)) == 0.25
    assert type(validate("plant", "push_rod.bits", np.int64(10))) is int
    assert validate("controller", "beta", 0.999) == 0.999
    assert validate("reference", "slope", -3) == -3.0


def test_bool_and_string_specs_are_exact():
    flag = ParamSpec("log.enabled", False, "Whether to log")
    assert flag.validate(True) is True and flag.ros_type_name == "PARAMETER_BOOL"
    for value in (1, 0, "true", None):
        with pytest.raises(ParamError) as excinfo:
            flag.validate(value)
        assert_one_line_error(excinfo, "log.enabled: expected a bool, got")
    label = ParamSpec("label", "x", "A free-form label")
    assert label.validate("anything") == "anything"
    with pytest.raises(ParamError, match="expected a string, got b'x'"):
        label.validate(b"x")


def test_spec_describes_itself_for_ros_descriptors():
    beta = SCHEMA["controller"]["beta"]
    assert (beta.qualified_name, beta.constraint, beta.ros_type_name) == (
        "controller.beta", "float in (0.5, 1)", "PARAMETER_DOUBLE")
    assert SCHEMA["plant"]["push_rod.bits"].constraint == "int in [1, 32]"
    assert SCHEMA["plant"]["push_rod.bits"].ros_type_name == "PARAMETER_INTEGER"
    assert SCHEMA["reference"]["profile"].ros_type_name == "PARAMETER_STRING"


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"name": "bad name", "default": 1.0, "description": "x"}, "dotted identifiers"),
        ({"name": "a..b", "default": 1.0, "description": "x"}, "dotted identifiers"),
        ({"name": "a", "default": None, "description": "x"}, "default must be"),
        ({"name": "a", "default": 1.0, "description": "two\nlines"}, "one non-empty line"),
        ({"name": "a", "default": 1.0, "description": "no unit", "unit": "m"}, "(m)"),
        ({"name": "a", "default": -1.0, "description": "x", "minimum": 0.0}, "a: expected a float >= 0"),
        ({"name": "a", "default": "x", "description": "x", "minimum": 0.0}, "bounds apply only"),
        ({"name": "a", "default": "x", "description": "x", "choices": ("y",)}, "expected one of 'y'"),
        ({"name": "a", "default": 1, "description": "x", "choices": ("1",)}, "choices must be"),
        ({"name": "a", "default": 1.0, "description": "x", "minimum": 2.0, "maximum": 1.0}, "minimum"),
    ],
)
def test_a_malformed_spec_is_refused_when_declared(kwargs, fragment):
    with pytest.raises(ValueError, match=None) as excinfo:
        ParamSpec(**kwargs)
    assert fragment in str(excinfo.value)


def test_unknown_node_and_parameter_are_one_line_errors():
    with pytest.raises(ParamError) as excinfo:
        validate("plnat", "J_l", 1.0)
    assert_one_line_error(excinfo, "unknown node 'plnat'", "valid nodes: plant, controller, reference")
    with pytest.raises(ParamError) as excinfo:
        validate("plant", "disturbance.frequncy", 1.0)
    assert_one_line_error(excinfo, "unknown parameter 'plant.disturbance.frequncy'",
                          "did you mean 'disturbance.frequency'?")
    with pytest.raises(ParamError) as excinfo:
        validate("plant", "control_rate", 1000.0)
    assert_one_line_error(excinfo, "it is a parameter of node 'controller'")
    with pytest.raises(ParamError) as excinfo:
        validate("plant", "push_rod", 1.0)
    assert_one_line_error(excinfo, "plant.push_rod is a group of parameters (push_rod.lead,", "not a value")
    with pytest.raises(ParamError) as excinfo:
        validate("plant", 3, 1.0)
    assert_one_line_error(excinfo, "parameter names must be strings, got 3 (int)")


def test_error_messages_are_one_line_even_for_multiline_values():
    with pytest.raises(ParamError) as excinfo:
        validate("reference", "profile", "half\nsine")
    assert_one_line_error(excinfo, r"got 'half\nsine'")
    assert str(ParamError("a\n  b\r\n\nc")) == "a b c"


# --------------------------------------------------------------------------------------------------
# Params files

GOOD_FILE = """\
plant:
  ros__parameters:
    J_l: 0.6
    sample_rate: 1000            # an int-looking float is fine either way
    disturbance:
      kind: sinusoidal
      frequency: 3
    push_rod:
      bits: 10
controller:
  ros__parameters:
    beta: 0.75
    ftac:
      gamma:
        tau1: 2.0e-4
"""


def test_load_yaml_returns_only_the_given_parameters_converted(tmp_path):
    loaded = load_yaml(write(tmp_path, GOOD_FILE))
    assert loaded == {
        "plant": {"J_l": 0.6, "sample_rate": 1000.0, "disturbance.kind": "sinusoidal",
                  "disturbance.frequency": 3.0, "push_rod.bits": 10},
        "controller": {"beta": 0.75, "ftac.gamma.tau1": 2.0e-4},
    }
    assert type(loaded["plant"]["disturbance.frequency"]) is float
    assert type(loaded["plant"]["push_rod.bits"]) is int


def test_nested_dotted_and_mixed_keys_are_the_same_parameters(tmp_path):
    nested = "plant:\n  ros__parameters:\n    push_rod:\n      bits: 8\n      seed: 3\n    hall: {pole_pairs: 2}\n"
    dotted = "plant:\n  ros__parameters:\n    push_rod.bits: 8\n    push_rod.seed: 3\n    hall.pole_pairs: 2\n"
    mixed = "/plant:\n  ros__parameters:\n    push_rod: {bits: 8}\n    push_rod.seed: 3\n    hall.pole_pairs: 2\n"
    expected = {"plant": {"push_rod.bits": 8, "push_rod.seed": 3, "hall.pole_pairs": 2}}
    for index, text in enumerate((nested, dotted, mixed)):
        assert load_yaml(write(tmp_path, text, f"{index}.yaml")) == expected
    deep = "controller:\n  ros__parameters:\n    ftac.gamma: {D12: 0.5}\n    ftac: {gamma.D1: 0.25}\n"
    assert load_yaml(write(tmp_path, deep)) == {"controller": {"ftac.gamma.D12": 0.5, "ftac.gamma.D1": 0.25}}


def test_an_empty_ros_parameters_overrides_nothing(tmp_path):
    assert load_yaml(write(tmp_path, "reference:\n  ros__parameters:\n")) == {"reference": {}}


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        pytest.param("plant:\n  J_l: 0.5\n", ["plant: missing 'ros__parameters'"], id="missing-ros-parameters"),
        pytest.param("plant: 3\n", ["plant: missing 'ros__parameters'"], id="node-is-a-scalar"),
        pytest.param("plant:\n  ros__parameters: {J_l: 0.5}\n  extra: 1\n",
                     ["unexpected key 'extra' next to 'ros__parameters'"], id="key-next-to-ros-parameters"),
        pytest.param("plant:\n  ros__parameters: [1, 2]\n", ["plant.ros__parameters: expected a mapping"],
                     id="ros-parameters-is-a-list"),
        pytest.param("brake:\n  ros__parameters: {}\n",
                     ["unknown node 'brake' (valid nodes: plant, controller, reference)"], id="unknown-node"),
        pytest.param("plant:\n  ros__parameters: {J_x: 0.5}\n",
                     ["unknown parameter 'plant.J_x' (did you mean"], id="unknown-parameter"),
        pytest.param("plant:\n  ros__parameters:\n    push_rod: {bitz: 3}\n",
                     ["unknown parameter 'plant.push_rod.bitz' (did you mean 'push_rod.bits'?)"],
                     id="unknown-nested-parameter"),
        pytest.param("plant:\n  ros__parameters:\n    rod: {bits: 3}\n", ["unknown parameter 'plant.rod'"],
                     id="unknown-group"),
        pytest.param("plant:\n  ros__parameters:\n    J_l: {value: 0.5}\n",
                     ["plant.J_l: expected a float > 0 (kg·m²), got {'value': 0.5} (mapping)"],
                     id="mapping-for-a-value"),
        pytest.param("plant:\n  ros__parameters:\n    push_rod: 3\n", ["plant.push_rod is a group"],
                     id="value-for-a-group"),
        pytest.param("plant:\n  ros__parameters:\n    push_rod: {bits: 8}\n    push_rod.bits: 9\n",
                     ["plant.push_rod.bits is given twice"], id="nested-and-dotted-twice"),
        pytest.param("plant:\n  ros__parameters: {}\n/plant:\n  ros__parameters: {}\n",
                     ["node 'plant' is given twice"], id="node-twice"),
        pytest.param("controller:\n  ros__parameters:\n    beta: 1.5\n",
                     ["controller.beta: expected a float in (0.5, 1), got 1.5"], id="out-of-range"),
        pytest.param("plant:\n  ros__parameters:\n    push_rod.bits: 1.5\n",
                     ["plant.push_rod.bits: expected an int"], id="float-for-int"),
        pytest.param("plant:\n  ros__parameters:\n    J_l: .nan\n", ["expected a finite float"], id="nan"),
        pytest.param("plant:\n  ros__parameters:\n    yes: 1\n",
                     ["parameter names must be strings, got True (bool)", "yes/no/on/off"], id="bool-key"),
        pytest.param("", ["the file is empty"], id="empty-file"),
        pytest.param("- plant\n", ["expected a mapping of node names at the top level, got ['plant'] (list)"],
                     id="top-level-list"),
        pytest.param("3: {ros__parameters: {}}\n", ["node names must be strings"], id="int-node-name"),
        pytest.param("plant:\n  ros__parameters:\n    J_l: 0.5\n   C_l: 0.1\n", [":4:", "YAML syntax error"],
                     id="syntax-error-line"),
        pytest.param("plant:\n  ros__parameters:\n    J_l: [0.5\n", ["YAML syntax error"], id="unclosed-flow"),
        pytest.param("plant: {}\n---\nplant: {}\n", [":2:", "YAML syntax error"], id="two-documents"),
        pytest.param("plant:\n  ros__parameters:\n    J_l: !!python/object:os.system {}\n",
                     [":3:", "unsupported YAML tag", "python/object"], id="python-object-tag"),
        pytest.param("plant:\n  ros__parameters:\n    J_l: !!python/name:os.system\n",
                     [":3:", "unsupported YAML tag"], id="python-name-tag"),
        pytest.param("plant:\n  ros__parameters:\n    J_l: 0.5\x07\n", [":3:", "YAML syntax error"],
                     id="control-character"),
        pytest.param("plant:\n  ros__parameters:\n    push_rod.seed: " + "1" * 5000 + "\n",
                     ["YAML value cannot be read"], id="int-beyond-str-digits"),
        pytest.param("plant:\n  ros__parameters:\n    hall.offset: 2001-02-30\n", ["YAML value cannot be read"],
                     id="impossible-date"),
        pytest.param("plant:\n  ros__parameters:\n    hall.offset: 2001-02-03\n",
                     ["plant.hall.offset: expected a float (rad), got datetime.date(2001, 2, 3) (date)"],
                     id="date-for-float"),
    ],
)
def test_a_bad_file_is_a_one_line_error_naming_the_file(tmp_path, text, fragments):
    path = write(tmp_path, text)
    with pytest.raises(ParamError) as excinfo:
        load_yaml(path)
    message = assert_one_line_error(excinfo, *fragments)
    assert message.startswith(str(path)), message


def test_a_yaml_alias_bomb_is_refused_without_walking_it(tmp_path):
    # 2^40 paths through maps if walked: the loader must reject the unknown group at its top.
    levels = ["l0: &l0 {a: 1, b: 1}"] + [f"l{k}: &l{k} {{a: *l{k - 1}, b: *l{k - 1}}}" for k in range(1, 41)]
    text = "plant:\n  ros__parameters:\n" + "".join(f"    {line}\n" for line in levels)
    with pytest.raises(ParamError) as excinfo:
        load_yaml(write(tmp_path, text))
    assert_one_line_error(excinfo, "unknown parameter 'plant.l0'")


def test_missing_directory_and_non_utf8_files_are_one_line_errors(tmp_path):
    cases = [(tmp_path / "absent.yaml", "cannot read the file"), (tmp_path, "cannot read the file")]
    binary = tmp_path / "latin1.yaml"
    binary.write_bytes("plant:\n  ros__parameters: {hall.offset: 0.0}  # \xb0\n".encode("latin-1"))
    cases.append((binary, "not UTF-8"))
    for path, fragment in cases:
        with pytest.raises(ParamError) as excinfo:
            load_yaml(path)
        assert_one_line_error(excinfo, str(path), fragment)


def test_a_directory_is_an_unreadable_file(tmp_path):
    """A real read error that root cannot bypass (file modes do not stop root)."""
    with pytest.raises(ParamError) as excinfo:
        load_yaml(tmp_path)
    assert_one_line_error(excinfo, str(tmp_path), "cannot read the file")


def test_a_read_error_is_a_one_line_error_even_as_root(tmp_path, monkeypatch):
    """Root ignores file modes, so a permission error is faked to exercise that path."""
    path = write(tmp_path, GOOD_FILE)

    def refuse(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_text", refuse)
    with pytest.raises(ParamError) as excinfo:
        load_yaml(path)
    assert_one_line_error(excinfo, f"{path}: cannot read the file: Permission denied")


# --------------------------------------------------------------------------------------------------
# Merging and the whole configuration


def test_merge_fills_defaults_and_later_layers_win():
    assert merge() == {node: defaults(node) for node in NODES}
    merged = merge({"plant": {"J_l": 1, "J_m": 0.3}}, {"/plant": {"J_l": 2.0}, "reference": {"amplitude": 4}})
    assert merged["plant"]["J_l"] == 2.0 and merged["plant"]["J_m"] == 0.3
    assert merged["reference"]["amplitude"] == 4.0 and type(merged["reference"]["amplitude"]) is float
    assert merged["controller"] == defaults("controller")
    assert list(merged["plant"]) == list(SCHEMA["plant"])


@pytest.mark.parametrize(
    ("layers", "fragments"),
    [
        (({"plant": {"J_l": -1.0}},), ["layer 1: plant.J_l: expected a float > 0"]),
        (({}, {"brake": {}}), ["layer 2: unknown node 'brake'"]),
        (({"plant": {"J_x": 1.0}},), ["layer 1: unknown parameter 'plant.J_x'"]),
        (({"plant": 3},), ["layer 1: plant: expected a mapping of parameter names"]),
        (([("plant", {})],), ["layer 1: expected a mapping of node names"]),
    ],
)
def test_merge_validates_every_layer(layers, fragments):
    with pytest.raises(ParamError) as excinfo:
        merge(*layers)
    assert_one_line_error(excinfo, *fragments)


def test_load_config_stacks_files_in_order(tmp_path):
    first = write(tmp_path, GOOD_FILE, "first.yaml")
    second = write(tmp_path, "plant:\n  ros__parameters:\n    J_l: 0.7\n", "second.yaml")
    config = load_config([first, str(second)])
    assert config["plant"]["J_l"] == 0.7
    assert config["plant"]["push_rod.bits"] == 10
    assert config["controller"]["beta"] == 0.75
    assert config["reference"] == defaults("reference")
    assert load_config([second, first])["plant"]["J_l"] == 0.6
    assert load_config([]) == merge()


def test_rig_config_is_complete_and_read_only():
    config = load_config([])
    assert isinstance(config, RigConfig) and set(config) == set(NODES) and len(config) == 3
    with pytest.raises(TypeError):
        config["plant"]["J_l"] = 1.0  # type: ignore[index]
    with pytest.raises(TypeError):
        config.parameters["plant"] = {}  # type: ignore[index]
    with pytest.raises(AttributeError):
        config.parameters = {}  # type: ignore[misc]
    plain = config.to_dict()
    plain["plant"]["J_l"] = 1.0
    assert config["plant"]["J_l"] == 0.52 and plain == {**merge(), "plant": {**defaults("plant"), "J_l": 1.0}}


def test_rig_config_refuses_an_incomplete_or_invalid_set():
    incomplete = merge()
    del incomplete["plant"]["J_l"]
    with pytest.raises(ParamError) as excinfo:
        RigConfig(incomplete)
    assert_one_line_error(excinfo, "RigConfig: plant: missing J_l")
    with pytest.raises(ParamError) as excinfo:
        RigConfig({"plant": defaults("plant")})
    assert_one_line_error(excinfo, "missing node(s) controller, reference")
    with pytest.raises(ParamError) as excinfo:
        RigConfig({**merge(), "plant": {**defaults("plant"), "J_l": "x"}})
    assert_one_line_error(excinfo, "plant.J_l: expected a float")


def test_load_config_takes_a_sequence_of_paths(tmp_path):
    with pytest.raises(TypeError, match="sequence of paths"):
        load_config(str(write(tmp_path, GOOD_FILE)))  # type: ignore[arg-type]


def test_load_config_names_the_files_when_they_disagree(tmp_path):
    plant = write(tmp_path, "plant:\n  ros__parameters: {sample_rate: 500.0, push_rod.pwm_frequency: 500.0}\n",
                  "plant.yaml")
    with pytest.raises(ParamError) as excinfo:
        load_config([plant])
    assert_one_line_error(excinfo, f"{plant}: plant.sample_rate = 500 Hz must equal controller.control_rate")
    controller = write(tmp_path, "controller:\n  ros__parameters: {control_rate: 500}\n"
                       "reference:\n  ros__parameters: {publish_rate: 500}\n", "controller.yaml")
    assert load_config([plant, controller])["controller"]["control_rate"] == 500.0


# --------------------------------------------------------------------------------------------------
# Cross-parameter checks


def test_the_defaults_are_consistent():
    check_consistency(merge())
    check_consistency({})  # missing nodes take their defaults


@pytest.mark.parametrize(
    ("overrides", "names"),
    [
        pytest.param({"reference": {"lead_in": 0.1}}, ["reference.lead_in", "reference.smoothing_sigma"],
                     id="lead-in-below-6-sigma"),
        pytest.param({"reference": {"smoothing_sigma": 0.0, "lead_in": 0.0}},
                     ["reference.smoothing_sigma = 0", "reference.profile", "'half_sine'"], id="sigma-zero-half-sine"),
        pytest.param({"reference": {"smoothing_sigma": 0.0, "profile": "step"}},
                     ["reference.smoothing_sigma = 0", "'step'"], id="sigma-zero-step"),
        pytest.param({"controller": {"control_rate": 500.0}}, ["plant.sample_rate", "controller.control_rate"],
                     id="rates-differ"),
        pytest.param({"plant": {"integration_rate": 500.0}, "controller": {}},
                     ["plant.sample_rate", "plant.integration_rate", "<="], id="sample-above-integration"),
        pytest.param({"plant": {"integration_rate": 2500.0}}, ["plant.integration_rate / plant.sample_rate = 2.5"],
                     id="fractional-substeps"),
        pytest.param({"plant": {"push_rod.pwm_frequency": 400.0}},
                     ["plant.sample_rate / plant.push_rod.pwm_frequency = 2.5"], id="fractional-pwm-ratio"),
        pytest.param({"plant": {"push_rod.pwm_frequency": 2000.0}},
                     ["plant.sample_rate / plant.push_rod.pwm_frequency = 0.5", ">= 1"], id="pwm-faster-than-samples"),
        pytest.param({"reference": {"publish_rate": 500.0}}, ["reference.publish_rate", "controller.control_rate"],
                     id="reference-rate-differs"),
        pytest.param({"controller": {"clock_mode": "realtime"}},
                     ["plant.clock_mode", "controller 'realtime'", "plant 'lockstep'"], id="clock-modes-differ"),
    ],
)
def test_a_cross_parameter_violation_names_both_parameters(overrides, names):
    with pytest.raises(ParamError) as excinfo:
        check_consistency(merge(overrides))
    assert_one_line_error(excinfo, *names)


@pytest.mark.parametrize(
    "overrides",
    [
        pytest.param({"reference": {"profile": "raised_cosine", "smoothing_sigma": 0.0, "lead_in": 0.0}},
                     id="raised-cosine-unsmoothed"),
        pytest.param({"reference": {"smoothing_sigma": 0.05, "lead_in": 0.3}}, id="lead-in-exactly-6-sigma"),
        pytest.param({"plant": {"sample_rate": 500.0, "integration_rate": 500.0, "push_rod.pwm_frequency": 250.0},
                      "controller": {"control_rate": 500}, "reference": {"publish_rate": 500.0}},
                     id="one-substep-two-samples-per-pwm"),
        pytest.param({"plant": {"sample_rate": 3000.0, "integration_rate": 9000.0, "push_rod.pwm_frequency": 1000.0},
                      "controller": {"control_rate": 3000.0}, "reference": {"publish_rate": 3000.0}},
                     id="decimal-rates"),
    ],
)
def test_consistent_edge_cases_pass(overrides):
    check_consistency(merge(overrides))


# --------------------------------------------------------------------------------------------------
# Generated params files


@pytest.mark.parametrize("node", NODES)
def test_the_config_file_is_the_generated_dump(node):
    path = CONFIG_DIR / f"{node}.yaml"
    assert path.read_text(encoding="utf-8") == dump_yaml(node), (
        f"{path} is stale: regenerate it with `python -m ehb_hil.params --write config`")


@pytest.mark.parametrize("node", NODES)
def test_the_config_file_loads_to_the_defaults_with_their_types(node):
    loaded = load_yaml(CONFIG_DIR / f"{node}.yaml")
    assert loaded == {node: defaults(node)}
    for name, value in loaded[node].items():
        assert type(value) is SCHEMA[node][name].value_type, name
    # ROS parses the same text: a float parameter must not be written like an int (rclpy refuses
    # an integer override for a double parameter).
    raw = yaml.safe_load(dump_yaml(node))[node]["ros__parameters"]

    def leaves(tree, prefix=""):
        for key, item in tree.items():
            yield from leaves(item, f"{prefix}{key}.") if isinstance(item, dict) else [(prefix + key, item)]

    for name, value in leaves(raw):
        assert type(value) is SCHEMA[node][name].value_type, name


@pytest.mark.parametrize("node", NODES)
def test_the_dump_comments_every_value_with_its_description(node):
    lines = dump_yaml(node).splitlines()
    start = lines.index("  ros__parameters:")
    assert lines[start - 1] == f"{node}:" and all(line.startswith("#") for line in lines[: start - 1])
    groups: list[str] = []  # the nested keys enclosing the current line
    seen = []
    for index in range(start + 1, len(lines)):
        line = lines[index]
        depth = (len(line) - len(line.lstrip(" "))) // 2 - 2
        if line.lstrip().startswith("#"):
            continue
        key, _, value = line.strip().partition(":")
        del groups[depth:]
        if not value:
            groups.append(key)
            continue
        name = ".".join([*groups, key])
        spec = SCHEMA[node][name]
        assert lines[index - 1].strip() == f"# {spec.description}; {spec.constraint}", name
        seen.append(name)
    assert seen == list(SCHEMA[node])


def test_the_dump_writes_floats_that_yaml_reads_as_floats():
    lines = dump_yaml("plant").splitlines()
    assert "    # Driven-side (load) moment of inertia J_l (kg·m²); float > 0" in lines
    assert "      noise_std: 2.0e-06" in lines  # YAML 1.1 (PyYAML) reads 2e-06 as a string
    assert "    torque_limit: 0.0" in lines


def test_the_dumps_of_all_nodes_together_form_one_params_file(tmp_path):
    path = write(tmp_path, "".join(dump_yaml(node) for node in NODES))
    assert load_yaml(path) == {node: defaults(node) for node in NODES}


def test_the_module_writes_the_config_files(tmp_path, capsys):
    from ehb_hil.params.dump import main as params_main  # what `python -m ehb_hil.params` runs

    assert params_main(["--write", str(tmp_path)]) == 0
    for node in NODES:
        assert (tmp_path / f"{node}.yaml").read_text(encoding="utf-8") == dump_yaml(node)
    assert params_main(["reference"]) == 0
    assert capsys.readouterr().out == dump_yaml("reference")


# --------------------------------------------------------------------------------------------------
# Property: any document either loads to a complete valid configuration or is a ParamError

ALL_NAMES = sorted({name for specs in SCHEMA.values() for name in specs})
GROUPS = sorted({name.rsplit(".", 1)[0] for name in ALL_NAMES if "." in name})
# The schema's own defaults and choices: values that often pass, so loads also succeed.
PLAUSIBLE_VALUES = [spec.default for specs in SCHEMA.values() for spec in specs.values()] + [
    choice for specs in SCHEMA.values() for spec in specs.values() for choice in spec.choices or ()]


def mostly(common: st.SearchStrategy, rare: st.SearchStrategy) -> st.SearchStrategy:
    """``common`` about four times in five (st.one_of would weight each flattened branch equally)."""
    # Hypothesis favours the first elements of sampled_from, so the rare case goes last.
    return st.sampled_from((True, True, True, True, False)).flatmap(lambda usual: common if usual else rare)


scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
)
junk = st.one_of(scalars, st.lists(scalars, max_size=3))
values = mostly(st.sampled_from(PLAUSIBLE_VALUES), junk)


def names_of(node: str) -> st.SearchStrategy:
    """Mostly the node's own parameter names; else another node's, a group, or any text."""
    return mostly(st.sampled_from(list(SCHEMA[node])),
                  st.one_of(st.sampled_from(ALL_NAMES), st.sampled_from(GROUPS), st.text(max_size=10)))


def parameters_of(node: str) -> st.SearchStrategy:
    """A ros__parameters map: dotted names, sometimes a nested group."""
    leaf_names = sorted({name.rsplit(".", 1)[-1] for name in SCHEMA[node]})
    nested = st.dictionaries(st.sampled_from(leaf_names) | st.text(max_size=4), values, max_size=3)
    return st.dictionaries(names_of(node), mostly(values, nested), max_size=4)


@st.composite
def documents(draw: st.DrawFn) -> object:
    if not draw(mostly(st.just(True), st.just(False))):
        return draw(junk)
    document = {}
    for _ in range(draw(st.integers(0, 3))):
        node = draw(st.sampled_from(NODES))
        key = draw(mostly(st.sampled_from([node, "/" + node]), st.text(max_size=8)))
        document[key] = draw(mostly(
            st.fixed_dictionaries({"ros__parameters": parameters_of(node)}),
            st.one_of(st.fixed_dictionaries({"ros__parameters": st.none() | junk}),
                      st.dictionaries(st.text(max_size=6), values, max_size=2), junk)))
    return document


def assert_complete_and_valid(config):
    assert set(config) == set(NODES)
    for node in NODES:
        assert list(config[node]) == list(SCHEMA[node])
        for name, value in config[node].items():
            assert validate(node, name, value) == value and type(value) is SCHEMA[node][name].value_type
    check_consistency(config)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(document=documents())
def test_any_params_file_loads_completely_or_is_a_param_error(tmp_path_factory, document):
    path = tmp_path_factory.getbasetemp() / "property.yaml"
    path.write_text(yaml.safe_dump(document, allow_unicode=True), encoding="utf-8")
    try:
        config = load_config([path])
    except ParamError as exc:
        assert len(str(exc).splitlines()) == 1 and str(exc).startswith(str(path))
        return
    assert_complete_and_valid(config)
    # What the file set (as plain dotted keys) is what the configuration holds.
    for key, body in document.items():
        for name, value in (body["ros__parameters"] or {}).items():
            if not isinstance(value, dict):
                assert config[key.removeprefix("/")][name] == validate(key, name, value)


@settings(max_examples=200, deadline=None)
@given(layers=st.lists(st.dictionaries(
    mostly(st.sampled_from(NODES), st.text(max_size=6)),
    mostly(st.dictionaries(st.sampled_from(ALL_NAMES) | st.text(max_size=6), values | st.builds(object),
                           max_size=4), junk),
    max_size=3), max_size=3))
def test_any_layers_merge_completely_or_are_a_param_error(layers):
    try:
        merged = merge(*layers)
    except ParamError as exc:
        assert len(str(exc).splitlines()) == 1
        return
    config = RigConfig(merged)
    assert set(config) == set(NODES)
    for node in NODES:
        for name, value in config[node].items():
            assert validate(node, name, value) == value
