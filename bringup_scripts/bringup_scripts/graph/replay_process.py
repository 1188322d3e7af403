"""`pkm replay`'s loop: a Player (graph.bag_replay) publishing a recording into the graph until the
end or SIGINT/SIGTERM, paused until SIGUSR1 if asked, and its summary (values only; the options
live in commands/replay.py)."""

from __future__ import annotations

import json
import math
import os
import signal
import threading


from bringup_scripts.formatting import plural
from bringup_scripts.graph.bag_replay import Player
from bringup_scripts.graph.process_session import ProcessSession

__all__ = ["replay"]


def replay(directory, *, rate: float = 1.0, topics=None, start: float = 0.0, loop: bool = False,
           clock: bool = False, goals_only: bool = False, namespace: str | None = None,
           into_live_graph: bool = False, wait: float | None = None, start_paused: bool = False,
           json_out: bool = False) -> int:
    """Replay ``directory`` until the end or SIGINT/SIGTERM (see ``pkm replay --help`` for what each
    setting does); print a summary (one JSON object with ``json_out``). Returns the exit status."""
    player = node = None
    session = ProcessSession(on_stop=lambda: player.stop() if player is not None else None)
    try:
        import rclpy

        player = Player(
            directory,
            rate=rate,
            topics=topics,
            start=start,
            loop=loop,
            clock=clock,
            goals_only=goals_only,
            namespace=namespace,
            into_live_graph=into_live_graph,
        )
        if session.requests:
            player.stop()
        context = session.ros_context()
        node = rclpy.create_node(f"pkm_replay_{os.getpid()}", context=context, start_parameter_services=False)
        player.create_publishers(node)
        wait = wait if wait is not None else (10.0 if goals_only else 2.0)
        player.wait_for_subscribers(wait, required=goals_only)
        if start_paused:
            resume = threading.Event()
            signal.signal(signal.SIGUSR1, lambda signum, frame: resume.set())
            print(f"paused: kill -USR1 {os.getpid()} to start", flush=True)
            while not resume.is_set() and not session.requests:
                resume.wait(0.1)
        player.check_live_graph(node)           # a graph may have started while it waited
        stats = player.play()
        player.flush()
    finally:
        session.shut_down(node)
        session.restore()
        signal.signal(signal.SIGUSR1, signal.SIG_DFL)
    late = stats.lateness_us()
    doc = {
        "recording": str(directory),
        "published": stats.published,
        "total": stats.total,
        "first_goal_tries": player.first_goal_tries if goals_only else None,
        "wall_s": stats.wall_s,
        "loops": stats.loops,
        "rate": rate if math.isfinite(rate) else "max",
        "messages_per_s": stats.total / stats.wall_s if stats.wall_s > 0 else None,
        "lateness_us": late,
        "stopped_by": session.stopped_by,
    }
    if json_out:
        print(json.dumps(doc))
    else:
        lat = (
            f"; publish lateness median {late['median']:.0f} us, p95 {late['p95']:.0f} us"
            if late["median"] is not None
            else ""
        )
        print(
            f"replayed {plural(stats.total, 'message')} on "
            f"{plural(sum(1 for n in stats.published.values() if n), 'topic')} in "
            f"{stats.wall_s:.2f} s ({doc['messages_per_s'] or 0:.0f} msg/s){lat}"
        )
    return 0
