# ehb_hil campaign scenario (ehb-hil campaign paper_sim): the paper's simulation experiments
# (Section 4) on the emulated rig, FTAC against the adaptive backstepping baseline ([33]-style: the
# same law with every λ = 0). The paper gives no disturbance; these are the plausible ones of
# config/plant.yaml's disturbance.* defaults (sinusoidal for experiment 1, proportional for 2).
scenario: paper_sim
description: >-
  The paper's simulation experiments: experiment 1, half-sine 2 rad (period π s) with a sinusoidal
  disturbance; experiment 2, a ramp from 1 s at 5 rad/s to 1 rad with a proportional disturbance;
  each with the FTAC and the adaptive controller (paper Fig. 5 and 10).
mode: lockstep
parameters:
  controller: {beta: 0.67}
thresholds:
  e_ideal_small: 0.1
  e_ideal_large: 0.2
  max_dropped_samples: 0
tests:
  - name: exp1_ftac
    title: Experiment 1, half-sine 2 rad, sinusoidal disturbance, FTAC
    parameters:
      reference: {profile: half_sine, amplitude: 2.0}
      plant: {disturbance.kind: sinusoidal}
      controller: {controller_type: ftac}
  - name: exp1_adaptive
    title: Experiment 1, half-sine 2 rad, sinusoidal disturbance, adaptive
    parameters:
      reference: {profile: half_sine, amplitude: 2.0}
      plant: {disturbance.kind: sinusoidal}
      controller: {controller_type: adaptive}
  - name: exp2_ftac
    title: Experiment 2, ramp to 1 rad, proportional disturbance, FTAC
    parameters:
      reference: {profile: ramp, start: 1.0, slope: 5.0, final: 1.0, duration: 4.0}
      plant: {disturbance.kind: proportional}
      controller: {controller_type: ftac}
  - name: exp2_adaptive
    title: Experiment 2, ramp to 1 rad, proportional disturbance, adaptive
    parameters:
      reference: {profile: ramp, start: 1.0, slope: 5.0, final: 1.0, duration: 4.0}
      plant: {disturbance.kind: proportional}
      controller: {controller_type: adaptive}
comparisons:
  - {name: fig5_half_sine, title: "Experiment 1 (paper Fig. 5): FTAC against the adaptive controller",
     tests: [exp1_ftac, exp1_adaptive]}
  - {name: fig10_ramp, title: "Experiment 2 (paper Fig. 10): FTAC against the adaptive controller",
     tests: [exp2_ftac, exp2_adaptive]}
claims:
  - text: "Ramp: FTAC's overshoot about 30 % below the adaptive controller's"
    source: "Section 4, Fig. 10"
    kind: reduction
    test: exp2_ftac
    baseline: exp2_adaptive
    metric: overshoot
    paper: 0.30
    at_least: 0.2
  - text: "Ramp: FTAC's peak tracking error below the adaptive controller's"
    source: "Section 4, Fig. 10-11"
    kind: reduction
    test: exp2_ftac
    baseline: exp2_adaptive
    metric: max_abs_z1
    at_least: 0.0
  - text: "Half-sine: FTAC's peak tracking error below the adaptive controller's"
    source: "Section 4, Fig. 5-6"
    kind: reduction
    test: exp1_ftac
    baseline: exp1_adaptive
    metric: max_abs_z1
    at_least: 0.0
