"""Reports of a planar robot's recording (``robot.kind: planar``): one move of it turned back into
a :class:`~bringup_scripts.simulation.planar_runner.PlanarRunResult` and measured with
:mod:`bringup_scripts.simulation.planar_metrics`, the functions ``pkm simulate --json`` uses for a
planar robot, so an offline recording's report equals the offline metrics.

From the recording: ``joint_states`` (every joint by name, chain by chain: values and rates),
``reference`` and ``effort_command`` (the actuated joints); the model coordinates are solved from
the joint values (w = T q + w0, T of full column rank), the platform pose, loop-closure residual
and residual energy computed from them with the recording's robot (custom_data ``robot``,
:func:`~bringup_scripts.recording.metadata.planar_robot_of_custom`, or ``--params``).
The goal pose: the shaper's answer (goal/status ``x``, ``y``, ``phi``), else the scenario's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from bringup_scripts.files import write_text_atomic
from bringup_scripts.reports.moves import series_on, shaper_of, baseline_missing, moves, pick_move, shaper_end
from bringup_scripts.reports.recording import Recording, ReportError
from bringup_scripts.simulation.baseline import digest_run
from bringup_scripts.simulation.planar_metrics import metrics_view, planar_move_metrics
from bringup_scripts.simulation.metrics import comparison_metrics
from pkm_msgs_py.json_values import json_default
from pkm_msgs_py.planar import PlanarDescription

__all__ = ["planar_robot_of", "planar_recorded_run", "planar_recording_metrics", "write_planar_report",
           "compare_planar", "compare_planar_markdown"]


def planar_robot_of(rec: Recording, override=None) -> PlanarDescription | None:
    """The planar robot of a recording: ``override`` if it is one, else custom_data's ``robot`` if
    that is a planar one; None for a five-bar recording (or override)."""
    from bringup_scripts.recording.metadata import planar_robot_of_custom

    if override is not None:
        return override if getattr(override, "kind", None) == "planar" else None
    return planar_robot_of_custom(rec.custom.get("robot"))


def _goal_phi(rec: Recording, goal_id, fallback: float) -> float:
    for s in rec.goal_status:
        v = s["values"]
        if v.get("goal_id", v.get("id")) == goal_id and isinstance(v.get("phi"), (int, float)):
            return float(v["phi"])
    sc = rec.custom.get("scenario")
    if isinstance(sc, dict) and len(sc.get("goal") or ()) == 3:
        return float(sc["goal"][2])
    return fallback


def _pose_and_residual(m, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The platform pose (N, 3) and the loop closures' largest |C| (N,) at every row of q: the
    model's points (PlanarModel.pose, .constraint) evaluated for all rows at once."""
    from pkm_plant import planar_dynamics as pdyn

    terms = m.mdl[pdyn.MDL_TERMS]
    a = terms[:, 0].astype(np.int64)
    s = terms[:, 5].astype(np.int64)
    cd, sd, c0, c1 = terms[:, 1], terms[:, 2], terms[:, 3], terms[:, 4]
    rot = a >= 0
    th = np.where(rot[None, :], q[:, np.maximum(a, 0)], 0.0)
    c, sn = np.cos(th), np.sin(th)
    ex = np.where(rot[None, :], c * cd - sn * sd, cd)
    ey = np.where(rot[None, :], sn * cd + c * sd, sd)
    ln = np.where(c1[None, :] != 0.0, c0 + c1 * q[:, s], c0)

    def point(k: int) -> np.ndarray:
        t0, t1 = (int(v) for v in m.mdl[pdyn.MDL_POINTS][k])
        bx, by = m.mdl[pdyn.MDL_PBASE][k]
        return np.column_stack([bx + (ln[:, t0:t1] * ex[:, t0:t1]).sum(axis=1),
                                by + (ln[:, t0:t1] * ey[:, t0:t1]).sum(axis=1)])

    pose = np.zeros((len(q), 3))
    pose[:, :2] = point(m.platform_point)
    if m.phi_index >= 0:
        pose[:, 2] = q[:, m.phi_index]
    cons = [point(int(k)) for k in m.mdl[pdyn.MDL_CONS]]
    residual = np.max(np.abs(np.hstack(cons)), axis=1) if cons else np.zeros(len(q))
    return pose, residual


