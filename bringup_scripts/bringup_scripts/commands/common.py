"""What the ``pkm`` commands share: argument types, the robot and simulation options, the
JSON/text output and the one-line error.

Errors in what is passed end in one line on stderr naming the bad value and exit status 2
(argparse for the arguments, :func:`bringup_scripts.cli.main` with :func:`error_line` for
what a command finds later).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from bringup_scripts.cpus import usable_cpus

__all__ = ["point_or_pose", "error_line", "point", "coordinate", "MAX_COORDINATE_M",
           "control_rate", "positive", "number", "ros_namespace", "integer", "domain_id", "add_graph_args",
           "add_robot_args", "load_robot", "add_sim_args", "scenario_from", "SHAPER_OPTIONS",
           "shaper_settings", "emit",
           "move_index", "add_recording_robot_args", "robot_or_none", "add_point_args", "process_main",
           "add_budget_args", "check_budget", "cap_workers", "usable_cpus", "note", "DEFAULT_MAX_STEPS",
           "MAX_STEPS_ENV", "STAGES"]


def error_line(exc: BaseException) -> str:
    """The one line a command prints for an error: the message's first line, or the type."""
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


# ----------------------------------------------------------------------------- argument types
#: |x|, |y| above this (m) are not a point of any five-bar this package models: refused as
#: arguments, before a kinematics formula squares them into an overflow.
MAX_COORDINATE_M = 1000.0


def point(text: str) -> tuple[float, float]:
    """Parse 'X,Y' (m)."""
    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a point X,Y (two numbers in m)") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"{text!r}: coordinates must be finite")
    if max(abs(x), abs(y)) > MAX_COORDINATE_M:
        raise argparse.ArgumentTypeError(
            f"{text!r}: not a physical point (|x|, |y| <= {MAX_COORDINATE_M:g} m)")
    return (x, y)


def point_or_pose(text: str) -> tuple[float, ...]:
    """Parse 'X,Y' (m) or 'X,Y,PHI' (m, m, PHI in degrees as typed: the caller converts)."""
    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        v = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a point X,Y (two numbers in m) or a pose "
                                         "X,Y,PHI (m, m, degrees)") from None
    if not all(math.isfinite(c) for c in v):
        raise argparse.ArgumentTypeError(f"{text!r}: coordinates must be finite")
    if max(abs(c) for c in v[:2]) > MAX_COORDINATE_M:
        raise argparse.ArgumentTypeError(
            f"{text!r}: not a physical point (|x|, |y| <= {MAX_COORDINATE_M:g} m)")
    return v


def coordinate(text: str) -> float:
    """A finite coordinate in m, |v| <= MAX_COORDINATE_M."""
    v = number(text)
    if abs(v) > MAX_COORDINATE_M:
        raise argparse.ArgumentTypeError(
            f"{text!r}: not a physical coordinate (|v| <= {MAX_COORDINATE_M:g} m)")
    return v


def control_rate(text: str) -> float | None:
    """'continuous' (None: PD inside the integrator) or a sampling rate in Hz, 1..1e5."""
    if text == "continuous":
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 'continuous' or a rate in Hz") from None
    if not (math.isfinite(v) and 1 <= v <= 1e5):
        raise argparse.ArgumentTypeError(f"{text!r}: a control rate must be 1..100000 Hz")
    return v


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def positive(text: str) -> float:
    """A finite number > 0."""
    v = _float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number > 0")
    return v


def number(text: str) -> float:
    """A finite number."""
    v = _float(text)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: must be finite")
    return v


def ros_namespace(text: str) -> str:
    """A ROS namespace, made absolute ('pkm' -> '/pkm')."""
    ns = "/" + text.strip("/")
    if any(not (c.isalnum() or c in "_/") for c in ns) or "//" in ns or (len(ns) > 1 and ns[1].isdigit()):
        raise argparse.ArgumentTypeError(f"{text!r} is not a valid ROS namespace")
    return ns


