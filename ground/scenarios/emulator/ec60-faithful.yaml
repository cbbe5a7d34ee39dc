# Emulator truth: EC 60 flat + EPOS4 50/5 with the faithful measurement chain.
# Each part is an effect that can be switched off (0) here; the preset ec60_flat_faithful
# (ground/drives/epos4/physics.py, WheelTruth.ec60_flat_faithful) holds the same values.
#
# hall_edges: speed from Hall edge timing. pole_pairs 7: EC 60 flat (maxon catalogue; docs/design.md
#   §4 "100 W variant: 7 pole pairs"; not verifiable in this build's reference store),
#   6 edges per electrical turn -> 42 edges per revolution (0.150 rad apart);
#   edge_error_rad 0.01745 (1 electrical degree, Hall sensor placement: assumed);
#   sample_period_s 40e-6 (edges seen by the 25 kHz current loop, docs/design.md §4).
# speed_filter: 0x30D3:01 "velocity actual averaged", first-order low pass at 5 Hz (EPOS4
#   firmware specification, as remembered; not verified here): tau = 1/(2 pi 5) = 31.8 ms.
# current_filter: 0x30D1:01 "current actual averaged", first-order at 50 Hz (same source): 3.18 ms;
#   current_noise: 5 mA per 1 ms sample of the current loop (assumed).
# current_deadband 0.3 A (the seed paper), coulomb 0.2 mN m, viscous 1e-7 N m s/rad (ec60_flat).
# Sample-and-hold: the emulator latches the TxPDO values at each SYNC and applies RxPDOs on
#   the SYNC (transmission type 1), so the flight reads values one wheel period old.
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
