"""The planar model on robots that are not presets: other lengths and masses, mass centres off the
link middle (and behind the joint), base angles, unequal gains, friction. Checks that hold for any
description: energy is conserved without actuation, the poles of the reduction equal those of a
finite-difference linearisation of the full nonlinear closed loop (FK by Newton, accelerations of
the kernel), and every preset runs a step."""

from __future__ import annotations

import numpy as np
import pytest

from pkm_msgs_py.planar import five_bar_as_planar
from pkm_msgs_py.robot import PLANAR_PRESETS, load_preset
from pkm_plant import planar_dynamics as pdyn
from pkm_plant.integrators import IntegratorSettings
from pkm_plant.planar_model import PlanarModel
from pkm_plant.planar_plant import PlanarPlant, make_control, simulate_step
from pkm_shaper.planar_modal import planar_modes


def _unseen(name: str):
    d = load_preset(name)
    d = d.replace(kp=tuple(k * f for k, f in zip(d.kp, (0.8, 1.0, 1.3))),
                  kd=tuple(k * f for k, f in zip(d.kd, (1.2, 0.9, 1.0))), platform_inertia=0.006)
    for i, c in enumerate(d.chains):
        com = tuple(v * f for v, f in zip(c.com, (0.7, 1.4))) if name != "3rpr" else (0.1, -0.2)
        masses = tuple(m * (1.0 + 0.2 * i) for m in c.masses)
        turn = 0.3 if name == "3rrr" else 0.0
        d = d.replace_chain(i, com=com, masses=masses, base_angle=c.base_angle + turn)
    return d


ROBOTS = {"3rrr": _unseen("3rrr"), "3prr": _unseen("3prr"), "3rpr": _unseen("3rpr"),
          "five_bar": five_bar_as_planar(load_preset("paper")).replace_chain(0, com=(0.2, 0.5))}


@pytest.mark.parametrize("name", list(ROBOTS))
def test_free_motion_conserves_energy(name):
    d = ROBOTS[name]
    m = PlanarModel(d.replace(kp=(0.0,) * d.dof, kd=(0.0,) * d.dof))
    q = m.ik(d.home)
    # a velocity on the constraint manifold: the null space of B, from actuated joint rates
    _, B = m.constraint(q)
    Ta = m.T[m.act]
    qd = np.linalg.solve(np.vstack([B, Ta]), np.concatenate([np.zeros(B.shape[0]), [0.4, -0.3, 0.2][:m.dof]]))
    plant = PlanarPlant(m, IntegratorSettings(method="ode5", dt=1e-3), np.concatenate([q, qd]))
    t, x, aux = plant.advance(1.0, make_control(m, mode="hold"), np.linspace(0.01, 1.0, 100))
    e0 = 0.5 * qd @ m.mass_matrix(q) @ qd
    assert e0 > 1e-3
    drift = np.abs(aux[:, pdyn.AUX_KINETIC] - e0).max() / e0
    assert drift < 1e-7, f"{name}: relative energy drift {drift:.2e}"
    assert np.abs(x[-1, :m.n] - q).max() > 0.05          # it did move


def _fd_poles(m: PlanarModel, q0: np.ndarray) -> np.ndarray:
    """Poles from a central-difference Jacobian of the nonlinear closed loop in (qa, qa_dot)."""
    nd = m.dof
    qa0 = m.actuated(q0)
    Ta = m.T[m.act]
    wk = pdyn.make_work(m.n, m.mdl[pdyn.MDL_TERMS].shape[0], m.mdl[pdyn.MDL_CONS].shape[0])

    def f(z):
        qa, qad = z[:nd], z[nd:]
        q = m.fk(qa, q0)
        _, B = m.constraint(q)
        qd = np.linalg.solve(np.vstack([B, Ta]), np.concatenate([np.zeros(B.shape[0]), qad]))
        tau = m.kp * (qa0 - qa) - m.kd * qad
        qdd = np.empty(m.n)
        assert pdyn.accel(m.mdl, q, qd, tau, 0.0, 0.0, wk, qdd)
        return np.concatenate([qad, Ta @ qdd])

    z0 = np.concatenate([qa0, np.zeros(nd)])
    J = np.empty((2 * nd, 2 * nd))
    for k in range(2 * nd):
        e = np.zeros(2 * nd)
        e[k] = 1e-6
        J[:, k] = (f(z0 + e) - f(z0 - e)) / 2e-6
    return np.linalg.eigvals(J)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_poles_equal_a_linearisation_of_the_nonlinear_loop(name):
    d = ROBOTS[name]
    m = PlanarModel(d)
    pose = np.array(d.home) + np.array([0.02, -0.015, 0.05][:d.dof])
    q = m.ik(pose)
    want = sorted([s for s in _fd_poles(m, q) if s.imag > 0], key=abs)
    for method in ("reduced", "descriptor"):
        got = planar_modes(m, q, method)
        assert len(got) == d.dof
        for g, s in zip(got, want):
            assert g.f_hz == pytest.approx(abs(s) / (2 * np.pi), rel=1e-6), (name, method)
            assert g.zeta == pytest.approx(-s.real / abs(s), rel=1e-5), (name, method)