def integer(lo: int, hi: int, what: str) -> Callable[[str], int]:
    """The argparse type of an integer lo..hi; ``what`` is the error's words for the range."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text!r}: {what}")
        return v
    return parse


#: A ROS_DOMAIN_ID, 0..232.
domain_id = integer(0, 232, "a ROS domain id is 0..232")


def add_point_args(p: argparse.ArgumentParser, what: str) -> None:
    """Positional X Y (m) of ``what``."""
    p.add_argument("x", type=coordinate, help=f"x of {what} (m)")
    p.add_argument("y", type=coordinate, help=f"y of {what} (m)")


# ----------------------------------------------------------------------------- common options
RECORDING = "recording (bag directory or .mcap file)"


def add_recording_arg(p: argparse.ArgumentParser, help: str = RECORDING) -> None:
    """The positional DIR of the commands that read or write a recording."""
    p.add_argument("directory", metavar="DIR", help=help)


def add_topics_arg(p: argparse.ArgumentParser, help: str) -> None:
    """``--topics TOPIC...`` (relative names resolve in the namespace)."""
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help=help)


def add_graph_args(p: argparse.ArgumentParser) -> None:
    """--namespace NS and --domain-id N of the graph a command starts or talks to."""
    from pkm_msgs_py.topics import DEFAULT_NAMESPACE

    p.add_argument("--namespace", type=ros_namespace, default=DEFAULT_NAMESPACE,
                   help="namespace (default /pkm)")
    p.add_argument("--domain-id", type=domain_id, default=None,
                   help="ROS_DOMAIN_ID of the graph (default: env)")


def add_robot_args(p: argparse.ArgumentParser) -> None:
    """--preset NAME | --params FILE."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default="paper", help="robot preset (default: paper)")
    g.add_argument("--params", metavar="FILE", help="ROS 2 params file with robot/control/limits sections")


def load_robot(args: argparse.Namespace):
    """The RobotDescription named by --params or --preset."""
    from pkm_msgs_py.robot import load_params_file, load_preset

    return load_params_file(args.params) if args.params else load_preset(args.preset)


def add_sim_args(p: argparse.ArgumentParser, with_shaper: bool = True) -> None:
    """The robot, integrator, control-rate and (with_shaper) shaper options of an offline run."""
    from pkm_shaper.names import DESIGNS, FAMILIES, MODE_SETS

    add_robot_args(p)
    p.add_argument("--duration", type=positive, default=6.0, help="simulated time in s (default 6)")
    p.add_argument("--dt", type=positive, default=1e-4, help="integrator step in s (default 1e-4)")
    p.add_argument(
        "--integrator",
        choices=("ode3", "rk4", "ode5", "adaptive"),
        default="ode3",
        help="ode3 = Bogacki-Shampine fixed step (the paper's), rk4, ode5 = Dormand-Prince 5 fixed step "
        "(< 1e-6 rad on C at --dt 4e-3), or adaptive DOP853",
    )
    p.add_argument(
        "--control-rate",
        type=control_rate,
        default=None,
        metavar="continuous|HZ",
        help="continuous PD inside the integrator (default, as the paper) or sampled PD "
        "at HZ with zero-order hold (as the ROS graph)",
    )
    if with_shaper:
        from pkm_shaper.shaper_params import DEFAULTS

        # offline, a run is unshaped by default and designed on the mean configuration (the
        # shaper node's defaults: shaper.family zv, shaper.design refined); the rest as the node
        p.add_argument("--shaper", choices=FAMILIES, default="none", help="shaper family (default none)")
        modes = DEFAULTS["shaper.modes"]
        p.add_argument("--modes", choices=MODE_SETS, default=modes, help=f"modes to cancel (default {modes})")
        p.add_argument(
            "--design",
            choices=DESIGNS,
            default="mean",
            help="where the poles come from: initial/mean/final configuration of the move, "
            "scheduled from the measured state while it runs, swept along the whole line; "
            "or refined: the mean design adjusted on the nonlinear model from the measured state "
            "so that the robot is at rest on the goal when the command ends, as the graph's "
            "shaper does by default (default mean)",
        )
        p.add_argument(
            "--design-evaluations", type=int, default=None, metavar="N",
            help="refined design: at most N predictions per goal (default "
            f"{DEFAULTS['shaper.design_max_evaluations']}, as the shaper node)",
        )
        p.add_argument(
            "--design-lead", type=float, default=None, metavar="S",
            help="refined design: its first impulse S s after the goal, the time the design has "
            f"(default {DEFAULTS['shaper.design_budget_ms'] / 1e3:g}, the shaper node's "
            "shaper.design_budget_ms)",
        )
        p.add_argument(
            "--plant-params", metavar="FILE", default=None,
            help="params file of the simulated robot when it differs from the model the shaper "
            "designs with (--params / --preset); its robot.friction_* and sensor.* (noise, encoder "
            "resolution; they need --control-rate) are the plant's (docs/plant-effects.md)",
        )
        profile = DEFAULTS["shaper.profile"]
        p.add_argument(
            "--profile", default=profile,
            help=f"unshaped reference: step, multistep:N or ramp:T (default {profile})"
        )
        p.add_argument(
            "--v-tol",
            type=float,
            default=None,
            help="tolerable residual vibration of the EI family and SI "
            f"(default {DEFAULTS['shaper.v_tol']:g})",
        )


