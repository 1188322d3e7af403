"""Robustness of the shapers to model error: sensitivity curves and a Monte Carlo over link inertia.

Two parts, on one move (default trajectory B), all shapers designed from the NOMINAL model's
poles at the Cartesian mid-point of the move (the mean-value design of docs/design-notes.md, Shaping):

(a) sensitivity curves V(omega / omega_n) over +-30 % for each family, single-mode at the low
    mode and the multi-mode product (low * high) at each of the two poles, with the width of the
    band where V <= 5 % (:func:`pkm_shaper.sensitivity.insensitivity_width`);
(b) Monte Carlo: n samples of the link masses and inertias (m1, m2, J1, J2, mp), each scaled
    by an independent factor 1 + u, u ~ U(-p, +p) (numpy ``default_rng(seed)``, drawn all at
    once so the samples do not depend on workers or chunking). Every sample robot runs the
    unshaped step and every multi-mode shaper (designed once, on the nominal model), and gives
    per family PRE (against that sample's own unshaped run, docs/design-notes.md, Metrics), PRV, and the
    residual vibration of E after the shaper's last impulse, max_{t >= t_s} |p_E - p_goal|.

The Monte Carlo runs ode5 at 4 ms (``FAST``, the fastest fixed step under 1e-6 rad on C,
docs/performance.md), or at 5 ms where a step-doubling test on the nominal and corner robots
allows it (:func:`monte_carlo_settings`: on A and B, not on C), output at every step and at
each shaper's last impulse, all runs of a chunk in one compiled call (runner.run_batch) on
this process's threads by default;
:func:`integrator_check` measures its distance from the reference setting (ode3 at 0.1 ms,
1 kHz) in angles, PRE and residual vibration on the nominal and the lightest corner robot and
the study reports it. Results: ``robustness.json``, ``robustness.md``,
``robustness_samples.csv``, ``sensitivity.png`` and ``robustness_mc.png`` in ``out_dir``.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from bringup_scripts.simulation.metrics import comparison_metrics, residual_vibration_m
from bringup_scripts.simulation.trajectories import TRAJECTORIES
from bringup_scripts.formatting import fmt
from bringup_scripts.simulation.runner import Scenario, SignalReference, run, run_batch
from pkm_msgs_py.json_values import finite_or_none, json_default
from pkm_msgs_py.robot import RobotDescription
from pkm_plant.health import modes_of
from pkm_plant.integrators import IntegratorSettings
from pkm_plant.kinematics import end_effector, inverse_kinematics
from pkm_plant.outcome import task_space_outcome
from pkm_shaper.modal import modes
from pkm_shaper.sensitivity import BAND_SLACK, insensitivity_band, residual_vibration
from pkm_shaper.shapers import SHAPERS, ImpulseSequence
from pkm_shaper.signals import PiecewiseLinear, shape

__all__ = ["PERTURBED", "FAST", "REFERENCE", "DEFAULT_FAMILIES", "RobustnessError", "design_shapers",
           "monte_carlo_settings", "monte_carlo_scenario",
           "shaped_reference", "sample_factors", "perturbed_robot", "sensitivity_study", "integrator_check",
           "run_monte_carlo", "run_robustness", "band_width_text"]

#: The inertial parameters the Monte Carlo perturbs.
PERTURBED = ("m1", "m2", "J1", "J2", "mp")
#: Integrator of the Monte Carlo: ode5 at 4 ms (the fastest fixed step under 1e-6 rad on C),
#: output every step and at each shaper's last impulse; see monte_carlo_settings for 5 ms.
FAST = IntegratorSettings(method="ode5", dt=4e-3, record_constraint_forces=False)
#: Longer ode5 steps the Monte Carlo takes where the step-doubling test passes (longest first).
LONGER_STEPS = (5e-3,)
#: The step-doubling test on the nominal and the corner robot, every run: final angles within
#: STEP_TOL_RAD and E at each t_s within STEP_TOL_ENERGY (relative) of the half step's.
STEP_TOL_RAD = 1e-8
STEP_TOL_ENERGY = 1e-6
#: The reference setting: the paper's ode3 at 0.1 ms.
REFERENCE = IntegratorSettings()
DEFAULT_FAMILIES = ("zv", "zvd", "ei", "ei2", "si")
#: Simulated time after the longest shaper ends, s (the low mode decays as exp(-t/1.8 s) on B).
SETTLE_S = 2.0
V_TOL = 0.05


class RobustnessError(ValueError):
    """A bad study setting (family, move, run count, perturbation); the message names it."""


# ----------------------------------------------------------------------------- design
def design_shapers(robot: RobotDescription, move: str, families) -> dict:
    """Mean-point modes of ``move`` and, per family, the single-mode (low) and multi-mode shapers.

    Returns {"point", "q_mid", "modes": [{"label", "omega_n", "zeta", "f_hz"}],
    "shapers": {family: {"single": ImpulseSequence, "multi": ImpulseSequence}}}.
    """
    start, goal = TRAJECTORIES[move]
    q0 = inverse_kinematics(robot, start)
    # The mid-point and IK exactly as pkm_shaper.planning.ShapedReference takes them (from E at
    # the start configuration), so that the nominal design is the one `pkm simulate` uses.
    mid = (np.asarray(end_effector(robot, q0), float) + np.asarray(goal, float)) / 2
    q_mid = inverse_kinematics(robot, mid, near=q0)
    ms = modes(robot, q_mid, shapes=False)
    out = {}
    for fam in families:
        seqs = [SHAPERS[fam].function(m.omega_n, m.zeta) for m in ms]
        multi = seqs[0]
        for s in seqs[1:]:
            multi = multi.convolve(s)
        out[fam] = {"single": seqs[0], "multi": multi}
    return {"point": mid.tolist(), "q_mid": q_mid.tolist(),
            "modes": [{"label": m.label, "omega_n": m.omega_n, "zeta": m.zeta, "f_hz": m.f_hz} for m in ms],
            "shapers": out}


def shaped_reference(q_start, q_goal, seq: ImpulseSequence | None) -> PiecewiseLinear:
    """The step q_start -> q_goal (actuated angles, at t = 0) shaped by ``seq`` (None: unshaped).

    Built as pkm_shaper.planning.ShapedReference builds it (constant start + shaped increment),
    so a run with it matches ``simulate_move`` with the same shaper bit for bit.
    """
    qa, qb = np.asarray(q_start, float)[[0, 2]], np.asarray(q_goal, float)[[0, 2]]
    inc = PiecewiseLinear.step(0.0, np.zeros(2), qb - qa)
    return PiecewiseLinear.constant(qa) + (inc if seq is None else shape(inc, seq))


# ----------------------------------------------------------------------------- sampling
def sample_factors(n: int, perturbation: float, seed: int) -> np.ndarray:
    """(n, 5) factors 1 + U(-perturbation, +perturbation) for PERTURBED, from default_rng(seed)."""
    rng = np.random.default_rng(seed)
    return 1.0 + rng.uniform(-perturbation, perturbation, size=(n, len(PERTURBED)))


def perturbed_robot(robot: RobotDescription, factors) -> RobotDescription:
    """``robot`` with m1, m2, J1, J2, mp multiplied by ``factors`` (validated by RobotDescription)."""
    return robot.replace(**{k: getattr(robot, k) * float(f) for k, f in zip(PERTURBED, factors)})


# ----------------------------------------------------------------------------- (a) sensitivity
def _band(seq: ImpulseSequence, omega_n: float, zeta: float, v_tol: float) -> tuple[float, float]:
    """(low, high) ratio edges of the band around omega_n with V <= v_tol; high = inf if unbounded.

    With damping, V(omega) -> A_N (the last amplitude) as omega grows, and
    V(r omega_n) <= A_N + sum_{i<N} A_i exp(-zeta r omega_n (t_N - t_i)) for every r above a
    given one. When that bound is below v_tol at some r_b and V <= v_tol on a fine grid over
    [1, r_b], the band has no upper edge (pkm_shaper.sensitivity.insensitivity_band would scan
    to its cap of 1024 omega_n, tens of seconds); else insensitivity_band gives both edges.
    """
    a, t = np.abs(seq.amplitudes), seq.times - seq.times[0]
    if zeta > 0 and a[-1] < v_tol:
        r_b = 4.0
        def bound(r_b):
            return a[-1] + np.sum(a[:-1] * np.exp(-zeta * r_b * omega_n * (t[-1] - t[:-1])))
        while bound(r_b) > v_tol and r_b < 1024:
            r_b *= 2
        per_unit = 1000 * math.ceil(max(omega_n * t[-1] / (2 * math.pi), 1.0))
        r = np.arange(int(r_b * per_unit) + 1) / per_unit
        inside = residual_vibration(seq, r * omega_n, zeta) <= v_tol + BAND_SLACK
        if inside[per_unit:].all() and r_b < 1024:
            k = np.flatnonzero(~inside[:per_unit])[-1]      # V(0) = 1: an edge below 1 always exists
            f = lambda x: float(residual_vibration(seq, x * omega_n, zeta)) - v_tol  # noqa: E731
            return float(brentq(f, r[k], r[k + 1], xtol=1e-13)), math.inf
    return insensitivity_band(seq, omega_n, zeta, v_tol)


def sensitivity_study(design: dict, ratios=None, v_tol: float = V_TOL) -> dict:
    """V against omega / omega_n for every family: single-mode at the low pole, multi at both.

    Returns {"ratios", "curves": {family: {"single_low", "multi_low", "multi_high"}},
    "bands": {family: {case: (low, high)}}, "widths": {family: {case: high - low}}}: the
    band around the pole where V <= v_tol, as ratios of omega_n (high = inf where V stays
    below v_tol at every higher frequency, see _band), and its width as a fraction of omega_n.
    """
    r = np.linspace(0.7, 1.3, 601) if ratios is None else np.asarray(ratios, float)
    low, high = design["modes"][0], design["modes"][-1]
    curves, bands = {}, {}
    for fam, s in design["shapers"].items():
        cases = {"single_low": (s["single"], low), "multi_low": (s["multi"], low),
                 "multi_high": (s["multi"], high)}
        curves[fam] = {k: residual_vibration(seq, r * m["omega_n"], m["zeta"])
                       for k, (seq, m) in cases.items()}
        bands[fam] = {k: _band(seq, m["omega_n"], m["zeta"], v_tol) for k, (seq, m) in cases.items()}
    widths = {f: {k: hi - lo for k, (lo, hi) in b.items()} for f, b in bands.items()}
    return {"ratios": r, "curves": curves, "bands": bands, "widths": widths, "v_tol": v_tol}


def _plot_sensitivity(sens: dict, design: dict, path: Path, move: str) -> Path:
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save
    low, high = design["modes"][0], design["modes"][-1]
    titles = {"single_low": f"single-mode at the low pole ({low['f_hz']:.3f} Hz, ζ = {low['zeta']:.3f})",
              "multi_low": "multi-mode (low × high) at the low pole",
              "multi_high": f"multi-mode at the high pole ({high['f_hz']:.3f} Hz, ζ = {high['zeta']:.3f})"}
    fig, axs = plt.subplots(1, 3, figsize=(16, 4.8), sharey=True)
    for ax, (key, title) in zip(axs, titles.items()):
        for fam, c in sens["curves"].items():
            ax.plot(sens["ratios"], 100 * c[key], lw=1.3,
                    label=f"{SHAPERS[fam].label} (width {band_width_text(sens['widths'][fam][key])} %)")
        ax.axhline(100 * sens["v_tol"], color="k", lw=0.7, ls="--")
        ax.set(title=title, xlabel="ω / ω_n (design)", ylim=(0, 40))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axs[0].set_ylabel("residual vibration V [%]")
    fig.suptitle(f"Sensitivity of the mean-point shapers of trajectory {move} (dashed: V = "
                 f"{100 * sens['v_tol']:.0f} %; width = band around the pole with V below it, % of ω_n)")
    fig.tight_layout()
    return save(fig, path, crop=False)


# ----------------------------------------------------------------------------- (b) Monte Carlo
def _ratio_pct(a: float, b: float) -> float | None:
    """100 a / b as comparison_metrics gives PRE and PRV (None where not finite or b <= 0)."""
    v = 100.0 * a / b if b > 0 else math.nan
    return v if math.isfinite(v) else None


def _f_ratio(robot: RobotDescription, q_start, design_point, nominal_modes) -> list[float]:
    try:
        ms = modes(robot, inverse_kinematics(robot, design_point, near=q_start), shapes=False)
        return [m.omega_n / n["omega_n"] for m, n in zip(ms, nominal_modes)]
    except ValueError:
        return [float("nan"), float("nan")]


def _all_runs(robots, scenario: Scenario, refs: dict, t_s: dict) -> dict:
    """runner.run_batch of every robot's unshaped step and shaped moves (in that order, per
    robot: 1 + len(refs) runs), each queried at every family's t_s (columns in refs' order)."""
    runs = [None, *(refs[f] for f in refs)]
    return run_batch([rb for rb in robots for _ in runs], scenario, runs * len(robots),
                     np.tile(np.array([t_s[f] for f in refs]), (len(robots) * len(runs), 1)),
                     with_move_metrics=False)


def _chunk_task(state: dict, factors: list) -> list[dict]:
    """The campaign engine's task: the metrics of each sample (row of factors) of a chunk.

    One runner.run_batch call runs every sample's unshaped step and shaped moves; each run is
    queried at every shaper's last impulse t_s (a sample of the trace, Scenario.trace_times).
    Per family: PRE and PRV against the sample's own unshaped run at that family's t_s, the
    residual vibration max_{t >= t_s} |p_E - p_goal| of the shaped and the unshaped run.
    """
    fams = list(state["refs"])
    sc = state["scenario"]
    robots = [perturbed_robot(state["robot"], f) for f in factors]
    b = _all_runs(robots, state["scenario"], state["refs"], state["t_s"])
    energy, rv = b["energy_at_query_J"], b["residual_vibration_m"]
    out = []
    for i, rb in enumerate(robots):
        un = i * (1 + len(fams))
        sample = {"families": {}, "f_ratio": _f_ratio(rb, b["q_start"][un], state["point"], state["modes"])}
        for j, fam in enumerate(fams):
            sh = un + 1 + j
            # where the perturbed robot's platform ended (pkm_plant.outcome): a failed run's PRE is
            # no success, and the statistics leave it out
            oc = task_space_outcome(rb, b["final_x"][sh, :4], sc.goal, sc.start, modes_of(b["q_goal"][sh]),
                                    tail_motion=float(b["tail_motion_m"][sh]))
            sample["families"][fam] = {
                "pre_pct": _ratio_pct(energy[sh, j], energy[un, j]),
                "prv_pct": _ratio_pct(rv[sh, j], rv[un, j]),
                "rv_m": float(rv[sh, j]), "rv_unshaped_m": float(rv[un, j]),
                "final_error_m": oc["final_error_m"], "outcome": oc["verdict"]}
        out.append(sample)
    return out


def monte_carlo_scenario(robot: RobotDescription, design: dict, move: str,
                         settings: IntegratorSettings = FAST) -> tuple[Scenario, dict, dict]:
    """The Monte Carlo's scenario (the move, long enough for every shaper to ring down, sampled
    at every step and at each t_s), the shaped references and the t_s per family."""
    start, goal = TRAJECTORIES[move]
    longest = max(s["multi"].times[-1] for s in design["shapers"].values())
    duration = float(math.ceil(longest + SETTLE_S))
    t_s = {fam: float(s["multi"].times[-1]) for fam, s in design["shapers"].items()}
    rate = min(1000.0, 1.0 / settings.dt)
    sc = Scenario(start, goal, duration=duration, integrator=settings, trace_rate=rate,
                  trace_times=tuple(sorted(set(t_s.values()))))
    q_start = inverse_kinematics(robot, start)
    q_goal = inverse_kinematics(robot, goal, near=q_start)
    refs = {fam: shaped_reference(q_start, q_goal, s["multi"]) for fam, s in design["shapers"].items()}
    return sc, refs, t_s


def _stats(x) -> dict:
    x = np.asarray([v for v in x if v is not None], float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p90": None, "max": None, "min": None, "n": 0}
    return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)), "max": float(x.max()),
            "min": float(x.min()), "n": int(x.size)}


def _step_probe(robots, design: dict, move: str, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Final angles (R, 4) and E at every t_s (R, K) of every run of ``robots`` at ode5 ``dt``."""
    sc, refs, t_s = monte_carlo_scenario(robots[0], design, move, replace(FAST, dt=dt))
    b = _all_runs(robots, sc, refs, t_s)
    return b["final_x"][:, :4], b["energy_at_query_J"]