def planar_recorded_run(rec: Recording, desc: PlanarDescription, move: int | None = 0):
    """One move of a planar recording as a PlanarRunResult (times relative to the move's start).

    Raises ReportError when the recording's joint_states do not carry the description's joints
    (names, count)."""
    from bringup_scripts.simulation.planar_runner import PlanarRunResult, coordinates_of_joints
    from bringup_scripts.simulation.runner import Scenario
    from pkm_plant.planar_model import PlanarModel

    m = PlanarModel(desc)
    js = rec.joint_states
    pos = js.data["position"]
    if pos.ndim != 2 or pos.shape[1] != desc.n_joints:
        got = pos.shape[1] if pos.ndim == 2 else 0
        raise ReportError(f"{rec.path}: joint_states carry {got} joints, the robot {desc.name} has "
                          f"{desc.n_joints} ({', '.join(desc.joint_names)})")
    ms = moves(rec)
    idx, mv, t_end = pick_move(ms, move, rec.path)
    t0 = float(mv["t0"])
    sel = (js.t >= t0 - 1e-12) & (js.t < t_end - 1e-12)
    if sel.sum() < 2:
        raise ReportError(f"{rec.path}: move {idx + 1} has {int(sel.sum())} joint_states samples")
    ns = js.ns[sel]
    t = js.t[sel] - t0
    w = pos[sel]
    wd = js.data["velocity"][sel] if js.data["velocity"].shape == pos.shape else np.zeros_like(w)
    q, qd = coordinates_of_joints(m, w, wd, wrap_phi=True)
    dof = m.dof
    ref = series_on(rec.reference, ns, "position", dof)
    ref_dot = series_on(rec.reference, ns, "velocity", dof)
    eff = series_on(rec.effort_command, ns, "effort", dof)
    if np.all(np.isnan(eff)):
        eff = js.data["effort"][sel][:, m.act] if js.data["effort"].shape == pos.shape else eff
    pose, residual = _pose_and_residual(m, q)
    qa = w[:, m.act]
    start = pose[0].copy()
    gx, gy = mv["goal"][:2]
    gphi = _goal_phi(rec, mv.get("id"), start[2]) if dof == 3 else 0.0
    gphi -= 2 * np.pi * np.round((gphi - start[2]) / (2 * np.pi))      # within pi of the start
    goal_pose = (gx, gy, gphi) if dof == 3 else (gx, gy)
    q_goal = m.ik(goal_pose, near=q[0])
    qa_goal = m.actuated(q_goal)
    kin = np.array([0.5 * qdi @ m.mass_matrix(qi) @ qdi for qi, qdi in zip(q, qd)])
    energy = kin + 0.5 * ((qa_goal[None, :] - qa) ** 2 * m.kp[None, :]).sum(axis=1)
    step = max(1, int(round(0.01 / max(float(np.median(np.diff(t))), 1e-9))))
    ratios = m.measures_many(q[[*range(0, len(t), step), len(t) - 1]])["A_sigma_ratio"]
    goal3 = m.pose(q_goal)
    if dof == 3:
        goal3[2] = gphi
    drift = rec.custom.get("max_drift") if rec.offline and idx == 0 else None
    sc = Scenario(start=tuple(start[:2]), goal=(gx, gy), duration=float(t[-1]))
    run = PlanarRunResult(
        t=t, x=np.hstack([q, qd]), pose=pose, joints=w, qa=qa, efforts=eff, ref=ref, ref_dot=ref_dot,
        residual=residual, energy=energy, q_start=q[0].copy(), q_goal=q_goal, qa_start=qa[0].copy(),
        qa_goal=qa_goal, start=start, goal=goal3, max_drift=float(drift) if isinstance(drift, (int, float))
        else 0.0, min_type2_ratio=float(min(ratios)), model=m, scenario=sc)
    run.shaper = shaper_of(rec, idx, t0, t_end)
    run.origin = t0   # type: ignore[attr-defined]
    return run


