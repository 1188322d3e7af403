"""Cross-check of the plant against an independent MuJoCo model of the same robot.

The MuJoCo model (tests/mujoco_model.py) is generated from the preset and
shares no dynamics code with pkm_plant: MuJoCo derives the mass matrix, bias forces and
loop-closure forces from bodies, hinges and a stiff equality ``connect``. On the unshaped
steps A, B and C (6 s, continuous PD) the offline runner (ode3 at 1e-4 s) and MuJoCo (RK4 at
1e-4 s) must give the same joint trajectories to 1e-6 rad at 1 kHz. C swings through two
parallel singularities, so it also exercises the descriptor form there.

The MuJoCo model is itself checked against the independent reference trace of B, so that a
broken MJCF cannot make the cross-check pass or fail for the wrong reason.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import mujoco_model as mm  # noqa: E402  (tests/ is on sys.path: pytest.ini)
from bringup_scripts.simulation.runner import Scenario, run  # noqa: E402
from pkm_msgs_py.robot import load_preset  # noqa: E402
from pkm_plant.dynamics import mass_matrix  # noqa: E402
from pkm_plant.integrators import IntegratorSettings  # noqa: E402
from pkm_plant.kinematics import inverse_kinematics  # noqa: E402

MOVES = {
    "A": ((0.5, 0.5), (0.5, 0.6)),
    "B": ((0.6, 1.15), (0.7, 1.15)),
    "C": ((0.2, 0.6), (0.5, 1.15)),
}
TOL_RAD = 1e-6
# The independent reference figures (data/reference/README.md).
REFERENCE = Path(__file__).resolve().parent / "data" / "reference"


@pytest.fixture(scope="module")
def robot():
    return load_preset("paper")


@pytest.fixture(scope="module")
def model(robot):
    return mm.build_model(robot)


@pytest.fixture(scope="module")
def mujoco_runs(robot, model):
    cache = {}

    def get(name):
        if name not in cache:
            start, goal = MOVES[name]
            cache[name] = mm.simulate(robot, start, goal, 6.0, model=model)
        return cache[name]

    return get


def test_model_structure(robot, model):
    assert (model.nq, model.nv, model.nu, model.neq) == (4, 4, 2, 1)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.timestep == pytest.approx(1e-4)
    assert not np.any(model.opt.gravity)
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    assert np.all(model.dof_damping == 0) and np.all(model.dof_armature == 0)
    assert sum(model.body_mass) == pytest.approx(2 * robot.m1 + 2 * robot.m2 + robot.mp)


def test_qpos_conversion_roundtrip():
    q = np.array([1.3, -2.9, -0.1, 2.7])
    qpos = mm.qpos_from_q(q)
    np.testing.assert_allclose(qpos, [1.3, -4.2, -0.1, 2.8])
    np.testing.assert_allclose(mm.q_from_qpos(qpos), q)


@pytest.mark.parametrize("point", [(0.5, 0.5), (0.6, 1.15), (0.2, 0.6), (0.35, 0.875)])
def test_mass_matrix_matches_mujoco(robot, model, point):
    """Eqs. (12)-(15) (absolute angles, m_p on chain 1's tip) against MuJoCo's CRB inertia."""
    q = inverse_kinematics(robot, point)
    np.testing.assert_allclose(mm.mass_matrix_absolute(model, q), mass_matrix(q, robot.params_array()),
                               rtol=0, atol=1e-10)


def test_mass_matrix_with_platform_inertia(robot):
    r = robot.replace(platform_inertia=0.05, m1=0.13, J2=0.1)
    q = inverse_kinematics(r, (0.6, 1.15))
    np.testing.assert_allclose(mm.mass_matrix_absolute(mm.build_model(r), q),
                               mass_matrix(q, r.params_array()), rtol=0, atol=1e-12)


def test_mujoco_model_matches_shared_reference_B(mujoco_runs):
    """The generated MJCF reproduces the independent reference trace of B (1 kHz)."""
    ref = np.load(REFERENCE / "trace_B.npz")
    m = mujoco_runs("B")
    np.testing.assert_allclose(m.t, ref["t"], atol=1e-12)
    np.testing.assert_allclose(m.q[0], ref["q0"], atol=1e-12)
    err = np.abs(m.q - ref["q"]).max()
    assert err < TOL_RAD, f"MuJoCo model vs shared reference B: {err:.3g} rad"
    # The stiff connect keeps the loop closed (the default soft one drifts ~1e-3).
    assert m.residual.max() < 1e-7


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_runner_matches_mujoco(robot, mujoco_runs, name):
    start, goal = MOVES[name]
    res = run(robot, Scenario(start, goal, duration=6.0, control_rate=None,
                              integrator=IntegratorSettings(method="ode3", dt=1e-4), trace_rate=1000.0))
    m = mujoco_runs(name)
    assert res.t.shape == m.t.shape == (6001,)
    np.testing.assert_allclose(res.t, m.t, atol=1e-12)
    np.testing.assert_allclose(res.q_goal, m.q_goal, atol=1e-12)
    err = np.abs(res.q - m.q).max(axis=0)
    assert np.all(err < TOL_RAD), f"{name}: runner vs MuJoCo max |dq| per angle = {err}"
    # Torques follow (continuous PD on the same state); loose bound, velocities are noisier.
    assert np.abs(res.tau - m.tau).max() < 1e-3
    # C really does cross parallel singularities (the point of running it in all four coordinates).
    if name == "C":
        assert any(e.kind == "parallel" for e in res.events)