def monte_carlo_settings(robot: RobotDescription, design: dict, move: str,
                         perturbation: float = 0.0) -> tuple[IntegratorSettings, dict]:
    """The Monte Carlo's integrator: ode5 at the longest step of LONGER_STEPS that passes the
    step-doubling test (its results against those at half the step, on the nominal and the
    lightest corner robot: final angles within STEP_TOL_RAD, E at each t_s within
    STEP_TOL_ENERGY), else FAST (4 ms). Returns the settings and the test's figures. On B the
    5 ms step passes (and differs from ode3 at 0.1 ms by ~1e-9 rad); on C, which crosses two
    parallel singularities, it does not, and 4 ms runs (7e-7 rad). integrator_check measures
    the choice against the reference either way."""
    robots = [robot] + ([perturbed_robot(robot, np.full(len(PERTURBED), 1.0 - perturbation))]
                        if perturbation > 0 else [])
    tried = []
    for dt in LONGER_STEPS:
        (qa, ea), (qb, eb) = _step_probe(robots, design, move, dt), _step_probe(robots, design, move, dt / 2)
        d_q = float(np.max(np.abs(qa - qb)))
        d_e = float(np.max(np.abs(ea - eb) / np.maximum(np.abs(eb), 1e-300)))
        ok = bool(np.isfinite(d_q) and np.isfinite(d_e) and d_q < STEP_TOL_RAD and d_e < STEP_TOL_ENERGY)
        tried.append({"dt": dt, "final_angle_difference_rad": d_q, "energy_relative_difference": d_e,
                      "passed": ok})
        if ok:
            return replace(FAST, dt=dt), {"steps_tried": tried}
    return FAST, {"steps_tried": tried}


