# A campaign of a planar robot (docs/campaigns.md, "A planar robot"): 3-RRR moves in x, y, phi
# around home, the platform's and the first chain's masses drawn, shapers designed on the drawn robot.
name: planar-3rrr
seed: 7
scenarios: 20
robot:
  preset: 3rrr
  design_model: sampled        # a planar robot's drawn parameters need it (pkm simulate designs on the robot it runs)
parameters:
  robot.platform.mass: {uniform: [-0.2, 0.2], relative: true}
  robot.c1.masses: {uniform: [-0.1, 0.1], relative: true, independent: true}
moves:
  random:
    distance: [0.02, 0.08]     # m, the platform's travel
    rotation: [0.05, 0.2]      # rad, |dphi| (sign drawn)
    # box: [[-0.05, -0.05], [0.05, 0.05]]   starts' x, y (default: home +- 0.05 m)
    # angle: [-0.1, 0.1]                    starts' phi in rad (default: home's +- 0.1)
    # points: 11                            poses of the line that must be reachable and clear
designs: [zv/all/mean, zv/all/refined]
timing: {control_rate: continuous, integrator: rk4, dt: 0.001, duration: 3.0}
