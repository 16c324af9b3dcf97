# sgenv settings: `sgenv run SCENE --config configs/env.yaml` (every key optional;
# the values below are the built-in defaults). See sgenv/config.py; every value has a
# declared range (sgenv.config.EnvFile, sgenv.sim.SimConfig), e.g. control_period <= 1 s.
control_period: 0.02          # s: one HFVC action is held this long (50 Hz)
contact_gap: 0.0005           # m: an environment feature this close to its table is a contact
sim:                          # sgenv.sim.SimConfig
  engine: pybullet            # or mujoco (the mujoco extra; docs/engines.md)
  time_step: 0.001            # s, physics step
  solver_iterations: 50       # PyBullet solver iterations per step
  contact_stiffness: 100000.0 # N/m per contact point
  contact_damping: 100.0      # N s/m per contact point
  sensor_noise: [0.0, 0.0, 0.0]        # wrist sensor std (N, N, N m)
  object_pose_noise: [0.0, 0.0, 0.0]   # initial object pose std (m, m, rad)
gains:                        # sgenv.control.ControlGains
  force_gain: 0.001           # (m/s)/N, admittance of the force loop (scaled units)
  sensor_time_constant: 0.002 # s, low-pass on the wrist sensor
  max_force_speed: 0.1        # m/s, limit of the force loop's speed
preload:                      # sgenv.env.Preload: at reset the hand presses to K_F along the grasp normal
  enabled: true               # off: the task starts at zero force
  max_duration: 1.0           # s, the preload stops here even if K_F is not reached
pose_source: truth            # object pose the planner uses: truth (simulator) | hand (estimated from
                              # the hand's motion and the planned modes, as without vision; sgenv.loop)