def run_monte_carlo(robot: RobotDescription, design: dict, move: str, factors: np.ndarray,
                    settings: IntegratorSettings = FAST, progress=None, workers: int | None = None,
                    scheduler: str | None = None, chunk_size: int | None = None,
                    threads: int | None = None) -> dict:
    """Simulate every sample (rows of ``factors``) unshaped and with every multi-mode shaper.

    The shapers of ``design`` (the nominal model's) are used unchanged on every sample. The
    samples run on the campaign engine (bringup_scripts.studies.engine): ``threads`` threads
    of this process (the default when neither workers nor a scheduler is given, nor
    $DASK_SCHEDULER_ADDRESS: the usable CPUs; the compiled batch releases the GIL), ``workers``
    processes of a Dask LocalCluster
    (1: in this process), or the Dask ``scheduler`` at that address; the results do not
    depend on any of them. ``progress(done, total)`` is called after each chunk. Returns
    {"nominal": metrics of the nominal robot, "samples": [metrics per sample, in order],
    "scenario", "runs", "wall_s", "execution"}.
    """
    from bringup_scripts.studies.engine import Execution, map_items

    sc, refs, t_s = monte_carlo_scenario(robot, design, move, settings)
    state = {"robot": robot, "scenario": sc, "refs": refs, "t_s": t_s, "point": design["point"],
             "modes": design["modes"]}
    # The nominal robot, in this process: also loads (or compiles) the kernels before any
    # worker or thread needs them.
    nominal = _chunk_task(state, [np.ones(len(PERTURBED))])[0]
    n = len(factors)
    execution = Execution(workers, scheduler, chunk_size, threads).or_threads() if n > 1 else Execution(1)
    t0 = time.perf_counter()
    res = map_items(_chunk_task, list(factors), state, execution, progress=progress)
    wall = time.perf_counter() - t0
    return {"nominal": nominal, "samples": res.results, "runs": n * (1 + len(refs)), "wall_s": wall,
            "execution": res.execution, "startup_s": res.startup_s,
            "scenario": {"start": list(sc.start), "goal": list(sc.goal), "duration_s": sc.duration,
                         "integrator": {"method": settings.method, "dt": settings.dt},
                         "trace_rate_hz": sc.trace_rate},
            "t_s": t_s}


