name: paper-hil-physical-failure
description: "Seed paper HIL set-up in HIL-b with a physically induced failure: no fault injection (commands unscaled); in the emulated drive wheel 3's torque constant falls to 50 % at t = 600 s. Current commands with the model-based inverse of the identified deadband and friction (a velocity loop would hide a torque-constant loss). Run with --hil-step b --wheel-feedback observer | measured-speed | measured-current."
satellite: satellite-paper-hil.yaml
emulator: emulator/paper-hil-physical-failure.yaml
wheel_model: wheel-models/ec60-faithful-current.yaml
controller:
  K: 0.01
  alpha: 0.03
  beta: 5.0e-3
  gamma: 100.0
  lambda_bar: 1.0e-7
  theta_min: 0.0
  theta_max: 1.0
  theta_init: 1.0
  k_icl: 10.0
  null_space_gain: 0.1    # hold the wheels at their bias speeds along the null space (current mode has no velocity loop)
fault_injection: []
command:
  mode: current
  deadband_inverse: model
  # identified (wheel-models/ec60-faithful-current.yaml, mean of the four wheels)
  deadband_compensation_A: 0.29991
  deadband_smoothing_A: 0.001
  coulomb_friction_Nm: 2.0030e-4
  viscous_friction_Nm_s_per_rad: 0.9992e-7
# 0x6076 motor rated torque, the unit of the CST target torque (per mille): 10 mN m gives a
# 10 uN m (0.19 mA) command step instead of 0.1 mN m with the default 0.1 N m, half the
# wheel's Coulomb friction and more than the steady-state torques of this scenario
rated_torque_Nm: 0.01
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
  source: "this project's goal for a failure inside the drive: theta_hat_3 within 0.05 of wheel 3's true effectiveness (emulator truth log), healthy within 0.05 of theirs"
  theta_hat_max_error_vs_effectiveness: 0.05   # max_i |theta_hat_i - effectiveness_true_i| at the end
