# Preset `3rrr`: a 3-RRR planar parallel manipulator (robot.kind: planar, docs/robots.md).
#
# Base joints on a circle of 0.5 m at 90, 210, 330 deg (actuated, absolute angle of the
# proximal link = its joint value, base_angle 0); platform joints on a circle of 0.125 m at 90,
# 210, 330 deg in the platform frame (origin = platform mass centre). Proximal links 0.30 m,
# 0.30 kg, mass centre 0.15 m, 0.00225 kg m^2; distal links 0.30 m, 0.20 kg, 0.15 m,
# 0.0015 kg m^2; platform 0.60 kg, 0.004 kg m^2. Working mode +1: the elbow to the left of the
# line from the base joint to the platform joint. Kp 16 N m/rad, Kd 0.16 N m s/rad.
/**:
  ros__parameters:
    robot:
      kind: planar
      dof: 3
      chains: [c1, c2, c3]
      c1:
        joints: [R, R, R]
        actuated: 0
        base: [0.0, 0.5]
        base_angle: 0.0
        lengths: [0.3, 0.3]
        com: [0.15, 0.15]
        masses: [0.3, 0.2]
        inertias: [0.00225, 0.0015]
        attach: [0.0, 0.125]
        working_mode: 1
      c2:
        joints: [R, R, R]
        actuated: 0
        base: [-0.43301270189222, -0.25]
        base_angle: 0.0
        lengths: [0.3, 0.3]
        com: [0.15, 0.15]
        masses: [0.3, 0.2]
        inertias: [0.00225, 0.0015]
        attach: [-0.10825317547306, -0.0625]
        working_mode: 1
      c3:
        joints: [R, R, R]
        actuated: 0
        base: [0.43301270189222, -0.25]
        base_angle: 0.0
        lengths: [0.3, 0.3]
        com: [0.15, 0.15]
        masses: [0.3, 0.2]
        inertias: [0.00225, 0.0015]
        attach: [0.10825317547306, -0.0625]
        working_mode: 1
      platform: {mass: 0.6, inertia: 0.004}
      home: [0.0, 0.0, 0.0]   # m, m, rad
    control:
      kp: [16.0, 16.0, 16.0]
      kd: [0.16, 0.16, 0.16]
