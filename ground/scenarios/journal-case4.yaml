name: journal-case4
description: "Journal case 4 (as reproduced here): 6 wheels, wheel 1 fails at 300 s (step to 0) and wheel 4 degrades to 0.6 from the start. The exact journal fault values were not available; these are this project's choice."
satellite: satellite-journal-6rw.yaml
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
  # Null-space term on the estimated array G diag(theta_hat) (flightsw/control/icl.py). Needed:
  # for this 6-wheel G, G diag(d) G^T = 0 with d = [-1, 1, -1, 1, -1, 1], so the pinv allocation
  # alone never excites theta~ = d and lambda_min(S_YY) stays ~2e-10 (ICL never switches on).
  # Not in the gain table of docs/design.md §3 (an added option, 1/s); the wheels relax to their initial speeds.
  null_space_gain: 0.1
fault_injection:
  - {wheel: 1, kind: step, value: 0.0, start_s: 300}
  - {wheel: 4, kind: constant, value: 0.6}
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
  source: "journal case 4 (6 wheels): both degraded wheels identified"
  fault_values: "ours: the journal's exact fault values were not available to this project"
