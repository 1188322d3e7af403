# The showcase campaign of docs/campaigns.md:
#   pkm campaign run docs/campaigns/showcase.yaml --out results/showcase
#   pkm campaign report results/showcase
# 5000 robots (inertias, payload, joint friction) x random moves, each run unshaped, with mean multi-mode ZV and with the default
# design (refined): 10,000 shaped runs (15,000 simulated runs with the unshaped baselines).
name: showcase
seed: 2026
scenarios: 5000
robot:
  preset: paper
  design_model: nominal        # the shapers know the nominal robot only; each run is on a drawn one
parameters:
  robot.J1: {uniform: [-0.2, 0.2], relative: true}    # proximal link inertia x U(0.8, 1.2)
  robot.J2: {uniform: [-0.2, 0.2], relative: true}    # distal link inertia x U(0.8, 1.2)
  robot.mp: {uniform: [0.3, 0.8]}                     # payload, kg (nominal 0.5)
  robot.friction_viscous: {uniform: [0.0, 0.05], independent: true}   # N m s/rad, each joint its own
  robot.friction_coulomb: {uniform: [0.0, 0.05], independent: true}   # N m, each joint its own
moves:
  random:
    distance: [0.05, 0.3]      # m, |goal - start|
    margins: {parallel_sin: 0.2, serial_sin: 0.1, jacobian_ratio: 0.1}   # along the whole line
designs: [zv/all/mean, zv/all/refined]
timing: {control_rate: continuous, integrator: rk4, dt: 0.001, duration: 4.0}
