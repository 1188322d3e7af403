"""Viscous joint friction in the linearisation and in the model-based design.

The poles with friction are checked against the nonlinear loop (finite differences of the
plant's right-hand side), against a matrix built here from the friction's dissipation
function, and the two pole methods against each other; the model-based design predicts
with the friction it is told about.
"""

import numpy as np
import pytest
import scipy.linalg

from bringup_scripts.simulation.move import simulate_move
from bringup_scripts.simulation.runner import Scenario, SignalReference, run
from pkm_msgs_py.robot import load_preset
from pkm_plant.dynamics import mass_matrix
from pkm_plant.integrators import IntegratorSettings
from pkm_plant.kinematics import (constraint_jacobian, inverse_kinematics)
from pkm_shaper.model_based import DesignProblem, RefineSettings, predict_states
from pkm_shaper.modal import modes, modes_many, poles_descriptor, poles_reduced, reduced_state_space
from pkm_shaper.planning import ShapedReference, ShaperConfig
from pkm_shaper.signals import PiecewiseLinear, shape
from test_modal import closed_loop_jacobian  # the same finite-difference linearisation, with friction

NOMINAL = load_preset("paper")
FV = (0.05, 0.03, 0.04, 0.02)                # N m s/rad: theta1, phi1 (elbow 1), theta2, phi2 (elbow 2)
ROUGH = NOMINAL.replace(friction_viscous=FV)
POINTS = [(0.5, 0.5), (0.5, 0.6), (0.6, 1.15), (0.7, 1.15), (0.2, 0.6), (0.35, 0.875), (0.8, 0.9)]


def _sorted(ev):
    ev = np.asarray(ev)
    return ev[np.lexsort((ev.imag, np.round(np.abs(ev), 6)))]


@pytest.mark.parametrize("p", POINTS)
def test_both_pole_methods_agree_with_friction(p):
    q = inverse_kinematics(ROUGH, p)
    a, b = _sorted(poles_descriptor(ROUGH, q)), _sorted(poles_reduced(ROUGH, q))
    assert len(a) == 4
    np.testing.assert_allclose(a, b, rtol=1e-9)
    assert np.abs(b - _sorted(poles_reduced(NOMINAL, q))).min() > 1e-3      # friction moved them


@pytest.mark.parametrize("p", POINTS[:5])
def test_poles_with_friction_are_the_linearised_nonlinear_loop(p):
    q = inverse_kinematics(ROUGH, p)
    fd = _sorted(np.linalg.eigvals(closed_loop_jacobian(ROUGH, q)))
    np.testing.assert_allclose(fd, _sorted(poles_reduced(ROUGH, q)), rtol=1e-5)


def test_smoothed_coulomb_linearises_to_its_slope_which_the_model_leaves_out():
    """The nonlinear loop with Coulomb friction, linearised at rest, has viscous friction
    F_c / eps (the tanh's slope): a property of the smoothing, so the model does not use it."""
    eps = 0.5                       # a wide smoothing, to see the effect at rest
    fc = (0.02, 0.01, 0.02, 0.01)
    coulomb = NOMINAL.replace(friction_coulomb=fc, friction_velocity_eps=eps)
    q = inverse_kinematics(NOMINAL, (0.6, 1.15))
    fd = _sorted(np.linalg.eigvals(closed_loop_jacobian(coulomb, q)))
    slope = NOMINAL.replace(friction_viscous=tuple(np.array(fc) / eps))
    np.testing.assert_allclose(fd, _sorted(poles_reduced(slope, q)), rtol=1e-5)
    np.testing.assert_allclose(poles_reduced(coulomb, q), poles_reduced(NOMINAL, q), rtol=0, atol=0)


def _independent_state_matrix(robot, q):
    """A from scratch: the null space of B from scipy (orthonormal, not the actuated-identity
    basis), the damping as the Hessian of the Rayleigh dissipation function
    R(qd) = 1/2 [kd1 th1'^2 + kd2 th2'^2 + sum_j fv_base,j th_j'^2 + fv_elbow,j (ph_j' - th_j')^2]
    taken by finite differences, and the stiffness of the PD on the actuated joints."""
    p = robot.params_array()
    M = mass_matrix(q, p)
    Z = scipy.linalg.null_space(constraint_jacobian(robot, q))          # (4, 2)
    fv = robot.friction_viscous

    def rayleigh(v):
        return 0.5 * (robot.kd[0] * v[0] ** 2 + robot.kd[1] * v[2] ** 2 + fv[0] * v[0] ** 2
                      + fv[2] * v[2] ** 2 + fv[1] * (v[1] - v[0]) ** 2 + fv[3] * (v[3] - v[2]) ** 2)

    h = 1e-3
    D = np.zeros((4, 4))
    for i in range(4):
        for j in range(4):
            ei, ej = np.eye(4)[i] * h, np.eye(4)[j] * h
            D[i, j] = (rayleigh(ei + ej) - rayleigh(ei - ej) - rayleigh(ej - ei)
                       + rayleigh(-ei - ej)) / (4 * h * h)
    K = np.diag([robot.kp[0], 0.0, robot.kp[1], 0.0])
    Mz, Dz, Kz = Z.T @ M @ Z, Z.T @ D @ Z, Z.T @ K @ Z
    Mi = np.linalg.inv(Mz)
    return np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ Kz, -Mi @ Dz]])