def integrator_check(robot: RobotDescription, design: dict, move: str, factors=None,
                     duration: float | None = None, settings: IntegratorSettings = FAST) -> dict:
    """How far the Monte Carlo's setting (``settings``) is from the reference (REFERENCE, 1 kHz).

    For the nominal robot and, if given, each row of ``factors``: the unshaped step and every
    multi-mode shaper of ``design``, run with both settings (through runner.run); per run the
    max |q_FAST - q_REFERENCE| (rad, all four joints, at FAST's samples), and per shaper the
    difference of PRE (pp) and the relative difference of the residual vibration of E after t_s
    as the Monte Carlo computes them (FAST's samples, each t_s among them).
    """
    sc_fast, refs, t_s = monte_carlo_scenario(robot, design, move, settings)
    if duration is not None:
        sc_fast = replace(sc_fast, duration=float(duration))
    sc_ref = replace(sc_fast, integrator=REFERENCE, trace_rate=1000.0)
    robots = [("nominal", robot)] + [(f"factors {np.round(f, 4).tolist()}", perturbed_robot(robot, f))
                                     for f in ([] if factors is None else factors)]
    cases = []
    for name, rb in robots:
        runs = {}
        for key, sc in (("fast", sc_fast), ("reference", sc_ref)):
            runs[key] = {"unshaped": (run(rb, sc), None)}
            for fam, sig in refs.items():
                runs[key][fam] = (run(rb, sc, SignalReference(sig)), t_s[fam])
        for label in runs["fast"]:
            (a, ts), (b, _) = runs["fast"][label], runs["reference"][label]
            k = np.clip(np.searchsorted(b.t, a.t - 1e-9), 0, b.t.size - 1)
            if not np.allclose(b.t[k], a.t, rtol=0, atol=1e-9):
                raise RuntimeError("integrator check: the reference is not sampled at the fast run's times")
            row = {"robot": name, "run": label, "max_angle_error_rad": float(np.max(np.abs(a.q - b.q[k])))}
            if ts is not None:
                pa = comparison_metrics(a, runs["fast"]["unshaped"][0], ts)["pre_pct"]
                pb = comparison_metrics(b, runs["reference"]["unshaped"][0], ts)["pre_pct"]
                row["pre_difference_pp"] = abs(pa - pb)
                va = residual_vibration_m(a.t, a.ee, a.goal, ts)
                vb = residual_vibration_m(b.t, b.ee, b.goal, ts)
                row["rv_relative_difference"] = abs(va - vb) / vb if vb > 0 else 0.0
            cases.append(row)
    return {"fast": {"method": settings.method, "dt": settings.dt, "trace_rate_hz": sc_fast.trace_rate},
            "reference": {"method": REFERENCE.method, "dt": REFERENCE.dt, "trace_rate_hz": sc_ref.trace_rate},
            "duration_s": sc_fast.duration,
            "max_angle_error_rad": max(c["max_angle_error_rad"] for c in cases),
            "max_pre_difference_pp": max(c.get("pre_difference_pp", 0.0) for c in cases),
            "max_rv_relative_difference": max(c.get("rv_relative_difference", 0.0) for c in cases),
            "cases": cases}


