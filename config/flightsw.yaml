# flightsw: the documented default for the embedded computer (Jetson Nano class, 4 cores).
# Validated once at start (`flightsw check-config config/flightsw.yaml`); a bad key, type or
# range stops the service before anything moves, naming this file, the key and the reason.
# Units are SI unless the key says otherwise. Omitted keys take the defaults of
# flightsw/config.py (each section class documents its keys).

scheduler:
  base_period_s: 0.05          # base tick T (s): 20 Hz; tick k is due at t0 + k*T (absolute, no drift)
  clock: wall                  # wall: time.monotonic (real time) | lockstep: simulation time from the ground link
  cpu_affinity: [1]            # CPUs the service runs on; = CPUAffinity= in deploy/flightsw.service (CPU 1 exists on 2- and 4-core boards; [] = inherited)
  policy: fifo                 # fifo: SCHED_FIFO when permitted (else SCHED_OTHER + one warning) | other
  priority: 80                 # SCHED_FIFO priority, 1..99 (keep below the CAN/kernel IRQ threads)
  mlockall: true               # lock all current and future pages (needs LimitMEMLOCK=infinity)
  gc_gen0_in_slack: false      # collect gc generation 0 in slack time (the collector is off in the loop)
  warm_up: true                # compile every flight kernel before READY=1 (no JIT inside the loop)
  lockstep_timeout_s: 0.1      # lockstep: one wait on the simulation clock before housekeeping runs
  testing: {}                  # parameters of the test tasks (flightsw.tasks.testing); unused in flight
  rate_groups:                 # run in this order each tick; tasks in declared order
    - name: control            # 10 Hz control loop (the paper's rate)
      divisor: 2               # runs every 2nd base tick ...
      offset: 0                # ... at ticks 0, 2, 4, ...
      tasks: [link_in, controller, fault_injection, command_conversion, flight_log]
      budget_s: 0.02           # group execution above this counts an overrun
    - name: io                 # 20 Hz wheel telemetry and commands (group names differ from task names)
      divisor: 1
      offset: 0
      tasks: [wheels, link_out]
      budget_s: 0.01

telemetry:                     # the flightsw.timing datagram (see flightsw/telemetry.py)
  host: 127.0.0.1              # where the profiling tool / ground link listens
  port: 47300                  # UDP port; 0 turns the datagram off (the structlog event stays)
  period_s: 1.0                # one summary per period, outside the cycle

logging:
  dir: /var/lib/flightsw/logs  # wheel log and per-cycle records (written by the recorders)
  level: info                  # debug | info | warning | error
  flush_period_s: 0.5          # recorders are flushed this often, outside the cycle (a SIGKILL loses < 1 s)
  record_capacity: 256         # preallocated records per recorder between flushes

link:                          # ground link (flightsw/link/, flightsw/tasks/link.py)
  key_file: /etc/flightsw/link.key   # pre-shared HMAC-SHA256 key, mode 0600 (refused if group/other can read)
  bind_host: 0.0.0.0           # where ESTIMATE packets arrive (the laptop is on the bench network)
  bind_port: 47200
  ground_host: 127.0.0.1       # where TELEMETRY goes: set to the laptop running groundsim
  ground_port: 47201
  allow_sources: []            # optional allow-list "host" or "host:port"; [] = any authenticated source
                               # (either way the flight locks onto one ground: see flightsw/link/udp.py)
  replay_window: 64            # sequence numbers accepted out of order within this window
  stale_after_periods: 3       # no valid estimate for this many control periods -> safe mode
  recover_after_packets: 3     # valid packets needed to leave safe mode
  max_age_s: 1.0               # packets whose sender timestamp is older are stale (hosts NTP-synced)
  poll_budget_s: 0.002         # time one poll may spend reading datagrams (a flood costs at most this per cycle)

can:                           # the CAN interface, python-can names
  interface: socketcan         # socketcan on the Jetson (can0), or a USB adapter's python-can backend;
                               # rwhil-emulated: emulated drives (the simulation side's plugin)
  channel: can0
  bitrate: 1000000             # EPOS4: 20 k ... 1 M
  options: {}                  # the interface's own keyword arguments (rwhil-emulated: truth: builtin
                               # or an emulator truth YAML)

wheels:                        # EPOS4 Compact 50/5 CAN + EC 60 flat, one node per wheel
  node_ids: [1, 2, 3, 4]       # CANopen node ids, in the order of controller.spin_axes
  directions: [1, 1, 1, 1]     # spin sign of each motor relative to its spin axis
  command_mode: velocity       # velocity (CSV, the paper's choice) | current | torque (CST)
  torque_constant_Nm_per_A: 0.0525   # EC 60 flat 150 W (check the exact part)
  rotor_inertia_kg_m2: 8.1e-5  # rotor + flywheel about the spin axis
  max_torque_Nm: 0.05
  max_speed_rad_s: 366.0
  max_current_A: 5.0           # EPOS4 50/5: 5 A continuous
  heartbeat_producer_ms: 100   # each drive's heartbeat (0x1017)
  master_heartbeat_ms: 100     # this service's heartbeat (0x700 + master_node_id)
  consumer_heartbeat_ms: 300   # drives quick-stop when the master's heartbeat is silent this long (0x1016)
  master_node_id: 127
  bringup_timeout_s: 2.0       # bound of each bring-up step (boot-up, SDO, NMT, CiA 402)
  max_fault_resets: 3          # bounded fault-reset retries, then the wheel stays unavailable
  calibration: []              # per node: {node_id, speed_scale, current_scale, current_offset_A}
  on_wheel_lost: continue      # a wheel lost (wheel_lost event): continue on the others | safe_mode (held until back)

