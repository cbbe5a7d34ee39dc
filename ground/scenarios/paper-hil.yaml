name: paper-hil
description: "Seed paper HIL parameters (J = diag{0.30, 0.42, 0.42}, K = 0.01, phi_3 = 0.5, velocity commands, bias speeds +-100 rad/s) with K_ICL = 10 and torques saturated at 50 mN m."
satellite: satellite-paper-hil.yaml
controller:
  K: 0.01
  alpha: 0.03
  beta: 5.0e-3
  gamma: 100.0
  lambda_bar: 1.0e-7
  theta_min: 0.0
  theta_max: 1.0     # health is an effectiveness: a wheel delivers at most its full torque (docs/design.md §2)
  theta_init: 1.0
  k_icl: 10.0
fault_injection:
  - {wheel: 3, kind: constant, value: 0.5}
command: {mode: velocity}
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
  source: "this project's check of the seed paper's HIL set-up in simulation: theta_hat within 0.04 of the truth by 4000 s"
  theta_hat_max_error_final: 0.04    # max_i |theta_hat_i - phi_i| at the end of the run
  at_s: 4000
