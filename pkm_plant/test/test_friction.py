"""Joint friction in the plant: the generalised forces of a joint-relative model, the energy it
dissipates, and its parameters' validation. Each check would fail on a wrong sign, a friction
term in the wrong coordinate or a lost parameter."""

import numpy as np
import pytest
from scipy.integrate import cumulative_simpson

from pkm_msgs_py.robot import N_PARAMS, P_FC, P_FEPS, P_FV, RobotDescriptionError, from_flat, load_preset
from pkm_plant import integrators as itg
from pkm_plant.dynamics import (accel, coriolis, friction_forces, friction_power, friction_regressor,
                                kinetic_energy, mass_matrix)
from pkm_plant.kinematics import consistent_velocity, constraint_jacobian, inverse_kinematics
from pkm_plant.plant import Plant

ROBOT = load_preset("paper")
FV = (0.03, 0.02, 0.05, 0.01)
FC = (0.04, 0.01, 0.02, 0.05)
ROUGH = ROBOT.replace(friction_viscous=FV, friction_coulomb=FC, kp=(0.0, 0.0), kd=(0.0, 0.0))


def joint_torques(qd, fv, fc, eps):
    """Independent model: the four joints' relative velocities, each joint's torque."""
    th1, ph1, th2, ph2 = qd
    w = np.array([th1, ph1 - th1, th2, ph2 - th2])      # base: theta_j; elbow: phi_j - theta_j
    return w, -np.asarray(fv) * w - np.asarray(fc) * np.tanh(w / eps)


def test_preset_has_no_friction_and_the_parameter_vector_carries_it():
    assert not ROBOT.has_friction and ROUGH.has_friction
    p = ROUGH.params_array()
    assert p.shape == (N_PARAMS,)
    np.testing.assert_array_equal(p[P_FV:P_FV + 4], FV)
    np.testing.assert_array_equal(p[P_FC:P_FC + 4], FC)
    assert p[P_FEPS] == ROUGH.friction_velocity_eps == 1e-3
    np.testing.assert_array_equal(ROBOT.params_array()[P_FV:P_FEPS], 0.0)


def test_friction_forces_are_the_joint_torques_mapped_by_virtual_work():
    """Q_f . dq = t . dw for every dq: the generalised forces do the joints' virtual work, so
    the elbow torque acts on phi_j with its reaction on theta_j, and the power is t . w."""
    rng = np.random.default_rng(7)
    p = ROUGH.params_array()
    for _ in range(50):
        qd = rng.normal(scale=0.05, size=4)
        w, t = joint_torques(qd, FV, FC, ROUGH.friction_velocity_eps)
        Q = friction_forces(qd, p)
        for dq in np.eye(4):
            dw = np.array([dq[0], dq[1] - dq[0], dq[2], dq[3] - dq[2]])
            assert Q @ dq == pytest.approx(t @ dw, abs=1e-15)
        assert friction_power(qd, p) == pytest.approx(t @ w, rel=1e-12) and t @ w < 0
    # a rigid rotation of a whole chain (theta_j' = phi_j') turns its elbow by nothing
    elbow1 = ROUGH.replace(friction_viscous=(0, 1, 0, 0), friction_coulomb=(0, 1, 0, 0))
    Q = friction_forces(np.array([0.3, 0.3, 0.0, 0.0]), elbow1.params_array())
    np.testing.assert_array_equal(Q, 0.0)


def test_accelerations_satisfy_the_equations_of_motion_with_friction():
    """M qdd + H + B^T lambda = tau + Q_f, Q_f built here from the joint torques."""
    rng = np.random.default_rng(11)
    p = ROUGH.params_array()
    out = np.empty(6)
    for _ in range(30):
        q = inverse_kinematics(ROBOT, rng.uniform([0.55, 1.05], [0.75, 1.2]))
        qd = consistent_velocity(ROBOT, q, rng.normal(scale=0.1, size=2))
        tau = rng.normal(size=2)
        accel(q, qd, tau[0], tau[1], p, 0.0, 0.0, out)
        _, t = joint_torques(qd, FV, FC, ROUGH.friction_velocity_eps)
        Qf = np.array([t[0] - t[1], t[1], t[2] - t[3], t[3]])
        lhs = mass_matrix(q, p) @ out[:4] + coriolis(q, qd, p) + constraint_jacobian(ROBOT, q).T @ out[4:]
        np.testing.assert_allclose(lhs, np.array([tau[0], 0, tau[1], 0]) + Qf, atol=1e-12)
        B = constraint_jacobian(ROBOT, q)
        assert np.abs(B @ out[:4] + _bdot_qd(q, qd)).max() < 1e-12     # and stays on the manifold


def _bdot_qd(q, qd):
    L1, L2 = ROBOT.L1, ROBOT.L2
    return np.array([L1 * np.cos(q[0]) * qd[0] ** 2 + L2 * np.cos(q[1]) * qd[1] ** 2
                     - L1 * np.cos(q[2]) * qd[2] ** 2 - L2 * np.cos(q[3]) * qd[3] ** 2,
                     L1 * np.sin(q[0]) * qd[0] ** 2 + L2 * np.sin(q[1]) * qd[1] ** 2
                     - L1 * np.sin(q[2]) * qd[2] ** 2 - L2 * np.sin(q[3]) * qd[3] ** 2])


