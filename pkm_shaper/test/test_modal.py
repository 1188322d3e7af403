"""Poles of the linearised closed loop, checked three independent ways."""

import json
from pathlib import Path

import numpy as np
import pytest

from pkm_msgs_py.robot import load_preset
from pkm_plant import integrators as itg
from pkm_plant.kinematics import consistent_velocity, inverse_kinematics
from pkm_shaper.modal import (ModalError, modes, modes_at_point, modes_many, poles_descriptor, poles_reduced,
                              reduced_state_space)

ROBOT = load_preset("paper")
POINTS = [(0.5, 0.5), (0.5, 0.6), (0.6, 1.15), (0.65, 1.15), (0.7, 1.15), (0.2, 0.6), (0.35, 0.875),
          (0.5, 1.15), (0.8, 0.9)]
# The independent reference cases (tests/data/reference/README.md).
REFERENCE = Path(__file__).resolve().parents[2] / "tests" / "data" / "reference" / "public_cases.json"


def _sorted(ev):
    ev = np.asarray(ev)
    return ev[np.lexsort((ev.imag, np.round(np.abs(ev), 6)))]


@pytest.mark.parametrize("p", POINTS)
def test_descriptor_pencil_and_null_space_reduction_agree(p):
    q = inverse_kinematics(ROBOT, p)
    a, b = _sorted(poles_descriptor(ROBOT, q)), _sorted(poles_reduced(ROBOT, q))
    assert len(a) == 4 and len(b) == 4
    np.testing.assert_allclose(a, b, rtol=1e-9)


def closed_loop_jacobian(robot, q0, h=1e-6):
    """Finite-difference Jacobian of the full nonlinear closed loop (the runner's right-hand
    side, continuous PD about theta_ref = theta0) in the actuated state [theta, thetadot]:
    each perturbation is mapped onto the constraint manifold (IK of the perturbed actuated
    angles in the same assembly mode, consistent velocities). Also used with friction
    (test_friction_modal)."""
    from pkm_plant.kinematics import assembly_mode, forward_kinematics
    asm = int(assembly_mode(q0))
    c = itg.make_control(kp=robot.kp, kd=robot.kd, tau_max=robot.tau_max,
                         ref=(q0[0], q0[2]), pd=True)
    p = robot.params_array()

    def f(z):
        q = forward_kinematics(robot, z[0], z[1], asm)
        qd = consistent_velocity(robot, q, z[2:])
        xd = itg.rhs(0.0, np.concatenate([q, qd]), p, c, itg.IntegratorSettings().vector())
        return np.array([z[2], z[3], xd[4], xd[6]])

    z0 = np.array([q0[0], q0[2], 0.0, 0.0])
    J = np.zeros((4, 4))
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        J[:, k] = (f(z0 + e) - f(z0 - e)) / (2 * h)
    return J


@pytest.mark.parametrize("p", POINTS[:6])
def test_poles_agree_with_finite_difference_linearisation_of_the_nonlinear_loop(p):
    q = inverse_kinematics(ROBOT, p)
    fd = _sorted(np.linalg.eigvals(closed_loop_jacobian(ROBOT, q)))
    np.testing.assert_allclose(fd, _sorted(poles_reduced(ROBOT, q)), rtol=1e-5)


@pytest.mark.parametrize("p", POINTS[:6])
def test_poles_agree_with_python_control_damp(p):
    control = pytest.importorskip("control")
    q = inverse_kinematics(ROBOT, p)
    A, B = reduced_state_space(ROBOT, q)
    sys = control.ss(A, B, np.eye(4), np.zeros((4, 2)))
    wn, zeta, _ = control.damp(sys, doprint=False)
    ms = modes(ROBOT, q)
    ours = sorted({(round(m.omega_n, 9), round(m.zeta, 9)) for m in ms})
    theirs = sorted({(round(w, 9), round(z, 9)) for w, z in zip(wn, zeta)})
    np.testing.assert_allclose(np.array(ours), np.array(theirs), rtol=1e-7)


def test_modes_are_labelled_low_then_high_with_consistent_fields():
    _, ms = modes_at_point(ROBOT, (0.65, 1.15))
    assert [m.label for m in ms] == ["low", "high"]
    for m in ms:
        assert m.pole.imag > 0 and m.pole.real < 0
        np.testing.assert_allclose(m.omega_n, abs(m.pole))
        np.testing.assert_allclose(m.zeta, -m.pole.real / abs(m.pole))
        np.testing.assert_allclose(m.omega_d, m.omega_n * np.sqrt(1 - m.zeta**2))
        np.testing.assert_allclose(m.f_hz, m.omega_n / (2 * np.pi))
        np.testing.assert_allclose(np.linalg.norm(m.shape), 1.0)
    # the self-check: poles at the IK of (0.65, 1.15)
    np.testing.assert_allclose([ms[0].f_hz, ms[0].zeta, ms[1].f_hz, ms[1].zeta],
                               [1.196981, 0.075209, 2.688136, 0.168901], atol=1e-6)


def test_mode_shape_is_a_null_vector_of_the_quadratic_pencil():
    from pkm_shaper.modal import reduced_matrices
    q = inverse_kinematics(ROBOT, (0.5, 0.5))
    Mr, D, K, _ = reduced_matrices(ROBOT, q)
    for m in modes(ROBOT, q):
        v = np.array(m.shape)
        assert np.abs((Mr * m.pole**2 + D * m.pole + K) @ v).max() < 1e-9


def test_vectorised_map_equals_pointwise_modes():
    pts = np.array(POINTS + [(5.0, 5.0)])
    mm = modes_many(ROBOT, pts)
    for i, p in enumerate(POINTS):
        _, ms = modes_at_point(ROBOT, p)
        np.testing.assert_allclose([mm["f_low"][i], mm["zeta_low"][i], mm["f_high"][i], mm["zeta_high"][i]],
                                   [ms[0].f_hz, ms[0].zeta, ms[1].f_hz, ms[1].zeta], rtol=1e-10)
    assert np.isnan(mm["f_low"][-1])


def test_poles_match_the_independent_reference_cases():
    cases = json.loads(REFERENCE.read_text())
    for pt in cases["points"]:
        _, ms = modes_at_point(ROBOT, pt["p"])
        for m, ref in zip(ms, pt["modes"]):
            np.testing.assert_allclose([m.f_hz, m.zeta], [ref["f_hz"], ref["zeta"]], rtol=1e-9)


def test_singular_configuration_raises_a_modal_error():
    q = inverse_kinematics(ROBOT, (0.6, 1.15)).copy()
    q[3] = q[1]                      # distal links aligned: passive columns of B singular
    with pytest.raises(ModalError, match="parallel singularity"):
        poles_reduced(ROBOT, q)
