"""The five-bar written as robot.kind: planar (dof 2, two [R, R] chains, the platform a point mass at
the tips) gives the five-bar kernel's results to round-off: the same coordinates, mass matrix,
constraint, accelerations (with friction), trajectories of the unshaped steps B and C (C swings
through parallel singularities) and poles."""

from __future__ import annotations

import numpy as np
import pytest

from pkm_msgs_py.planar import five_bar_as_planar
from pkm_msgs_py.robot import load_preset
from pkm_plant import dynamics as dyn
from pkm_plant import planar_dynamics as pdyn
from pkm_plant.integrators import AUX_EE_X, AUX_EE_Y, IntegratorSettings, make_control
from pkm_plant.kinematics import inverse_kinematics
from pkm_plant.plant import Plant
from pkm_plant.planar_model import PlanarModel
from pkm_plant.planar_plant import PlanarPlant, simulate_step
from pkm_shaper.modal import ModalError, modes
from pkm_shaper.planar_modal import planar_modes

MOVES = {"B": ((0.6, 1.15), (0.7, 1.15)), "C": ((0.2, 0.6), (0.5, 1.15))}
POINTS = [(0.5, 0.5), (0.6, 1.15), (0.2, 0.6), (0.35, 0.875)]


@pytest.fixture(scope="module")
def robots():
    r = load_preset("paper")
    return r, PlanarModel(five_bar_as_planar(r))


def test_coordinates_and_inverse_kinematics_are_the_five_bars(robots):
    r, m = robots
    assert m.n == 4 and [c.kind for c in m.coords] == ["R"] * 4
    for p in POINTS:
        d = m.ik(p) - inverse_kinematics(r, p)                  # the planar IK wraps to [-pi, pi)
        np.testing.assert_allclose(d - 2 * np.pi * np.round(d / (2 * np.pi)), 0.0, atol=1e-14)
        np.testing.assert_allclose(m.pose(m.ik(p))[:2], p, atol=1e-14)


