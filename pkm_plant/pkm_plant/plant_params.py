"""The plant node's parameters (besides the robot description every node declares).

Sections ``plant`` (stepping, integration, publishing) and ``sensor`` (what its joint
sensors report: pkm_plant.sensor; a plant-only params file carries them).
"""

from pkm_msgs_py import convert as cv
from pkm_plant import integrators as itg


def parameters(robot):
    P = cv.ParamSpec
    return (P("graph.control_rate", 1000.0, "control rate of the graph (Hz)", (1.0, 1e4)),
            P("plant.mode", "lockstep", "stepping", choices=("lockstep", "realtime")),
            P("plant.initial_position", list(robot.home), "start of E (five-bar) or of the platform, at "
              "rest: [x, y] (m) or, for a dof-3 planar robot, [x, y, phi] (m, rad; phi of robot.home if "
              "omitted)"),
            P("plant.integrator", "ode3", "integration method", choices=tuple(itg.METHODS)),
            P("plant.dt", 1e-4, "integrator step (s)", (1e-7, 0.05)),
            P("plant.lockstep_timeout", 1.0, "re-publish a state unanswered for this long (s)",
              (0.01, 60.0)),
            P("plant.command_timeout", 0.1, "realtime: the safe stop (plant.on_timeout) after this "
              "long without an effort_command (s)", (0.001, 60.0)),
            P("plant.on_timeout", "brake", "realtime: safe stop after command_timeout without an "
              "effort_command: brake (damping), zero (torque) or hold (the last command)",
              choices=("brake", "zero", "hold")),
            P("plant.brake_damping", 2.0, "realtime: damping of the safe-stop brake on each actuated "
              "joint (N m s/rad; N s/m for a prismatic one)", (0.0, 1e4)),
            P("plant.recorder_timeout", 5.0, "lockstep: step on without a recorder that has not "
              "acknowledged for this long (s)", (0.01, 600.0)),
            P("plant.publish_every", 10, "end_effector, constraint_forces (platform_pose, "
              "constraint_multipliers), /clock every N steps; a planar robot's mode and singularity "
              "watch too",
              (1, 10000)),
            P("plant.realtime_priority", 0, "realtime: SCHED_FIFO priority of the process (0: normal "
              "scheduling)", (0, 99)),
            P("plant.markers_rate", 30.0, "mechanism markers on 'markers' (Hz of sim time, 0: off)",
              (0.0, 1000.0)),
            P("sensor.position_noise_std", 0.0, "joint_states: Gaussian position noise per joint, "
              "standard deviation (rad, 0: none)", (0.0, 1.0)),
            P("sensor.encoder_resolution", 0.0, "joint_states: encoder quantisation step (rad, 0: none; "
              "velocity then from the quantised positions)", (0.0, 1.0)),
            P("sensor.seed", 0, "seed of the position noise", (0, 2**31 - 1)))


def sensor_settings(values):
    """SensorSettings from the declared ``sensor.*`` values."""
    from pkm_plant.sensor import SensorSettings
    return SensorSettings.from_flat({k: v for k, v in values.items() if k.startswith("sensor.")})
