# Identified by groundsim identify from a current-mode log of the emulator with the faithful
# chain (ground/scenarios/emulator/ec60-faithful.yaml; truth: deadband 0.3 A, Coulomb 2e-4 N m, viscous
# 1e-7 N m s/rad, 0x30D3:01 filter 31.8 ms):
#   python -m tools.emulator_wheel_log --truth ground/scenarios/emulator/ec60-faithful.yaml --mode current --out log.csv
#   groundsim identify log.csv --model base.yaml --out DIR     (base.yaml: this file without effects)
# RMS velocity 3141 -> 0.144 rad/s, current 0.2652 -> 0.00198 A. Used by the wheel observer (--wheel-model)
# and, averaged over the wheels, by paper-hil-physical-failure's command conversion.
wheel:
  command_mode: current
  inertia_kg_m2: 8.1e-05
  torque_constant_Nm_per_A: 0.0525
  velocity_loop_time_constant_s: 0.05
  effects:
  - name: current_deadband
    wheel: 1
    parameters: {width_A: 0.2998289795301363}
  - name: coulomb_friction
    wheel: 1
    parameters: {torque_Nm: 0.00020052383440045133}
  - name: viscous_friction
    wheel: 1
    parameters: {coefficient_Nm_s_per_rad: 1.0016279491647695e-07}
  - name: speed_filter
    wheel: 1
    parameters: {time_constant_s: 0.03467959766761774}
  - name: current_deadband
    wheel: 2
    parameters: {width_A: 0.2999588955230334}
  - name: coulomb_friction
    wheel: 2
    parameters: {torque_Nm: 0.00020013173722705925}
  - name: viscous_friction
    wheel: 2
    parameters: {coefficient_Nm_s_per_rad: 9.999553669176491e-08}
  - name: speed_filter
    wheel: 2
    parameters: {time_constant_s: 0.03446672301630579}
  - name: current_deadband
    wheel: 3
    parameters: {width_A: 0.2999037487214529}
  - name: coulomb_friction
    wheel: 3
    parameters: {torque_Nm: 0.0002003413868908296}
  - name: viscous_friction
    wheel: 3
    parameters: {coefficient_Nm_s_per_rad: 9.965657751979707e-08}
  - name: speed_filter
    wheel: 3
    parameters: {time_constant_s: 0.03441432016812272}
  - name: current_deadband
    wheel: 4
    parameters: {width_A: 0.2999404477952232}
  - name: coulomb_friction
    wheel: 4
    parameters: {torque_Nm: 0.00020020181310902472}
  - name: viscous_friction
    wheel: 4
    parameters: {coefficient_Nm_s_per_rad: 9.987917785296006e-08}
  - name: speed_filter
    wheel: 4
    parameters: {time_constant_s: 0.03451465074813022}
