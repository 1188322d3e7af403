"""``pkm campaign run SPEC.yaml --out DIR`` and ``pkm campaign report DIR``: user-defined
campaigns (what to vary in a YAML spec) on the Dask campaign engine."""

from __future__ import annotations

import argparse
import json

from bringup_scripts.commands.common import add_budget_args, add_engine_args, check_budget, execution_from

NAME = "campaign"
HELP = "user-defined campaigns on Dask: run SPEC.yaml, report DIR"
PARSER = {"description": "Run a campaign of scenarios (robots, moves, designs, control timing drawn as a "
          "YAML spec says; docs/campaigns.md) on a Dask LocalCluster, an existing scheduler or in this "
          "process, streamed to a directory and resumable; report its distributions and worst cases."}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    r = sub.add_parser("run", help="run (or finish) the campaign of SPEC.yaml into --out DIR",
                       description="Draw and check every scenario of SPEC.yaml, then run them (the unshaped "
                       "step and every design) into DIR: one JSON-lines file per finished chunk and a "
                       "manifest. The same command after an interruption runs only what is missing.")
    r.add_argument("spec", metavar="SPEC.yaml", help="the campaign spec (docs/campaigns.md)")
    r.add_argument("--out", required=True, metavar="DIR", help="campaign directory (created; resumed if it "
                   "holds this campaign)")
    add_engine_args(r)
    add_budget_args(r)
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--json", action="store_true", help="print what was run as one JSON object")
    rep = sub.add_parser("report", help="distributions, worst cases and their pkm simulate commands",
                         description="PRE per design (p50/p95/p99/max, histogram, CDF, over the workspace) "
                         "and the worst runs, each with the pkm simulate command that reproduces it.")
    rep.add_argument("dir", metavar="DIR", help="a campaign directory (pkm campaign run --out)")
    rep.add_argument("--out", default=None, metavar="DIR", help="report folder (default DIR/report)")
    rep.add_argument("--worst", type=int, default=5, metavar="K",
                     help="worst runs listed per design (default 5)")
    rep.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    rep.add_argument("--json", action="store_true", help="print the report document as JSON")


def run(args: argparse.Namespace) -> int:
    return run_action(args) if args.action == "run" else report_action(args)


def run_action(args: argparse.Namespace) -> int:
    from bringup_scripts.studies.campaign_runs import estimate_steps, run_campaign
    from bringup_scripts.studies.campaign_spec import load_spec

    spec = load_spec(args.spec)
    execution = execution_from(args)
    check_budget(args, *estimate_steps(spec))
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=spec.scenarios, unit="scenario", desc=f"campaign {spec.name}", dynamic_ncols=True,
                   disable=None)

        def progress(done, total):
            bar.update(done - bar.n)
    res = run_campaign(spec, args.out, execution, progress if bar is not None else None)
    if bar is not None:
        bar.close()
    doc = {"campaign": spec.name, "dir": args.out, "scenarios": res.items, "rows": len(res.results),
           "run_now": res.computed, "skipped": res.skipped, "execution": res.execution, "wall_s": res.wall_s,
           "startup_s": res.startup_s, "chunk_size": res.chunk_size, "complete": res.manifest.get("complete")}
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"campaign {spec.name}: {res.computed} scenarios x {len(spec.designs)} designs run on "
              f"{res.execution} in {res.wall_s:.1f} s (+ {res.startup_s:.1f} s start-up), {res.skipped} "
              f"found finished; {len(res.results)} rows in {args.out}")
        print(f"next: pkm campaign report {args.out}")
    return 0


def report_action(args: argparse.Namespace) -> int:
    from bringup_scripts.studies.campaign_report import campaign_report, markdown

    if args.worst < 0:
        raise ValueError(f"--worst {args.worst}: expected a number of runs >= 0")
    doc = campaign_report(args.dir, args.out, worst=args.worst, plots=not args.no_plots)
    if args.json:
        print(json.dumps(doc))
        return 0
    print(markdown(doc).rstrip())
    print("wrote " + ", ".join(v if isinstance(v, str) else ", ".join(v) for v in doc["files"].values()))
    return 0
