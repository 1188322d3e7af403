# The "true robot" of the README's `pkm calibrate --offline --plant-params docs/examples/true.yaml`:
# the preset `paper` geometry with masses and inertias off by up to 25 %, another payload,
# joint friction and encoder noise and quantisation (bringup_scripts' random_robot(paper, 7),
# rounded). Identification recovers these values from the offline runner's recordings.
/**:
  ros__parameters:
    robot:
      base1: [1.0, 0.0]
      base2: [0.5, 0.87]
      L1: 0.65
      L2: 0.70
      lc1: 0.325
      lc2: 0.35
      m1: 0.1063                 # kg (preset 0.1)
      m2: 0.1199                 # kg (preset 0.1)
      J1: 0.0455                 # kg m^2 (preset 0.04)
      J2: 0.1035                 # kg m^2 (preset 0.12)
      mp: 0.45                   # kg (preset 0.5)
      platform_inertia: 0.0
      working_mode: [-1, 1]
      home: [0.6, 1.15]
      friction_viscous: [0.0437, 0.0003, 0.0411, 0.0399]   # N m s/rad [theta1, phi1, theta2, phi2]
      friction_coulomb: [0.0234, 0.0152, 0.0139, 0.0127]   # N m
      friction_velocity_eps: 0.001
    control:
      kp: [50.0, 50.0]
      kd: [1.0, 1.0]
      tau_max: [.inf, .inf]
    limits:
      min_parallel_sin: 0.05
      min_serial_sin: 0.05
      min_jacobian_ratio: 0.02
    sensor:
      position_noise_std: 2.0e-5      # rad
      encoder_resolution: 2.4e-5      # rad (about 2 pi / 2^18)
      seed: 7