def scenario_from(args: argparse.Namespace, start, goal):
    """The runner.Scenario of the parsed simulation options."""
    from bringup_scripts.simulation.runner import Scenario
    from pkm_plant.integrators import IntegratorSettings

    return Scenario(
        start=start,
        goal=goal,
        duration=args.duration,
        control_rate=args.control_rate,
        integrator=IntegratorSettings(method=args.integrator, dt=args.dt),
        trace_rate=getattr(args, "trace_rate", 1000.0),
    )


#: The shaper options of an offline run and the shaper parameter each one sets.
SHAPER_OPTIONS = {"shaper": "shaper.family", "modes": "shaper.modes", "design": "shaper.design",
                  "profile": "shaper.profile", "v_tol": "shaper.v_tol",
                  "design_evaluations": "shaper.design_max_evaluations"}


def shaper_settings(args: argparse.Namespace, robot):
    """The pkm_shaper.shaper_params.ShaperSettings of the parsed shaper options (the shaper node's
    defaults where an option is not given); ValueError names the option and the bad value."""
    from pkm_msgs_py.errors import ParameterError
    from pkm_shaper.shaper_params import ShaperSettings

    values = {name: getattr(args, opt) for opt, name in SHAPER_OPTIONS.items()
              if getattr(args, opt) is not None}
    options = {name: "--" + opt.replace("_", "-") for opt, name in SHAPER_OPTIONS.items()}
    if args.design_lead is not None:
        values["shaper.design_budget_ms"] = args.design_lead * 1e3
        options["shaper.design_budget_ms"] = "--design-lead (s)"
    try:
        return ShaperSettings.from_values(robot, values)
    except ParameterError as exc:
        opt = next((o for name, o in options.items() if str(exc).startswith(name)), None)
        raise ValueError(f"{opt}: {exc}" if opt else str(exc)) from None


# ----------------------------------------------------------------------------- output
def emit(args: argparse.Namespace, doc: dict[str, Any], text: str) -> None:
    """Print ``doc`` as one JSON line if ``--json`` was given, else ``text``."""
    if getattr(args, "json", False):
        from pkm_msgs_py.json_values import json_default

        print(json.dumps(doc, indent=None, default=json_default))
    else:
        print(text)


# ----------------------------------------------------------------------------- recordings
def move_index(text: str) -> int | None:
    """A move of a recording, numbered from 1 as the reports number them, or 'last' (None);
    the index (from 0) the report functions take."""
    if text == "last":
        return None
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a move number (1, 2, ...) or 'last'") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: moves are numbered from 1 (or 'last')")
    return v - 1


def add_recording_robot_args(p: argparse.ArgumentParser) -> None:
    """--preset | --params, defaulting to the recording's robot (custom_data), else paper."""
    add_robot_args(p)
    p.set_defaults(preset=None)


def robot_or_none(args: argparse.Namespace):
    """The robot named by --preset/--params, or None: the recording's own."""
    return load_robot(args) if (args.params or args.preset) else None


# ----------------------------------------------------------------------------- budgets
#: Integrator steps a command may run without --max-steps (or $PKM_MAX_STEPS): at 3-8 us per
#: step on this machine's cores, 2e8 is 10-30 minutes of one core; the paper's table with the
#: reference integrator is 3.5e7, the default robustness study 3.5e7.
DEFAULT_MAX_STEPS = 200_000_000
MAX_STEPS_ENV = "PKM_MAX_STEPS"
#: Right-hand-side evaluations per step (the adaptive integrator's DOP853: 12).
STAGES = {"ode3": 3, "rk4": 4, "ode5": 6, "adaptive": 12}


