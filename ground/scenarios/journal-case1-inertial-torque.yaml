name: journal-case1-inertial-torque
description: "Journal case 1 with a disturbance torque fixed in the inertial frame (3e-5, -2e-5, 2.5e-5 N m in N) in the truth, an effect outside the identification's library; groundsim close-loop discovers it and gives the controller its inertial_torque."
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
  k_icl: 10.0
fault_injection:
  - {wheel: 3, kind: constant, value: 0.0}
command: {mode: current}
truth_effects:
  - {name: inertial_torque, parameters: {torque_N_Nm: [3.0e-5, -2.0e-5, 2.5e-5]}}
orbit: {a_m: 6.878e+6, e: 0.0, i_rad: 0.8901, argp_rad: 0.5236, raan_rad: 0.3491, nu0_rad: 0.7854}
schedule:
  - {start_s: 0, mode: inertial}
  - {start_s: 720, mode: nadir}
  - {start_s: 1440, mode: inertial}
  - {start_s: 2000, mode: nadir}
duration_s: 4000
control_period_s: 0.1
max_step_s: 0.05
reference:
  source: "journal (Nehma et al., J. Spacecraft and Rockets, doi 10.2514/1.A36424), case 1"
  lambda_cross_time_s: 720
  mean_error_degraded_pct: 1.38
  mean_error_healthy_pct: 6.38
  max_torque_degraded_pct: 6.46
