# ehb_hil campaign scenario (ehb-hil campaign adaptation): the paper's HIL tests 1-3 on a plant that
# is not Table 1, with the paper's gradient adaptation and with the identifying one (docs/adaptation.md).
# The plant: a 20 % heavier motor, a 20 % stiffer mesh and a 20 % lighter load than Table 1, the
# controller's nominal model unchanged (config/controller.yaml). On it the paper's law breaks the 6 rad
# limit; the identifying law meets all three. Layout: see ehb_hil/campaign/scenario.py.
scenario: adaptation
description: >-
  HIL tests 1-3 (half-sine 2, 4, 6 rad, period π s, FTAC β = 0.67) on a plant 20 % off Table 1
  (J_m +20 %, k_d +20 %, J_l −20 %), once with the paper's gradient adaptation and once with the
  identifying adaptation (RLS identification of the plant from the Hall and push-rod sensors).
mode: lockstep
parameters:
  controller: {controller_type: ftac, beta: 0.67}
  reference: {profile: half_sine}
  plant: {J_m: 0.252, k_d: 0.396, J_l: 0.416}
thresholds:
  e_ideal_small: 0.1
  e_ideal_large: 0.2
  amplitude_split: 2.0
  max_dropped_samples: 0
tests:
  # The identifying law's tests carry the paper's limits. The paper law's are the baseline: they check
  # only that the rig ran them (no dropped sample, no divergence); the claims below say where they fail.
  - name: off_2rad_identifying
    title: HIL test 1 on the off-nominal plant, identifying adaptation
    parameters: {reference: {amplitude: 2.0}, controller: {adaptation: identifying}}
  - name: off_4rad_identifying
    title: HIL test 2 on the off-nominal plant, identifying adaptation
    parameters: {reference: {amplitude: 4.0}, controller: {adaptation: identifying}}
  - name: off_6rad_identifying
    title: HIL test 3 on the off-nominal plant, identifying adaptation
    parameters: {reference: {amplitude: 6.0}, controller: {adaptation: identifying}}
  - name: off_2rad_paper
    title: HIL test 1 on the off-nominal plant, the paper's adaptation
    parameters: {reference: {amplitude: 2.0}, controller: {adaptation: paper}}
    thresholds: {e_ideal_small: 1000.0, e_ideal_large: 1000.0}
  - name: off_4rad_paper
    title: HIL test 2 on the off-nominal plant, the paper's adaptation
    parameters: {reference: {amplitude: 4.0}, controller: {adaptation: paper}}
    thresholds: {e_ideal_small: 1000.0, e_ideal_large: 1000.0}
  - name: off_6rad_paper
    title: HIL test 3 on the off-nominal plant, the paper's adaptation
    parameters: {reference: {amplitude: 6.0}, controller: {adaptation: paper}}
    thresholds: {e_ideal_small: 1000.0, e_ideal_large: 1000.0}
comparisons:
  - {name: off_2rad, title: "Half-sine 2 rad on the off-nominal plant: identifying against the paper's adaptation",
     tests: [off_2rad_identifying, off_2rad_paper]}
  - {name: off_4rad, title: "Half-sine 4 rad on the off-nominal plant: identifying against the paper's adaptation",
     tests: [off_4rad_identifying, off_4rad_paper]}
  - {name: off_6rad, title: "Half-sine 6 rad on the off-nominal plant: identifying against the paper's adaptation",
     tests: [off_6rad_identifying, off_6rad_paper]}
claims:
  - text: "Identifying adaptation, 2 rad: max tracking error < 0.1 rad"
    source: "Section 5, Fig. 15 (the paper's limit)"
    kind: below
    test: off_2rad_identifying
    metric: max_abs_e_ideal
    bound: 0.1
  - text: "Identifying adaptation, 4 rad: max tracking error < 0.2 rad"
    source: "Section 5, Fig. 16 (the paper's limit)"
    kind: below
    test: off_4rad_identifying
    metric: max_abs_e_ideal
    bound: 0.2
  - text: "Identifying adaptation, 6 rad: max tracking error < 0.2 rad"
    source: "Section 5, Fig. 17 (the paper's limit)"
    kind: below
    test: off_6rad_identifying
    metric: max_abs_e_ideal
    bound: 0.2
  - text: "The paper's adaptation, 6 rad: max tracking error ≥ 0.2 rad (breaks the limit the identifying law meets)"
    source: "Section 5, Fig. 17 (the paper's limit)"
    kind: above
    test: off_6rad_paper
    metric: max_abs_e_ideal
    bound: 0.2
  - text: "6 rad: the identifying adaptation's max tracking error at least 30 % below the paper's"
    source: "docs/adaptation.md"
    kind: reduction
    test: off_6rad_identifying
    baseline: off_6rad_paper
    metric: max_abs_e_ideal
    at_least: 0.3