def _summarise(mc: dict, families) -> dict:
    out = {}
    for fam in families:
        every = [s["families"][fam] for s in mc["samples"]]
        rows = [r for r in every if r.get("outcome") != "failed"]
        nom = mc["nominal"]["families"][fam]
        out[fam] = {"t_s": mc["t_s"][fam], "nominal": nom, "failed": len(every) - len(rows),
                    "final_error_m": _stats([r.get("final_error_m") for r in rows]),
                    **{k: _stats([r[k] for r in rows])
                       for k in ("pre_pct", "prv_pct", "rv_m", "rv_unshaped_m")}}
    fr = np.array([s["f_ratio"] for s in mc["samples"]], float)
    out["f_ratio"] = {"low": _stats(fr[:, 0]), "high": _stats(fr[:, 1])}
    return out


def _plot_monte_carlo(mc: dict, families, path: Path, title: str) -> Path:
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(15, 5.5))
    labels = [SHAPERS[f].label for f in families]
    def column(f, key, scale=1.0):
        return scale * np.array([s["families"][f][key] for s in mc["samples"]], float)
    pre = [column(f, "pre_pct") for f in families]
    rv = [column(f, "rv_m", 1e3) for f in families]
    rvu = [column(f, "rv_unshaped_m", 1e3) for f in families]
    pos = np.arange(1, len(families) + 1)
    a1.violinplot(pre, pos, showmedians=True, showextrema=True)
    a1.boxplot(pre, positions=pos, widths=0.15, showfliers=False)
    for p, f in zip(pos, families):
        a1.plot(p, mc["nominal"]["families"][f]["pre_pct"], "r*", ms=10, label="nominal" if p == 1 else None)
    a1.set_xticks(pos, labels)
    a1.set_yscale("log")
    a1.set(ylabel="PRE [%] (vs the sample's own unshaped run)", title="percent residual energy at t_s")
    a2.boxplot(rvu, positions=pos - 0.18, widths=0.3, showfliers=True, patch_artist=True,
               boxprops={"facecolor": "0.85"}, flierprops={"markersize": 2})
    a2.boxplot(rv, positions=pos + 0.18, widths=0.3, showfliers=True, patch_artist=True,
               boxprops={"facecolor": "tab:blue", "alpha": 0.6}, flierprops={"markersize": 2})
    a2.set_xticks(pos, labels)
    a2.set_yscale("log")
    a2.set(ylabel="max |p_E − p_goal| for t ≥ t_s [mm]",
           title="residual vibration of E after the shaper ends (grey: unshaped, same window)")
    for a in (a1, a2):
        a.grid(alpha=0.3, which="both")
    a1.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path, crop=False)


