"""Core objects from a validated parameter set (the ``plant``, ``controller``, ``reference`` nodes).

The offline runner and the ROS nodes build their parts here from the same parameters, so a value in
``config/*.yaml`` means the same thing in both.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any, Mapping

from ehb_hil.core.controllers.base import ControlLaw
from ehb_hil.core.controllers.ftac import ESTIMATES, FiniteTimeAdaptiveController, FtacGains, nominal_prior
from ehb_hil.core.controllers.pid import LoadAnglePid, PidGains
from ehb_hil.core.faults import FaultInjector, FaultSchedule, FaultyHall, FaultyPlant, FaultyPushRod
from ehb_hil.core.identifier import IdentifierSettings, PlantIdentifier
from ehb_hil.core.observer import TwoMassObserver
from ehb_hil.core.offline import Rig
from ehb_hil.core.plant import Disturbance, Plant, PlantParams, make_disturbance
from ehb_hil.core.reference import Reference, ReferenceSpec
from ehb_hil.core.sensors import HallSensor, PwmPushRodSensor

__all__ = [
    "plant_params", "nominal_params", "build_disturbance", "build_plant", "build_hall", "build_push_rod",
    "build_reference", "build_observer", "build_law", "build_faults", "build_rig",
]

Params = Mapping[str, Any]
_PLANT_FIELDS = tuple(f.name for f in fields(PlantParams))
_DISTURBANCE_PARAMS = {
    "none": (),
    "sinusoidal": ("load_amplitude", "motor_amplitude", "frequency"),
    "proportional": ("load_position_gain", "load_velocity_gain", "motor_velocity_gain"),
}


def plant_params(plant: Params) -> PlantParams:
    """The true plant (Table 1 by default) from the ``plant`` node's parameters."""
    return PlantParams(**{name: plant[name] for name in _PLANT_FIELDS})


def nominal_params(controller: Params) -> PlantParams:
    """The controller's belief about the plant (``nominal.*``): observer model and adaptive prior."""
    return PlantParams(**{name: controller["nominal." + name] for name in _PLANT_FIELDS})


def build_disturbance(plant: Params) -> Disturbance:
    kind = plant["disturbance.kind"]
    return make_disturbance(kind, **{n: plant["disturbance." + n] for n in _DISTURBANCE_PARAMS[kind]})


def build_plant(plant: Params) -> Plant:
    limit = plant["torque_limit"]
    return Plant(plant_params(plant), integration_rate=plant["integration_rate"],
                 disturbance=build_disturbance(plant), torque_limit=limit if limit > 0.0 else None)


def build_hall(plant: Params) -> HallSensor:
    return HallSensor(pole_pairs=plant["hall.pole_pairs"], offset=plant["hall.offset"])


def build_push_rod(plant: Params) -> PwmPushRodSensor:
    return PwmPushRodSensor(
        lead=plant["push_rod.lead"], span=plant["push_rod.span"], range_min=plant["push_rod.range_min"],
        bits=plant["push_rod.bits"], noise_std=plant["push_rod.noise_std"],
        delay_periods=plant["push_rod.delay_periods"], pwm_frequency=plant["push_rod.pwm_frequency"],
        seed=plant["push_rod.seed"])


def build_faults(plant: Params, plant_model: Plant, hall: HallSensor, push_rod: PwmPushRodSensor) -> FaultInjector:
    """The fault schedule of the ``plant`` parameters applied to these plant and sensors."""
    return FaultInjector(FaultSchedule(plant), plant_model, hall, push_rod, plant["sample_rate"])


def build_reference(reference: Params) -> Reference:
    return Reference(ReferenceSpec(
        profile=reference["profile"], amplitude=reference["amplitude"], period=reference["period"],
        # ``start`` is the ramp's and the step's delay; the periodic profiles start with the run.
        start=reference["start"] if reference["profile"] in ("ramp", "step") else None, slope=reference["slope"], final=reference["final"],
        smoothing_sigma=reference["smoothing_sigma"], lead_in=reference["lead_in"],
        duration=reference["duration"]))