@pytest.mark.parametrize("p", POINTS[:5])
def test_poles_with_friction_match_an_independent_matrix_and_python_control(p):
    q = inverse_kinematics(ROUGH, p)
    A = _independent_state_matrix(ROUGH, q)
    np.testing.assert_allclose(_sorted(scipy.linalg.eigvals(A)), _sorted(poles_reduced(ROUGH, q)), rtol=1e-7)
    control = pytest.importorskip("control")
    Ar, Br = reduced_state_space(ROUGH, q)
    wn, zeta, _ = control.damp(control.ss(Ar, Br, np.eye(4), np.zeros((4, 2))), doprint=False)
    wi, zi, _ = control.damp(control.ss(A, np.zeros((4, 1)), np.eye(4), np.zeros((4, 1))), doprint=False)
    ours = sorted((m.omega_n, m.zeta) for m in modes(ROUGH, q))
    for w, z in ((wn, zeta), (wi, zi)):
        theirs = sorted({(round(a, 9), round(b, 9)) for a, b in zip(w, z)})
        np.testing.assert_allclose(np.array(ours), np.array(theirs), rtol=1e-6)


@pytest.mark.parametrize("p", POINTS)
def test_damping_ratio_grows_with_viscous_friction(p):
    q = inverse_kinematics(NOMINAL, p)
    zetas = []
    for scale in (0.0, 0.5, 1.0, 2.0):
        r = NOMINAL.replace(friction_viscous=tuple(scale * np.array(FV)))
        zetas.append([m.zeta for m in modes(r, q)])
    zetas = np.array(zetas)
    assert np.all(np.diff(zetas, axis=0) > 0), zetas


def test_modal_map_includes_friction():
    pts = np.array(POINTS)
    mm = modes_many(ROUGH, pts)
    for i, p in enumerate(POINTS):
        ms = modes(ROUGH, inverse_kinematics(ROUGH, p))
        np.testing.assert_allclose([mm["f_low"][i], mm["zeta_low"][i], mm["f_high"][i], mm["zeta_high"][i]],
                                   [ms[0].f_hz, ms[0].zeta, ms[1].f_hz, ms[1].zeta], rtol=1e-9)


@pytest.mark.parametrize("control_rate", [None, 1000.0])
def test_prediction_kernel_carries_the_friction_of_its_model(control_rate):
    """The model-based design's compiled prediction with friction (viscous and Coulomb) is the
    runner on the same robot, to round-off."""
    robot = ROUGH.replace(friction_coulomb=(0.02, 0.01, 0.03, 0.01))
    start, goal = (0.2, 0.6), (0.5, 1.15)
    q0 = inverse_kinematics(robot, start)
    qg = inverse_kinematics(robot, goal, near=q0)
    ref = ShapedReference(robot, ShaperConfig("zv", "all", "refined"), q0)
    factors, _ = ref._factors(inverse_kinematics(robot, (np.add(start, goal)) / 2, near=q0))
    seed = factors[0]
    for f in factors[1:]:
        seed = seed.convolve(f)
    prob = DesignProblem(robot, np.concatenate([q0, np.zeros(4)]), 0.0, PiecewiseLinear.constant(q0[[0, 2]]),
                         (qg - q0)[[0, 2]], qg[[0, 2]], seed, control_rate, factors=factors)
    seq = prob.seed.shifted(0.04)
    t = np.arange(1, 801) * 1e-3
    x = predict_states(prob, seq, t, RefineSettings(dt=1e-3))
    step = PiecewiseLinear.step(0.0, q0[[0, 2]], qg[[0, 2]])
    sc = Scenario(start, goal, 0.8, control_rate=control_rate,
                  integrator=IntegratorSettings(method="rk4", dt=1e-3))
    r = run(robot, sc, SignalReference(shape(step, seq)))
    assert np.abs(x[:, :4] - r.q[1:]).max() < 1e-9
    r0 = run(NOMINAL, sc, SignalReference(shape(step, seq)))
    assert np.abs(r0.q - r.q).max() > 1e-3                  # friction changes the motion


def test_refined_design_with_the_friction_in_its_model_does_better():
    """A robot with joint friction: the default design on a model that knows the friction
    leaves less residual energy than on the frictionless preset."""
    true = NOMINAL.replace(friction_viscous=(0.05,) * 4, friction_coulomb=(0.02,) * 4)
    sc = Scenario((0.6, 1.15), (0.7, 1.15), duration=2.5, control_rate=1000.0)
    cfg = ShaperConfig("zv", "all", "refined")
    blind = simulate_move(NOMINAL, sc, cfg, plant_robot=true)
    told = simulate_move(true, sc, cfg, plant_robot=true, unshaped=blind.unshaped)
    pre_blind, pre_told = blind.result["metrics"]["pre_pct"], told.result["metrics"]["pre_pct"]
    assert pre_told < 0.5 * pre_blind and pre_told < 0.1, (pre_told, pre_blind)
