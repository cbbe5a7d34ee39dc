name: journal-case5
description: "Journal case 5 (as reproduced here): 4 wheels, wheel 3 health decays logarithmically from 500 s and drops to 0.2. The journal truncates the ICL sums and resets them periodically; here the memory forgets exponentially (120 s) and a null-motion excitation of the wheels, gated by the model residual, keeps information coming in the nadir hold, where the attitude profile carries almost none, while the model does not explain the data."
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
  # Issue 17. The journal's variant (icl_mode: truncate, reset_period_s: 1000) ends at theta_hat_3 = 0.54
  # against 0.2: after the last reset the nadir hold excites almost nothing and the ICL term stays off.
  icl_mode: accumulate
  icl_forgetting_s: 120.0          # exponential forgetting of S_YY, S_YU (a sample 120 s old weighs 1/e)
  null_excitation_rad_s: 150.0     # null-motion excitation: up to +-150 rad/s of wheel speed along null(G diag(theta_hat))
  null_excitation_period_s: 20.0   # torque amplitude J_RW * 150 * 2 pi / 20 = 2.7 mN m (13.5 % of the 20 mN m limit)
  # the excitation only while the model fails to explain the data: amplitude x r2 / (r2 + ref^2), r2 the
  # 20 s low-pass of |residual|^2; ref = 3e-7 N m, about the residual of theta_hat_3 off by 1e-4 under the
  # full excitation (measured), so the gain is 1/2 there and falls off quadratically below it
  null_excitation_residual_ref_Nm: 3.0e-7
  # tracking while the health changes (docs/health-tracking.md): the lag is rate x (memory + 1 / (ICL gain x
  # information)). The memory shortens with the same misfit gain from 120 s to one excitation period (20 s, the
  # shortest memory that still holds a full cycle of it), and the normalised ICL gain (S_YY + lambda_bar I)^-1 / 10 s
  # brings theta_hat to the memory's least-squares solution in 10 s whatever the information level (directions
  # with less information than lambda_bar are damped, not amplified)
  icl_forgetting_min_s: 20.0
  icl_convergence_s: 10.0
fault_injection:
  - {wheel: 3, kind: log_decay, value: 0.2, start_s: 500, duration_s: 1500}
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
reference:
  source: "journal case 5: time-varying health (the journal: ICL with truncation and periodic reset; here: forgetting and null-motion excitation)"
  fault_values: "ours: the journal's exact fault values were not available to this project"
