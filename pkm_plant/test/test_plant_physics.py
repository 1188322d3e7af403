"""Physics checks of the plant core: each would fail on a wrong model or integrator."""

import numpy as np
import pytest

from pkm_msgs_py.robot import load_preset
from pkm_plant import integrators as itg
from pkm_plant.dynamics import accel, coriolis, kinetic_energy, mass_matrix
from pkm_plant.kinematics import (
    KinematicsError,
    assembly_mode,
    consistent_velocity,
    constraint_jacobian,
    constraint_residual,
    end_effector,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_many,
)
from pkm_plant.plant import Plant

ROBOT = load_preset("paper")
P = ROBOT.params_array()
MODES = [(-1, 1), (1, -1), (1, 1), (-1, -1)]


def random_reachable(rng, n, mode=None):
    """Random points reachable by both chains (and, with ``mode``, well away from singularities)."""
    pts = []
    while len(pts) < n:
        p = rng.uniform([-0.4, -0.4], [1.6, 1.6])
        q, ok = inverse_kinematics_many(ROBOT, p[None], mode)
        if ok[0]:
            pts.append(p)
    return np.array(pts)


def random_states(rng, n):
    """Random consistent states (q on the manifold, qd with B qd = 0) in the preset's working mode."""
    out = []
    for p in random_reachable(rng, 4 * n):
        q = inverse_kinematics(ROBOT, p)
        if abs(np.sin(q[1] - q[3])) < 0.2:
            continue
        qd = consistent_velocity(ROBOT, q, rng.normal(size=2))
        out.append((q, qd))
        if len(out) == n:
            break
    return out


@pytest.mark.parametrize("mode", MODES)
def test_fk_of_ik_returns_the_point_in_every_working_mode(mode):
    rng = np.random.default_rng(1)
    for p in random_reachable(rng, 200, mode):
        q = inverse_kinematics(ROBOT, p, working_mode=mode)
        np.testing.assert_allclose(end_effector(ROBOT, q), p, atol=1e-12, rtol=0)
        np.testing.assert_allclose(constraint_residual(ROBOT, q), 0, atol=1e-12)
        if abs(np.sin(q[1] - q[3])) > 1e-6:
            q2 = forward_kinematics(ROBOT, q[0], q[2], int(assembly_mode(q)))
            np.testing.assert_allclose(q2[[1, 3]], q[[1, 3]], atol=1e-9)


def test_ik_rejects_unreachable_and_nan_points_with_the_value_named():
    with pytest.raises(KinematicsError, match="out of reach of chain"):
        inverse_kinematics(ROBOT, (5.0, 5.0))
    with pytest.raises(KinematicsError, match="not finite"):
        inverse_kinematics(ROBOT, (float("nan"), 1.0))


def test_ik_targets_are_continuous_with_the_start():
    q0 = inverse_kinematics(ROBOT, (0.6, 1.15)) + 2 * np.pi * np.array([1, -1, 2, 0])
    q1 = inverse_kinematics(ROBOT, (0.7, 1.15), near=q0)
    assert np.all(np.abs(q1 - q0) < np.pi)


def test_mass_matrix_is_symmetric_positive_definite():
    rng = np.random.default_rng(2)
    for q, _ in random_states(rng, 100):
        M = mass_matrix(q, P)
        np.testing.assert_allclose(M, M.T, atol=0)
        assert np.linalg.eigvalsh(M).min() > 0


def _lagrangian_coriolis(q, qd, h=1e-6):
    """H from the Lagrangian by central differences of M:
    H_i = sum (dM_ij/dq_k - 1/2 dM_jk/dq_i) qd_j qd_k."""
    dM = np.zeros((4, 4, 4))
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        dM[:, :, k] = (mass_matrix(q + e, P) - mass_matrix(q - e, P)) / (2 * h)
    return np.einsum("ijk,j,k->i", dM, qd, qd) - 0.5 * np.einsum("jki,j,k->i", dM, qd, qd)