def report_markdown(doc: dict) -> str:
    cfg, widths, bands, summ = (doc["config"], doc["sensitivity"]["widths"], doc["sensitivity"]["bands"],
                                doc["summary"])
    mc, ic = doc["monte_carlo"], doc["integrator_check"]
    a, b = TRAJECTORIES[cfg["move"]]
    p = cfg["perturbation"]
    modes_txt = ", ".join(f"{m['label']} {m['f_hz']:.4f} Hz ζ = {m['zeta']:.4f}"
                          for m in doc["design"]["modes"])
    point = tuple(round(x, 4) for x in doc["design"]["point"])
    lines = [f"# Robustness of the shapers on trajectory {cfg['move']}: {tuple(a)} → {tuple(b)} "
             f"(preset `{doc['preset']}`)", "",
             f"Shapers designed at the mid-point {point} of the nominal model: {modes_txt}.", "",
             "## Sensitivity (width of the band with V ≤ 5 %, % of ω_n, and its edges as ω/ω_n)", "",
             "| family | single-mode at low | multi-mode at low | multi-mode at high "
             "| multi-mode duration [s] |",
             "|---|---|---|---|---|"]
    for fam, w in widths.items():
        bd = bands[fam]
        cell = lambda k: f"{band_width_text(w[k])} ({bd[k][0]:.3f}–{_edge_txt(bd[k][1])})"  # noqa: E731
        lines.append(f"| {SHAPERS[fam].label} | {cell('single_low')} | {cell('multi_low')} | "
                     f"{cell('multi_high')} | {summ[fam]['t_s']:.4f} |")
    fr = summ["f_ratio"]
    lines += ["", f"## Monte Carlo: {cfg['n_runs']} samples, m1, m2, J1, J2, mp each × U(1 − {p:g}, "
              f"1 + {p:g}), seed {cfg['seed']}", "",
              f"{mc['runs']} runs ({cfg['n_runs']} samples × (1 unshaped + {len(cfg['families'])} shaped)), "
              f"{mc['integrator']['method']} dt = {mc['integrator']['dt']:g} s, {mc['duration_s']:g} s each, "
              f"sampled at {mc['trace_rate_hz']:g} Hz and at each t_s, on {cfg['execution']}: "
              f"**{mc['wall_s']:.1f} s** (whole study {doc['wall_s']:.1f} s).", "",
              "The perturbed robots' mean-point frequencies relative to the nominal: low "
              f"{fmt(fr['low']['min'], 4)}–{fmt(fr['low']['max'], 4)}, high {fmt(fr['high']['min'], 4)}–"
              f"{fmt(fr['high']['max'], 4)}.", "",
              "| family | t_s [s] | PRE nominal [%] | PRE median / p90 / max [%] "
              "| PRV median / p90 / max [%] "
              "| residual vib. median / p90 / max [mm] | unshaped, same window, median / max [mm] "
              "| E at the end, max [mm] | failed |",
              "|---|---|---|---|---|---|---|---|---|"]
    for fam in cfg["families"]:
        s = summ[fam]
        def trip(d, sc=1.0, nd=3):
            return " / ".join(fmt(d[k], nd, sc) for k in ("median", "p90", "max"))
        rvu = s["rv_unshaped_m"]
        lines.append(f"| {SHAPERS[fam].label} | {s['t_s']:.4f} | {fmt(s['nominal']['pre_pct'], 4)} | "
                     f"{trip(s['pre_pct'])} | {trip(s['prv_pct'], 1.0, 2)} | {trip(s['rv_m'], 1e3, 4)} | "
                     f"{fmt(rvu['median'], 3, 1e3)} / {fmt(rvu['max'], 3, 1e3)} "
                     f"| {fmt(s['final_error_m']['max'], 3, 1e3)} | {s['failed']} |")
    lines += ["", "PRE = 100 E_shaped(t_s) / E_unshaped(t_s) with E the residual energy about the goal and "
              "t_s the shaper's last impulse, each sample against its own unshaped run; PRV = the same ratio "
              "of max_{t ≥ t_s} |p_E − p_goal|; residual vibration = that maximum for the shaped run. "
              "Failed: samples whose platform ended off the goal (outside the move's 2 % band, at rest) or "
              "in other modes; they are left out of the other columns.", ""]
    if ic["cases"]:
        lines += [f"Integrator check: {ic['fast']['method']} at {ic['fast']['dt']:g} s against "
                  f"{ic['reference']['method']} at {ic['reference']['dt']:g} s on {len(ic['cases'])} runs "
                  "(nominal and lightest-corner robot, unshaped and every shaper): max angle difference "
                  f"**{ic['max_angle_error_rad']:.2e} rad**, max PRE difference "
                  f"{ic['max_pre_difference_pp']:.2e} pp, max relative difference of the residual vibration "
                  f"{ic['max_rv_relative_difference']:.2e}.",
                  ""]
    return "\n".join(lines)


