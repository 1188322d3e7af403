# Preset `3prr`: a 3-PRR planar parallel manipulator (robot.kind: planar, docs/robots.md).
#
# Actuated sliders (point masses 0.40 kg, a body of length 0) on rails through (0, 0.5),
# (-0.4330, -0.25), (0.4330, -0.25) m along 180, 300, 60 deg (`base` a point of the rail,
# `base_angle` its direction; the joint value is the slider's travel from that point); links
# 0.60 m, 0.25 kg, mass centre 0.30 m, 0.0075 kg m^2; platform joints on 0.125 m at 90, 210,
# 330 deg; platform 0.60 kg, 0.004 kg m^2. Working mode +1: the slider beyond the foot of the
# perpendicular from the platform joint to its rail, in the rail's direction. Kp 200 N/m,
# Kd 2.0 N s/m.
/**:
  ros__parameters:
    robot:
      kind: planar
      dof: 3
      chains: [c1, c2, c3]
      c1:
        joints: [P, R, R]
        actuated: 0
        base: [0.0, 0.5]
        base_angle: 3.141592653589793
        lengths: [0.0, 0.6]
        com: [0.0, 0.3]
        masses: [0.4, 0.25]
        inertias: [0.0, 0.0075]
        attach: [0.0, 0.125]
        working_mode: 1
      c2:
        joints: [P, R, R]
        actuated: 0
        base: [-0.43301270189222, -0.25]
        base_angle: 5.235987755982989
        lengths: [0.0, 0.6]
        com: [0.0, 0.3]
        masses: [0.4, 0.25]
        inertias: [0.0, 0.0075]
        attach: [-0.10825317547306, -0.0625]
        working_mode: 1
      c3:
        joints: [P, R, R]
        actuated: 0
        base: [0.43301270189222, -0.25]
        base_angle: 1.0471975511965976
        lengths: [0.0, 0.6]
        com: [0.0, 0.3]
        masses: [0.4, 0.25]
        inertias: [0.0, 0.0075]
        attach: [0.10825317547306, -0.0625]
        working_mode: 1
      platform: {mass: 0.6, inertia: 0.004}
      home: [0.0, 0.0, 0.0]   # m, m, rad
    control:
      kp: [200.0, 200.0, 200.0]
      kd: [2.0, 2.0, 2.0]