def build_observer(controller: Params) -> TwoMassObserver:
    """The state observer, with the sensor resolutions expressed in the angles it estimates."""
    to_angle = 2.0 * math.pi / controller["observer.push_rod_lead"]
    levels = 2 ** controller["observer.push_rod_bits"] - 1
    return TwoMassObserver(
        nominal_params(controller), dt=1.0 / controller["control_rate"],
        hall_resolution=2.0 * math.pi / (6 * controller["observer.hall_pole_pairs"]),
        push_rod_angle_resolution=controller["observer.push_rod_span"] / levels * to_angle,
        push_rod_angle_noise_std=controller["observer.push_rod_noise_std"] * to_angle,
        push_rod_delay_steps=controller["observer.push_rod_delay_steps"],
        load_accel_noise=controller["observer.load_accel_noise"],
        motor_accel_noise=controller["observer.motor_accel_noise"],
        motor_disturbance_drift=controller["observer.motor_disturbance_drift"])


def ftac_gains(controller: Params) -> FtacGains:
    names = ("s1", "s2", "s7", "s12", "lambda1", "lambda2", "lambda7", "lambda12", "phi",
             "eps1", "eps2", "eps3", "eps4", "leakage_sigma", "leakage_lambda")
    return FtacGains(beta=controller["beta"], **{n: controller["ftac." + n] for n in names},
                     gamma={n: controller["ftac.gamma." + n] for n in ESTIMATES})


def build_law(controller: Params) -> ControlLaw:
    """The law named by ``controller_type``: ftac, adaptive (ftac without λ terms) or pid; the ftac and
    adaptive laws adapt as ``adaptation`` says (the paper's gradient laws, or an identifier)."""
    kind = controller["controller_type"]
    if kind == "pid":
        return LoadAnglePid(PidGains(kp=controller["pid.kp"], ki=controller["pid.ki"], kd=controller["pid.kd"],
                                     integral_limit=controller["pid.integral_limit"]))
    nominal = nominal_params(controller)
    prior = nominal_prior(nominal.state_form_coefficients())
    identifier = None
    if controller["adaptation"] == "identifying":
        identifier = PlantIdentifier(nominal, 1.0 / controller["control_rate"],
                                     controller["observer.push_rod_delay_steps"],
                                     settings=identifier_settings(controller))
    return FiniteTimeAdaptiveController(ftac_gains(controller), prior, finite_time=(kind == "ftac"),
                                        identifier=identifier)


def identifier_settings(controller: Params) -> IdentifierSettings:
    names = ("load_bandwidth", "motor_bandwidth", "forgetting_time", "inertia_std", "friction_std",
             "torque_noise", "load_accel_noise", "bound", "min_motor_speed")
    return IdentifierSettings(**{n: controller["identifier." + n] for n in names})


def build_rig(config: Mapping[str, Params]) -> Rig:
    """All parts of one offline run from the full parameter set of the three nodes.

    Raises
    ------
    ValueError
        A combination the schema cannot see (one line), including values whose derived quantities
        overflow, divide by zero or would need more memory than there is (e.g. ftac.phi = 5e-324,
        reference.period = 1e-12).
    """
    try:
        return _build_rig(config)
    except (OverflowError, ZeroDivisionError, MemoryError, FloatingPointError) as exc:
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise ValueError(f"the parameters give an unusable model ({type(exc).__name__}: {detail})") from None


def _build_rig(config: Mapping[str, Params]) -> Rig:
    plant, controller, reference = config["plant"], config["controller"], config["reference"]
    ref = build_reference(reference)
    plant_model, hall, push_rod = build_plant(plant), build_hall(plant), build_push_rod(plant)
    injector = build_faults(plant, plant_model, hall, push_rod)
    if injector.schedule.configured_kinds:
        # The same injector as the plant node's, driven by the offline loop's calls (one step per
        # sample). The dropouts are the transport's: the offline loop has no messages to drop.
        plant_model, hall, push_rod = (FaultyPlant(plant_model, injector), FaultyHall(hall, injector),
                                       FaultyPushRod(push_rod, injector))
    return Rig(plant=plant_model, hall=hall, push_rod=push_rod,
               observer=build_observer(controller), law=build_law(controller),
               reference=ref.table(1.0 / controller["control_rate"]),
               push_rod_lead=controller["observer.push_rod_lead"], profile_start=ref.profile_start)
