"""The MuJoCo model generated from a planar description (tests/planar_mujoco.py) against the
independent reference of the three public presets, and on robots the reference does not have.

The reference (tests/data/reference/planar/, byte-for-byte copies of the public planar reference:
``public_cases.json``, ``trace_<set>_<move>.npz``, and the three robots in the description form
``3rrr.yaml``, ``3prr.yaml``, ``3rpr.yaml``) is a constrained-Lagrangian DAE of other authors in
absolute coordinates (scipy DOP853, rtol 1e-11). Here the generated MJCF must reproduce:

* the IK of every listed pose (nominal working mode) to 1e-9;
* the closed-loop poles (f, zeta) at every pose to 1e-4 relative (the reference's analytic ones);
* the unshaped 4 s steps, every joint and the platform pose, to 1e-6 (rad, m) at 1 kHz (the
  ``large`` moves here, the ``small`` ones slow-marked);
* the five-bar written as ``kind: planar`` (dof 2) against the five-bar's reference trace B.

Then robots nobody has checked: a 3-RRR with unequal links, mass centres off the middle (one
behind its joint), turned bases and unequal gains, and a mixed RRR / PRR / RPR robot: loops
closed to < 1e-9 m along a step, energy conserved with the PD off (also on a dof-2 robot of
an [R, P] and a [P, R] chain), and the energy lost to
viscous joint friction equal to the friction's dissipation integral. So later tests can use
the generator on unseen robots.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import planar_mujoco as pm  # noqa: E402

DATA = Path(__file__).resolve().parent / "data" / "reference"
PLANAR = DATA / "planar"
PRESETS = {"RRR_pub": "3rrr.yaml", "PRR_pub": "3prr.yaml", "RPR_pub": "3rpr.yaml"}
TRACE_TOL = 1e-6  # rad, m
POLE_RTOL = 1e-4


@pytest.fixture(scope="module")
def cases():
    return json.loads((PLANAR / "public_cases.json").read_text())["sets"]


@pytest.fixture(scope="module")
def models():
    cache = {}

    def get(key):
        if key not in cache:
            desc = pm.load_description(PLANAR / PRESETS[key])
            cache[key] = desc, pm.build_model(desc)
        return cache[key]

    return get


def reference_joints(mechanism: str, q: np.ndarray, desc: dict) -> np.ndarray:
    """The reference's q = [qa_1..3, qp_1..3, x, y, phi] as the description's joints, chain by
    chain (the reference README's table)."""
    qa, qp, phi = q[:, :3], q[:, 3:6], q[:, 8]
    cols = []
    for i, ch in enumerate(desc["chains"]):
        if mechanism == "3-RRR":
            cols += [qa[:, i], qp[:, i] - qa[:, i], phi - qp[:, i]]
        elif mechanism == "3-PRR":
            cols += [qa[:, i], qp[:, i] - ch["base_angle"], phi - qp[:, i]]
        elif mechanism == "3-RPR":
            cols += [qp[:, i], qa[:, i], phi - qp[:, i]]
        else:
            raise AssertionError(mechanism)
    return np.column_stack(cols)


def angle_diff(desc: dict, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b per joint column, revolute columns modulo 2 pi."""
    d = np.asarray(a, float) - np.asarray(b, float)
    isR = np.array([j == "R" for c in desc["chains"] for j in c["joints"]])
    d[..., isR] = pm._wrap(d[..., isR])
    return d


@pytest.mark.parametrize("key", list(PRESETS))
def test_model_structure(models, key):
    desc, m = models(key)
    assert (m.nq, m.nv, m.nu, m.neq) == (7, 7, 3, 2)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and m.opt.timestep == pytest.approx(1e-4)
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and m.opt.tolerance == pytest.approx(1e-14)
    np.testing.assert_allclose(m.eq_solref, [pm.STIFF_SOLREF] * 2)
    np.testing.assert_allclose(m.eq_solimp, [pm.STIFF_SOLIMP] * 2)
    total = sum(sum(c["masses"]) for c in desc["chains"]) + desc["platform"]["mass"]
    assert sum(m.body_mass) == pytest.approx(total)
    assert not np.any(m.opt.gravity) and np.all(m.dof_damping == 0)
    assert np.all(m.qpos0 == 0)  # joint values are qpos, not qpos - qpos0


@pytest.mark.parametrize("key", list(PRESETS))
def test_inverse_kinematics_and_loop_closure_match_reference(cases, models, key):
    desc, m = models(key)
    for p in cases[key]["poses"]:
        q = pm.inverse_kinematics(desc, p["pose"])
        ref = np.array(p["ik"][p["nominal_mode"]]["joints"])
        err = np.abs(angle_diff(desc, np.concatenate(q), ref)).max()
        assert err < 1e-9, f"{key} {p['name']}: IK differs from the reference by {err:.3g}"
        qpos = pm.qpos_from_joints(desc, q)
        assert pm.connect_residual(desc, m, qpos)[0] < 1e-11
        dpose = pm.platform_pose(desc, m, qpos)[0] - p["pose"]
        dpose[2] = pm._wrap(dpose[2])  # a sum of joint angles: phi modulo 2 pi
        assert np.abs(dpose).max() < 1e-12
        # Newton from a nearby guess lands on the same branch as the closed form.
        qn = pm.inverse_kinematics(desc, p["pose"], near=[v + 0.02 for v in q], method="newton")
        np.testing.assert_allclose(np.concatenate(qn), np.concatenate(q), atol=1e-10)


@pytest.mark.parametrize("key", list(PRESETS))
def test_poles_match_reference(cases, models, key):
    desc, m = models(key)
    for p in cases[key]["poses"]:
        got = np.array(pm.poles(desc, p["pose"], model=m))
        ref = np.array([(mode["f_hz"], mode["zeta"]) for mode in p["poles"]["analytic"]])
        rel = np.abs(got - ref) / np.abs(ref)
        assert rel.max() < POLE_RTOL, f"{key} {p['name']}: poles {got.tolist()} vs {ref.tolist()}"


def _check_move(cases, models, key, move):
    desc, m = models(key)
    mv = next(x for x in cases[key]["moves"] if x["name"] == move)
    ref = np.load(PLANAR / mv["trace_file"])
    out = pm.simulate_step(desc, mv["P0"], mv["P1"], T=mv["T_s"], model=m)
    assert out["t"].shape == ref["t"].shape == (4001,)
    np.testing.assert_allclose(out["t"], ref["t"], atol=1e-12)
    np.testing.assert_allclose(out["qa_goal"], mv["qa_goal"], atol=1e-9)
    dq = np.abs(angle_diff(desc, out["q"], reference_joints(cases[key]["mechanism"], ref["q"], desc)))
    dpose = np.abs(out["pose"] - ref["pose"])
    assert dq.max() < TRACE_TOL, f"{key} {move}: max |dq| per joint {dq.max(axis=0)}"
    assert dpose.max() < TRACE_TOL, f"{key} {move}: max |d(x, y, phi)| {dpose.max(axis=0)}"
    assert out["residual"].max() < 1e-8
    # The move is a real one: the platform travels and comes back towards the goal.
    assert np.abs(out["pose"][-1] - mv["P0"]).max() > 0.9 * np.abs(np.subtract(mv["P1"], mv["P0"])).max()


@pytest.mark.parametrize("key", list(PRESETS))
def test_step_matches_reference_trace_large(cases, models, key):
    _check_move(cases, models, key, "large")


@pytest.mark.slow
@pytest.mark.parametrize("key", list(PRESETS))
def test_step_matches_reference_trace_small(cases, models, key):
    _check_move(cases, models, key, "small")


def five_bar(s1: int = -1, s2: int = 1) -> dict:
    """The `paper` five-bar as kind: planar (dof 2: two [R, R] chains, the platform a point)."""
    def chain(base, s):
        return {"joints": ["R", "R"], "actuated": 0, "base": base, "base_angle": 0.0,
                "lengths": [0.65, 0.70], "com": [0.325, 0.35], "masses": [0.1, 0.1],
                "inertias": [0.04, 0.12], "attach": [0.0, 0.0], "working_mode": s}
    return {"robot": {"kind": "planar", "dof": 2, "chains": ["c1", "c2"], "c1": chain([1.0, 0.0], s1),
                      "c2": chain([0.5, 0.87], s2), "platform": {"mass": 0.5, "inertia": 0.0},
                      "home": [0.6, 1.15]},
            "control": {"kp": [50.0, 50.0], "kd": [1.0, 1.0]}}


def test_five_bar_as_planar_matches_five_bar_reference():
    """dof 2: the five-bar's independent reference trace B (q absolute [th1, ph1, th2, ph2]),
    first 2 s."""
    ref = np.load(DATA / "trace_B.npz")
    desc = pm.load_description(five_bar())
    out = pm.simulate_step(desc, ref["P0"], ref["P1"], T=2.0)
    q = out["q"]
    q_abs = np.column_stack([q[:, 0], q[:, 0] + q[:, 1], q[:, 2], q[:, 2] + q[:, 3]])
    err = np.abs(pm._wrap(q_abs - ref["q"][:2001])).max()
    assert err < TRACE_TOL, f"five-bar as planar vs reference B: {err:.3g} rad"
    assert out["pose"].shape == (2001, 2) and "phi" not in out
    np.testing.assert_allclose(out["pose"][0], ref["P0"], atol=1e-12)


# ------------------------------------------------------------------------------------------
# Robots the reference does not have
# ------------------------------------------------------------------------------------------

def unseen_3rrr() -> dict:
    """A 3-RRR with unequal links, off-centre (one negative) mass centres, turned bases, an
    asymmetric platform, unequal gains and chain ``a`` in the other working mode (homogenised
    A sigma ratio 0.22-0.28 on the poses used: regular)."""
    def chain(base, ang, L, com, m, J, attach, s=1):
        return {"joints": ["R", "R", "R"], "actuated": 0, "base": base, "base_angle": ang, "lengths": L,
                "com": com, "masses": m, "inertias": J, "attach": attach, "working_mode": s}
    return {"robot": {
        "kind": "planar", "dof": 3, "chains": ["a", "b", "c"],
        "a": chain([0.02, 0.52], 0.4, [0.28, 0.33], [0.09, 0.21], [0.35, 0.15], [0.003, 0.0011], [0.01, 0.13],
                   s=-1),
        "b": chain([-0.45, -0.22], -1.0, [0.32, 0.29], [-0.03, 0.11], [0.25, 0.22], [0.0021, 0.0017],
                   [-0.10, -0.07]),
        "c": chain([0.41, -0.27], 2.5, [0.30, 0.31], [0.19, 0.20], [0.30, 0.18], [0.0025, 0.0012],
                   [0.12, -0.05]),
        "platform": {"mass": 0.7, "inertia": 0.005}, "home": [0.0, 0.0, 0.0]},
        "control": {"kp": [14.0, 19.0, 16.5], "kd": [0.12, 0.2, 0.15]}}


def unseen_mixed() -> dict:
    """One chain of each kind on one platform: RRR, PRR (slider with a mass centre off its
    joint) and RPR (leg joints of non-zero length)."""
    rrr = {"joints": ["R", "R", "R"], "actuated": 0, "base": [0.0, 0.5], "base_angle": 0.0,
           "lengths": [0.3, 0.3], "com": [0.12, 0.17], "masses": [0.3, 0.2], "inertias": [0.00225, 0.0015],
           "attach": [0.0, 0.125], "working_mode": 1}
    prr = {"joints": ["P", "R", "R"], "actuated": 0, "base": [-0.4330, -0.25], "base_angle": 2.094,
           "lengths": [0.02, 0.6], "com": [0.01, 0.25], "masses": [0.4, 0.25], "inertias": [0.0, 0.0075],
           "attach": [-0.108, -0.0625], "working_mode": 1}
    rpr = {"joints": ["R", "P", "R"], "actuated": 1, "base": [0.4330, -0.25], "base_angle": 0.3,
           "lengths": [0.05, 0.02], "com": [0.15, -0.12], "masses": [0.35, 0.2],
           "inertias": [0.002625, 0.0015],
           "attach": [0.108, -0.0625], "working_mode": 1}
    return {"robot": {"kind": "planar", "dof": 3, "chains": ["r", "p", "l"], "r": rrr, "p": prr, "l": rpr,
                      "platform": {"mass": 0.6, "inertia": 0.004}, "home": [0.0, 0.0, 0.0]},
            "control": {"kp": [16.0, 200.0, 180.0], "kd": [0.16, 2.0, 1.8]}}


def unseen_rp_pr() -> dict:
    """dof 2: a point platform between an actuated telescopic leg [R, P] (joint offsets on the
    leg, its piston's mass centre behind its joint) and an actuated slider [P, R] on a vertical
    rail."""
    leg = {"joints": ["R", "P"], "actuated": 1, "base": [0.0, 0.0], "base_angle": 0.2, "lengths": [0.05, 0.1],
           "com": [0.1, -0.05], "masses": [0.3, 0.2], "inertias": [0.002, 0.001], "working_mode": 1}
    rail = {"joints": ["P", "R"], "actuated": 0, "base": [0.5, 0.0], "base_angle": 1.5708,
            "lengths": [0.0, 0.4], "com": [0.0, 0.22], "masses": [0.4, 0.25], "inertias": [0.0, 0.004],
            "working_mode": 1}
    return {"robot": {"kind": "planar", "dof": 2, "chains": ["leg", "rail"], "leg": leg, "rail": rail,
                      "platform": {"mass": 0.5}, "home": [0.3, 0.2]},
            "control": {"kp": [150.0, 200.0], "kd": [1.5, 2.0]}}


UNSEEN = {"3rrr_unequal": unseen_3rrr, "mixed_rrr_prr_rpr": unseen_mixed}
FREE_POSE = {"3rrr_unequal": [0.01, 0.02, -0.05], "mixed_rrr_prr_rpr": [0.01, 0.02, -0.05],
             "dof2_rp_pr": [0.3, 0.2]}


def _free_state(desc, m, pose, seed):
    """qpos at IK(pose) and a random qvel tangent to the loop closures (null space of the
    connect Jacobian)."""
    qpos = pm.qpos_from_joints(desc, pm.inverse_kinematics(desc, pose))
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    J = np.asarray(d.efc_J).reshape(d.nefc, m.nv)
    _, sv, vt = np.linalg.svd(J)
    null = vt[int(np.sum(sv > 1e-9 * sv[0])):]
    assert null.shape[0] == desc["dof"]
    v = null.T @ np.random.default_rng(seed).normal(size=desc["dof"])
    return qpos, 0.5 * v / np.abs(v).max()


@pytest.mark.parametrize("name", list(UNSEEN))
def test_unseen_robot_step_keeps_loops_closed(name):
    desc = pm.load_description(UNSEEN[name]())
    m = pm.build_model(desc)
    pose0, pose1 = [0.01, -0.02, 0.05], [0.05, 0.03, 0.15]
    q0 = pm.inverse_kinematics(desc, pose0)
    assert pm.connect_residual(desc, m, pm.qpos_from_joints(desc, q0))[0] < 1e-12
    out = pm.simulate_step(desc, pose0, pose1, T=1.0, model=m)
    assert out["residual"].max() < 1e-9, f"{name}: loop-closure gap {out['residual'].max():.3g} m"
    # Every joint's trace, chain by chain, is consistent with the platform pose (the closing
    # chains' platform revolutes are phi minus their last body's angle).
    for i, ch in enumerate(desc["chains"]):
        cols = [out["joints"][f"{ch['name']}_j{k}"] for k in range(3)]
        for n in (0, 500, 1000):
            frames, end, ang = pm.chain_frames(ch, [c[n] for c in cols[:2]])
            phi = out["phi"][n]
            rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
            np.testing.assert_allclose(end, out["pose"][n, :2] + rot @ ch["attach"], atol=1e-9)
            assert abs(pm._wrap(ang + cols[2][n] - phi)) < 1e-12
    # The actuated joints oscillate about the goal's IK values (lightly damped: not settled
    # after 1 s, but their mean over the last half second is near the goal).
    qa = np.array([out["joints"][f"{c['name']}_j{c['actuated']}"] for c in desc["chains"]])
    step = np.linalg.norm(out["qa_goal"] - out["qa_start"])
    assert np.linalg.norm(qa[:, 500:].mean(axis=1) - out["qa_goal"]) < 0.3 * step
    modes = pm.poles(desc, pose0, model=m)
    assert len(modes) == 3 and all(f > 0.1 and 0 < z < 1 for f, z in modes)


@pytest.mark.parametrize("name", list(FREE_POSE))
def test_unseen_robot_conserves_energy_without_control(name):
    desc = pm.load_description({**UNSEEN, "dof2_rp_pr": unseen_rp_pr}[name]())
    n = desc["dof"]
    m = pm.build_model(desc, kp=[0.0] * n, kd=[0.0] * n)
    qpos, qvel = _free_state(desc, m, FREE_POSE[name], seed=3)
    run = pm.simulate(m, qpos, qvel, np.zeros(n), T=1.0)
    E = run["energy"]
    assert E[0] > 1e-3
    drift = np.abs(E - E[0]).max() / E[0]
    assert drift < 1e-9, f"{name}: relative energy drift {drift:.3g} over 1 s"
    assert pm.connect_residual(desc, m, run["qpos"]).max() < 1e-9
    assert np.abs(run["qpos"][-1] - qpos).max() > 0.05  # it moved


def test_viscous_friction_dissipates_as_its_law():
    """E(0) - E(t) = integral of sum b_j qdot_j^2 over every joint, including the closing
    chains' platform revolutes (fixed tendons)."""
    raw = unseen_3rrr()
    b = [0.003, 0.001, 0.002, 0.004, 0.0, 0.002, 0.001, 0.003, 0.005]
    raw["robot"]["friction_viscous"] = b
    desc = pm.load_description(raw)
    m = pm.build_model(desc, kp=[0.0] * 3, kd=[0.0] * 3)
    qpos, qvel = _free_state(desc, m, [0.0, 0.0, 0.0], seed=5)
    run = pm.simulate(m, qpos, qvel, np.zeros(3), T=0.5, rate=10000.0)
    # Joint velocities, the closing chains' platform revolutes included: joints_from_qpos is
    # affine (linear plus the base angles), so apply it to qvel and remove its constant part.
    qd = pm.joints_from_qpos(desc, run["qvel"]) - pm.joints_from_qpos(desc, np.zeros(m.nq))
    power = (np.asarray(b) * qd**2).sum(axis=1)
    dt = run["t"][1] - run["t"][0]
    lost = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * dt)])
    E = run["energy"]
    assert E[0] - E[-1] > 0.05 * E[0]  # friction matters here
    # (measured 4e-8 of E0; without the tendons' damping 0.1)
    np.testing.assert_allclose(E[0] - E, lost, atol=1e-6 * E[0])