@pytest.mark.parametrize("point", POINTS)
def test_mass_matrix_constraint_and_accelerations(robots, point):
    r, _ = robots
    rf = r.replace(friction_viscous=(0.01, 0.02, 0.03, 0.04), friction_coulomb=(0.05, 0.0, 0.02, 0.01),
                   platform_inertia=0.03)
    m = PlanarModel(five_bar_as_planar(rf))
    p = rf.params_array()
    q = inverse_kinematics(rf, point)
    qd = np.array([0.3, -0.7, 1.1, 0.4])
    np.testing.assert_allclose(m.mass_matrix(q), dyn.mass_matrix(q, p), rtol=0, atol=1e-15)
    C, B = m.constraint(q)
    np.testing.assert_allclose(C, dyn.constraint(q, p), atol=1e-15)
    np.testing.assert_allclose(B, dyn.constraint_jacobian(q, p), atol=1e-15)
    want = np.zeros(6)
    dyn.accel(q, qd, 0.8, -0.4, p, 0.0, 0.0, want)
    wk = pdyn.make_work(4, m.mdl[pdyn.MDL_TERMS].shape[0], m.mdl[pdyn.MDL_CONS].shape[0])
    got = np.zeros(4)
    assert pdyn.accel(m.mdl, q, qd, np.array([0.8, -0.4]), 0.0, 0.0, wk, got)
    np.testing.assert_allclose(got, want[:4], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(wk[pdyn.Work.LAM], want[4:], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["B", "C"])
@pytest.mark.parametrize("method,dt", [("ode3", 1e-3), ("ode5", 4e-3)])
def test_unshaped_steps_equal_the_five_bar_kernel(robots, name, method, dt):
    r, m = robots
    start, goal = MOVES[name]
    s = IntegratorSettings(method=method, dt=dt)
    res = simulate_step(m, start, goal, 6.0, s, trace_rate=250.0)
    q0 = m.ik(start)
    qg = inverse_kinematics(r, goal, near=q0)
    plant = Plant(r, s, np.concatenate([q0, np.zeros(4)]))
    c = make_control(kp=r.kp, kd=r.kd, tau_max=r.tau_max, ref=(qg[0], qg[2]), pd=True)
    _, x, aux = plant.advance(6.0, c, res.t[1:])
    err = np.abs(res.x[1:] - x).max(axis=0)
    assert err[:4].max() < 1e-11, f"{name}: planar vs five-bar kernel, max |dq| = {err[:4]}"
    assert err[4:].max() < 1e-9
    np.testing.assert_allclose(res.pose[1:, :2], aux[:, AUX_EE_X:AUX_EE_Y + 1], atol=1e-11)
    if name == "C":
        assert any(e.kind == "parallel" for e in plant.events)


def test_sampled_pd_holds_between_samples(robots):
    """The sampled PD (1 kHz, zero-order hold) against the five-bar plant stepped period by
    period with the efforts computed from the state at each sample."""
    r, m = robots
    start, goal = MOVES["B"]
    s = IntegratorSettings(method="ode3", dt=1e-3)
    res = simulate_step(m, start, goal, 0.5, s, control_rate=1000.0, trace_rate=1000.0)
    q0 = m.ik(start)
    qg = inverse_kinematics(r, goal, near=q0)
    plant = Plant(r, s, np.concatenate([q0, np.zeros(4)]))
    ref = np.array([qg[0], qg[2]])
    xs = []
    for k in range(500):
        x = plant.x
        tau = np.asarray(r.kp) * (ref - x[[0, 2]]) - np.asarray(r.kd) * x[[4, 6]]
        plant.advance((k + 1) / 1000.0, make_control(tau=tuple(tau), tau_max=r.tau_max))
        xs.append(plant.x.copy())
    np.testing.assert_allclose(res.x[1:], np.array(xs), rtol=0, atol=1e-11)


@pytest.mark.parametrize("point", POINTS)
def test_poles_equal_the_five_bars(robots, point):
    r, m = robots
    q = inverse_kinematics(r, point)
    want = modes(r, q)
    for method in ("reduced", "descriptor"):
        got = planar_modes(m, q, method)
        assert [g.label for g in got] == ["low", "high"]
        for g, w in zip(got, want):
            assert g.f_hz == pytest.approx(w.f_hz, rel=1e-11)
            assert g.zeta == pytest.approx(w.zeta, rel=1e-11)


def test_parallel_singularity_has_no_poles(robots):
    """Distal links aligned (phi2 = phi1 + pi): B's passive columns are parallel, [B; T_a] singular."""
    r, m = robots
    q = inverse_kinematics(r, (0.6, 1.15))
    q[3] = q[1] + np.pi
    with pytest.raises(ModalError, match="singular"):
        planar_modes(m, q)


def test_multipliers_equal_the_five_bars(robots):
    r, m = robots
    x0 = np.concatenate([m.ik((0.5, 0.5)), [0.2, -0.1, 0.3, 0.05]])
    x0[4:] = np.linalg.solve(np.vstack([m.constraint(x0[:4])[1], m.T[m.act]]), [0, 0, 0.2, 0.3])
    qdd, lam = PlanarPlant(m, x0=x0).accelerations([0.7, -0.2])
    want = Plant(r, x0=x0).constraint_forces([0.7, -0.2])
    np.testing.assert_allclose(lam, want, rtol=1e-12, atol=1e-12)
    assert qdd.shape == (4,) and np.all(np.isfinite(qdd))


def test_plant_advance_records_and_faults(robots):
    _, m = robots
    plant = PlanarPlant(m, IntegratorSettings(method="rk4", dt=1e-3))
    t, x, aux = plant.advance(0.01, pdyn_control(m), [0.005, 0.01])
    assert t.tolist() == [0.005, 0.01] and x.shape == (2, 8) and aux.shape == (2, pdyn.N_AUX)
    with pytest.raises(ValueError, match="before the plant time"):
        plant.advance(0.0, pdyn_control(m))


def pdyn_control(m):
    from pkm_plant.planar_plant import make_control as planar_control

    return planar_control(m, mode="pd", ref=m.actuated(m.ik(m.desc.home)))
