# ehb_hil campaign scenario (ehb-hil campaign hil): the paper's HIL tests 1-3 (Section 5, Fig. 15-17).
# Layout: see ehb_hil/campaign/scenario.py. Parameters are node -> {parameter: value} with the
# names of config/{plant,controller,reference}.yaml; a test's parameters win over the scenario's.
scenario: hil
description: >-
  The paper's HIL tests 1-3 on the emulated rig: half-sine tracking of 2, 4 and 6 rad, period π s,
  with the FTAC (β = 0.67); the driven-gear angle read from the PWM push-rod sensor, the motor angle
  from the Hall sensors.
mode: lockstep
parameters:
  controller: {controller_type: ftac, beta: 0.67}
  reference: {profile: half_sine}
thresholds:
  # The paper's claims on the error against the ideal profile: < 0.1 rad (2 rad), < 0.2 rad (4, 6 rad).
  e_ideal_small: 0.1
  e_ideal_large: 0.2
  amplitude_split: 2.0
  # Lockstep loses no sample.
  max_dropped_samples: 0
tests:
  - name: hil_2rad
    title: HIL test 1, half-sine 2 rad, FTAC
    parameters: {reference: {amplitude: 2.0}}
    thresholds: {measured_limits: {max_abs_z1: 0.06}}
  - name: hil_4rad
    title: HIL test 2, half-sine 4 rad, FTAC
    parameters: {reference: {amplitude: 4.0}}
    thresholds: {measured_limits: {max_abs_z1: 0.12}}
  - name: hil_6rad
    title: HIL test 3, half-sine 6 rad, FTAC
    parameters: {reference: {amplitude: 6.0}}
    thresholds: {measured_limits: {max_abs_z1: 0.18}}
claims:
  - text: "HIL test 1 (2 rad): max tracking error < 0.1 rad"
    source: "Section 5, Fig. 15"
    kind: below
    test: hil_2rad
    metric: max_abs_e_ideal
    bound: 0.1
    paper: 0.1
  - text: "HIL test 2 (4 rad): max tracking error < 0.2 rad"
    source: "Section 5, Fig. 16"
    kind: below
    test: hil_4rad
    metric: max_abs_e_ideal
    bound: 0.2
    paper: 0.2
  - text: "HIL test 3 (6 rad): max tracking error < 0.2 rad"
    source: "Section 5, Fig. 17"
    kind: below
    test: hil_6rad
    metric: max_abs_e_ideal
    bound: 0.2
    paper: 0.2
