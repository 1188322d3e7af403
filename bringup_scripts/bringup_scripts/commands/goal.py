"""``pkm goal X Y [--phi DEG]``: send a goal to a running graph; the run is
graph.goal_client.send_goal."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys

from bringup_scripts.commands.common import (add_graph_args, add_point_args, add_robot_args, emit, error_line,
                                             load_robot, positive)


def degrees(text: str) -> float:
    """A platform angle in degrees (finite, |a| <= 360)."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and abs(v) <= 360.0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a platform angle in degrees, |DEG| <= 360")
    return v

NAME = "goal"
HELP = "send a goal to a running graph"
PARSER = {"description": "Publish one goal for E (the platform), print the shaper's answer; with --wait "
          "block until the move has settled and print its metrics. With --phi the goal is a goal_pose "
          "(the platform's orientation, for a robot of dof 3); without, a point goal, and a dof-3 robot "
          "keeps the orientation commanded last (its answer's phi says which)."}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_point_args(p, "the goal")
    p.add_argument("--phi", type=degrees, default=None, metavar="DEG",
                   help="the platform's orientation at the goal, in DEGREES (a goal_pose; in the message "
                   "and the answers it is in rad); default: keep the orientation commanded last")
    p.add_argument("--wait", action="store_true", help="wait until the move settles, print its metrics")
    p.add_argument("--timeout", type=positive, default=60.0, metavar="S",
                   help="give up after S s (default 60)")
    p.add_argument("--settle", type=positive, default=0.5, metavar="S",
                   help="settled = inside the 2 %% band for S s of graph time (default 0.5)")
    add_graph_args(p)
    p.add_argument("--frame", default="world", help=argparse.SUPPRESS)
    add_robot_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


class _ErrorFilter(io.TextIOBase):
    """stderr while ``--json`` runs: lines ``pkm goal: ...`` (the failure) are kept for the JSON
    object, the others (progress) pass through."""

    def __init__(self, target) -> None:
        self.target, self.kept, self._line = target, [], ""

    def write(self, text: str) -> int:
        self._line += text
        while "\n" in self._line:
            line, self._line = self._line.split("\n", 1)
            if line.startswith("pkm goal:"):
                self.kept.append(line.removeprefix("pkm goal:").strip())
            else:
                self.target.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self.target.flush()

    def fileno(self) -> int:   # faulthandler (rclpy's EventsExecutor) writes to the real stderr
        return self.target.fileno()


class _Captured(io.StringIO):
    """stdout while ``--json`` runs: kept to be merged into one JSON object."""

    def __init__(self, target) -> None:
        super().__init__()
        self.target = target

    def fileno(self) -> int:
        return self.target.fileno()


def _send(args: argparse.Namespace) -> int:
    from bringup_scripts.graph.goal_client import send_goal

    phi = math.radians(args.phi) if args.phi is not None else None
    return send_goal(args.x, args.y, phi=phi, frame=args.frame, namespace=args.namespace,
                     domain_id=args.domain_id, robot=load_robot(args) if args.wait else None,
                     timeout=args.timeout, settle=args.settle,
                     emit=lambda doc, text: emit(args, doc, text), json_out=args.json)


def run(args: argparse.Namespace) -> int:
    if not args.json:
        return _send(args)
    # --json: whatever happens, stdout is one JSON object; a failure has an "error" field
    out, err = _Captured(sys.stdout), _ErrorFilter(sys.stderr)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = _send(args)
    except (ValueError, OSError, RuntimeError) as exc:
        rc, err.kept = 2, [*err.kept, error_line(exc)]
    text = out.getvalue().strip()
    if rc == 0:
        print(text)
        return 0
    try:
        doc = json.loads(text) if text else {}
    except ValueError:
        doc = {"output": text}
    if not isinstance(doc, dict):
        doc = {"answer": doc}
    if "error" not in doc:
        if err.kept:
            doc["error"] = "; ".join(err.kept)
        elif doc.get("reason"):
            doc["error"] = f"rejected: {doc['reason']}: {doc.get('why', '')}".rstrip(": ")
        else:
            doc["error"] = f"failed (exit status {rc})"
    goal = [args.x, args.y] + ([math.radians(args.phi)] if args.phi is not None else [])
    print(json.dumps({"goal": goal, "ok": False, **doc}))
    return rc