def test_constrained_accelerations_agree_with_a_null_space_derivation():
    """Independent route: Coriolis from differentiating the Lagrangian, then reduced coordinates
    qd = N thetadot, qdd = N thetadd + w (B w = -Bdot qd), N^T M qdd = N^T (tau - H)."""
    rng = np.random.default_rng(3)
    out = np.empty(6)
    for q, qd in random_states(rng, 50):
        tau = rng.normal(size=2)
        np.testing.assert_allclose(coriolis(q, qd, P), _lagrangian_coriolis(q, qd), atol=1e-7)
        accel(q, qd, tau[0], tau[1], P, 0.0, 0.0, out)
        B = constraint_jacobian(ROBOT, q)
        Bp, Ba = B[:, [1, 3]], B[:, [0, 2]]
        N = np.zeros((4, 2))
        N[[0, 2], [0, 1]] = 1.0
        N[[1, 3], :] = -np.linalg.solve(Bp, Ba)
        L1, L2 = ROBOT.L1, ROBOT.L2
        bdot_qd = np.array(
            [
                L1 * np.cos(q[0]) * qd[0] ** 2
                + L2 * np.cos(q[1]) * qd[1] ** 2
                - L1 * np.cos(q[2]) * qd[2] ** 2
                - L2 * np.cos(q[3]) * qd[3] ** 2,
                L1 * np.sin(q[0]) * qd[0] ** 2
                + L2 * np.sin(q[1]) * qd[1] ** 2
                - L1 * np.sin(q[2]) * qd[2] ** 2
                - L2 * np.sin(q[3]) * qd[3] ** 2,
            ]
        )
        w = np.zeros(4)
        w[[1, 3]] = np.linalg.solve(Bp, -bdot_qd)
        M = mass_matrix(q, P)
        f = np.array([tau[0], 0, tau[1], 0]) - _lagrangian_coriolis(q, qd)
        thdd = np.linalg.solve(N.T @ M @ N, N.T @ (f - M @ w))
        qdd_ref = N @ thdd + w
        np.testing.assert_allclose(out[:4], qdd_ref, rtol=1e-8, atol=1e-8 * np.abs(qdd_ref).max())
        # and the multipliers reproduce the equations of motion
        lam = out[4:]
        np.testing.assert_allclose(
            M @ out[:4] + coriolis(q, qd, P) + B.T @ lam, [tau[0], 0, tau[1], 0], atol=1e-9
        )


def test_free_motion_conserves_kinetic_energy():
    """Kp = Kd = 0, small consistent initial velocity, RK4 at 1e-4 s for 5 s."""
    robot = ROBOT.replace(kp=(0.0, 0.0), kd=(0.0, 0.0))
    q = inverse_kinematics(robot, (0.6, 1.15))
    x0 = np.concatenate([q, consistent_velocity(robot, q, (0.02, -0.015))])
    plant = Plant(robot, itg.IntegratorSettings(method="rk4", dt=1e-4), x0=x0)
    e0 = plant.kinetic_energy()
    t_rec = np.linspace(0.05, 5.0, 100)
    _, xs, _ = plant.advance(5.0, itg.make_control(), t_rec)
    e = np.array([kinetic_energy(x[:4], x[4:], P) for x in xs])
    assert np.abs(xs[-1, :4] - q).max() > 0.01  # it really moved
    assert np.abs(e / e0 - 1).max() < 1e-8
    m = np.abs(np.sin(xs[:, 1] - xs[:, 3])).min()
    assert m > 0.2  # stayed in the well-conditioned workspace


def test_loop_closure_residual_stays_tiny_over_a_controlled_run():
    plant = Plant(
        ROBOT, itg.IntegratorSettings(method="ode3", dt=1e-4), x0=Plant.rest_state(ROBOT, (0.6, 1.15))
    )
    qg = inverse_kinematics(ROBOT, (0.7, 1.15), near=plant.q)
    c = itg.make_control(kp=ROBOT.kp, kd=ROBOT.kd, tau_max=ROBOT.tau_max, ref=(qg[0], qg[2]), pd=True
    )
    _, _, aux = plant.advance(10.0, c, np.arange(1, 10001) * 1e-3)
    assert aux[:, 4].max() < 1e-10
    assert plant.max_drift < 1e-10


