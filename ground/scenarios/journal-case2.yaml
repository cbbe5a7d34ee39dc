name: journal-case2
description: "Journal case 2: as case 1 but without the ICL term (K_ICL = 0): gradient adaptation alone, theta_hat does not converge."
satellite: satellite-journal.yaml
controller:
  K: 0.5
  alpha: 0.03
  beta: 5.0e-3
  gamma: 100.0
  lambda_bar: 1.0e-7
  theta_min: 0.0
  theta_max: 1.0     # health is an effectiveness: a wheel delivers at most its full torque (docs/design.md §2)
  theta_init: 1.0
  k_icl: 0.0
fault_injection:
  - {wheel: 3, kind: constant, value: 0.0}
command: {mode: current}
orbit: {a_m: 6.878e+6, e: 0.0, i_rad: 0.8901, argp_rad: 0.5236, raan_rad: 0.3491, nu0_rad: 0.7854}
schedule:
  - {start_s: 0, mode: inertial}
  - {start_s: 720, mode: nadir}
  - {start_s: 1440, mode: inertial}
  - {start_s: 2000, mode: nadir}
duration_s: 4000
control_period_s: 0.1
max_step_s: 0.05
baseline: false
reference:
  source: "journal case 2 (no ICL): estimates do not converge to the truth"