def _free_decay(robot, seconds=3.0, dt=1e-4):
    q = inverse_kinematics(robot, (0.6, 1.15))
    x0 = np.concatenate([q, consistent_velocity(robot, q, (0.4, -0.3))])
    plant = Plant(robot, itg.IntegratorSettings(method="rk4", dt=dt), x0=x0)
    t = np.arange(1, int(round(seconds / dt)) + 1) * dt
    _, xs, _ = plant.advance(seconds, itg.make_control(), t)
    t = np.concatenate([[0.0], t])
    xs = np.vstack([x0, xs])
    p = robot.params_array()
    e = np.array([kinetic_energy(x[:4], x[4:], p) for x in xs])
    return t, xs, e


def test_energy_falls_at_the_rate_of_the_friction_power():
    """Controller off, friction on: E(0) - E(t) equals the integral of the dissipated power
    sum_i (fv_i w_i^2 + fc_i w_i tanh(w_i / eps)), computed here from the joint velocities."""
    t, xs, e = _free_decay(ROUGH, seconds=2.0)
    w, tq = zip(*(joint_torques(x[4:], FV, FC, ROUGH.friction_velocity_eps) for x in xs))
    dissipated = -np.einsum("ni,ni->n", np.array(w), np.array(tq))
    lost = cumulative_simpson(dissipated, x=t, initial=0.0)
    assert e[-1] < 1e-12 * e[0]                     # Coulomb friction stops it (viscous alone would not)
    assert np.all(np.abs(np.array(w)).min(axis=0) < ROUGH.friction_velocity_eps)  # through the smoothing
    assert np.all(np.diff(e) <= 0) and np.all(np.diff(e)[e[1:] > 1e-20 * e[0]] < 0)   # monotonically
    np.testing.assert_allclose(e[0] - e, lost, rtol=0, atol=2e-8 * e[0])


def test_energy_is_conserved_without_friction():
    robot = ROBOT.replace(kp=(0.0, 0.0), kd=(0.0, 0.0))
    _, _, e = _free_decay(robot)
    assert np.abs(e / e[0] - 1).max() < 1e-9


def test_smoothed_coulomb_is_accurate_at_the_reference_step():
    """A controlled move with Coulomb friction on every joint: ode3 at 1e-4 s against DOP853 at
    tight tolerances (the smoothing keeps the right-hand side smooth enough for a fixed step)."""
    robot = ROBOT.replace(friction_viscous=(0.05,) * 4, friction_coulomb=(0.05,) * 4)
    qg = inverse_kinematics(robot, (0.7, 1.15), near=inverse_kinematics(robot, (0.6, 1.15)))
    c = itg.make_control(kp=robot.kp, kd=robot.kd, tau_max=robot.tau_max, ref=(qg[0], qg[2]), pd=True)
    rec = np.arange(1, 3001) * 1e-3
    runs = []
    for s in (itg.IntegratorSettings(method="ode3", dt=1e-4),
              itg.IntegratorSettings(method="adaptive", rtol=1e-11, atol=1e-12)):
        pl = Plant(robot, s, x0=Plant.rest_state(robot, (0.6, 1.15)))
        runs.append(pl.advance(3.0, c, rec)[1])
    assert np.abs(runs[0][:, :4] - runs[1][:, :4]).max() < 1e-6


@pytest.mark.parametrize("key,value,match", [
    ("robot.friction_viscous", [0.1, -0.01, 0.0, 0.0], r"robot.friction_viscous = \(0.1, -0.01, 0.0, 0.0\): "
     r"expected four finite friction coefficients >= 0"),
    ("robot.friction_coulomb", [0.1, 0.0, float("nan"), 0.0], r"robot.friction_coulomb = \(0.1, 0.0, nan"),
    ("robot.friction_viscous", [0.1, 0.0], r"robot.friction_viscous = \[0.1, 0.0\]: expected a list of four"),
    ("robot.friction_coulomb", 0.1, r"robot.friction_coulomb = 0.1: expected a list of four"),
    ("robot.friction_velocity_eps", 0.0, r"robot.friction_velocity_eps = 0.0: the Coulomb smoothing"),
    ("robot.friction_velocity_eps", float("inf"), r"robot.friction_velocity_eps = inf"),
])
def test_bad_friction_values_are_named(key, value, match):
    flat = ROBOT.to_flat()
    flat[key] = value
    with pytest.raises(RobotDescriptionError, match=match):
        from_flat(flat)


def test_friction_round_trips_through_the_flat_parameters():
    flat = ROUGH.to_flat()
    assert flat["robot.friction_viscous"] == list(FV) and flat["robot.friction_coulomb"] == list(FC)
    assert from_flat(flat) == ROUGH
    assert ROBOT.replace(friction_viscous=np.array(FV)).friction_viscous == FV   # arrays become tuples


def test_friction_regressor_is_the_friction_model_linear_in_its_coefficients():
    rng = np.random.default_rng(5)
    p = ROUGH.params_array()
    qd = rng.normal(scale=0.02, size=(40, 4))
    Y = friction_regressor(qd, ROUGH.friction_velocity_eps)
    theta = np.concatenate([FV, FC])
    want = np.array([friction_forces(v, p) for v in qd])
    np.testing.assert_allclose(Y @ theta, want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(friction_regressor(qd[0], ROUGH.friction_velocity_eps) @ theta, want[0],
                               rtol=0, atol=1e-15)
