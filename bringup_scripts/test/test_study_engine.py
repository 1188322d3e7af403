"""The studies on the campaign engine: the same results in this process, in other chunks and on a
LocalCluster; `pkm study ... --scheduler` reaches the engine."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bringup_scripts import cli
from bringup_scripts.studies import refine
from bringup_scripts.studies import workspace as studies
from bringup_scripts.studies import table
from bringup_scripts.studies import vs_trajectory
from bringup_scripts.studies.robustness import FAST
from bringup_scripts.studies.engine import Execution, map_items
from pkm_msgs_py.robot import load_preset


@pytest.fixture(scope="module")
def robot():
    return load_preset("paper")


def _square(context, items):
    return [context * x * x for x in items]


def test_engine_results_come_back_in_item_order_whatever_the_chunks():
    items = list(range(23))
    want = [3 * x * x for x in items]
    seen = []
    for k in (1, 4, 23, 100):
        res = map_items(_square, items, 3, Execution(workers=1, chunk_size=k),
                        progress=lambda d, t: seen.append((d, t)))
        assert res.results == want and res.chunks == -(-23 // k) and res.computed == 23
    assert seen[0] == (0, 23) and seen[-1] == (23, 23)
    assert map_items(_square, [], 3, Execution(workers=2)).results == []     # no cluster for nothing


def _slow_square(context, items):
    import time

    time.sleep(0.01 * (len(items) % 3))          # chunks finish out of order
    return [context * x * x for x in items]


def _fails_on_seven(context, items):
    if 7 in items:
        raise ArithmeticError("item 7")
    return list(items)


def test_engine_on_threads_of_this_process_gives_the_same_results_in_order():
    items = list(range(29))
    seen = []
    res = map_items(_slow_square, items, 3, Execution(threads=3, chunk_size=4),
                    progress=lambda d, t: seen.append((d, t)))
    assert res.results == [3 * x * x for x in items] and res.chunks == 8
    assert res.execution == "this process, 3 threads (no Dask)" and res.startup_s == 0.0
    assert seen[0] == (0, 29) and seen[-1] == (29, 29) and [d for d, _ in seen] == sorted(d for d, _ in seen)
    # workers or a scheduler win over threads; one thread is the plain in-process loop
    assert Execution(workers=2, threads=3).resolved().threads is None
    assert Execution(threads=1).describe() == "this process (no Dask)"
    with pytest.raises(ArithmeticError, match="item 7"):
        map_items(_fails_on_seven, items, None, Execution(threads=2, chunk_size=2))
    with pytest.raises(ValueError, match="threads = 0"):
        Execution(threads=0)


def test_or_threads_fills_in_threads_only_where_nothing_says_where_to_run(monkeypatch):
    from bringup_scripts.cpus import usable_cpus

    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    assert Execution(chunk_size=7).or_threads() == Execution(None, None, 7, usable_cpus())
    for ex in (Execution(workers=2), Execution(scheduler="tcp://127.0.0.1:1"), Execution(threads=3)):
        assert ex.or_threads() == ex
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:2")
    assert Execution().or_threads() == Execution()


def test_robustness_runs_on_threads_by_default_and_the_cli_names_conflicts(monkeypatch, capsys):
    from bringup_scripts.studies import robustness
    from bringup_scripts.cpus import usable_cpus

    seen = {}

    def fake(robot, out, **kw):
        seen.update(kw)
        raise RuntimeError("stop here")

    monkeypatch.setattr(robustness, "run_robustness", fake)
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    assert cli.main(["study", "robustness", "--runs", "3"]) == 2
    assert seen["threads"] == usable_cpus() and seen["workers"] is None and seen["scheduler"] is None
    seen.clear()
    assert cli.main(["study", "robustness", "--runs", "3", "--workers", "1"]) == 2
    assert seen["threads"] is None and seen["workers"] == 1
    capsys.readouterr()
    assert cli.main(["study", "robustness", "--threads", "2", "--workers", "1"]) == 2
    assert "--threads 2 and --workers 1: give one" in capsys.readouterr().err
    assert cli.main(["study", "robustness", "--threads", "0"]) == 2
    assert "--threads 0: expected a number of threads >= 1" in capsys.readouterr().err
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:2")
    seen.clear()
    assert cli.main(["study", "robustness", "--runs", "3"]) == 2     # the variable's cluster, not threads
    assert seen["threads"] is None and seen["workers"] is None


@pytest.mark.slow   # make test: the table on a local cluster
def test_table_designs_are_made_once_on_the_workers_and_sent_with_the_jobs(robot, monkeypatch):
    """On a cluster the table's first stage designs each (move, family) group on a worker; the
    designs come back and go out with the jobs, which then solve none of them again."""
    from bringup_scripts.studies.engine import Session
    from pkm_shaper import shapers
    from pkm_shaper.planning import ShaperConfig

    configs = [ShaperConfig(f, "all", d) for f in ("si", "ei2", "zv") for d in ("initial", "mean")]
    shapers._si_normalised.cache_clear()
    shapers._ei_normalised.cache_clear()
    with Session(Execution(workers=2)) as session:
        durations, context = table._all_durations(robot, ("B",), configs, session)
    assert shapers._si_normalised.entries() and shapers._ei_normalised.entries()   # from the workers
    want = table._durations(robot, "B", configs)
    assert durations["B"] == want and all(d > 0 for d in want)
    shapers._si_normalised.cache_clear()
    shapers._ei_normalised.cache_clear()

    def no_solver(*a, **k):
        raise AssertionError("a design was solved again")

    monkeypatch.setattr(shapers, "_si_lp", no_solver)
    monkeypatch.setattr("scipy.optimize.root", no_solver)
    jobs = [(robot, FAST, "B", c, 4.0, max(want)) for c in configs]
    rows = table._table_chunk(context, jobs)
    assert all("error" not in r for r in rows)
    assert [r["delay_s"] for r in rows] == pytest.approx(want, abs=1e-12)


def test_table_on_a_local_cluster_gives_the_rows_of_the_in_process_run(robot, tmp_path):
    """...and the same response plot: drawn by a second process beside the in-process table,
    by this process while the cluster runs the table."""
    kw = {"moves": ("B",), "families": ("zv",), "designs": ("initial", "mean"), "plots": True,
          "quiet": True}
    one = table.run_table(robot, tmp_path / "one", workers=1, **kw)
    two = table.run_table(robot, tmp_path / "two", workers=2, chunk_size=3, **kw)
    assert two["execution"] == "Dask LocalCluster of 2 processes"
    png = [(tmp_path / d / "response_B.png").read_bytes() for d in ("one", "two")]
    assert png[0][:8] == b"\x89PNG\r\n\x1a\n" and len(png[0]) > 20_000 and png[0] == png[1]
    assert one["plots"] == [str(tmp_path / "one" / "response_B.png")]

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert strip(one["rows"]) == strip(two["rows"]) and len(one["rows"]) == one["runs"]
    mean_zv = next(r for r in one["rows"] if (r["family"], r["modes"], r["design"]) == ("zv", "all", "mean"))
    assert 0 < mean_zv["pre_pct"] < 5                                # README: 0.50 % on B (ode3 1e-4)


def test_map_and_geometry_do_not_depend_on_where_they_run(robot, tmp_path):
    a = studies.run_map(robot, tmp_path / "a", 24)
    b = studies.run_map(robot, tmp_path / "b", 24, execution=Execution(workers=1, chunk_size=5))
    za, zb = np.load(tmp_path / "a" / "map.npz"), np.load(tmp_path / "b" / "map.npz")
    for k in za.files:
        np.testing.assert_array_equal(za[k], zb[k])
    assert a["lines"] == b["lines"]
    # the preset's B stays in one assembly mode, well conditioned (README: sigma ratio >= 0.10)
    assert a["lines"]["B"]["assembly_mode_constant"] and a["lines"]["B"]["min_jacobian_ratio"] > 0.1
    g1 = studies.run_geometry(robot, tmp_path / "g1", 7)
    g2 = studies.run_geometry(robot, tmp_path / "g2", 7, execution=Execution(workers=2, chunk_size=3))
    assert g1["best_per_mode"] == g2["best_per_mode"] and g1["preset"] == g2["preset"]


@pytest.mark.slow   # make test: the table on a local cluster
def test_vs_trajectory_and_the_refined_monte_carlo_in_other_chunks_give_the_same_numbers(robot, tmp_path):
    a = vs_trajectory.run_vs_trajectory(robot, tmp_path / "a", ("A", "B"), settings=FAST, duration=3.0)
    b = vs_trajectory.run_vs_trajectory(robot, tmp_path / "b", ("A", "B"), settings=FAST, duration=3.0,
                                        execution=Execution(workers=1, chunk_size=2))
    assert a["moves"] == b["moves"] and sorted(a["files"]["png"]) == ["A", "B"]
    r1 = refine.refined_monte_carlo(robot, "B", 6, seed=2, perturbation=0.1)
    r2 = refine.refined_monte_carlo(robot, "B", 6, seed=2, perturbation=0.1,
                                    execution=Execution(workers=1, chunk_size=4))
    r1.pop("refinement"), r2.pop("refinement")          # the design's wall time differs, nothing else
    assert r1 == r2
    assert r1["refined"]["median_pre_pct"] < r1["mean_zv"]["median_pre_pct"]


def test_study_commands_take_the_engine_options(monkeypatch, capsys, tmp_path):
    seen = {}

    def fake(robot, out, *a, **kw):
        seen.update(kw)
        raise RuntimeError("stop here")

    monkeypatch.setattr(table, "run_table", fake)
    assert cli.main(["study", "table", "--scheduler", "tcp://127.0.0.1:1", "--chunk-size", "5"]) == 2
    assert seen["scheduler"] == "tcp://127.0.0.1:1" and seen["chunk_size"] == 5 and seen["workers"] is None
    capsys.readouterr()
    assert cli.main(["study", "table", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"]) == 2
    assert "--scheduler tcp://127.0.0.1:1 and --workers 2: give one" in capsys.readouterr().err
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:2")
    seen.clear()
    assert cli.main(["study", "table"]) == 2
    assert seen["workers"] is None and seen["scheduler"] is None        # the engine reads the variable
    assert Execution(seen["workers"], seen["scheduler"]).resolved().scheduler == "tcp://127.0.0.1:2"
    assert Execution(1).resolved().scheduler is None                    # --workers 1 stays in-process
    assert cli.main(["study", "map", "--grid", "12", "--out", str(tmp_path / "m"), "--workers", "1",
                     "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["grid"] == 12


@pytest.mark.slow   # make test: the table on a local cluster
def test_si_rows_of_pkm_study_table_are_the_same_in_process_and_on_a_local_cluster(tmp_path):
    """The SI design's solves round with the BLAS's thread count: `pkm` runs one BLAS thread, as
    Dask's workers do, so --workers 1 and a LocalCluster give the same rows to the last bit (a
    multi-threaded BLAS in the driver differed in the 9th digit)."""
    import csv
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    pkm = str(Path(sys.executable).parent / "pkm")
    rows = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}"
        subprocess.run([pkm, "study", "table", "--moves", "A", "--families", "si", "--no-plots",
                        "--out", str(out), "--workers", workers], env=env, check=True, capture_output=True,
                       timeout=240)
        with open(out / "table.csv") as f:
            rows.append([{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)])
    assert len(rows[0]) >= 8 and rows[0] == rows[1]


def _worker_pid() -> int:
    import os

    return os.getpid()


def _pids(context, items):
    import os

    return [(os.getpid(), context + x) for x in items]


_WARMED = []


def _warm() -> None:
    _WARMED.append(1)          # in the worker's copy of this module


def _warmed(context, items):
    return [len(_WARMED) for _ in items]


@pytest.mark.slow   # make test: the table on a local cluster
def test_a_session_starts_the_cluster_once_for_several_maps_and_warms_each_worker(monkeypatch):
    from bringup_scripts.studies import engine
    from bringup_scripts.studies.engine import Session

    with Session(Execution(workers=2), warm=_warm) as session:
        pids = set(session.client().run(_worker_pid).values())
        first = map_items(_pids, list(range(12)), 10, Execution(chunk_size=2), session=session)
        second = map_items(_warmed, list(range(6)), None, session=session)
        assert [r[1] for r in first.results] == list(range(10, 22))
        assert {r[0] for r in first.results} <= pids and len(pids) == 2     # the session's workers
        assert first.execution == second.execution == "Dask LocalCluster of 2 processes"
        assert first.chunks == 6
        assert second.results == [1] * 6                     # warm ran once on each worker
    assert not _WARMED                                       # ...and not here
    with pytest.raises(ValueError, match="no Dask client"):
        Session(Execution(workers=1)).client()
    # a failed start-up is raised where the client is needed, and closing is still clean
    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 1.0)
    bad = Session(Execution(scheduler="tcp://127.0.0.1:9"))
    with pytest.raises(Exception, match="cannot connect"):
        map_items(_pids, [1], 0, session=bad)
    bad.close()
