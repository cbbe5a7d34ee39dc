# Journal case 1 (4 wheels, ICL, ideal torque actuation) in MIL, 200 runs: how often does the
# adaptive controller find a degraded wheel's health, and does it stay right on the healthy ones?
#   groundsim campaign campaigns/case1-robustness.yaml --out runs/case1-robustness
# Format: ground/campaign/spec.py. Run k's draws come from (seed, k) alone:
#   groundsim campaign campaigns/case1-robustness.yaml --out runs/case1-robustness --only 17
name: case1-robustness
description: >-
  Journal case 1 in MIL: the degraded wheel drawn from {1, 2, 3, 4}, its constant health
  uniform in [0, 0.9], initial body rates normal (mean 0, 0.005 rad/s per axis), a sensor
  noise seed per run (recorded; MIL has perfect state knowledge, so it does not act there).
scenario: journal-case1
mode: mil
runs: 200
seed: 20261215
time_limit_s: 600
baseline: false
sensor_seed: per_run
parameters:
  fault_injection[0].wheel: {dist: choice, values: [1, 2, 3, 4]}
  fault_injection[0].value: {dist: uniform, low: 0.0, high: 0.9}
  satellite.initial.omega_rad_s: {dist: normal, mean: 0.0, std: 0.005}
criteria:
  degraded_within_0p05_by_2000s: "degraded_within_0p05_time_s <= 2000"
  healthy_error_below_2pct: "mean_error_healthy_pct < 2"
# On a Slurm cluster (groundsim campaign ... --scheduler jobqueue), for example:
# cluster: {kind: slurm, jobs: 10, cores: 1, memory: 2GB, walltime: "01:00:00", queue: short}