# ------------------------------------------------------------------------------------------
# Descriptions it refuses
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("edit, words", [
    (lambda r: r["robot"]["a"].update(actuated=5), "robot.a.actuated"),
    (lambda r: r["robot"]["b"].update(actuated=2), "robot.b.actuated"),
    (lambda r: r["robot"]["a"].update(lengths=[0.3]), "robot.a.lengths"),
    (lambda r: r["robot"]["a"].update(joints=["R", "X", "R"]), "robot.a.joints"),
    (lambda r: r["robot"]["c"].update(joints=["R", "R", "P"]), "robot.c.joints"),
    (lambda r: r["control"].update(kp=[1.0, 2.0]), "control.kp"),
    (lambda r: r["robot"].pop("b"), "robot.b"),
    (lambda r: r["robot"].update(friction_coulomb=[0.01] * 9), "robot.friction_coulomb"),
])
def test_bad_descriptions_name_the_key(edit, words):
    raw = copy.deepcopy(unseen_3rrr())
    edit(raw)
    with pytest.raises(pm.DescriptionError, match=words.replace(".", r"\.")):
        pm.load_description(raw)


def test_unreachable_pose_is_refused():
    desc = pm.load_description(PLANAR / "3rrr.yaml")
    with pytest.raises(pm.DescriptionError, match="cannot reach"):
        pm.inverse_kinematics(desc, [0.6, 0.0, 0.0])


def test_dof2_robot_step_and_poles():
    desc = pm.load_description(unseen_rp_pr())
    m = pm.build_model(desc)
    assert (m.nq, m.neq) == (4, 1)
    out = pm.simulate_step(desc, [0.3, 0.2], [0.33, 0.17], T=1.0, model=m)
    assert out["pose"].shape == (1001, 2) and out["residual"].max() < 1e-9
    np.testing.assert_allclose(out["pose"][0], [0.3, 0.2], atol=1e-12)
    assert np.linalg.norm(out["pose"][500:].mean(axis=0) - [0.33, 0.17]) < 0.3 * math.hypot(0.03, 0.03)
    modes = pm.poles(desc, [0.3, 0.2], model=m)
    assert len(modes) == 2 and all(f > 0.1 and 0 < z < 1 for f, z in modes)


def test_dof2_platform_is_a_point():
    raw = five_bar()
    raw["robot"]["c1"]["attach"] = [0.1, 0.0]
    with pytest.raises(pm.DescriptionError, match=r"robot\.c1\.attach"):
        pm.load_description(raw)
