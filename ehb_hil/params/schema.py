"""The rig's parameters, declared once: :data:`SCHEMA` (node -> dotted name -> :class:`ParamSpec`).

Three nodes (:data:`NODES`): ``plant`` (the gear drive's true constants, rates, sensors,
disturbances, scheduled faults), ``controller`` (control law, nominal model, observer) and
``reference`` (the profile). The order of declaration is the order of the generated
``config/<node>.yaml``. The fault windows come from :data:`ehb_hil.core.faults.FAULT_KINDS`, the one
list of fault kinds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

from ehb_hil.core.faults import FAULT_KINDS
from ehb_hil.params.spec import ParamSpec

__all__ = ["FTAC_ESTIMATES", "FTAC_GAMMA_DEFAULTS", "SCHEMA", "NODES", "GROUPS", "GROUP_DESCRIPTIONS"]


def _positive(name: str, default: float, description: str, unit: str = "") -> ParamSpec:
    return ParamSpec(name, default, description, unit, minimum=0.0, min_inclusive=False)


def _non_negative(name: str, default: float | int, description: str, unit: str = "") -> ParamSpec:
    return ParamSpec(name, default, description, unit, minimum=0)


def _finite(name: str, default: float, description: str, unit: str = "") -> ParamSpec:
    return ParamSpec(name, default, description, unit)


def _bits(name: str, default: int, description: str) -> ParamSpec:
    # 1..32: the range PwmPushRodSensor accepts, so a config that loads also builds the sensor.
    return ParamSpec(name, default, description, minimum=1, maximum=32)


def _choice(name: str, default: str, choices: tuple[str, ...], description: str) -> ParamSpec:
    return ParamSpec(name, default, description, choices=choices)


# The physical constants of the gear drive (Table 1): the plant's true values and, offset 10-20 %,
# the controller's nominal model. One list so the two sets cannot describe or check them differently.
_PHYSICAL_CONSTANTS: tuple[tuple[str, str, str], ...] = (
    ("J_l", "driven-side (load) moment of inertia J_l", "kg·m²"),
    ("J_m", "drive-side (motor) moment of inertia J_m", "kg·m²"),
    ("C_l", "driven-side viscous friction coefficient C_l", "N·m·s/rad"),
    ("C_m", "drive-side viscous friction coefficient C_m", "N·m·s/rad"),
    ("k_d", "gear-mesh (dead-zone contact) stiffness k_d", "N·m/rad"),
    ("beta_l", "left break point β_l of the backlash dead zone", "rad"),
    ("beta_r", "right break point β_r of the backlash dead zone", "rad"),
    ("gear_ratio", "transmission ratio i, motor rad per load rad", ""),
)
_PLANT_CONSTANTS = {"J_l": 0.52, "J_m": 0.21, "C_l": 0.124, "C_m": 0.11, "k_d": 0.33,
                    "beta_l": 0.062, "beta_r": 0.051, "gear_ratio": 20.0}
_NOMINAL_CONSTANTS = {"J_l": 0.47, "J_m": 0.25, "C_l": 0.14, "C_m": 0.10, "k_d": 0.30,
                      "beta_l": 0.068, "beta_r": 0.056, "gear_ratio": 20.0}


def _physical_specs(prefix: str, values: Mapping[str, float], nominal: bool) -> list[ParamSpec]:
    specs = []
    for name, what, unit in _PHYSICAL_CONSTANTS:
        unit_text = f" ({unit})" if unit else ""
        description = f"Nominal {what}, the controller's model{unit_text}" if nominal \
            else f"{what[0].upper()}{what[1:]}{unit_text}"
        specs.append(_positive(prefix + name, values[name], description, unit))
    return specs


# The adaptation gains Γ of the 17 FTAC estimates, in the order of the paper's steps 2, 3 and 4
# (tools/gen_ftac.py ESTIMATES). Placeholders until the retune: edit the values here only.
# Relative adaptation gains (θ̂'/|θ0| per unit regressor). The regressors span 1e-1 (a2) to 1e11
# (a11) on the 6 rad test, so each gain is 0.02 /s divided by its regressor's RMS there: every estimate
# then drifts by at most a few % per second. Five times faster destabilised the 6 rad test, because
# a1, a2, a3 and D1 are each estimated two or three times independently (docs/model.md#the-update-laws-leakage-to-a-nominal-prior).
FTAC_GAMMA_DEFAULTS: dict[str, float] = {
    "tau1": 2.0e-4, "a2": 5.0e-2, "a3": 3.0e-2, "D1": 2.0e-1,                      # step 2
    "a1": 8.0e-4, "a21": 2.0e-2, "a31": 4.0e-3, "D11": 2.0e-2,                     # step 3
    "tau2": 2.0e-12, "b1": 3.0e-7, "b2": 2.0e-8, "b3": 4.0e-8, "D2": 2.0e-6,       # step 4
    "a11": 1.0e-13, "a22": 2.0e-12, "a32": 6.0e-12, "D12": 1.0e-11,
}
#: Names of the 17 FTAC parameter estimates, in the controller's vector order.
FTAC_ESTIMATES: tuple[str, ...] = tuple(FTAC_GAMMA_DEFAULTS)

_DISTURBANCE_KINDS = ("none", "sinusoidal", "proportional")
_CONTROLLER_TYPES = ("ftac", "adaptive", "pid")
_ADAPTATIONS = ("paper", "identifying")
_PROFILES = ("half_sine", "ramp", "raised_cosine", "step")
_CLOCK_MODES = ("lockstep", "realtime")


def _clock_mode() -> ParamSpec:
    return _choice("clock_mode", "lockstep", _CLOCK_MODES,
                   "lockstep: the plant owns /clock and waits for each command; realtime: wall clock")


# The plant's scheduled faults (ehb_hil/core/faults.py): a window [start, end) of run time per kind of
# faults.FAULT_KINDS, described by what the fault does. Two kinds declare their windows themselves:
# the push-rod dropout with the sensor (its descriptions predate the others), the torque limit last
# (it applies from the start by default).
_FAULT_EFFECTS: dict[str, str] = {
    "hall_freeze": "the Hall sensor holds its last value",
    "push_rod_freeze": "the push rod holds its last value",
    "hall_dropout": "no Hall message is published",
    "noise_burst": "extra noise is added to the push rod",
    "push_rod_delay": "the push rod lags by fault.push_rod_delay_samples more",
    "pwm_stuck": "the push rod reads fault.pwm_stuck_duty",
    "kd_drift": "k_d drifts at fault.kd_drift_rate",
    "deadzone_drift": "the dead-zone width drifts at fault.deadzone_drift_rate",
    "command_loss": "received commands are dropped",
}
_OWN_WINDOWS = ("push_rod_dropout", "torque_limit")
if set(_FAULT_EFFECTS) | set(_OWN_WINDOWS) != set(FAULT_KINDS):
    raise ValueError(f"the schema describes the fault kinds {sorted(set(_FAULT_EFFECTS) | set(_OWN_WINDOWS))}, "
                     f"ehb_hil.core.faults has {sorted(FAULT_KINDS)}")


def _fault_window_specs() -> list[ParamSpec]:
    specs = []
    for kind in FAULT_KINDS:
        if kind in _OWN_WINDOWS:
            continue
        what = _FAULT_EFFECTS[kind]
        specs.append(_finite(f"fault.{kind}_start", -1.0, f"Run time from which {what}, < 0 = never (s)", "s"))
        specs.append(_finite(f"fault.{kind}_end", -1.0, f"Run time at which the {kind} fault ends, < 0 = never (s)",
                             "s"))
    # The torque limit (plant.torque_limit > 0) applies from its start, by default from the beginning.
    specs.append(_finite("fault.torque_limit_start", 0.0,
                         "Run time from which plant.torque_limit > 0 applies, < 0 = never (s)", "s"))
    specs.append(_finite("fault.torque_limit_end", -1.0,
                         "Run time at which plant.torque_limit stops applying, < 0 = never (s)", "s"))
    return specs


_PLANT_SPECS: list[ParamSpec] = [
    *_physical_specs("", _PLANT_CONSTANTS, nominal=False),
    _positive("integration_rate", 10000.0, "RK4 sub-step rate of the plant integration (Hz)", "Hz"),
    _positive("sample_rate", 1000.0,
              "Sensor sampling and lockstep rate, = controller.control_rate, <= integration_rate (Hz)", "Hz"),
    _non_negative("torque_limit", 0.0, "Symmetric motor torque limit |u| <= torque_limit, 0 = no limit (N·m)",
                  "N·m"),
    _choice("disturbance.kind", "none", _DISTURBANCE_KINDS, "External disturbance torque model"),
    _finite("disturbance.load_amplitude", 0.10,
            "Load-side torque amplitude of the sinusoidal disturbance (N·m)", "N·m"),
    _finite("disturbance.motor_amplitude", 0.05,
            "Motor-side torque amplitude of the sinusoidal disturbance (N·m)", "N·m"),
    _positive("disturbance.frequency", 2.0, "Angular frequency ω of the sinusoidal disturbance (rad/s)", "rad/s"),
    _non_negative("disturbance.load_position_gain", 0.5,
                  "Load-angle gain k_p of the proportional disturbance τ_l = −k_p·x1 − k_v·x2 (N·m/rad)",
                  "N·m/rad"),
    _non_negative("disturbance.load_velocity_gain", 0.1,
                  "Load-velocity gain k_v of the proportional disturbance (N·m·s/rad)", "N·m·s/rad"),
    _non_negative("disturbance.motor_velocity_gain", 0.04,
                  "Motor-velocity gain k_m of the proportional disturbance τ_m = −k_m·x4 (N·m·s/rad)",
                  "N·m·s/rad"),
    ParamSpec("hall.pole_pairs", 4, "Motor pole pairs p; the Hall sector width is 2π/(6p) rad", minimum=1),
    _finite("hall.offset", 0.0, "Motor angle where Hall sector 0 starts (rad)", "rad"),
    _positive("push_rod.lead", 0.005, "Ball-screw lead, push-rod travel per driven-gear revolution (m)", "m"),
    _positive("push_rod.span", 0.010, "Push-rod travel covered by PWM duty 0..1 (m)", "m"),
    _finite("push_rod.range_min", -0.001, "Push-rod displacement at PWM duty 0 (m)", "m"),
    _bits("push_rod.bits", 12, "Resolution of the PWM duty decoder, in bits"),
    _non_negative("push_rod.noise_std", 2e-6, "Standard deviation of the push-rod displacement noise (m)", "m"),
    _non_negative("push_rod.delay_periods", 1, "Whole PWM periods between capture and use of a push-rod value"),
    _positive("push_rod.pwm_frequency", 1000.0,
              "PWM frequency of the push-rod sensor, divides plant.sample_rate (Hz)", "Hz"),
    _non_negative("push_rod.seed", 0, "Seed of the push-rod noise generator (reproducible runs)"),
    _clock_mode(),
    _non_negative("run_duration", 0.0, "Simulated time after which the plant stops stepping, 0 = never (s)", "s"),
    _positive("command_timeout", 0.005, "Realtime: zero torque once the latest command is older than this (s)",
              "s"),
    _positive("lockstep_resend_period", 0.05,
              "Lockstep: wall time after which an unanswered sample is published again (s)", "s"),
    ParamSpec("wait_for_recorder", False,
              "Lockstep: start only once a recorder also subscribes to every sample topic the plant publishes"),
    ParamSpec("clock_observers", 0,
              "Lockstep: further /clock subscribers (e.g. a campaign's probe timing faults) to wait for",
              minimum=0, maximum=100),
    _non_negative("recorder_max_lead", 0.25,
                  "Lockstep with wait_for_recorder: largest lead of a sample over the recorder's written "
                  "progress (/recorder/written), 0 = never wait for it (s)", "s"),
    _finite("fault.push_rod_dropout_start", -1.0,
            "Run time from which no push-rod message is published, < 0 = never (s)", "s"),
    _finite("fault.push_rod_dropout_end", -1.0,
            "Run time at which push-rod messages resume, < 0 = never (s)", "s"),
    *_fault_window_specs(),
    _non_negative("fault.noise_burst_sigma", 5e-5,
                  "Std of the extra push-rod displacement noise during the noise burst (m)", "m"),
    ParamSpec("fault.push_rod_delay_samples", 5, "Extra push-rod delay during the added-delay fault, in samples",
              minimum=0, maximum=1000),
    ParamSpec("fault.pwm_stuck_duty", 0.5, "PWM duty the push rod reads while stuck, 0..1", minimum=0.0,
              maximum=1.0),
    ParamSpec("fault.kd_drift_rate", -0.02, "Relative rate of change of k_d during its drift (1/s)", "1/s",
              minimum=-10.0, maximum=10.0),
    ParamSpec("fault.deadzone_drift_rate", 0.05,
              "Relative rate of change of the dead-zone width (β_l and β_r) during its drift (1/s)", "1/s",
              minimum=-10.0, maximum=10.0),
]

_CONTROLLER_SPECS: list[ParamSpec] = [
    _choice("controller_type", "ftac", _CONTROLLER_TYPES,
            "Controller in the loop: finite-time adaptive (ftac), adaptive baseline or PID"),
    _positive("control_rate", 1000.0, "Control loop rate, = plant.sample_rate (Hz)", "Hz"),
    ParamSpec("beta", 0.67, "Finite-time power β of the sig^β terms", minimum=0.5, maximum=1.0,
              min_inclusive=False, max_inclusive=False),
    _positive("ftac.s1", 20.0, "Linear backstepping gain s1 of step 1 (error z1)"),
    _positive("ftac.s2", 15.0, "Linear backstepping gain s2 of step 2 (error z2)"),
    _positive("ftac.s7", 15.0, "Linear backstepping gain s7 of step 3 (error z3)"),
    _positive("ftac.s12", 25.0, "Linear backstepping gain s12 of step 4 (error z4)"),
    _non_negative("ftac.lambda1", 0.8, "Finite-time gain λ1 of step 1 (error z1)"),
    _non_negative("ftac.lambda2", 0.3, "Finite-time gain λ2 of step 2 (error z2)"),
    _non_negative("ftac.lambda7", 0.2, "Finite-time gain λ7 of step 3 (error z3)"),
    _non_negative("ftac.lambda12", 0.05, "Finite-time gain λ12 of step 4 (error z4)"),
    _positive("ftac.phi", 0.25, "Width φ of the singularity-free switch replacing sig^β near 0"),
    _positive("ftac.eps1", 0.7, "Width ε1 of the robust term tanh(z2/ε1) of step 2"),
    _positive("ftac.eps2", 0.2, "Width ε2 of the robust term tanh(P2·z3/ε2) of step 3"),
    _positive("ftac.eps3", 1.3, "Width ε3 of the robust term tanh(z4/ε3) of step 4"),
    _positive("ftac.eps4", 1.0, "Width ε4 of the robust term tanh(P3·z4/ε4) of step 4"),
    _non_negative("ftac.leakage_sigma", 0.3, "σ-modification rate pulling the estimates towards the prior (1/s)",
                  "1/s"),
    _non_negative("ftac.leakage_lambda", 0.05, "Finite-time leakage rate towards the prior (1/s)", "1/s"),
    *(_non_negative(f"ftac.gamma.{name}", gain, f"Adaptation gain Γ of the estimate {name}")
      for name, gain in FTAC_GAMMA_DEFAULTS.items()),
    _choice("adaptation", "paper", _ADAPTATIONS,
            "How the ftac/adaptive law adapts: the paper's gradient laws (paper) or RLS identification "
            "of the plant from the sensors (identifying, docs/adaptation.md)"),
    _positive("identifier.load_bandwidth", 30.0, "Bandwidth ω of the load regression's filter ω²/(s+ω)² (rad/s)",
              "rad/s"),
    _positive("identifier.motor_bandwidth", 10.0,
              "Bandwidth ω of the motor regression's filter ω²/(s+ω)² (rad/s)", "rad/s"),
    _positive("identifier.forgetting_time", 4.0, "Memory of the identifier while the data is informative (s)", "s"),
    _positive("identifier.inertia_std", 0.2, "Relative std of the prior of J_m and i·k_d/J_l"),
    _positive("identifier.friction_std", 0.1, "Relative std of the prior of C_m, C_l/J_l and the dead zone"),
    _positive("identifier.torque_noise", 1.0, "Std of the motor regression's equation error (N·m)", "N·m"),
    _positive("identifier.load_accel_noise", 1.0, "Std of the load regression's equation error (rad/s²)",
              "rad/s²"),
    _non_negative("identifier.min_motor_speed", 0.0,
                  "The identifier learns only while the filtered motor speed exceeds this (rad/s)", "rad/s"),
    ParamSpec("identifier.bound", 2.0, "Each identified value stays within [prior/bound, prior·bound]",
              minimum=1.0, min_inclusive=False),
    *_physical_specs("nominal.", _NOMINAL_CONSTANTS, nominal=True),
    _positive("observer.load_accel_noise", 3.0,
              "Std of the unmodelled load acceleration in the observer's process noise (rad/s²)", "rad/s²"),
    _positive("observer.motor_accel_noise", 50.0,
              "Std of the unmodelled motor acceleration in the observer's process noise (rad/s²)", "rad/s²"),
    _non_negative("observer.motor_disturbance_drift", 3000.0,
                  "Std of the drift of the estimated motor disturbance, 0 drops that state (rad/s³)", "rad/s³"),
    # ≤ 20: TwoMassObserver's limit (each step of delay is one more state of its Kalman model).
    ParamSpec("observer.push_rod_delay_steps", 1, "Control periods by which the push-rod reading lags x1",
              minimum=0, maximum=20),
    ParamSpec("observer.hall_pole_pairs", 4, "Motor pole pairs the observer assumes for the Hall resolution",
              minimum=1),
    _positive("observer.push_rod_lead", 0.005, "Ball-screw lead the observer assumes (m)", "m"),
    _positive("observer.push_rod_span", 0.010, "Push-rod PWM span the observer assumes (m)", "m"),
    _bits("observer.push_rod_bits", 12, "Push-rod decoder resolution the observer assumes, in bits"),
    _non_negative("observer.push_rod_noise_std", 2e-6, "Push-rod noise std the observer assumes (m)", "m"),
    _non_negative("pid.kp", 100.0, "PID proportional gain on the load-angle error (N·m/rad)", "N·m/rad"),
    _non_negative("pid.ki", 10.0, "PID integral gain on the load-angle error (N·m/(rad·s))", "N·m/(rad·s)"),
    _non_negative("pid.kd", 2.0, "PID derivative gain on the load-angle error (N·m·s/rad)", "N·m·s/rad"),
    _positive("pid.integral_limit", 1.0, "Anti-windup bound on the integrated load-angle error (rad·s)", "rad·s"),
    _clock_mode(),
    _positive("sensor_timeout", 0.005,
              "A sensor sample older than this makes the controller command zero torque (s)", "s"),
    _positive("diagnostics_period", 1.0, "Period of the timing summary on /diagnostics (s)", "s"),
    ParamSpec("wait_for_recorder", False,
              "Lockstep: answer the first sample only once a recorder also subscribes to the command and state"),
]

_REFERENCE_SPECS: list[ParamSpec] = [
    _choice("profile", "half_sine", _PROFILES, "Reference profile of the load angle x_d"),
    _finite("amplitude", 2.0, "Peak of the half_sine, raised_cosine and step profiles (rad)", "rad"),
    _positive("period", math.pi, "Period of the half_sine and raised_cosine profiles (s)", "s"),
    _non_negative("start", 1.0, "Time after the lead-in at which the ramp or step leaves 0 (s)", "s"),
    _finite("slope", 5.0, "Ramp rate, nonzero for the ramp profile (rad/s)", "rad/s"),
    _finite("final", 1.0, "Ramp end value, with the sign of slope (rad)", "rad"),
    _non_negative("smoothing_sigma", 0.03, "Std σ of the Gaussian smoothing window, 0 only for raised_cosine (s)",
                  "s"),
    _non_negative("lead_in", 0.25, "Time at rest before the profile starts, >= 6·smoothing_sigma (s)", "s"),
    _positive("duration", 3.0 * math.pi, "Profile length after the lead-in (s)", "s"),
    _clock_mode(),
    _positive("publish_rate", 1000.0, "Realtime: rate at which reference samples are published (Hz)", "Hz"),
    ParamSpec("wait_for_recorder", False,
              "Wait for a recorder as well as the controller: lockstep, answer /clock only once both "
              "subscribe to the reference; realtime, start the profile only then (without it, once the "
              "controller subscribes)"),
]


def _node_schema(node: str, specs: Sequence[ParamSpec]) -> dict[str, ParamSpec]:
    table: dict[str, ParamSpec] = {}
    for spec in specs:
        if spec.name in table:
            raise ValueError(f"{node}.{spec.name} is declared twice")
        table[spec.name] = replace(spec, node=node)
    # ROS cannot hold both a value `a` and a nested `a.b`: nested maps would make them one key.
    for name in table:
        parts = name.split(".")
        for depth in range(1, len(parts)):
            if ".".join(parts[:depth]) in table:
                raise ValueError(f"{node}.{name} is nested under the parameter {'.'.join(parts[:depth])}")
    return table


#: node -> parameter name -> spec, in declaration order (the order of the generated YAML).
SCHEMA: dict[str, dict[str, ParamSpec]] = {
    "plant": _node_schema("plant", _PLANT_SPECS),
    "controller": _node_schema("controller", _CONTROLLER_SPECS),
    "reference": _node_schema("reference", _REFERENCE_SPECS),
}
#: The node names, in schema order.
NODES: tuple[str, ...] = tuple(SCHEMA)

#: Dotted prefixes that are groups (e.g. "ftac", "ftac.gamma"), per node: where nested maps may go.
GROUPS: dict[str, frozenset[str]] = {
    node: frozenset(
        ".".join(name.split(".")[:depth]) for name in specs for depth in range(1, name.count(".") + 1)
    )
    for node, specs in SCHEMA.items()
}

#: Comments written above the nested maps of the generated YAML.
GROUP_DESCRIPTIONS: dict[tuple[str, str], str] = {
    ("plant", "disturbance"): "External disturbance torques τ_l, τ_m (docs/model.md#equations-of-motion-eq-1-2)",
    ("plant", "hall"): "Motor Hall sensors (drive-side angle x3)",
    ("plant", "push_rod"): "PWM push-rod displacement sensor (driven-side angle x1 through the ball screw)",
    ("controller", "ftac"): "Finite-time adaptive controller (paper Section 3)",
    ("controller", "ftac.gamma"): "Adaptation gains Γ of the 17 estimates",
    ("controller", "identifier"): "RLS plant identifier of the identifying adaptation (docs/adaptation.md)",
    ("controller", "nominal"): "The controller's model of the plant: observer model and adaptive prior",
    ("controller", "observer"): "Kalman observer of (θl, θl', θm, θm') from the Hall and push-rod readings",
    ("controller", "pid"): "PID baseline on the load angle",
}

