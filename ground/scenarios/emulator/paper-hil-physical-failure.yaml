# Emulator truth of the scenario paper-hil-physical-failure: the faithful EPOS4 +
# EC 60 flat chain (see ec60-faithful.yaml for each value and its source), the wheels at the
# paper's bias speeds, and the physically induced failure: at t = 600 s wheel 3's motor makes
# half the torque per ampere (a winding / magnet fault). Nothing tells the flight software.
preset: ec60_flat
effects:
  - {name: hall_edges, parameters: {pole_pairs: 7, edge_error_rad: 0.017453, sample_period_s: 4.0e-5}}
  - {name: hall_noise, parameters: {std_rad_s: 0.0}}
  - {name: speed_filter, parameters: {time_constant_s: 0.031831}}
  - {name: current_filter, parameters: {time_constant_s: 0.0031831}}
  - {name: current_noise, parameters: {std_A: 0.005}}
  - {name: current_deadband, parameters: {width_A: 0.3}}
  - {name: coulomb_friction, parameters: {torque_Nm: 2.0e-4}}
  - {name: viscous_friction, parameters: {coefficient_Nm_s_per_rad: 1.0e-7}}
nodes:
  - {node_id: 1, initial_speed_rad_s: 100.0}
  - {node_id: 2, initial_speed_rad_s: -100.0}
  - {node_id: 3, initial_speed_rad_s: -100.0}
  - {node_id: 4, initial_speed_rad_s: 100.0}
events:
  - {at_s: 600.0, node_id: 3, kind: torque_constant_loss, fraction: 0.5}
