# ehb_hil campaign scenario (ehb-hil campaign beta_sweep): the finite-time power β of the FTAC on the
# half-sine and the ramp (paper Fig. 8 and 13), with the disturbances of paper_sim.
scenario: beta_sweep
description: >-
  β = 0.6, 0.67 and 0.7 on the half-sine (2 rad, sinusoidal disturbance) and on the ramp (to 1 rad,
  proportional disturbance); the paper says β = 0.67 converges fastest.
mode: lockstep
parameters:
  controller: {controller_type: ftac}
thresholds:
  e_ideal_small: 0.1
  e_ideal_large: 0.2
  max_dropped_samples: 0
tests:
  - name: half_sine_beta_0p6
    title: Half-sine 2 rad, β = 0.6
    parameters:
      reference: {profile: half_sine, amplitude: 2.0}
      plant: {disturbance.kind: sinusoidal}
      controller: {beta: 0.6}
  - name: half_sine_beta_0p67
    title: Half-sine 2 rad, β = 0.67
    parameters:
      reference: {profile: half_sine, amplitude: 2.0}
      plant: {disturbance.kind: sinusoidal}
      controller: {beta: 0.67}
  - name: half_sine_beta_0p7
    title: Half-sine 2 rad, β = 0.7
    parameters:
      reference: {profile: half_sine, amplitude: 2.0}
      plant: {disturbance.kind: sinusoidal}
      controller: {beta: 0.7}
  - name: ramp_beta_0p6
    title: Ramp to 1 rad, β = 0.6
    parameters:
      reference: {profile: ramp, start: 1.0, slope: 5.0, final: 1.0, duration: 4.0}
      plant: {disturbance.kind: proportional}
      controller: {beta: 0.6}
  - name: ramp_beta_0p67
    title: Ramp to 1 rad, β = 0.67
    parameters:
      reference: {profile: ramp, start: 1.0, slope: 5.0, final: 1.0, duration: 4.0}
      plant: {disturbance.kind: proportional}
      controller: {beta: 0.67}
  - name: ramp_beta_0p7
    title: Ramp to 1 rad, β = 0.7
    parameters:
      reference: {profile: ramp, start: 1.0, slope: 5.0, final: 1.0, duration: 4.0}
      plant: {disturbance.kind: proportional}
      controller: {beta: 0.7}
comparisons:
  - {name: fig8_half_sine, title: "Half-sine (paper Fig. 8): β = 0.6, 0.67, 0.7",
     tests: [half_sine_beta_0p6, half_sine_beta_0p67, half_sine_beta_0p7]}
  - {name: fig13_ramp, title: "Ramp (paper Fig. 13): β = 0.6, 0.67, 0.7",
     tests: [ramp_beta_0p6, ramp_beta_0p67, ramp_beta_0p7]}
claims:
  - text: "Half-sine: β = 0.67 converges fastest (|z1| settles within 5 mrad soonest)"
    source: "Section 4, Fig. 8"
    kind: best
    test: half_sine_beta_0p67
    among: [half_sine_beta_0p6, half_sine_beta_0p67, half_sine_beta_0p7]
    metric: settling_time
    band: 0.005
  - text: "Ramp: β = 0.67 converges fastest (|z1| settles within 5 mrad soonest)"
    source: "Section 4, Fig. 13"
    kind: best
    test: ramp_beta_0p67
    among: [ramp_beta_0p6, ramp_beta_0p67, ramp_beta_0p7]
    metric: settling_time
    band: 0.005
  - text: "Ramp: β = 0.67 has the smallest RMS tracking error"
    source: "Section 4, Fig. 13"
    kind: best
    test: ramp_beta_0p67
    among: [ramp_beta_0p6, ramp_beta_0p67, ramp_beta_0p7]
    metric: rms_z1