def _steps_limit(text: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of steps") from None
    if not (math.isfinite(v) and 1 <= v <= 1e18) or v != int(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number of steps >= 1")
    return int(v)


def add_budget_args(p: argparse.ArgumentParser) -> None:
    """--max-steps N: the integrator-step budget (default $PKM_MAX_STEPS or 2e8)."""
    p.add_argument("--max-steps", type=_steps_limit, default=None, metavar="N",
                   help=f"refuse to start a run estimated at more than N integrator steps in all "
                   f"(default ${MAX_STEPS_ENV} or {DEFAULT_MAX_STEPS:.0e})")


def check_budget(args: argparse.Namespace, steps: float, detail: str) -> None:
    """Raise ValueError (one line: the estimate and how to allow it) if ``steps`` is over the budget
    of --max-steps, else $PKM_MAX_STEPS, else :data:`DEFAULT_MAX_STEPS`."""
    limit, source = getattr(args, "max_steps", None), "--max-steps"
    if limit is None:
        env = os.environ.get(MAX_STEPS_ENV)
        if env:
            try:
                limit, source = _steps_limit(env), f"${MAX_STEPS_ENV}"
            except argparse.ArgumentTypeError as exc:
                raise ValueError(f"{MAX_STEPS_ENV}={env}: {exc}") from None
        else:
            limit, source = DEFAULT_MAX_STEPS, "the default budget"
    if steps > limit:
        raise ValueError(f"about {steps:.2g} integrator steps ({detail}), over {source} of {limit:.2g}; "
                         f"pass --max-steps N or set {MAX_STEPS_ENV}=N to run it anyway")


def note(args: argparse.Namespace, text: str) -> None:
    """One line ``pkm COMMAND: note: ...`` on stderr (stdout stays the result, also with --json)."""
    name = " ".join(x for x in (getattr(args, "command", None), getattr(args, "study", None)) if x)
    print(f"pkm {name}: note: {text}" if name else f"note: {text}", file=sys.stderr)


def cap_workers(args: argparse.Namespace, workers: int, option: str = "--workers") -> int:
    """``workers`` if it is 1..the usable CPUs; more is capped there with a one-line note;
    below 1 is a ValueError."""
    if workers < 1:
        kind = "threads" if option == "--threads" else "processes"
        raise ValueError(f"{option} {workers}: expected a number of {kind} >= 1")
    cpus = usable_cpus()
    if workers > cpus:
        note(args, f"{option} {workers}: capped at {cpus}, the CPUs this process may use")
        return cpus
    return workers


# ----------------------------------------------------------------------------- processes
def process_main(argv: Sequence[str] | None, prog: str, description: str,
                 add_arguments: Callable[[argparse.ArgumentParser], None],
                 run: Callable[[argparse.Namespace], int], label: str) -> int:
    """``main()`` of a command that also runs as its own process (``python -m ...``): parse,
    run; a ValueError or OSError is one line ``LABEL: error: ...`` and exit status 2."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    add_arguments(ap)
    args = ap.parse_args(argv)
    try:
        return run(args)
    except (ValueError, OSError) as exc:
        print(f"{label}: error: {error_line(exc)}", file=sys.stderr)
        return 2


# ----------------------------------------------------------------------------- campaign engine
def add_engine_args(p: argparse.ArgumentParser, default_workers: int | None = None,
                    threads: bool = False) -> None:
    """--workers N, --scheduler ADDR, --chunk-size K (and with ``threads`` --threads N): where a
    campaign or study runs (bringup_scripts.studies.engine)."""
    if threads:
        default = "none: the work runs on threads, see --threads"
    elif default_workers is None:
        default = "the CPUs this process may use, or $DASK_SCHEDULER_ADDRESS"
    else:
        default = f"{default_workers}"
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help=f"processes of the embedded Dask LocalCluster, one thread each; 1 runs in this "
                   f"process without Dask (default {default})")
    # only the commands with --threads name it (campaign run and study table have none)
    unset = "neither --workers nor --threads is given" if threads else "--workers is not given"
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help=f"run on an existing Dask scheduler instead (also $DASK_SCHEDULER_ADDRESS when "
                   f"{unset})")
    if threads:
        p.add_argument("--threads", type=int, default=None, metavar="N",
                       help="threads of this process, without Dask (default: the CPUs this process may use; "
                       "the runs are compiled code that releases the GIL, so threads run in parallel "
                       "without a cluster's start-up)")
    p.add_argument("--chunk-size", type=int, default=None, metavar="K",
                   help="scenarios per chunk (default: about 10 chunks per worker, at most 100; results "
                   "do not depend on it)")
    p.set_defaults(default_workers=default_workers, engine_threads=threads)


def execution_from(args: argparse.Namespace):
    """The campaign engine's Execution of --workers/--scheduler/--threads/--chunk-size (workers
    and threads capped at the usable CPUs, with a note)."""
    import os

    from bringup_scripts.studies.engine import SCHEDULER_ENV, Execution

    workers, scheduler, threads = args.workers, args.scheduler, getattr(args, "threads", None)
    if scheduler is not None and workers is not None:
        raise ValueError(f"--scheduler {scheduler} and --workers {workers}: give one (the cluster has its "
                         "own workers)")
    if threads is not None and (workers is not None or scheduler is not None):
        other = f"--workers {workers}" if workers is not None else f"--scheduler {scheduler}"
        raise ValueError(f"--threads {threads} and {other}: give one")
    if args.chunk_size is not None and args.chunk_size < 1:
        raise ValueError(f"--chunk-size {args.chunk_size}: expected a number of scenarios >= 1")
    if (scheduler is None and workers is None and threads is None
            and not os.environ.get(SCHEDULER_ENV, "").strip()):
        workers = getattr(args, "default_workers", None)
    if workers is not None:
        workers = cap_workers(args, workers)
    if threads is not None:
        threads = cap_workers(args, threads, "--threads")
    ex = Execution(workers=workers, scheduler=scheduler, chunk_size=args.chunk_size, threads=threads)
    return ex.or_threads() if getattr(args, "engine_threads", False) else ex