def planar_recording_metrics(rec: Recording, desc: PlanarDescription, move: int | None = 0,
                             baseline: Recording | None = None,
                             baseline_desc: PlanarDescription | None = None):
    """(metrics, run, baseline_run) of one move: planar_move_metrics, and with a baseline
    (another recording, else an offline recording's digest) PRE, PRV and the ratios
    (planar_comparison_metrics' keys) and ``unshaped``."""
    run = planar_recorded_run(rec, desc, move)
    met = planar_move_metrics(run)
    t_s = shaper_end(rec, run, move)
    base_run = None
    if baseline is not None:
        base_run = planar_recorded_run(baseline, baseline_desc or desc, 0)
        met.update(comparison_metrics(metrics_view(run), metrics_view(base_run), 0.0 if t_s is None else t_s))
        met["peak_effort_ratio"] = met.pop("peak_torque_ratio")
        met["unshaped"] = planar_move_metrics(base_run)
    elif rec.offline and isinstance(rec.custom.get("baseline"), dict) and t_s is not None:
        digest = rec.custom["baseline"]
        if abs(float(digest["t_s"]) - t_s) > 1e-12:
            raise ReportError(f"{rec.path}: custom_data baseline is for t_s = {digest['t_s']}, "
                              f"the run's is {t_s}")
        met.update(comparison_metrics(metrics_view(run), digest_run(digest), t_s))
        met["peak_effort_ratio"] = met.pop("peak_torque_ratio")
        met["unshaped"] = digest["metrics"]
    return met, run, base_run


def _pose_list(p, dof: int) -> list[float]:
    return [float(v) for v in p[:dof]] if dof == 3 else [float(p[0]), float(p[1])]


def write_planar_report(rec: Recording, desc: PlanarDescription, path, out=None,
                        baseline: Recording | None = None, baseline_desc=None, move: int | None = 0,
                        plots: bool = True) -> dict:
    """report.md, report.json and a PNG (platform position, path, angle, actuated joints with the
    reference, efforts, energy: plots.plot_planar_run) of one move of a planar recording."""
    met, run, base_run = planar_recording_metrics(rec, desc, move, baseline, baseline_desc)
    ms = moves(rec)
    idx = pick_move(ms, move, rec.path)[0]
    dof = desc.dof
    src = Path(path)
    out = Path(out) if out is not None else src.with_name(src.name.removesuffix(".mcap") + "_report")
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "recording": str(src), "source": "offline" if rec.offline else "live", "robot": desc.name,
        "kind": "planar", "dof": dof, "joint_names": desc.joint_names, "actuated": desc.actuated_names,
        "namespace": rec.namespace,
        "move": {"index": idx, "number": idx + 1, "count": len(ms), "t0": ms[idx]["t0"],
                 "start": _pose_list(run.start, dof), "goal": _pose_list(run.goal, dof),
                 "samples": len(run.t),
                 "duration_s": float(run.t[-1] - run.t[0])},
        "shaper": run.shaper,
        "baseline": (str(baseline.path) if baseline is not None else
                     "custom_data digest of the offline unshaped run" if "unshaped" in met else None),
        "baseline_missing": None if "unshaped" in met else baseline_missing(rec, shaper_end(rec, run, move)),
        "metrics": met, "plots": [],
    }
    if plots:
        from bringup_scripts.plots import plot_planar_run

        runs = {"recorded": run}
        if base_run is not None:
            runs = {"unshaped (baseline)": base_run, "recorded": run}
        title = f"{src.name}: move {idx + 1} of {len(ms)}, {desc.name}"
        doc["plots"] = [str(plot_planar_run(runs, out / "platform.png", title=title))]
    write_text_atomic(out / "report.json", json.dumps(doc, indent=1, default=json_default) + "\n")
    mv = doc["move"]
    md = [f"# Report of `{src}`", "",
          f"{doc['source']} recording, robot `{desc.name}` (planar, dof {dof}), move {mv['number']} of "
          f"{mv['count']}: {_pose_text(mv['start'], dof)} → {_pose_text(mv['goal'], dof)}, "
          f"{mv['samples']} samples.",
          ""]
    md += [f"- overshoot ({', '.join(desc.actuated_names)}): "
           + ", ".join(f"{v:.3g}" for v in met["overshoot_pct"]) + " %",
           f"- settling time (2 %, platform position): {_num(met['settling_time_s'])} s"
           + (f"; phi {_num(met.get('settling_time_phi_s'))} s" if dof == 3 else ""),
           f"- PRE {_num(met.get('pre_pct'))} %" if "pre_pct" in met else f"- PRE: {doc['baseline_missing']}"]
    md += [f"![{Path(p).stem}]({Path(p).name})" for p in doc["plots"]]
    write_text_atomic(out / "report.md", "\n".join(md) + "\n")
    doc["out"] = str(out)
    return doc


def _num(v) -> str:
    return "—" if v is None else f"{v:.4g}"


def _pose_text(p, dof: int) -> str:
    return f"({p[0]:.4g}, {p[1]:.4g}" + (f", {math.degrees(p[2]):.4g}°)" if dof == 3 else ") m")


