# How fast a decaying wheel health can be followed (docs/health-tracking.md): journal case 5's controller
# (residual-tied ICL memory, normalised ICL gain, residual-gated null-motion excitation) in MIL, wheel 3's
# health falling linearly by 0.5-0.8 over 100 s ... 3000 s, starting in the nadir hold (1000 s), at the
# slew to inertial (1440 s) or in the inertial hold (1700 s). Summary: the largest lag |theta_hat_3 - phi_3|
# after lambda crossed and the attitude error in the holds, per decay rate and failure time, and the plot
# plots/lag_vs_decay_rate.png.
#   groundsim campaign campaigns/health-decay.yaml --out runs/health-decay --workers 2
name: health-decay
description: >-
  Journal case 5's controller in MIL (forgetting 120 s shortened to 20 s by the residual's misfit gain,
  normalised ICL gain 10 s, null-motion excitation +-150 rad/s gated by the residual): wheel 3's health
  ramps from 1 down by 0.5 or 0.8 (to 0.5 or 0.2) over 100, 200, 400, 800, 1600 or 3000 s,
  starting in the nadir hold (1000 s), at the slew to inertial (1440 s) or in the inertial hold (1700 s);
  5000 s runs, so the longest decay ends inside the run.
scenario: journal-case5
mode: mil
runs: 36
seed: 20261224
time_limit_s: 600
baseline: false
sensor_seed: per_run
parameters:
  duration_s: {dist: fixed, value: 5000}
  fault_injection[0].kind: {dist: fixed, value: ramp}
  fault_injection[0].wheel: {dist: fixed, value: 3}
  # a full factorial (dist grid): 6 decay lengths x 3 failure times x 2 depths = 36 runs
  fault_injection[0].duration_s: {dist: grid, values: [100, 200, 400, 800, 1600, 3000]}
  fault_injection[0].start_s: {dist: grid, values: [1000, 1440, 1700]}
  fault_injection[0].value: {dist: grid, values: [0.5, 0.2]}
criteria:
  lag_after_lambda_within_0p05: "degraded_max_error_after_lambda <= 0.05"
  hold_attitude_error_below_1e-4: "attitude_error_max_in_holds_after_lambda < 1e-4"
