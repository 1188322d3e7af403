"""The campaign engine and `pkm campaign`: same rows whatever runs them, resumable, checked specs.

A small campaign (20 scenarios x 2 designs, random moves, drawn inertias and payload) runs in
this process, on a LocalCluster of 2 workers, on a real scheduler with two workers started
here as processes, and killed half-way then restarted: every time the same rows, bit for bit
(the timings aside). The report's worst case is re-run with its `pkm simulate` command.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bringup_scripts import cli
from bringup_scripts.studies import engine
from bringup_scripts.studies.campaign_report import campaign_report
from bringup_scripts.studies.campaign_runs import run_campaign
from bringup_scripts.studies.campaign_spec import SpecError, expand, load_spec, parse_spec

SPEC = """\
name: test
seed: 7
scenarios: 20
parameters:
  robot.J1: {uniform: [-0.2, 0.2], relative: true}
  robot.J2: {uniform: [-0.2, 0.2], relative: true}
  robot.mp: {uniform: [0.3, 0.8]}
moves:
  random: {distance: [0.05, 0.25], margins: {parallel_sin: 0.2, serial_sin: 0.1, jacobian_ratio: 0.1}}
designs: [zv/all/mean, zv/all/refined]
timing: {duration: 2.0}
"""
BIN = Path(sys.executable).parent


def _strip(rows):
    """Rows without their timings (wall times and worker names are the only fields that vary)."""
    return [{k: v for k, v in r.items() if k != "timing"} for r in rows]


def _wait(cond, timeout: float, what: str, step: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "campaign.yaml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def reference(spec_file, tmp_path_factory):
    """The campaign in this process (no Dask), chunks of 3: the rows every other run must give."""
    out = tmp_path_factory.mktemp("ref") / "run"
    res = run_campaign(load_spec(spec_file), out, engine.Execution(workers=1, chunk_size=3))
    assert res.computed == 20 and res.skipped == 0 and len(res.results) == 40
    return out, res.results


# ----------------------------------------------------------------------------- seeds and draws
def test_item_rng_is_the_spawned_child_of_the_seed_sequence():
    children = np.random.SeedSequence(7).spawn(30)
    for i in (0, 1, 17, 29):
        a = engine.item_rng(7, i).uniform(size=5)
        b = np.random.default_rng(children[i]).uniform(size=5)
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(engine.item_rng(7, 1).uniform(size=5), engine.item_rng(7, 2).uniform(size=5))


def test_scenarios_follow_the_spec_and_do_not_depend_on_what_else_is_drawn(spec_file):
    from pkm_plant.kinematics import inverse_kinematics_many
    from pkm_plant.singularity import measures_many
    from bringup_scripts.studies.campaign_runs import plant_of

    spec = load_spec(spec_file)
    scs = expand(spec)
    assert [s["scenario"] for s in scs] == list(range(20))
    assert expand(spec, 13, 16) == scs[13:16]            # scenario i is the same drawn alone
    nom = spec.nominal
    for s in scs:
        p = s["params"]
        assert 0.8 * nom.J1 <= p["robot.J1"] <= 1.2 * nom.J1 and 0.8 * nom.J2 <= p["robot.J2"] <= 1.2 * nom.J2
        assert 0.3 <= p["robot.mp"] <= 0.8
        d = np.hypot(*np.subtract(s["goal"], s["start"]))
        assert 0.05 <= d <= 0.25
        robot = plant_of(nom, p)
        line = np.asarray(s["start"]) + np.linspace(0, 1, 201)[:, None] * np.subtract(s["goal"], s["start"])
        q, ok = inverse_kinematics_many(robot, line)
        m = measures_many(robot, q)
        assert ok.all() and m["parallel_sin"].min() > 0.19 and m["jacobian_ratio"].min() > 0.09
        assert len(set(np.sign(np.sin(q[:, 1] - q[:, 3])))) == 1       # one assembly mode
    # the draws spread over their ranges and over the workspace
    mp = [s["params"]["robot.mp"] for s in scs]
    assert max(mp) - min(mp) > 0.2
    assert np.ptp([s["start"][0] for s in scs]) > 0.3


# ----------------------------------------------------------------------------- same rows everywhere
@pytest.mark.slow   # make test: the scheduler and two workers started as processes
def test_local_cluster_of_two_workers_gives_the_rows_of_the_in_process_run(spec_file, reference, tmp_path):
    ref_dir, ref_rows = reference
    seen = []
    res = run_campaign(load_spec(spec_file), tmp_path / "run", engine.Execution(workers=2, chunk_size=4),
                       progress=lambda done, total: seen.append((done, total)))
    assert res.execution == "Dask LocalCluster of 2 processes"
    assert _strip(res.results) == _strip(ref_rows)
    assert len({r["timing"]["worker"] for r in res.results}) == 2       # both workers ran some
    assert seen[0] == (0, 20) and seen[-1] == (20, 20)
    # the physics is not a stub: the shaped runs leave little energy, refined less than mean ZV
    pre = {d: np.median([r["pre_pct"] for r in ref_rows if r["design"] == d])
           for d in ("zv/all/mean", "zv/all/refined")}
    assert 0 < pre["zv/all/refined"] < pre["zv/all/mean"] < 50


def test_a_scheduler_and_two_workers_started_as_processes_give_the_same_rows(spec_file, reference, tmp_path):
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1, started and stopped here."""
    _, ref_rows = reference
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    procs = []
    try:
        quiet = {"env": env, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        procs.append(subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                                       "--port", str(port), "--no-dashboard"], **quiet))
        for k in range(2):
            procs.append(subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1",
                                           "--no-nanny", "--no-dashboard", "--name", f"w{k}",
                                           "--death-timeout", "60"], **quiet))
        from dask.distributed import Client

        def two_workers():
            with contextlib.suppress(OSError, TimeoutError):
                with Client(address, timeout=2) as c:
                    return len(c.scheduler_info()["workers"]) == 2
            return False

        _wait(two_workers, 60, "the scheduler and its two workers", step=0.5)
        res = run_campaign(load_spec(spec_file), tmp_path / "run", engine.Execution(scheduler=address))
        assert res.execution == f"Dask scheduler {address}"
        assert _strip(res.results) == _strip(ref_rows)
        workers = {r["timing"]["worker"].split(":")[1] for r in res.results}
        assert workers <= {str(p.pid) for p in procs[1:]} and len(workers) == 2
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)


