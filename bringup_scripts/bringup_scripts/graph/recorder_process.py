"""Running the recorder: in this process on the caller's executor, as a child process, or as
``pkm record`` (:func:`record`, values only; the options live in commands/record.py).

The child is ``python -m bringup_scripts.graph.recorder_process SETTINGS`` with the settings of
:func:`record` as one JSON object (:func:`main`); it prints the ready line once subscribed.

Stopping: SIGINT or SIGTERM at any moment end the spin loop (the handler only sets a flag, it
never raises inside a write), and ``finally`` finishes the writer: the MCAP gets its summary and
footer, metadata.yaml its exact counts. In the meantime the writer's checkpoints (every second)
bound what a SIGKILL can lose; ``pkm salvage`` repairs that. A write that fails (a full disk)
stops the recorder at once: the writer cuts the file back to its last checkpoint and closes it
(recording.bag.BagWriteError); ``record`` prints that one line and returns 1.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from bringup_scripts.formatting import plural
from bringup_scripts.graph.process_session import ProcessSession
from bringup_scripts.recording.msgdefs import BagError
from bringup_scripts.recording.recorder_core import READY, open_writer, robot_doc

__all__ = ["RecorderHandle", "start_recorder", "record", "main"]


class RecorderHandle:
    """A recorder started by :func:`start_recorder`; ``stop()`` finishes it (idempotent)."""

    def __init__(self, directory: Path, node=None, executor=None, process: subprocess.Popen | None = None):
        self.directory = directory
        self.node, self.executor, self.process = node, executor, process
        self.counts: dict[str, int] | None = None
        self.returncode: int | None = None

    @property
    def in_process(self) -> bool:
        return self.node is not None

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """Finish the recording: in process, finish the writer and destroy the node; a child
        gets SIGINT (SIGKILL after ``timeout`` s, then the bag is repaired with ``recover``).

        Returns the messages recorded per topic.
        """
        if self.counts is not None:
            return self.counts
        if self.node is not None:
            if self.executor is not None:
                self.executor.remove_node(self.node)
            try:
                self.counts = self.node.close()
            finally:
                self.node.destroy_node()
            return self.counts
        proc = self.process
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        self.returncode = proc.returncode
        if proc.stdout is not None:
            proc.stdout.close()
        from bringup_scripts.recording.recover import recover

        self.counts = recover(self.directory)
        return self.counts


def start_recorder(
    directory,
    *,
    namespace: str = "/pkm",
    topics=None,
    all_topics: bool = False,
    clock: bool = False,
    executor=None,
    context=None,
    process: bool = False,
    env=None,
    compression: str | None = None,
    ready_timeout: float = 20.0,
    robot=None,
) -> RecorderHandle:
    """Start recording the graph into ``directory``; the handle's ``stop()`` finishes the bag.

    Parameters
    ----------
    directory : str or Path
        New (or empty) bag directory; BagError if it holds anything.
    namespace, topics, all_topics, clock
        What to record (see ``pkm record --help``).
    executor : rclpy executor, optional
        In process (``process=False``): the recorder node is added to this executor, which
        the caller spins (e.g. the single-process graph's); required then.
    context : rclpy Context, optional
        Context of the in-process node (default: the global one).
    process : bool
        Run the recorder as a child process (``python -m bringup_scripts.graph.recorder_process``,
        :func:`main`) instead; returns once it has subscribed (within ``ready_timeout`` s).
    env : dict, optional
        Environment of the child (ROS_DOMAIN_ID etc.; default: this process's).
    robot : RobotDescription or PlanarDescription, optional
        The graph's robot, written into custom_data (``robot``) so that the readers take it from
        the recording (a planar robot's joints, its description); a planar one's graph also has
        ``platform_pose`` and ``constraint_multipliers`` to record (recorder_core.planar_topics).

    Returns
    -------
    RecorderHandle

    Raises
    ------
    BagError
        The directory is in use, or the child did not start.
    """
    directory = Path(directory).absolute()
    if not process:
        if executor is None:
            raise ValueError("start_recorder(process=False) needs the executor that spins the graph")
        from bringup_scripts.graph.recorder_node import RecorderNode

        writer = open_writer(directory, namespace, compression, robot=robot_doc(robot))
        try:
            node = RecorderNode(writer, namespace=namespace, topics=topics, all_topics=all_topics,
                                clock=clock, context=context, planar=getattr(robot, "kind", None) == "planar")
        except BaseException:
            writer.finish()
            raise
        executor.add_node(node)
        return RecorderHandle(directory, node=node, executor=executor)
    if directory.exists() and (not directory.is_dir() or any(directory.iterdir())):
        raise BagError(f"{directory}: bag directory exists and is not empty; refusing to overwrite it")
    settings = dict(directory=str(directory), namespace=namespace, topics=list(topics or []) or None,
                    all_topics=all_topics, clock=clock, compression=compression, robot=robot_doc(robot))
    argv = [sys.executable, "-m", "bringup_scripts.graph.recorder_process", json.dumps(settings)]
    from bringup_scripts.processes import die_with_parent
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                            preexec_fn=die_with_parent)     # SIGTERM (closes the file) if we die
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(ready_timeout)
    if not line or not line[0].startswith(READY):
        proc.kill()
        proc.wait(timeout=10)
        raise BagError(
            f"{directory}: the recorder process did not start within {ready_timeout:g} s "
            f"(exit status {proc.returncode})"
        )
    return RecorderHandle(directory, process=proc)


def record(directory, *, namespace: str = "/pkm", topics=None, all_topics: bool = False, clock: bool = False,
           duration: float | None = None, compression: str | None = None, executor: str = "events",
           quiet: bool = False, robot: dict | None = None) -> int:
    """``pkm record``: record until SIGINT/SIGTERM (or ``duration`` s); the writer is finished in
    ``finally``. ``executor`` "events" or "single" (log/publish times from the middleware's
    receive/source timestamps). Prints the ready line, the counts (unless ``quiet``) and a
    summary; returns the exit status (1: a write error stopped it, its line on stderr). ``robot``:
    custom_data's robot entry (recording.recorder_core.robot_doc), None: none."""
    kind, session = executor, ProcessSession()
    writer = node = executor = None
    counts: dict[str, int] = {}
    t0 = time.monotonic()
    try:
        if duration is not None and not duration > 0:
            raise ValueError(f"duration = {duration}: expected a number of seconds > 0")
        writer = open_writer(directory, namespace, compression, robot=robot)
        context = session.ros_context()
        from bringup_scripts.graph.recorder_node import RecorderNode

        node = RecorderNode(writer, namespace=namespace, topics=topics, all_topics=all_topics, clock=clock,
                            message_info=kind == "single", context=context, log_failure=False,
                            planar=(robot or {}).get("kind") == "planar")
        if kind == "events":
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor(context=context)
        else:
            from rclpy.executors import SingleThreadedExecutor

            executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        print(
            f"{READY} {writer.directory}: {plural(len(node.subs), 'topic')} now (namespace {namespace}"
            f"{', and every topic that appears' if all_topics else ''}); Ctrl-C to stop",
            flush=True,
        )
        deadline = None if duration is None else t0 + duration
        while not session.requests and context.ok() and node.failure is None:
            if deadline is not None and time.monotonic() >= deadline:
                break
            executor.spin_once(timeout_sec=0.1)
    finally:
        if node is not None:
            counts = node.close()
        elif writer is not None:
            writer.finish()
            counts = writer.message_counts
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        session.shut_down(node)
        if writer is None or not writer.finished:
            session.restore()
    if node is not None and node.failure is not None:
        print(f"pkm record: {node.failure}", file=sys.stderr, flush=True)
        session.restore()
        return 1
    try:
        total = sum(counts.values())
        if not quiet:
            for topic, n in counts.items():
                print(f"  {n:8d}  {topic}")
        why = f"signal {session.stopped_by}" if session.requests else "duration reached"
        print(
            f"recorded {plural(total, 'message')} on "
            f"{plural(sum(1 for n in counts.values() if n), 'topic')} in "
            f"{time.monotonic() - t0:.1f} s to {writer.directory} ({why})",
            flush=True,
        )
    finally:
        session.restore()
    return 0


def main(argv=None) -> int:
    """The child process: :func:`record` of the JSON settings in ``argv[0]``."""
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        settings = json.loads(args[0]) if len(args) == 1 else None
    except ValueError:
        settings = None
    if not isinstance(settings, dict) or "directory" not in settings:
        print("usage: python -m bringup_scripts.graph.recorder_process '{\"directory\": DIR, ...}'",
              file=sys.stderr)
        return 2
    directory = settings.pop("directory")
    try:
        return record(directory, quiet=True, **settings)
    except (BagError, ValueError, OSError) as exc:
        print(f"recorder: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
