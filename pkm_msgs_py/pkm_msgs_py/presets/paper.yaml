# Preset `paper`: the five-bar (2-RR) of the paper, with the corrections of docs/design-notes.md.
#
# Table I of the paper gives 0.2 m links and bases 1.0 m apart, so the arms can never meet.
# Here the proximal links are 0.65 m and the distal links 0.70 m (mass centres at L/2, the
# paper's 0.1/0.2 ratio); every other Table I value is as printed. PD gains are not in the
# paper: Kp = 50 N m/rad and Kd = 1.0 N m s/rad on each actuated joint.
#
# ROS 2 params-file form: the same file feeds `--ros-args --params-file` of every node
# ("/**" matches any node name and namespace) and `pkm ... --params FILE`.
/**:
  ros__parameters:
    robot:
      base1: [1.0, 0.0]          # m, base joint of chain 1
      base2: [0.5, 0.87]         # m, base joint of chain 2
      L1: 0.65                   # m, proximal (actuated) link length, both chains
      L2: 0.70                   # m, distal (passive) link length, both chains
      lc1: 0.325                 # m, base joint -> proximal link mass centre
      lc2: 0.35                  # m, elbow -> distal link mass centre
      m1: 0.1                    # kg, proximal link mass
      m2: 0.1                    # kg, distal link mass
      J1: 0.04                   # kg m^2, proximal link inertia about its mass centre
      J2: 0.12                   # kg m^2, distal link inertia about its mass centre
      mp: 0.5                    # kg, platform point mass at chain 1's distal tip
      platform_inertia: 0.0      # kg m^2, rigid platform fixed to chain 1's distal link
      working_mode: [-1, 1]      # s1, s2: elbow branch of each chain's inverse kinematics
      home: [0.6, 1.15]          # m, default initial position of E (start of trajectory B)
      # Joint friction, [theta1, phi1, theta2, phi2]: base joint j on theta_j, elbow j on
      # phi_j - theta_j (docs/plant-effects.md). Zero: the ideal plant of the paper.
      friction_viscous: [0.0, 0.0, 0.0, 0.0]   # N m s/rad
      friction_coulomb: [0.0, 0.0, 0.0, 0.0]   # N m, smoothed as F_c tanh(w / eps)
      friction_velocity_eps: 0.001             # rad/s, eps of the Coulomb smoothing
    control:
      kp: [50.0, 50.0]           # N m/rad
      kd: [1.0, 1.0]             # N m s/rad
      tau_max: [.inf, .inf]      # N m, |tau| limit per actuator (.inf: no saturation)
    limits:
      min_parallel_sin: 0.05     # goals need |sin(phi1 - phi2)| above this
      min_serial_sin: 0.05       # goals need |sin(theta_j - phi_j)| above this
      min_jacobian_ratio: 0.02   # goals need sigma_min/sigma_max of the platform Jacobian above this
    shaper:
      family: zv                 # shaper family of the shaper node (docs/shaping.md)
      modes: all                 # modes to cancel: low, high or all
      design: refined            # model-based: the mean design adjusted on the model from the measured state
      design_max_evaluations: 60 # refined: predictions per goal at most (deterministic)
      design_budget_ms: 40.0     # refined: goal -> first impulse (ms); in realtime also its wall-clock limit