def test_a_campaign_killed_half_way_and_restarted_has_every_row_once(spec_file, reference, tmp_path):
    _, ref_rows = reference
    out = tmp_path / "run"
    cmd = [str(BIN / "pkm"), "campaign", "run", str(spec_file), "--out", str(out), "--workers", "1",
           "--chunk-size", "1", "--no-progress"]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait(lambda: len(list((out / "chunks").glob("chunk_*.jsonl"))) >= 3 or p.poll() is not None, 120,
              "three finished chunks", step=0.01)
        p.send_signal(signal.SIGKILL)
    finally:
        p.kill()
        p.wait(timeout=10)
    assert p.returncode == -signal.SIGKILL, p.stderr.read().decode()
    done = len(list((out / "chunks").glob("chunk_*.jsonl")))
    assert 3 <= done < 20, done                                   # killed half-way
    assert not json.loads((out / "campaign.json").read_text())["complete"]
    res = run_campaign(load_spec(spec_file), out, engine.Execution(workers=1))
    assert res.skipped == done and res.computed == 20 - done
    rows = engine.read_rows(out)
    keys = [(r["scenario"], r["design"]) for r in rows]
    assert len(keys) == len(set(keys)) == 40                      # every row exactly once
    assert _strip(rows) == _strip(ref_rows)
    again = run_campaign(load_spec(spec_file), out, engine.Execution(workers=1))
    assert again.computed == 0 and len(again.results) == 40 and again.manifest["complete"]


