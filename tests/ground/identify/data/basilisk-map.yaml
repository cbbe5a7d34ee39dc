# groundsim identify --columns: the names and units of tools/basilisk_log.py's CSV
columns:
  comment: "#"
  time: {column: time_ns, unit: ns}
  body_rate: {columns: [omega_BN_B_1, omega_BN_B_2, omega_BN_B_3], unit: rad/s}
  attitude: {columns: [sigma_BN_1, sigma_BN_2, sigma_BN_3], form: mrp, rotation: BN}
  wheel_speed: {columns: [wheelSpeeds_1, wheelSpeeds_2, wheelSpeeds_3, wheelSpeeds_4], unit: rad/s}
  # Basilisk's motorTorque acts on the wheel (the body gets -u_s along gs); identify's u is the
  # torque on the body
  wheel_torque: {columns: [motorTorque_1, motorTorque_2, motorTorque_3, motorTorque_4], unit: N*m, scale: -1}
  position: {columns: [r_BN_N_1, r_BN_N_2, r_BN_N_3], unit: m}