controller:                    # the adaptive ICL law (docs/design.md §2); the seed's HIL set-up
  inertia_kg_m2: [[0.30, 0, 0], [0, 0.42, 0], [0, 0, 0.42]]
  spin_axes: [[0.5774, 0.5774, 0.5774], [-0.5774, 0.5774, 0.5774], [0.5774, -0.5774, 0.5774], [-0.5774, -0.5774, 0.5774]]
  wheel_inertia_kg_m2: 8.1e-5
  max_torque_Nm: 0.05
  K: 0.01
  alpha: 0.03
  beta: 5.0e-3
  gamma: 100.0
  k_icl: 10.0                  # the seed used 1; 10 converges within 0.05 by 4000 s (docs/design.md §3)
  lambda_bar: 1.0e-7           # ICL switches on once lambda_min(S_YY) reaches this
  theta_min: 0.0               # box projection of the health estimates
  theta_max: 1.5
  theta_init: 1.0
  icl_mode: accumulate         # accumulate (cases 1-4) | truncate (case 5, with reset_period_s)
  reset_period_s: 0.0
  integrator: euler            # euler (the paper) | rk2
  null_space_gain: 0.0         # > 0: hold the wheels at their bias speeds through the null space
  bias_speeds_rad_s: [100, -100, -100, 100]
  effects: []                  # identified model effects, e.g. {name: coulomb_friction, wheel: 2, parameters: {torque_Nm: 2.0e-4}}
  plausibility_margin: 10.0    # reject estimates whose rate/attitude moved more than the wheels can do (0: off)
  plausibility_rate_floor_rad_s: 0.01    # added to the rate allowance (estimation noise)
  plausibility_attitude_floor_rad: 0.05  # added to the attitude allowance

fault_injection: []            # per-wheel health profiles, e.g. {wheel: 3, kind: constant, value: 0.5}
                               # kinds: constant step ramp log_decay intermittent stuck disabled

command:                       # torque -> drive commands
  mode: velocity               # velocity | current
  deadband_compensation_A: 0.0 # current mode: add sign(I) * this (tried in the paper); with
                               # deadband_inverse: model, the identified deadband width
  deadband_inverse: sign       # sign (the seed's law) | model (inverse of the identified drive:
                               # friction at the measured speed, continuous deadband inverse)
  deadband_smoothing_A: 0.001  # model: the inverse is linear within +- this motor current
  coulomb_friction_Nm: 0.0     # model: identified Coulomb friction (groundsim identify)
  viscous_friction_Nm_s_per_rad: 0.0   # model: identified viscous friction

attitude:                      # the on-board MEKF (flightsw/tasks/attitude.py; docs/attitude-on-board.md),
                               # used when scheduler.rate_groups list "attitude" after link_in
                               # (groundsim run --estimator flight does; the ground then sends SENSORS)
  gyro_arw: 1.0e-5             # gyro angle random walk, rad/s^0.5 (the data sheet's)
  gyro_rrw: 1.0e-7             # gyro rate random walk, rad/s^1.5
  mag_noise_nT: 20.0           # magnetometer noise per axis
  sun_noise_rad: 0.0017453292519943296   # sun sensor noise per axis (0.1 deg)
  att_sigma0_rad: 0.017453292519943295   # attitude sigma after the first TRIAD (1 deg)
  bias_sigma0_rad_s: 1.0e-3    # initial gyro bias sigma
  gate_nis: 64.0               # a vector sample whose normalised innovation squared is above this is rejected
  gyro_starved_after_periods: 5    # control periods without a gyro sample -> safe mode (estimator_starved)
  gyro_recover_after_periods: 5    # periods with gyro samples again to leave it
  reject_limit: 8              # consecutive rejections of magnetometer and sun sensor alike -> safe mode (estimator_diverged)
  att_sigma_max_rad: 0.08726646259971647   # or an attitude sigma above this (5 deg); then a new TRIAD
  recover_after_updates: 4     # accepted updates after the new TRIAD to leave that safe mode
  gmst0_rad: 0.0               # Earth rotation angle at GPS time 0 (the field model)
  sun_direction_N: [0.6, 0.7, 0.387298334620742]   # the sun at GPS time 0 (the ephemeris upload)
  sun_epoch_jd: 2451545.0      # Julian date of GPS time 0 (the sun's motion from the almanac)
  sun_motion: true             # false: hold the uploaded direction (the ground simulator's fixed sun)