def test_a_directory_of_another_campaign_is_refused(spec_file, reference, tmp_path):
    ref_dir, _ = reference
    other = tmp_path / "other.yaml"
    other.write_text(SPEC.replace("seed: 7", "seed: 8"))
    with pytest.raises(engine.EngineError, match="holds another campaign"):
        run_campaign(load_spec(other), ref_dir, engine.Execution(workers=1))
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(engine.EngineError, match="not empty and not a campaign directory"):
        run_campaign(load_spec(other), tmp_path / "busy", engine.Execution(workers=1))
    assert sorted(os.listdir(tmp_path / "busy")) == ["notes.txt"]


# ----------------------------------------------------------------------------- the report
def test_report_lists_the_worst_runs_with_a_pkm_simulate_command_that_reproduces_them(reference, tmp_path,
                                                                                        capsys):
    ref_dir, ref_rows = reference
    doc = campaign_report(ref_dir, tmp_path / "report", worst=2)
    assert doc["complete"] and doc["rows"] == doc["expected_rows"] == 40
    for label in ("zv/all/mean", "zv/all/refined"):
        s = doc["designs"][label]
        pre = [r["pre_pct"] for r in ref_rows if r["design"] == label]
        assert s["pre_pct"]["max"] == max(pre) and s["pre_pct"]["p50"] == float(np.percentile(pre, 50))
        assert [c["pre_pct"] for c in s["worst"]] == sorted(pre, reverse=True)[:2]
    for f in ("rows.csv", "report.md", "report.json", "pre_distribution.png", "pre_workspace.png"):
        assert (tmp_path / "report" / f).stat().st_size > 0
    worst = doc["designs"]["zv/all/refined"]["worst"][0]
    argv = shlex.split(worst["command"])
    assert argv[:2] == ["pkm", "simulate"] and "--plant-params" in argv
    capsys.readouterr()
    assert cli.main(argv[1:] + ["--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert sim["metrics"]["pre_pct"] == worst["pre_pct"]          # bit for bit


# ----------------------------------------------------------------------------- malformed specs
@pytest.mark.parametrize("change, named", [
    (("designs: [zv/all/mean, zv/all/refined]", "desings: [zv/all/mean]"), "desings: unknown key"),
    (("robot.mp: {uniform: [0.3, 0.8]}", "robot.mq: {uniform: [0.3, 0.8]}"),
     "parameters.robot.mq: unknown robot parameter"),
    (("robot.mp: {uniform: [0.3, 0.8]}", "robot.mp: {uniform: [0.8, 0.3]}"),
     "parameters.robot.mp.uniform = [0.8, 0.3]: empty range"),
    (("robot.mp: {uniform: [0.3, 0.8]}", "robot.mp: {choice: []}"),
     "parameters.robot.mp.choice = []: empty choice"),
    (("robot.mp: {uniform: [0.3, 0.8]}", "robot.mp: {uniform: [-0.5, 0.8]}"),
     "draws robot.mp = -"),
    (("random: {distance: [0.05, 0.25], margins: {parallel_sin: 0.2, serial_sin: 0.1, jacobian_ratio: 0.1}}",
      "choice: [A, {start: [0.5, 0.5], goal: [2.5, 0.5]}]"),
     "moves.choice[1] = line1: goal: point (2.5, 0.5) is out of reach of chain 1"),
    (("random: {distance: [0.05, 0.25], margins: {parallel_sin: 0.2, serial_sin: 0.1, jacobian_ratio: 0.1}}",
      "choice: [D]"), "moves.choice[0] = 'D': not a named move"),
    (("random: {distance: [0.05, 0.25], margins: {parallel_sin: 0.2, serial_sin: 0.1, jacobian_ratio: 0.1}}",
      "random: {distance: [0.3, 0.05]}"), "moves.random.distance = [0.3, 0.05]: empty range"),
    (("random: {distance: [0.05, 0.25], margins: {parallel_sin: 0.2, serial_sin: 0.1, jacobian_ratio: 0.1}}",
      "random: {distance: [0.05, 0.25], margins: {parallel_sin: 0.01}}"),
     "moves.random.margins.parallel_sin = 0.01: below the robot's limits.min_parallel_sin"),
    (("timing: {duration: 2.0}", "timing: {duration: 2.0, rate: 10}"), "timing.rate: unknown key"),
    (("designs: [zv/all/mean, zv/all/refined]", "designs: [zv/all/average]"),
     "designs[0]: design = 'average'"),
])
def test_a_malformed_spec_is_refused_in_one_line_naming_the_key_before_any_work(tmp_path, capsys, change,
                                                                                named):
    old, new = change
    assert old in SPEC
    p = tmp_path / "bad.yaml"
    p.write_text(SPEC.replace(old, new))
    out = tmp_path / "out"
    assert cli.main(["campaign", "run", str(p), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("pkm campaign: error: "), err
    assert named in err, err
    assert not out.exists()                                        # nothing was started


def test_named_moves_pair_keys_and_choices_draw_as_specified():
    spec = parse_spec({"scenarios": 30, "seed": 1, "moves": {"choice": ["A", "B", {"start": [0.5, 0.5],
                                                                                    "goal": [0.55, 0.62]}]},
                       "parameters": {"control.kp": {"choice": [40, 60]}, "robot.m1": {"value": 0.2},
                                      "robot.J1": {"normal": [0.0, 0.05], "relative": True}},
                       "designs": ["zvd/low/initial"],
                       "timing": {"control_rate": {"choice": ["continuous", 1000]}}})
    scs = expand(spec)
    assert {s["move"] for s in scs} == {"A", "B", "line2"}
    assert {tuple(s["params"]["control.kp"]) for s in scs} == {(40.0, 40.0), (60.0, 60.0)}
    assert all(s["params"]["robot.m1"] == 0.2 for s in scs)
    j1 = np.array([s["params"]["robot.J1"] for s in scs]) / spec.nominal.J1 - 1
    assert 0.01 < np.std(j1) < 0.1
    assert {s["control_rate"] for s in scs} == {None, 1000.0}
    with pytest.raises(SpecError, match=r"designs\[0\]: none is the unshaped step"):
        parse_spec({"scenarios": 1, "moves": {"choice": ["A"]}, "designs": ["none/all/mean"]})


def test_list_keys_draw_once_for_all_entries_or_once_per_entry():
    """robot.friction_* are four numbers: `independent: true` draws each joint's own value."""
    spec = parse_spec({"scenarios": 40, "seed": 3, "moves": {"choice": ["B"]}, "designs": ["zv/all/mean"],
                       "parameters": {"robot.friction_viscous": {"uniform": [0.0, 0.05], "independent": True},
                                      "robot.friction_coulomb": {"uniform": [0.0, 0.05]},
                                      "control.kd": {"choice": [[1.0, 2.0]]}}})
    scs = expand(spec)
    fv = np.array([s["params"]["robot.friction_viscous"] for s in scs])
    fc = np.array([s["params"]["robot.friction_coulomb"] for s in scs])
    assert fv.shape == fc.shape == (40, 4)
    assert np.all((fv >= 0) & (fv <= 0.05)) and np.all(np.ptp(fv, axis=1) > 0)   # each joint its own
    assert np.all(np.ptp(fc, axis=1) == 0) and np.ptp(fc[:, 0]) > 0.01           # one draw for all four
    assert all(s["params"]["control.kd"] == [1.0, 2.0] for s in scs)
    with pytest.raises(SpecError, match=r"parameters\.robot\.mp\.independent"):
        parse_spec({"scenarios": 1, "moves": {"choice": ["A"]}, "designs": ["zv/all/mean"],
                    "parameters": {"robot.mp": {"uniform": [0.3, 0.8], "independent": True}}})
    with pytest.raises(SpecError, match=r"choice\[0\] = \[0\.1, 0\.2\]: expected a number or a list of 4"):
        parse_spec({"scenarios": 1, "moves": {"choice": ["A"]}, "designs": ["zv/all/mean"],
                    "parameters": {"robot.friction_viscous": {"choice": [[0.1, 0.2]]}}})