def _write_samples_csv(mc: dict, factors: np.ndarray, families, path: Path) -> None:
    cols = ["sample", *PERTURBED, "f_ratio_low", "f_ratio_high"]
    for f in families:
        cols += [f"{f}_pre_pct", f"{f}_prv_pct", f"{f}_rv_m", f"{f}_rv_unshaped_m", f"{f}_final_error_m",
                 f"{f}_outcome"]
    from bringup_scripts.files import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for i, (s, fac) in enumerate(zip(mc["samples"], factors)):
            row = [i, *[f"{v:.17g}" for v in fac], *[f"{v:.17g}" for v in s["f_ratio"]]]
            for f in families:
                m = s["families"][f]
                row += [m["pre_pct"], m["prv_pct"], f"{m['rv_m']:.17g}", f"{m['rv_unshaped_m']:.17g}",
                        f"{m['final_error_m']:.17g}", m["outcome"]]
            w.writerow(row)


def _write_text(path: Path, text: str) -> None:
    from bringup_scripts.files import write_text_atomic

    write_text_atomic(path, text)


def _check(families, move, n_runs, perturbation, workers):
    for f in families:
        if f not in SHAPERS:
            raise RobustnessError(f"family {f!r}: not one of {', '.join(SHAPERS)}")
    if move not in TRAJECTORIES:
        raise RobustnessError(f"move {move!r}: not one of {', '.join(TRAJECTORIES)}")
    if int(n_runs) != n_runs or not 1 <= n_runs <= 1_000_000:
        raise RobustnessError(f"n_runs = {n_runs!r}: expected an integer 1..1000000")
    if not (math.isfinite(perturbation) and 0 <= perturbation < 1):
        raise RobustnessError(f"perturbation = {perturbation!r}: expected 0 <= p < 1 (a fraction)")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise RobustnessError(f"workers = {workers!r}: expected an integer >= 1")