def compare_planar(rec_a: Recording, desc_a: PlanarDescription, rec_b: Recording, desc_b: PlanarDescription,
                   move: int | None = 0) -> dict:
    """How two planar recordings of a move differ (B interpolated onto A's samples over the
    common span, times from each move's start): every joint (rad or m), the platform position
    (m) and angle (rad), the efforts; and both metric sets."""
    if desc_a.joint_names != desc_b.joint_names:
        raise ReportError(f"{rec_a.path} and {rec_b.path} are different robots (joints "
                          f"{desc_a.joint_names} vs {desc_b.joint_names})")
    m_a, run_a, _ = planar_recording_metrics(rec_a, desc_a, move)
    m_b, run_b, _ = planar_recording_metrics(rec_b, desc_b, move)
    lo, hi = max(run_a.t[0], run_b.t[0]), min(run_a.t[-1], run_b.t[-1])
    sel = (run_a.t >= lo - 1e-12) & (run_a.t <= hi + 1e-12)
    if hi < lo or sel.sum() == 0:
        raise ReportError(f"{rec_a.path} and {rec_b.path} have no common time span")
    t = run_a.t[sel]

    def on_a(run, arr):
        return np.column_stack([np.interp(t, run.t, arr[:, k]) for k in range(arr.shape[1])])

    dw = np.abs(run_a.joints[sel] - on_a(run_b, run_b.joints))
    dp = np.linalg.norm(run_a.pose[sel, :2] - on_a(run_b, run_b.pose[:, :2]), axis=1)
    dphi = np.abs(run_a.pose[sel, 2] - np.interp(t, run_b.t, run_b.pose[:, 2]))
    de = np.abs(run_a.efforts[sel] - on_a(run_b, run_b.efforts))
    k = int(np.argmax(dw.max(axis=1)))
    return {
        "a": str(rec_a.path), "b": str(rec_b.path), "robots": [desc_a.name, desc_b.name], "kind": "planar",
        "joint_names": desc_a.joint_names, "actuated": desc_a.actuated_names,
        "common": {"t_from_s": float(lo), "t_to_s": float(hi), "samples": int(sel.sum())},
        "max_joint_difference": dict(zip(desc_a.joint_names, dw.max(axis=0).tolist())),
        "max_abs_joint_difference": float(dw.max()), "at_time_s": float(t[k]),
        "max_platform_difference_m": float(dp.max()), "max_phi_difference_rad": float(dphi.max()),
        "max_effort_difference": dict(zip(desc_a.actuated_names, de.max(axis=0).tolist())),
        "same_goal": bool(np.allclose(run_a.goal, run_b.goal, atol=1e-9)),
        "metrics": {"a": m_a, "b": m_b},
    }


def compare_planar_markdown(doc: dict) -> str:
    c = doc["common"]
    lines = [f"# `{doc['a']}` (A) vs `{doc['b']}` (B)", "",
             f"Planar robot ({', '.join(doc['robots'])}). Common time span "
             f"{c['t_from_s']:.4f}-{c['t_to_s']:.4f} s "
             f"from each move's start ({c['samples']} samples of A, B interpolated onto them)"
             + ("" if doc["same_goal"] else "; **the goals differ**") + ".", "",
             "| largest difference | value |", "|---|---|"]
    lines += [f"| {n} [rad or m] | {v:.3e} |" for n, v in doc["max_joint_difference"].items()]
    lines += [f"| platform position [m] | {doc['max_platform_difference_m']:.3e} |",
              f"| platform angle [rad] | {doc['max_phi_difference_rad']:.3e} |"]
    lines += [f"| effort {n} [N m or N] | {v:.3e} |" for n, v in doc["max_effort_difference"].items()]
    lines += ["", "| metric | A | B |", "|---|---|---|"]
    ma, mb = doc["metrics"]["a"], doc["metrics"]["b"]
    for key in ("pre_pct", "prv_pct", "settling_time_s", "settling_time_phi_s", "final_error_m",
                "peak_effort"):
        if key in ma or key in mb:
            lines.append(f"| {key} | {_fmt(ma.get(key))} | {_fmt(mb.get(key))} |")
    lines.append(f"| overshoot_pct | {_fmt(ma.get('overshoot_pct'))} | {_fmt(mb.get('overshoot_pct'))} |")
    lines.append(f"| outcome | {ma['outcome']['verdict']} | {mb['outcome']['verdict']} |")
    return "\n".join(lines) + "\n"


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v)
    return f"{v:.4g}" if isinstance(v, (int, float)) else str(v)
