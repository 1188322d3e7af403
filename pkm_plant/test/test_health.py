"""The plant's own status (pkm_plant.health): modes, safe stop, realtime health; and the brake."""

import numpy as np

from pkm_msgs_py.robot import load_preset
from pkm_plant import integrators as itg
from pkm_plant.health import ERROR, OK, WARN, Health, modes_of, safe_stop_control
from pkm_plant.kinematics import forward_kinematics, inverse_kinematics
from pkm_plant.plant import Plant

ROBOT = load_preset("paper")


def test_a_change_of_assembly_mode_is_an_error_while_it_lasts():
    q = inverse_kinematics(ROBOT, (0.6, 1.15))
    h = Health(modes_of(q), 0.1)
    assert not h.state(q, 0.0) and h.level(0.0)[0] == OK
    other = forward_kinematics(ROBOT, q[0], q[2], -modes_of(q)[0])
    assert h.state(other, 1.0)
    level, text, values = h.level(1.0)
    assert level == ERROR and "assembly mode changed at t = 1.000 s" in text and values["mode_fault"]
    assert h.state(q, 2.0) and h.level(2.0)[0] == OK


def test_safe_stop_is_a_warning_stalls_errors_and_missed_periods_warnings_with_figures():
    h = Health((1, -1, 1), command_timeout=0.1, hold_s=5.0)
    assert "safe stop (brake)" in h.command(False, "brake", 0.12)
    assert h.command(False, "brake", 0.5) is None            # said once
    level, text, values = h.level(0.0)
    assert level == WARN and values["safe_stop"] == "brake" and values["safe_stops"] == 1
    assert h.command(True, "brake", 0.0) == "effort_command received: applying it"
    h.tick(0.333, 334, now=10.0)                              # the loop stalled 333 ms
    level, text, values = h.level(11.0)
    assert level == ERROR and values["stall_ms"] == 333.0 and "stalled 333 ms" in text
    h.close_window(10.0)
    assert h.level(16.0)[0] == OK                             # held 5 s, then gone
    for _ in range(100):
        h.tick(0.001, 1, now=20.0)
    h.tick(0.01, 10, now=20.0)                                # 9 missed of 110
    h.close_window(20.0)
    level, text, values = h.level(20.5)
    assert level == WARN and values["missed_recent"] == [9, 110] and "missed 9 of 110" in text


def test_the_brake_brings_the_moving_robot_to_rest_in_its_own_assembly_mode():
    """Torques cut mid-move (a stalled controller): the brake stops the mechanism; zero torque
    lets it coast on."""
    x0 = Plant.rest_state(ROBOT, (0.6, 1.15))
    qd0 = np.array([0.8, 0, -0.5, 0])
    from pkm_plant.kinematics import consistent_velocity
    moving = np.concatenate([x0[:4], consistent_velocity(ROBOT, x0[:4], qd0[[0, 2]])])
    out = {}
    for policy in ("brake", "zero"):
        pl = Plant(ROBOT, itg.IntegratorSettings(method="rk4", dt=1e-3), x0=moving.copy())
        for _ in range(2000):
            c = safe_stop_control(policy, pl.x, np.zeros(2), 2.0, ROBOT.tau_max)
            pl.advance(pl.t + 1e-3, c)
        out[policy] = (float(np.abs(pl.x[4:]).max()), modes_of(pl.x[:4]))
    assert out["brake"][0] < 1e-3 and out["brake"][1] == modes_of(x0[:4])
    assert out["zero"][0] > 0.1                                  # coasting without the brake


def test_hold_applies_the_last_command_and_zero_applies_none():
    x = Plant.rest_state(ROBOT, (0.6, 1.15))
    c = safe_stop_control("hold", x, np.array([0.3, -0.2]), 2.0, ROBOT.tau_max)
    assert itg.torques(0.0, x, c)[:2] == (0.3, -0.2)
    c = safe_stop_control("zero", x, np.array([0.3, -0.2]), 2.0, ROBOT.tau_max)
    assert itg.torques(0.0, x, c)[:2] == (0.0, 0.0)
