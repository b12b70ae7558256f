# ehb_hil sweep spec (ehb-hil sweep config/sweeps/plants_30pct_identifying.yaml): the identifying
# adaptation on 200 plants, each of the seven physical constants of the gear drive drawn uniformly
# within ±30 % of its Table 1 value, on the paper's HIL test 3 (half-sine 6 rad, FTAC). The controller's
# nominal model stays as it is (as off Table 1 as the paper law's). The 2 and 4 rad figures: the same
# file with `test: hil_2rad` / `test: hil_4rad`; the paper law: `adaptation: paper`. docs/adaptation.md.
scenario: hil
test: hil_6rad
description: >-
  200 plants within ±30 % of Table 1 (J_l, J_m, C_l, C_m, k_d, β_l, β_r drawn independently and
  uniformly), FTAC with the identifying adaptation (RLS identification from the Hall and push-rod
  sensors), nominal model unchanged, on HIL test 3 (half-sine 6 rad).
runs: 200
seed: 1
parameters:
  controller: {adaptation: identifying}
vary:
  plant.J_l: {uniform: [0.7, 1.3], relative: true}
  plant.J_m: {uniform: [0.7, 1.3], relative: true}
  plant.C_l: {uniform: [0.7, 1.3], relative: true}
  plant.C_m: {uniform: [0.7, 1.3], relative: true}
  plant.k_d: {uniform: [0.7, 1.3], relative: true}
  plant.beta_l: {uniform: [0.7, 1.3], relative: true}
  plant.beta_r: {uniform: [0.7, 1.3], relative: true}