def test_drift_control_matters():
    """Without projection or Baumgarte, the same run drifts measurably more."""

    def run(settings):
        pl = Plant(ROBOT, settings, x0=Plant.rest_state(ROBOT, (0.2, 0.6)))
        qg = inverse_kinematics(ROBOT, (0.5, 1.15), near=pl.q)
        c = itg.make_control(kp=ROBOT.kp, kd=ROBOT.kd, tau_max=ROBOT.tau_max, ref=(qg[0], qg[2]), pd=True
        )
        _, _, aux = pl.advance(3.0, c, np.arange(1, 301) * 1e-2)
        return aux[:, 4].max()

    off = run(itg.IntegratorSettings(method="rk4", dt=2e-3, projection_iterations=0))
    on = run(itg.IntegratorSettings(method="rk4", dt=2e-3))
    assert on < 1e-12 < off


def test_steps_are_split_exactly_at_stop_times():
    """Stopping at an off-grid time then continuing equals one run through that stop."""
    s = itg.IntegratorSettings(method="ode3", dt=1e-3)
    a = Plant(ROBOT, s, x0=Plant.rest_state(ROBOT, (0.6, 1.15)))
    b = Plant(ROBOT, s, x0=Plant.rest_state(ROBOT, (0.6, 1.15)))
    c = itg.make_control(tau=(0.3, -0.2))
    a.advance(0.1234567, c)
    assert a.t == 0.1234567
    a.advance(0.2, c)
    b.advance(0.2, c, [0.1234567, 0.2])
    np.testing.assert_array_equal(a.x, b.x)


def test_saturation_limits_the_torque():
    robot = ROBOT.replace(tau_max=(1.0, 2.0))
    s = itg.IntegratorSettings()
    pl = Plant(robot, s, x0=Plant.rest_state(robot, (0.6, 1.15)))
    qg = inverse_kinematics(robot, (0.7, 1.15), near=pl.q)
    c = itg.make_control(kp=robot.kp, kd=robot.kd, tau_max=robot.tau_max, ref=(qg[0], qg[2]), pd=True)
    _, _, aux = pl.advance(0.5, c, np.arange(1, 501) * 1e-3)
    assert np.abs(aux[:, 0]).max() <= 1.0 + 1e-15 and np.abs(aux[:, 1]).max() <= 2.0 + 1e-15
    assert aux[:, 5].any() and aux[:, 6].any()


def test_bad_integrator_settings_name_the_value():
    with pytest.raises(itg.IntegratorError, match="integrator = 'euler'"):
        itg.IntegratorSettings(method="euler")
    with pytest.raises(itg.IntegratorError, match="dt = "):
        itg.IntegratorSettings(dt=-1.0)


@pytest.mark.parametrize("method, order", [("ode3", 3), ("rk4", 4), ("ode5", 5)])
def test_fixed_step_methods_converge_at_their_order(method, order):
    """Halving the step divides the error by ~2^order (a wrong tableau entry drops the order)."""
    x0 = Plant.rest_state(ROBOT, (0.6, 1.15))
    goal = inverse_kinematics(ROBOT, (0.7, 1.15), near=x0[:4])
    c = itg.make_control(kp=ROBOT.kp, kd=ROBOT.kd, tau_max=ROBOT.tau_max, pd=True, ref=goal[[0, 2]])

    def final(m, dt):
        pl = Plant(ROBOT, itg.IntegratorSettings(m, dt, projection_iterations=0), x0=x0)
        pl.advance(0.4, c)
        return pl.x[:4]

    ref = final("ode5", 2.5e-4)
    h = 8e-3 if order == 5 else 4e-3
    e1 = np.abs(final(method, h) - ref).max()
    e2 = np.abs(final(method, h / 2) - ref).max()
    assert 2 ** (order - 0.6) < e1 / e2 < 2 ** (order + 0.6), (e1, e2, e1 / e2)