def run_robustness(robot: RobotDescription, out_dir, n_runs: int = 1000, seed: int = 0,
                   families=DEFAULT_FAMILIES, move: str = "B", perturbation: float = 0.1,
                   progress=None, workers: int | None = None, check_integrator: bool = True,
                   scheduler: str | None = None, chunk_size: int | None = None,
                   threads: int | None = None) -> dict:
    """The whole study: sensitivity curves, Monte Carlo, integrator check; writes out_dir.

    Parameters
    ----------
    robot : RobotDescription
        The nominal model (shapers are designed on it).
    out_dir : path
        Output folder (created).
    n_runs : int
        Monte Carlo samples; each is 1 + len(families) simulated runs.
    seed : int
        Seed of numpy ``default_rng`` for the factors.
    families : sequence of str
        Shaper families (keys of SHAPERS).
    move : str
        Trajectory A, B or C.
    perturbation : float
        Half-width p of the uniform factor 1 + U(-p, p) on m1, m2, J1, J2, mp.
    progress : callable(done, total), optional
        Called as Monte Carlo samples complete.
    workers : int or None
        Processes of the campaign engine's Dask LocalCluster; 1 runs in this process.
    scheduler : str, optional
        Address of an existing Dask scheduler to run the Monte Carlo on instead.
    threads : int or None
        Threads of this process to run the Monte Carlo on (no Dask); the default when neither
        workers nor scheduler is given: the usable CPUs.
    chunk_size : int, optional
        Samples per chunk (the results do not depend on it).
    check_integrator : bool
        Also run integrator_check (2 x 6 runs at the reference setting, a few tenths of a second).

    Returns
    -------
    dict
        The JSON document (``robustness.json``): config, design, sensitivity widths, summary,
        nominal metrics, integrator check, timing, file names; under the key ``samples`` (not
        written to the JSON; see the CSV) the per-sample metrics.
    """
    families = tuple(families)
    _check(families, move, n_runs, perturbation, workers)
    if threads is not None and (int(threads) != threads or threads < 1):
        raise RobustnessError(f"threads = {threads!r}: expected an integer >= 1")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    design = design_shapers(robot, move, families)
    factors = sample_factors(int(n_runs), float(perturbation), int(seed))
    settings, step_test = monte_carlo_settings(robot, design, move, float(perturbation))
    files = {"json": out_dir / "robustness.json", "markdown": out_dir / "robustness.md",
             "samples_csv": out_dir / "robustness_samples.csv",
             "sensitivity_png": out_dir / "sensitivity.png",
             "monte_carlo_png": out_dir / "robustness_mc.png"}
    # The Monte Carlo runs on its threads, workers or cluster while this thread computes the
    # sensitivity curves, their plot and the integrator check (they need only the design).
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1, thread_name_prefix="monte-carlo") as background:
        mc_future = background.submit(run_monte_carlo, robot, design, move, factors, settings, progress,
                                      workers, scheduler, chunk_size, threads)
        try:
            sens = sensitivity_study(design)
            _plot_sensitivity(sens, design, files["sensitivity_png"], move)
            corner = [np.full(len(PERTURBED), 1.0 - perturbation)] if perturbation > 0 else None
            ic = (integrator_check(robot, design, move, factors=corner, settings=settings)
                  if check_integrator else None)
        except BaseException:
            mc_future.cancel()
            raise
        mc = mc_future.result()
    summary = _summarise(mc, families)
    doc = {"preset": robot.name,
           "config": {"move": move, "n_runs": int(n_runs), "seed": int(seed), "families": list(families),
                      "perturbation": float(perturbation), "perturbed": list(PERTURBED),
                      "workers": workers, "threads": threads, "execution": mc["execution"],
                      "modes": "all", "design": "mean", "profile": "step"},
           "design": {"point": design["point"], "q_mid": design["q_mid"], "modes": design["modes"],
                      "shapers": {f: {"single": s["single"].to_dict(), "multi": s["multi"].to_dict()}
                                  for f, s in design["shapers"].items()}},
           "sensitivity": {"v_tol": sens["v_tol"],
                           "ratio_range": [float(sens["ratios"][0]), float(sens["ratios"][-1])],
                           "bands": sens["bands"], "widths": sens["widths"]},
           "monte_carlo": {**mc["scenario"], "runs": mc["runs"], "wall_s": mc["wall_s"],
                           "execution": mc["execution"], "startup_s": mc["startup_s"]},
           "summary": summary, "integrator_check": ic, "step_test": step_test}
    _plot_monte_carlo(mc, families, files["monte_carlo_png"],
                      f"Trajectory {move}: {n_runs} robots with m1, m2, J1, J2, mp × "
                      f"U(1 ± {perturbation:g}); multi-mode mean shapers of the nominal model")
    _write_samples_csv(mc, factors, families, files["samples_csv"])
    doc["wall_s"] = time.perf_counter() - t0
    doc["files"] = {k: str(v) for k, v in files.items()}
    if ic is None:
        doc["integrator_check"] = {"fast": {"method": settings.method, "dt": settings.dt}, "reference": {
            "method": REFERENCE.method, "dt": REFERENCE.dt}, "cases": [], "max_angle_error_rad": float("nan"),
            "max_pre_difference_pp": float("nan"), "max_rv_relative_difference": float("nan")}
    _write_text(files["markdown"], report_markdown(doc))
    _write_text(files["json"], json.dumps(finite_or_none(doc), indent=1, default=json_default))
    doc["samples"] = mc["samples"]
    doc["factors"] = factors
    return doc


def band_width_text(w: float, nd: int = 1) -> str:
    """A band width in % of omega_n; '∞' where the band has no upper edge."""
    return "∞" if not math.isfinite(w) else f"{100 * w:.{nd}f}"


def _edge_txt(r: float) -> str:
    return "∞" if not math.isfinite(r) else f"{r:.3f}"
