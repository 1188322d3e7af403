"""The campaign engine: one task mapped over a list of items in chunks, on Dask or in this process.

A campaign is a list of items (scenarios) and a task ``task(context, items) -> results``
(one result per item, in order) that computes each item from the item and the shared
``context`` alone. The engine cuts the items into chunks and runs them

* in this process, without Dask (``workers=1``: debugging, small studies);
* in this process on ``threads`` threads, without Dask: for tasks whose work is a compiled
  kernel that releases the GIL (``runner.run_batch``), parallel at no start-up cost;
* on an embedded ``dask.distributed.LocalCluster`` of ``workers`` processes, one thread each
  (the default: as many as this process may use CPUs);
* on an existing Dask cluster (``scheduler="tcp://HOST:PORT"``, else the environment's
  ``DASK_SCHEDULER_ADDRESS`` when no number of workers is asked for).

Results come back in item order. With ``out_dir`` each item's result is a list of JSON rows
(one per run) and each chunk is written as soon as it finishes, atomically, as
``chunks/chunk_<first item>.jsonl`` (one row a line, each with its ``item``), beside a
manifest ``campaign.json``. The same call on the same directory after a kill skips the
items already written: every row is there exactly once.

What a task computes must not depend on where or with what it runs: random draws come with
the item (:func:`item_rng`, numpy's SeedSequence spawned by item index), never from a worker's
state, so the results are the same bit for bit whatever the number of workers or the
chunking. Dask is imported only when a cluster is used.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from bringup_scripts.cpus import usable_cpus

__all__ = ["EngineError", "Execution", "Session", "CampaignResult", "item_rng", "map_items", "read_rows",
           "usable_cpus",
           "local_cluster", "read_manifest", "fingerprint_of", "chunk_size_for", "SCHEDULER_ENV", "MANIFEST",
           "CHUNKS"]

#: The environment variable naming an existing scheduler (Dask's own configuration name).
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
MANIFEST = "campaign.json"
CHUNKS = "chunks"
#: Version of the directory layout (manifest and chunk files).
FORMAT = 1
#: Chunks per worker the default chunk size aims at (a finished chunk is what a restart keeps;
#: each costs ~20 ms of CPU in Dask, bench/bench_campaign.py).
CHUNKS_PER_WORKER = 10
MAX_CHUNK = 100
#: Seconds to wait for an existing scheduler to answer.
CONNECT_TIMEOUT_S = 20.0


class EngineError(ValueError):
    """A bad engine setting or output directory; the message names it."""


@dataclass(frozen=True)
class Execution:
    """Where a campaign runs.

    workers : processes of the embedded LocalCluster; 1 runs in this process without Dask;
        None: $DASK_SCHEDULER_ADDRESS if set, else as many as the CPUs this process may use.
    scheduler : address of an existing Dask scheduler (``tcp://HOST:PORT``); wins over workers.
    chunk_size : items per chunk (default :func:`chunk_size_for`); does not change results.
    threads : run in this process on that many threads (no Dask) when neither a scheduler
        nor workers are given; for tasks that spend their time in GIL-free compiled code.
    """

    workers: int | None = None
    scheduler: str | None = None
    chunk_size: int | None = None
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.workers is not None and (int(self.workers) != self.workers or self.workers < 1):
            raise EngineError(f"workers = {self.workers!r}: expected an integer >= 1")
        if self.chunk_size is not None and (int(self.chunk_size) != self.chunk_size or self.chunk_size < 1):
            raise EngineError(f"chunk_size = {self.chunk_size!r}: expected an integer >= 1")
        if self.threads is not None and (int(self.threads) != self.threads or self.threads < 1):
            raise EngineError(f"threads = {self.threads!r}: expected an integer >= 1")
        if self.scheduler is not None and "://" not in str(self.scheduler):
            raise EngineError(f"scheduler = {self.scheduler!r}: expected an address such as tcp://HOST:PORT")

    def resolved(self) -> "Execution":
        """The explicit form: a scheduler address, or a number of workers."""
        if self.scheduler:
            return Execution(None, self.scheduler, self.chunk_size)
        if self.workers is None and self.threads is not None:
            return Execution(1, None, self.chunk_size, int(self.threads))
        if self.workers is None:
            env = os.environ.get(SCHEDULER_ENV, "").strip()
            if env:
                return Execution(None, env, self.chunk_size)
            return Execution(usable_cpus(), None, self.chunk_size)
        return Execution(self.workers, None, self.chunk_size, self.threads if self.workers == 1 else None)

    def or_threads(self) -> "Execution":
        """This execution or, when it names nowhere to run (no workers, threads nor scheduler,
        no $DASK_SCHEDULER_ADDRESS), the usable CPUs as threads of this process: the default of
        a campaign whose task is compiled code that releases the GIL."""
        if (self.workers is None and self.threads is None and self.scheduler is None
                and not os.environ.get(SCHEDULER_ENV, "").strip()):
            return Execution(None, None, self.chunk_size, usable_cpus())
        return self

    @property
    def in_process(self) -> bool:
        r = self.resolved()
        return r.scheduler is None and r.workers == 1

    @property
    def n_threads(self) -> int:
        """Threads of the in-process run (1 without ``threads``)."""
        return int(self.resolved().threads or 1)

    def describe(self) -> str:
        r = self.resolved()
        if r.scheduler:
            return f"Dask scheduler {r.scheduler}"
        if r.workers == 1:
            threads = r.threads or 1
            return "this process (no Dask)" if threads == 1 else f"this process, {threads} threads (no Dask)"
        return f"Dask LocalCluster of {r.workers} processes"


@dataclass
class CampaignResult:
    """What :func:`map_items` did: the results (or rows) in item order and how long it took."""

    results: list                 # one result per item (in-memory), or every row (out_dir)
    items: int
    computed: int                 # items run by this call
    skipped: int                  # items found finished in out_dir
    wall_s: float                 # from the first chunk submitted to the last one gathered
    startup_s: float              # cluster start-up or connection
    execution: str
    chunk_size: int
    chunks: int
    worker_s: float = 0.0         # sum over chunks of the time the task ran on its worker
    task_cpu_s: float = 0.0       # sum over chunks of the CPU time of the task's own thread
    manifest: dict = field(default_factory=dict)


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def item_rng(seed: int, index: int) -> np.random.Generator:
    """The random generator of item ``index`` of a campaign seeded ``seed``.

    ``SeedSequence(seed, spawn_key=(index,))`` is the ``index``-th child of
    ``SeedSequence(seed).spawn(n)`` (for any n > index), made without spawning the others.
    """
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(index),)))


def chunk_size_for(n_items: int, workers: int) -> int:
    """About CHUNKS_PER_WORKER chunks per worker, at most MAX_CHUNK items each."""
    return int(max(1, min(MAX_CHUNK, math.ceil(n_items / (CHUNKS_PER_WORKER * max(1, workers))))))


def fingerprint_of(doc: Any) -> str:
    """A short hash of a JSON-able document (what a campaign directory is the result of)."""
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


# ----------------------------------------------------------------------------- the task wrapper
def _run_chunk(indices: Sequence[int], items: Sequence, task: Callable, context: Any) -> dict:
    """Run ``task`` on one chunk (in a worker or in this process); results keyed by index."""
    t0, c0 = time.perf_counter(), time.thread_time()
    results = task(context, list(items))
    if len(results) != len(indices):
        raise RuntimeError(f"task {getattr(task, '__name__', task)!r} returned {len(results)} results "
                           f"for {len(indices)} items")
    return {"indices": list(indices), "results": list(results), "worker_s": time.perf_counter() - t0,
            "task_cpu_s": time.thread_time() - c0}


def _chunks(indices: Sequence[int], size: int) -> list[list[int]]:
    return [list(indices[k:k + size]) for k in range(0, len(indices), size)]


# ----------------------------------------------------------------------------- output directory
def _chunk_dir(out_dir: Path) -> Path:
    return out_dir / CHUNKS


def read_manifest(out_dir) -> dict | None:
    """The manifest of a campaign directory, or None if there is none."""
    path = Path(out_dir) / MANIFEST
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise EngineError(f"{path}: not a campaign manifest ({exc})") from None
    if not isinstance(doc, dict) or "fingerprint" not in doc:
        raise EngineError(f"{path}: not a campaign manifest (no fingerprint)")
    return doc


def _chunk_files(out_dir: Path) -> list[Path]:
    d = _chunk_dir(out_dir)
    return sorted(d.glob("chunk_*.jsonl")) if d.is_dir() else []


def read_rows(out_dir) -> list[dict]:
    """Every row written in ``out_dir``, in item order (and run order within an item).

    EngineError if a chunk file is not JSON lines or an item is in two chunk files.
    """
    out_dir = Path(out_dir)
    rows: list[dict] = []
    owner: dict[int, str] = {}
    for path in _chunk_files(out_dir):
        items_here: set[int] = set()
        for k, line in enumerate(path.read_text().splitlines(), start=1):
            try:
                row = json.loads(line)
                item = int(row["item"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise EngineError(f"{path}:{k}: not a campaign row ({exc})") from None
            if item in owner and owner[item] != path.name:
                raise EngineError(f"{path}: item {item} is also in {owner[item]}")
            items_here.add(item)
            rows.append(row)
        for i in items_here:
            owner[i] = path.name
    rows.sort(key=lambda r: r["item"])       # stable: the order within an item stays
    return rows


def _write_chunk(out_dir: Path, indices: list[int], results: list) -> None:
    from bringup_scripts.files import write_text_atomic
    from pkm_msgs_py.json_values import finite_or_none, json_default

    lines = []
    for i, rows in zip(indices, results):
        if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
            raise RuntimeError(f"item {i}: a campaign writing to a directory needs a non-empty list of "
                               "rows (dicts) per item")
        for r in rows:
            lines.append(json.dumps(finite_or_none({"item": i, **r}), default=json_default, allow_nan=False))
    write_text_atomic(_chunk_dir(out_dir) / f"chunk_{indices[0]:08d}.jsonl", "\n".join(lines) + "\n")


def _prepare_dir(out_dir: Path, fingerprint: str, n_items: int, description: Any,
                 files: dict[str, str] | None = None) -> tuple[dict, set[int]]:
    """Create or reopen a campaign directory (writing ``files``, name -> text, once it is known
    to be this campaign's); the manifest and the items already finished."""
    from bringup_scripts.files import write_text_atomic

    if out_dir.exists() and not out_dir.is_dir():
        raise EngineError(f"{out_dir}: exists and is not a directory")
    old = read_manifest(out_dir)
    if old is not None:
        if old["fingerprint"] != fingerprint:
            raise EngineError(f"{out_dir}: holds another campaign (fingerprint {old['fingerprint']}, "
                              f"this one {fingerprint}); pass another output directory")
        if old.get("items") != n_items:
            raise EngineError(f"{out_dir}: its manifest says {old.get('items')} items, this campaign has "
                              f"{n_items}")
    elif out_dir.is_dir() and any(out_dir.iterdir()):
        raise EngineError(f"{out_dir}: not empty and not a campaign directory; pass a new or empty one")
    _chunk_dir(out_dir).mkdir(parents=True, exist_ok=True)
    for name, text in (files or {}).items():
        write_text_atomic(out_dir / name, text)
    for tmp in _chunk_dir(out_dir).glob(".chunk_*.tmp"):     # left by a kill during a write
        with contextlib.suppress(OSError):
            tmp.unlink()
    done = {int(r["item"]) for r in read_rows(out_dir)}
    bad = sorted(i for i in done if not 0 <= i < n_items)
    if bad:
        raise EngineError(f"{out_dir}: rows of item {bad[0]}, outside this campaign's 0..{n_items - 1}")
    manifest = old or {"format": FORMAT, "fingerprint": fingerprint, "items": n_items,
                       "description": description, "created": _utc_now()}
    manifest = {**manifest, "complete": len(done) == n_items}
    write_text_atomic(out_dir / MANIFEST, json.dumps(manifest, indent=1, default=str))
    return manifest, done


# ----------------------------------------------------------------------------- Dask
#: Dask settings of the embedded cluster (scheduler, nannies and workers): no statistical
#: profiler (it samples each worker's stack every 10 ms), and the event-loop tick, memory and
#: system monitors at 1-2 s instead of 20-500 ms. Measured idle: 0.061 CPU-s per s of a
#: one-worker cluster with Dask's defaults, 0.010 with these (bench/bench_campaign.py).
WORKER_CONFIG = {"distributed.worker.profile.enabled": False,
                 "distributed.admin.tick.interval": "1s",
                 "distributed.worker.memory.monitor-interval": "1s",
                 "distributed.admin.system-monitor.interval": "2s"}


def local_cluster(workers: int):
    """The embedded ``dask.distributed.LocalCluster``: ``workers`` processes, one thread each, no
    dashboard, quiet logs, WORKER_CONFIG."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set(WORKER_CONFIG):
        return LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                            dashboard_address=None, silence_logs=logging.CRITICAL)


@contextlib.contextmanager
def _dask_client(execution: Execution) -> Iterator[Any]:
    """A distributed.Client: connected to the scheduler, or to a LocalCluster made here."""
    from dask.distributed import Client

    if execution.scheduler:
        try:
            client = Client(execution.scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise EngineError(f"scheduler {execution.scheduler}: cannot connect ({exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    cluster = local_cluster(int(execution.workers))
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


class Session:
    """Where several campaigns run, started ahead of them.

    For a LocalCluster or a scheduler, the cluster (or the connection) is started on a
    background thread as soon as the session is made, so that its start-up overlaps what the
    caller prepares meanwhile; ``warm`` (a module-level function, optional) then runs once on
    every worker, e.g. to import the task's modules and load its compiled kernels. Every
    ``map_items(..., session=this)`` uses it; :meth:`close` (or the ``with`` block's end) shuts
    it down. In this process (``workers=1``, threads) there is nothing to start.
    """

    def __init__(self, execution: Execution | None = None, warm: Callable[[], Any] | None = None):
        self.execution = (execution or Execution()).resolved()
        self._ready = None
        self._pool = None
        if not self.execution.in_process:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(1, thread_name_prefix="campaign-cluster")
            self._ready = self._pool.submit(self._start, warm)

    def _start(self, warm):
        stack = contextlib.ExitStack()
        try:
            client = stack.enter_context(_dask_client(self.execution))
            if warm is not None:
                client.run(warm)
        except BaseException:
            stack.close()
            raise
        return stack, client

    def client(self):
        """The distributed.Client (waits for the start-up; raises what it raised)."""
        if self._ready is None:
            raise EngineError("this session runs in this process: it has no Dask client")
        return self._ready.result()[1]

    def close(self) -> None:
        if self._ready is not None:
            ready, self._ready = self._ready, None
            try:
                stack, _ = ready.result()
            except BaseException:       # the start-up failed: nothing to shut down
                stack = None
            if stack is not None:
                stack.close()
            self._pool.shutdown(wait=True)

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _worker_count(client) -> int:
    return max(1, sum(client.nthreads().values()))


# ----------------------------------------------------------------------------- the map
def map_items(task: Callable[[Any, list], list], items: Sequence, context: Any = None,
              execution: Execution | None = None, *, out_dir=None, fingerprint: str | None = None,
              description: Any = None, files: dict[str, str] | None = None,
              progress: Callable[[int, int], None] | None = None,
              session: Session | None = None) -> CampaignResult:
    """Run ``task(context, chunk_of_items)`` over every item; the results in item order.

    Parameters
    ----------
    task : callable
        A module-level function (it is pickled to the workers) returning one result per item.
    items : sequence
        The items (picklable; small: each is sent with its chunk).
    context : object
        What every item needs (a robot, a design): sent to each worker once.
    execution : Execution
        Where to run (default: the CPUs of this machine, or $DASK_SCHEDULER_ADDRESS).
    out_dir : path, optional
        Stream the rows to this campaign directory and resume from it (see the module doc);
        each result must then be a non-empty list of JSON-able dicts. ``fingerprint`` (what the
        directory holds the result of, default a hash of the items) must match on a restart.
    description : JSON-able, optional
        Stored in the manifest.
    files : {name: text}, optional
        Written into out_dir (atomically) once it is known to hold this campaign.
    progress : callable(done, total), optional
        Called with the items finished (those found in out_dir included) after each chunk.
    session : Session, optional
        A cluster started beforehand (where it runs wins over ``execution``, whose chunk size
        still counts); the start-up time reported is the wait for it.

    Returns
    -------
    CampaignResult
        ``results``: per item (in memory) or every row of the directory (out_dir).
    """
    if session is not None:
        chunk = execution.chunk_size if execution is not None else None
        execution = replace(session.execution, chunk_size=chunk or session.execution.chunk_size)
    else:
        execution = (execution or Execution()).resolved()
    items = list(items)
    n = len(items)
    manifest: dict = {}
    done: set[int] = set()
    if out_dir is not None:
        out_dir = Path(out_dir)
        fingerprint = fingerprint or fingerprint_of(items)
        manifest, done = _prepare_dir(out_dir, fingerprint, n, description, files)
    pending = [i for i in range(n) if i not in done]
    results: list = [None] * n
    n_done = len(done)
    if progress:
        progress(n_done, n)

    worker_s = task_cpu = 0.0

    def collect(part: dict) -> None:
        nonlocal n_done, worker_s, task_cpu
        worker_s += part["worker_s"]
        task_cpu += part["task_cpu_s"]
        if out_dir is not None:
            _write_chunk(out_dir, part["indices"], part["results"])
        else:
            for i, r in zip(part["indices"], part["results"]):
                results[i] = r
        n_done += len(part["indices"])
        if progress:
            progress(n_done, n)

    t_start = time.perf_counter()
    if not pending:
        startup, t0, size, chunks = 0.0, time.perf_counter(), execution.chunk_size or 1, []
    elif execution.in_process and execution.n_threads == 1:
        size = execution.chunk_size or chunk_size_for(len(pending), 1)
        chunks = _chunks(pending, size)
        startup, t0 = 0.0, time.perf_counter()
        for idx in chunks:
            collect(_run_chunk(idx, [items[i] for i in idx], task, context))
    elif execution.in_process:
        from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

        threads = execution.n_threads
        size = execution.chunk_size or chunk_size_for(len(pending), threads)
        chunks = _chunks(pending, size)
        startup, t0 = 0.0, time.perf_counter()
        with ThreadPoolExecutor(threads, thread_name_prefix="campaign") as pool:
            running = {pool.submit(_run_chunk, idx, [items[i] for i in idx], task, context) for idx in chunks}
            try:
                while running:
                    finished, running = wait(running, return_when=FIRST_COMPLETED)
                    for fut in sorted(finished, key=lambda f: f.result()["indices"][0]):
                        collect(fut.result())
            except BaseException:
                for fut in running:
                    fut.cancel()
                raise
    else:
        held = contextlib.nullcontext(session.client()) if session is not None else _dask_client(execution)
        with held as client:
            from dask.distributed import as_completed

            size = execution.chunk_size or chunk_size_for(len(pending), _worker_count(client))
            chunks = _chunks(pending, size)
            ctx = client.scatter(context, broadcast=True, hash=False) if context is not None else None
            startup, t0 = time.perf_counter() - t_start, time.perf_counter()
            futures = client.map(_run_chunk, chunks, [[items[i] for i in idx] for idx in chunks],
                                 task=task, context=ctx, pure=False)
            try:
                for fut in as_completed(futures):
                    collect(fut.result())
                    fut.release()
            except BaseException:
                client.cancel(futures)
                raise
    wall = time.perf_counter() - t0
    if out_dir is not None:
        from bringup_scripts.files import write_text_atomic

        rows = read_rows(out_dir)
        finished = {int(r["item"]) for r in rows}
        manifest = {**manifest, "complete": len(finished) == n, "rows": len(rows),
                    "last_run": {"execution": execution.describe(), "items_run": len(pending), "wall_s": wall,
                                 "startup_s": startup, "chunk_size": size,
                                 "finished": _utc_now()}}
        write_text_atomic(out_dir / MANIFEST, json.dumps(manifest, indent=1, default=str))
        results = rows
    return CampaignResult(results=results, items=n, computed=len(pending), skipped=n - len(pending),
                          wall_s=wall, startup_s=startup, execution=execution.describe(), chunk_size=size,
                          chunks=len(chunks), worker_s=worker_s, task_cpu_s=task_cpu, manifest=manifest)
