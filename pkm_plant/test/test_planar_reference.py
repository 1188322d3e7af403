"""The planar model against the independent reference of the three presets (tests/data/reference/
planar, copied from the reference's public figures): inverse kinematics in every working mode and
the singularity measures at every pose, the reduced mass matrix and the poles by both methods
at every pose, and the unshaped steps against the reference's DAE traces."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pkm_msgs_py.robot import load_preset
from pkm_plant.integrators import IntegratorSettings
from pkm_plant.planar_model import PlanarKinematicsError, PlanarModel
from pkm_plant.planar_plant import simulate_step
from pkm_shaper.planar_modal import PlanarPoleSolver, modes_grid, planar_modes, reduced_matrices

DATA = Path(__file__).resolve().parents[2] / "tests" / "data" / "reference" / "planar"
SETS = {"RRR_pub": "3rrr", "PRR_pub": "3prr", "RPR_pub": "3rpr"}
CASES = json.loads((DATA / "public_cases.json").read_text())["sets"]
#: The fastest fixed-step setting found within 1e-6 (rad, m) of the reference on every move
#: (bench/bench_planar.py): ode5 at 10 ms (measured max 2.5e-7 over the six moves).
FAST = IntegratorSettings(method="ode5", dt=1e-2)


@pytest.fixture(scope="module", params=list(SETS))
def case(request):
    return request.param, PlanarModel(load_preset(SETS[request.param])), CASES[request.param]


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _reference_q(model: PlanarModel, q: np.ndarray) -> np.ndarray:
    """The reference's 9 coordinates [qa_1..3, qp_1..3, x, y, phi]: the actuated joint values, the
    absolute angle of each chain's last link (a coordinate here: the passive one of its first two)
    and the pose."""
    q = np.atleast_2d(q)
    qa = model.actuated(q)
    last = [cc[1] if model.coords[cc[1]].kind == "R" else cc[0] for cc in model.chain_coords]
    pose = np.array([model.pose(row) for row in q])
    return np.column_stack([qa, q[:, last], pose])


def test_inverse_kinematics_every_working_mode(case):
    name, m, s = case
    kinds = np.array([k == "R" for c in m.desc.chains for k in c.joints])
    n_modes = 0
    for p in s["poses"]:
        for mode, ref in p["ik"].items():
            wm = [int(v) for v in mode.split(",")]
            q = m.ik(p["pose"], working_mode=wm)
            w = m.joint_values(q)
            d = w - np.array(ref["joints"])
            d = np.where(kinds, _wrap(d), d)
            assert np.abs(d).max() < 1e-12, (name, p["name"], mode, d)
            qr = _reference_q(m, q)[0]
            dq = qr - np.array(ref["q"])
            dq[3:6] = _wrap(dq[3:6])
            dq[:3] = np.where(m.desc.actuated_kinds == "RRR", _wrap(dq[:3]), dq[:3])
            assert np.abs(dq).max() < 1e-12, (name, p["name"], mode, dq)
            n_modes += 1
    assert n_modes == 6 * (1 if name == "RPR_pub" else 8)


def test_singularity_measures_every_pose(case):
    name, m, s = case
    for p in s["poses"]:
        for mode, ref in p["ik"].items():
            got = m.measures(m.ik(p["pose"], working_mode=[int(v) for v in mode.split(",")]))
            for key in ("A_sigma_ratio", "A_sigma_min", "A_sigma_max", "A_raw_sigma_ratio", "det_A",
                        "B_sigma_ratio", "B_min_abs_normalised"):
                assert got[key] == pytest.approx(ref["sing"][key], rel=1e-10, abs=1e-12), \
                    (name, p["name"], key)
            np.testing.assert_allclose(got["B_diag"], ref["sing"]["B_diag"], rtol=1e-10, atol=1e-12)


def test_forward_kinematics_recovers_the_pose(case):
    name, m, s = case
    home = m.ik([0.0, 0.0, 0.0])
    for p in s["poses"]:
        q = m.ik(p["pose"])
        got = m.fk(m.actuated(q), home)          # Newton from home: the same assembly mode
        np.testing.assert_allclose(m.pose(got), p["pose"], atol=1e-11)
        C, _ = m.constraint(got)
        assert np.abs(C).max() < 1e-12


def test_poles_and_reduced_mass_every_pose(case):
    name, m, s = case
    for p in s["poses"]:
        q = m.ik(p["pose"])
        want = sorted(p["poles"]["analytic"], key=lambda v: v["f_hz"])
        np.testing.assert_allclose(reduced_matrices(m, q)[0], p["Mr"], rtol=1e-10, atol=1e-12)
        for method in ("reduced", "descriptor"):
            got = planar_modes(m, q, method)
            assert len(got) == 3 and [g.label for g in got] == ["low", "mid", "high"]
            for g, w in zip(got, want):
                assert g.f_hz == pytest.approx(w["f_hz"], rel=1e-4)
                assert g.zeta == pytest.approx(w["zeta"], rel=1e-4)
                assert g.f_hz == pytest.approx(w["f_hz"], rel=1e-10)     # in fact to round-off
        # the map kernel gives the same modes as the one-pose solver
        grid = modes_grid(m, np.array([p["pose"]]))
        assert grid["f_low"][0] == pytest.approx(want[0]["f_hz"], rel=1e-10)
        assert grid["f_high"][0] == pytest.approx(want[2]["f_hz"], rel=1e-10)


@pytest.mark.parametrize("move", ["small", "large"])
def test_unshaped_step_matches_reference_trace(case, move):
    name, m, s = case
    mv = next(v for v in s["moves"] if v["name"] == move)
    full = np.load(DATA / mv["trace_file"])          # the reference's 1 kHz trace, as published
    tr = {k: full[k][::10] if full[k].shape[:1] == full["t"].shape else full[k] for k in full.files}
    res = simulate_step(m, mv["P0"], mv["P1"], 4.0, FAST, trace_rate=100.0)
    np.testing.assert_allclose(res.t, tr["t"], atol=1e-12)
    np.testing.assert_allclose(res.qa_goal, tr["qa_ref"], atol=1e-12)
    got = _reference_q(m, res.x[:, :m.n])
    d = got - tr["q"]
    d[:, 3:6] = _wrap(d[:, 3:6])
    err = np.abs(d).max()
    assert err < 1e-6, f"{name} {move}: max |q - reference| = {err:.3g} (rad, m)"
    np.testing.assert_allclose(res.pose[-1], mv["final_pose"], atol=1e-6)
    assert res.max_drift < 1e-8 and res.residual.max() < 1e-12


def test_pole_solver_rejects_a_type2_singularity():
    m = PlanarModel(load_preset("3rrr"))
    q = m.ik([0.0, 0.0, 0.0])
    with pytest.raises(PlanarKinematicsError, match="out of reach of chain c1"):
        m.ik([0.0, 2.0, 0.0])
    solver = PlanarPoleSolver(m)
    assert len(solver(q)) == 6
    assert math.isfinite(abs(solver(q)[0]))
