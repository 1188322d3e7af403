"""pkm demo's 3-RRR move (offline: the same calls as the graph, which tests/test_graph_planar.py
checks against the offline runner): three runs, their table rows, recordings, reports, plot and
animation."""

from PIL import Image

from bringup_scripts import demo_runs as demo


def test_the_demo_runs_its_3rrr_move_unshaped_mean_and_refined(tmp_path):
    out = demo.run_demo(tmp_path / "demo", offline=True, moves=("3RRR",), duration=1.5)
    rows = out["rows"]
    assert [r["kind"] for r in rows] == ["unshaped", "mean", "shaped"]
    assert {r["robot"] for r in rows} == {"3rrr"} and all(len(r["overshoot_pct"]) == 3 for r in rows)
    mean, refined = rows[1]["pre_pct"], rows[2]["pre_pct"]
    assert refined < 0.1 < mean < 1.0, (mean, refined)        # the refined design ends at rest
    assert all(r["outcome"] == "ok" for r in rows[1:])
    d = tmp_path / "demo"
    for name in ("summary.md", "summary.json", "demo_3RRR.png", "demo_3RRR.gif"):
        assert (d / name).stat().st_size > 0, name
    w, h = Image.open(d / "demo_3RRR.gif").size
    assert w > 2 * h                                                   # three panels side by side
    recordings = sorted(p.name for p in (d / "recordings").iterdir())
    assert recordings == ["3RRR_mean", "3RRR_shaped", "3RRR_unshaped"]
    assert (d / "reports" / "3RRR_shaped").is_dir()
    assert "| 3RRR | zv/all/refined |" in (d / "summary.md").read_text()