@pytest.mark.parametrize("preset", PLANAR_PRESETS)
def test_every_preset_steps_and_settles_towards_its_goal(preset):
    d = load_preset(preset)
    m = PlanarModel(d)
    goal = (0.03, -0.02, np.radians(6.0))
    res = simulate_step(m, d.home, goal, 4.0, IntegratorSettings(method="ode5", dt=1e-2), trace_rate=100.0)
    assert res.t[-1] == pytest.approx(4.0) and res.x.shape == (401, 2 * m.n)
    assert np.abs(res.pose[-1] - goal).max() < 2e-3          # lightly damped: close, not settled
    np.testing.assert_allclose(m.actuated(res.q_goal), res.qa_goal)
    assert res.residual.max() < 1e-12


@pytest.mark.parametrize("name", list(ROBOTS))
def test_null_space_accelerations_equal_the_saddle_point_solve(name):
    """accel (the null space of B, chain 1's coordinates independent) gives the saddle-point
    system's accelerations and multipliers, with friction and Baumgarte terms, at random states."""
    d = ROBOTS[name]
    m = PlanarModel(d.replace(friction_viscous=tuple(0.01 * (i + 1) for i in range(d.n_joints)),
                              friction_coulomb=tuple(0.002 for _ in range(d.n_joints))))
    rng = np.random.default_rng(3)
    wk = pdyn.make_work(m.n, m.mdl[pdyn.MDL_TERMS].shape[0], m.mdl[pdyn.MDL_CONS].shape[0])
    q0 = m.ik(d.home)
    for _ in range(20):
        q = q0 + rng.normal(0.0, 0.05, m.n)            # off the closure too: B, gamma, C as they come
        qd = rng.normal(0.0, 1.0, m.n)
        tau = rng.normal(0.0, 1.0, m.dof)
        for ab in ((0.0, 0.0), (5.0, 20.0)):
            got, want = np.empty(m.n), np.empty(m.n)
            assert pdyn.accel(m.mdl, q, qd, tau, *ab, wk, got)
            lam = wk[pdyn.Work.LAM].copy()
            assert pdyn.accel_kkt(m.mdl, q, qd, tau, *ab, wk, want)
            scale = np.abs(want).max()
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * scale)
            np.testing.assert_allclose(lam, wk[pdyn.Work.LAM], rtol=0, atol=1e-11 * np.abs(lam).max())


def test_a_closing_chain_at_its_singularity_falls_back_to_the_saddle_point_solve():
    """Chain 2 of a 3-RRR stretched straight: its 2 x 2 block of B is singular, so the null-space
    solve cannot use it; accel still returns the (unique) accelerations by the saddle-point system."""
    m = PlanarModel(load_preset("3rrr"))
    q = m.ik([0.0, 0.0, 0.0])
    i0, i1 = m.mdl[pdyn.MDL_DEP][0]
    q[i1] = q[i0]                                       # chain 2's distal link in line with the proximal
    qd = np.linspace(-0.5, 0.5, m.n)
    wk = pdyn.make_work(m.n, m.mdl[pdyn.MDL_TERMS].shape[0], m.mdl[pdyn.MDL_CONS].shape[0])
    pdyn.dynamics_terms(m.mdl, q, qd, wk)
    pdyn._forces(m.mdl, qd, np.ones(3), wk)
    assert not pdyn._accel_nullspace(m.mdl, qd, 0.0, 0.0, wk, np.empty(m.n))
    got, want = np.empty(m.n), np.empty(m.n)
    assert pdyn.accel(m.mdl, q, qd, np.ones(3), 0.0, 0.0, wk, got)
    assert pdyn.accel_kkt(m.mdl, q, qd, np.ones(3), 0.0, 0.0, wk, want)
    np.testing.assert_array_equal(got, want)
