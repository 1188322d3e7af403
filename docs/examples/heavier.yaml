# A plant-only params file for the README's `pkm up --plant-params docs/examples/heavier.yaml`:
# the preset `paper` robot with a heavier payload (mp 0.5 -> 0.8 kg) and distal links
# (m2 0.1 -> 0.15 kg). The controller and the shaper keep the preset (their model), so the
# plant runs a robot the model does not know.
/**:
  ros__parameters:
    robot:
      base1: [1.0, 0.0]
      base2: [0.5, 0.87]
      L1: 0.65
      L2: 0.70
      lc1: 0.325
      lc2: 0.35
      m1: 0.1
      m2: 0.15                   # preset 0.1
      J1: 0.04
      J2: 0.12
      mp: 0.8                    # preset 0.5
      platform_inertia: 0.0
      working_mode: [-1, 1]
      home: [0.6, 1.15]
      friction_viscous: [0.0, 0.0, 0.0, 0.0]
      friction_coulomb: [0.0, 0.0, 0.0, 0.0]
      friction_velocity_eps: 0.001
    control:
      kp: [50.0, 50.0]
      kd: [1.0, 1.0]
      tau_max: [.inf, .inf]
    limits:
      min_parallel_sin: 0.05
      min_serial_sin: 0.05
      min_jacobian_ratio: 0.02
