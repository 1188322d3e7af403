"""The campaign engine's overhead per run: Dask against the plain in-process loop on the same runs.

One invocation, one set of scenarios (random moves, drawn inertias and payload, mean ZV; each
scenario is the unshaped step and one shaped run, 3 s simulated, RK4 at 1 ms):

* **loop**: ``for sc in scenarios: scenario_rows(ctx, sc)`` in this process, no engine;
* **engine, in process**: ``map_items(..., Execution(workers=1), out_dir=...)``: chunks, rows
  streamed to JSON-lines files, the manifest;
* **engine, Dask, 1 worker**: the same on a LocalCluster of one worker process (started
  beforehand and warmed up: its start-up and the worker's first imports are reported apart,
  they are paid once per campaign, not per run); the overhead column is this against the
  loop, which does the same work in one process;
* **engine, Dask, N workers**: all the CPUs, for the speed-up.

Rounds alternate loop / in-process / Dask and the median of the rounds is quoted, as wall
time and as CPU time (this process, which also holds the LocalCluster's scheduler and
nannies, plus every worker process: ``time.process_time`` read on each through
``Client.run``). The engine's overhead is that CPU time less the CPU time of the task's own
thread inside the chunks (``time.thread_time`` around each chunk's task), per run and as a
fraction of the task's: on a shared machine, where wall times swing by tens of per cent
from one round to the next, this is the robust figure. The rows of every variant are
checked to be identical. Prints a Markdown table (docs/performance.md).

    .venv/bin/python bench/bench_campaign.py [--scenarios N] [--rounds R] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

SPEC = {
    "name": "bench", "seed": 5, "scenarios": 0,
    "parameters": {"robot.J1": {"uniform": [-0.2, 0.2], "relative": True},
                   "robot.J2": {"uniform": [-0.2, 0.2], "relative": True},
                   "robot.mp": {"uniform": [0.3, 0.8]}},
    "moves": {"random": {"distance": [0.05, 0.3],
                         "margins": {"parallel_sin": 0.2, "serial_sin": 0.1, "jacobian_ratio": 0.1}}},
    "designs": ["zv/all/mean"],
    "timing": {"duration": 3.0},
}


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("timing", "item")} for r in rows]


def main() -> int:
    import warnings

    from dask.distributed import Client

    from bringup_scripts.studies.engine import Execution, local_cluster, map_items, read_rows
    from bringup_scripts.studies.campaign_runs import context_of, run_scenarios, scenario_rows
    from bringup_scripts.studies.campaign_spec import expand, parse_spec
    from pkm_msgs_py.json_values import finite_or_none

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=300, help="scenarios per variant (default 300)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    ap.add_argument("--chunk-size", type=int, default=None, help="scenarios per chunk (default the engine's)")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    a = ap.parse_args()
    warnings.filterwarnings("ignore", category=UserWarning, module="distributed")
    logging.getLogger("distributed").setLevel(logging.ERROR)
    spec = parse_spec({**SPEC, "scenarios": a.scenarios})
    scenarios = expand(spec)
    ctx = context_of(spec)
    cpus = len(os.sched_getaffinity(0))
    load0 = os.getloadavg()[0]
    scenario_rows(ctx, scenarios[0])                  # compile / load the kernels here first

    times: dict[str, list[float]] = {"loop": [], "engine, in process": [], "engine, Dask, 1 worker": [],
                                     f"engine, Dask, {cpus} workers": []}
    cpu: dict[str, list[float]] = {k: [] for k in times}
    task_cpu: dict[str, list[float]] = {k: [] for k in times}
    startup: dict[str, float] = {}
    reference = None
    with tempfile.TemporaryDirectory() as tmp:
        clusters = {}
        for n in (1, cpus):
            t0 = time.perf_counter()
            cl = local_cluster(n)               # the engine's own LocalCluster settings
            t1 = time.perf_counter()
            # warm-up: the workers import the packages and load the kernels once
            map_items(run_scenarios, scenarios[:2 * n], ctx, Execution(scheduler=cl.scheduler_address,
                                                                       chunk_size=1))
            startup[f"{n} worker{'s' if n > 1 else ''}"] = (t1 - t0, time.perf_counter() - t1)
            clusters[n] = cl
        probes = {n: Client(cl) for n, cl in clusters.items()}

        def cpu_now(n=None):
            """CPU seconds of this process (+ the workers of cluster n)."""
            own = time.process_time()
            return own + (sum(probes[n].run(time.process_time).values()) if n else 0.0)
        try:
            for k in range(a.rounds):
                c0, t0, th0 = cpu_now(), time.perf_counter(), time.thread_time()
                rows = [r for sc in scenarios for r in scenario_rows(ctx, sc)]
                times["loop"].append(time.perf_counter() - t0)
                task_cpu["loop"].append(time.thread_time() - th0)
                cpu["loop"].append(cpu_now() - c0)
                reference = _strip(json.loads(json.dumps(finite_or_none(rows))))
                ch = a.chunk_size
                variants = (("engine, in process", Execution(workers=1, chunk_size=ch)),
                            ("engine, Dask, 1 worker", Execution(scheduler=clusters[1].scheduler_address,
                                                                 chunk_size=ch)),
                            (f"engine, Dask, {cpus} workers",
                             Execution(scheduler=clusters[cpus].scheduler_address, chunk_size=ch)))
                for (name, ex), n in zip(variants, (None, 1, cpus)):
                    out = Path(tmp) / f"{name.replace(' ', '_').replace(',', '')}_{k}"
                    c0, t0 = cpu_now(n), time.perf_counter()
                    res = map_items(run_scenarios, scenarios, ctx, ex, out_dir=out, fingerprint=f"bench{k}")
                    total = time.perf_counter() - t0
                    times[name].append(total)
                    cpu[name].append(cpu_now(n) - c0)
                    task_cpu[name].append(res.task_cpu_s)
                    got = _strip(read_rows(out))
                    if got != reference:
                        print(f"rows of {name} differ from the loop's", file=sys.stderr)
                        return 1
                    if k == 0:
                        print(f"  {name}: {res.chunks} chunks of {res.chunk_size}, connect "
                              f"{res.startup_s:.2f} s", file=sys.stderr)
        finally:
            for c in probes.values():
                c.close()
            for cl in clusters.values():
                cl.close()
    med = {k: statistics.median(v) for k, v in times.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    # the engine's own CPU per round: all processes less the task's thread
    extra = {k: statistics.median([c - t for c, t in zip(cpu[k], task_cpu[k])]) for k in cpu}
    frac = {k: statistics.median([(c - t) / t for c, t in zip(cpu[k], task_cpu[k])]) for k in cpu}
    runs = 2 * a.scenarios
    base = med["loop"]
    print(f"Machine: {cpus} CPU(s), {platform.processor() or platform.machine()}; Python "
          f"{platform.python_version()}; 1-min load average {load0:.2f} at start, "
          f"{os.getloadavg()[0]:.2f} at end.")
    print(f"{a.scenarios} scenarios = {runs} runs (unshaped + mean ZV, 3 s, RK4 1 ms; random moves, J1, J2 "
          f"± 20 %, mp 0.3-0.8 kg), median of {a.rounds} alternating rounds; rows identical in every "
          "variant.")
    print()
    cbase = med_cpu["loop"]
    print("| variant | wall time | wall per run | wall vs the loop | CPU time (all processes) | CPU per run "
          "| CPU outside the task, per run | as % of the task's CPU |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, t in med.items():
        c = med_cpu[name]
        wall = "—" if name == "loop" else f"{100 * (t / base - 1):+.1f} %"
        if name.endswith("workers"):
            wall = f"speed-up {base / t:.2f}x"
        print(f"| {name} | {t:.2f} s | {1e3 * t / runs:.2f} ms | {wall} | {c:.2f} s "
              f"| {1e3 * c / runs:.2f} ms | {1e3 * extra[name] / runs:.3f} ms | {100 * frac[name]:.1f} % |")
    print()
    print("Once per campaign, not per run: " + "; ".join(
        f"LocalCluster of {k} start {s:.2f} s, first runs (imports, kernel loading) {w:.2f} s"
        for k, (s, w) in startup.items()))
    overhead = frac["engine, Dask, 1 worker"]
    overhead_n = frac[f"engine, Dask, {cpus} workers"]
    print(f"\nDask engine overhead per run (CPU of all processes outside the task, against the task's): "
          f"{100 * overhead:.1f} % on 1 worker, {100 * overhead_n:.1f} % on {cpus} (target < 10 %; the "
          f"plain loop's own: {100 * frac['loop']:.1f} %); CPU time against the loop's "
          f"{100 * (med_cpu['engine, Dask, 1 worker'] / cbase - 1):+.1f} % on 1 worker")
    if a.json:
        Path(a.json).write_text(json.dumps({"median_s": med, "times_s": times, "cpu_s": cpu,
                                            "task_cpu_s": task_cpu, "startup_s": startup, "runs": runs,
                                            "overhead": overhead},
                                           indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
