# Preset `3rpr`: a 3-RPR planar parallel manipulator (robot.kind: planar, docs/robots.md).
#
# Passive base joints on 0.5 m at 90, 210, 330 deg; actuated legs (the P joint's value is the
# leg length, `lengths: [0, 0]`): cylinder 0.35 kg, mass centre 0.15 m from the base joint,
# 0.002625 kg m^2; piston 0.20 kg, mass centre 0.15 m from the platform joint towards the base
# (`com: -0.15` from the piston's frame at the platform joint), 0.0015 kg m^2; platform joints
# on 0.125 m at 130, 250, 10 deg; platform 0.60 kg, 0.004 kg m^2. Kp 180 N/m, Kd 1.8 N s/m.
/**:
  ros__parameters:
    robot:
      kind: planar
      dof: 3
      chains: [c1, c2, c3]
      c1:
        joints: [R, P, R]
        actuated: 1
        base: [0.0, 0.5]
        base_angle: 0.0
        lengths: [0.0, 0.0]
        com: [0.15, -0.15]
        masses: [0.35, 0.2]
        inertias: [0.002625, 0.0015]
        attach: [-0.080348451210817, 0.095755555389872]
        working_mode: 1
      c2:
        joints: [R, P, R]
        actuated: 1
        base: [-0.43301270189222, -0.25]
        base_angle: 0.0
        lengths: [0.0, 0.0]
        com: [0.15, -0.15]
        masses: [0.35, 0.2]
        inertias: [0.002625, 0.0015]
        attach: [-0.042752517915709, -0.11746157759824]
        working_mode: 1
      c3:
        joints: [R, P, R]
        actuated: 1
        base: [0.43301270189222, -0.25]
        base_angle: 0.0
        lengths: [0.0, 0.0]
        com: [0.15, -0.15]
        masses: [0.35, 0.2]
        inertias: [0.002625, 0.0015]
        attach: [0.12310096912653, 0.021706022208366]
        working_mode: 1
      platform: {mass: 0.6, inertia: 0.004}
      home: [0.0, 0.0, 0.0]   # m, m, rad
    control:
      kp: [180.0, 180.0, 180.0]
      kd: [1.8, 1.8, 1.8]
