"""The import structure of the five packages and of bringup_scripts (docs/architecture.md), read
from the source.

Every .py file of pkm_msgs_py, pkm_controller, pkm_plant, pkm_shaper and bringup_scripts is
parsed with ``ast``; every import in it (module level or inside a function, absolute or
relative, and ``__import__`` / ``importlib.import_module`` of a constant name) that names a
module of the workspace is an edge of the module graph. The graph must have no cycle, and
an edge between packages must go down the order

    pkm_msgs_py  <  pkm_controller, pkm_plant (same level: neither imports the other)
                 <  pkm_shaper  <  bringup_scripts

Inside bringup_scripts every module has a place in BRINGUP_LEVELS (a subpackage by job, or a
module beside them): a module imports only modules of a lower level or of its own subpackage,
so two subpackages of one level import neither the other. Only the command layer parses
arguments; the bag layer (recording/) imports nothing of the graph, ROS or the rest of
bringup_scripts; no module imports a private name (``_x``) of another; node modules are thin.
Each check is shown failing on a planted fault (test_the_checks_fail_on_planted_faults).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LEVEL = {"pkm_msgs_py": 0, "pkm_controller": 1, "pkm_plant": 1, "pkm_shaper": 2, "bringup_scripts": 3}

#: bringup_scripts by job, from the top: the entry point, the command layer (options and
#: printing), the demo, the graph (composition, goal client, recorder and replay nodes, scenarios,
#: the live calibration), the studies (with campaigns and the engine) and identification, reports
#: of recordings, the offline closed loop, the bag layer, and small helpers.
BRINGUP_LEVELS: tuple[tuple[str, ...], ...] = (
    ("cli",),
    ("commands",),
    ("demo_runs",),
    ("graph",),
    ("studies", "identification"),
    ("reports",),
    ("simulation",),
    ("recording",),
    ("helpers",),
)
#: The modules beside the subpackages that any of them may use (and the package itself).
HELPERS = ("files", "formatting", "cpus", "processes", "plots", "params_yaml", "launch")
COMMAND_LAYER = ("cli", "commands")
#: What the bag layer may import besides the standard library and itself (like mcap-ros2-support).
RECORDING_IMPORTS = {"pkm_msgs_py", "yaml", "mcap", "mcap_ros2", "zstandard", "lz4", "numpy",
                     "ament_index_python"}
NODE_MAX_LINES = 150


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).parts[1:]                # drop the package's source folder
    parts = list(rel[:-1]) + [path.name[:-3].replace(".", "_")]   # launch/pkm.launch.py
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _sources() -> dict[str, Path]:
    out = {}
    for pkg in LEVEL:
        for path in sorted((ROOT / pkg / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


SOURCES = _sources()


def _is_package(name: str) -> bool:
    return SOURCES[name].name == "__init__.py"


def resolve_name(name: str) -> str | None:
    """The workspace module an imported dotted name is (or is inside), None if outside."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in SOURCES:
            return ".".join(parts)
        parts.pop()
    return None


def _imported_names(module: str, tree: ast.AST) -> set[str]:
    """Dotted names of everything the module imports, anywhere in it."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if _is_package(module) else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            names.add(stem)
            # `from package import module` imports that module
            names.update(f"{stem}.{alias.name}" for alias in node.names)
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Name) and node.func.id == "__import__")
                   or (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module"))):
            names.add(node.args[0].value)
    return names


def _graph() -> dict[str, set[str]]:
    graph = {}
    for module, path in SOURCES.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        targets = {resolve_name(n) for n in _imported_names(module, tree)}
        graph[module] = {t for t in targets if t is not None and t != module}
    return graph


GRAPH = _graph()


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a path that returns to its start) per strongly connected component."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def connect(v: str) -> None:                 # Tarjan, recursive (the graph is ~100 nodes)
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(comp)

    for v in sorted(graph):
        if v not in index:
            connect(v)

    cycles = []
    for comp in components:
        start = min(comp)
        path, seen = [start], {start}
        while True:                               # walk inside the component back to start
            nxt = sorted(w for w in graph[path[-1]] if w in comp)
            back = start in nxt
            if back:
                cycles.append(path + [start])
                break
            step = next((w for w in nxt if w not in seen), nxt[0])
            path.append(step)
            seen.add(step)
    return cycles


def _upward_edges(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for a, targets in sorted(graph.items()):
        pa = a.split(".")[0]
        for b in sorted(targets):
            pb = b.split(".")[0]
            if pa != pb and LEVEL[pb] >= LEVEL[pa]:
                bad.append(f"{a} -> {b}")
    return bad


def test_every_package_is_read():
    for pkg in LEVEL:
        assert pkg in SOURCES and len([m for m in SOURCES if m.split(".")[0] == pkg]) >= 2, pkg
    # the graph sees function-level and relative imports (known edges of the code)
    assert "bringup_scripts.studies.refine" in GRAPH["bringup_scripts.commands.study"]
    assert "bringup_scripts.recording.bag" in GRAPH["bringup_scripts.recording"]


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert _upward_edges({"pkm_plant.x": {"pkm_controller.y"}, "pkm_controller.y": set()}) == [
        "pkm_plant.x -> pkm_controller.y"]


def test_no_import_cycles():
    cycles = _cycles(GRAPH)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_packages_import_only_downwards():
    bad = _upward_edges(GRAPH)
    assert not bad, ("imports against the package order (pkm_msgs_py < pkm_controller, pkm_plant < "
                     "pkm_shaper < bringup_scripts):\n" + "\n".join(bad))


# ----------------------------------------------------------------------------- inside bringup_scripts
def _group(module: str) -> str:
    """The place of a bringup_scripts module: its subpackage, or ``helpers``."""
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in HELPERS:
        return "helpers"
    return parts[1]


def _rank(group: str) -> int | None:
    for i, level in enumerate(BRINGUP_LEVELS):
        if group in level:
            return len(BRINGUP_LEVELS) - i
    return None


def _bringup_violations(graph: dict[str, set[str]]) -> list[str]:
    """Edges of bringup_scripts that do not go down BRINGUP_LEVELS (up, or sideways between two
    subpackages of one level)."""
    bad = []
    for a, targets in sorted(graph.items()):
        if not a.startswith("bringup_scripts"):
            continue
        ga = _group(a)
        for b in sorted(targets):
            if not b.startswith("bringup_scripts"):
                continue
            gb = _group(b)
            if ga != gb and not (_rank(ga) or 0) > (_rank(gb) or 0):
                bad.append(f"{a} ({ga}) -> {b} ({gb})")
    return bad


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _private_imports(module: str, tree: ast.AST) -> list[str]:
    """Private names (``_x``) of another workspace module that ``module`` imports or reads."""
    bad = []
    aliases: dict[str, str] = {}           # local name -> workspace module it is bound to
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                target = resolve_name(a.name)
                if target is not None and target != module:
                    if any(_is_private(p) for p in a.name.split(".")):
                        bad.append(f"{module}: import {a.name}")
                    aliases[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            stem = next(iter(_imported_names(module, ast.Module(body=[node], type_ignores=[]))), "")
            stems = _imported_names(module, ast.Module(body=[node], type_ignores=[]))
            base = min(stems, key=len) if stems else stem
            target = resolve_name(base) if base else None
            if target is None or target == module:
                continue
            for a in node.names:
                if _is_private(a.name):
                    bad.append(f"{module}: {a.name} from {base}")
                full = f"{base}.{a.name}"
                if full in SOURCES:
                    aliases[a.asname or a.name] = full
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and _is_private(node.attr) and isinstance(node.value, ast.Name)
                and node.value.id in aliases and resolve_name(aliases[node.value.id]) not in (None, module)):
            bad.append(f"{module}: {node.value.id}.{node.attr} of {aliases[node.value.id]}")
    return bad


def _external_roots(module: str, tree: ast.AST) -> set[str]:
    """Top-level names of the modules outside the workspace that ``module`` imports (rclpy's
    serialization functions, pure CDR code, do not count: a bag writer handed an rclpy message
    serialises it)."""
    return {n.split(".")[0] for n in _imported_names(module, tree)
            if n and resolve_name(n) is None and not n.startswith("rclpy.serialization")}


BRINGUP = sorted(m for m in SOURCES if m.startswith("bringup_scripts"))
TREES = {m: ast.parse(SOURCES[m].read_text(), filename=str(SOURCES[m])) for m in SOURCES}


def test_every_bringup_module_has_a_place():
    homeless = [m for m in BRINGUP if _rank(_group(m)) is None]
    assert not homeless, f"modules of bringup_scripts outside BRINGUP_LEVELS (give them a place): {homeless}"
    subpackages = {_group(m) for m in BRINGUP} - {"helpers", "cli", "demo_runs"}
    assert len(subpackages) >= 7, subpackages        # commands + six libraries by job
    beside = sorted(m for m in BRINGUP if len(m.split(".")) == 2 and not _is_package(m))
    assert len(beside) <= 9, f"too many modules beside the subpackages: {beside}"


def test_bringup_subpackages_import_only_downwards():
    bad = _bringup_violations(GRAPH)
    order = " > ".join(", ".join(level) for level in BRINGUP_LEVELS)
    assert not bad, f"imports against bringup_scripts' order ({order}):\n" + "\n".join(bad)


def test_only_the_command_layer_parses_arguments():
    bad = [m for m in BRINGUP
           if _group(m) not in COMMAND_LAYER and "argparse" in _imported_names(m, TREES[m])]
    assert not bad, f"libraries take values, commands take arguments; argparse in {bad}"


def test_the_bag_layer_imports_only_pkm_msgs_py_mcap_and_yaml():
    """(and the package's helpers beside the subpackages: files, formatting)"""
    for m in BRINGUP:
        if _group(m) != "recording":
            continue
        ours = sorted(t for t in GRAPH[m] if t.startswith("bringup_scripts")
                      and _group(t) not in ("recording", "helpers"))
        assert not ours, f"{m} imports {ours}"
        other = _external_roots(m, TREES[m]) - RECORDING_IMPORTS - set(sys.stdlib_module_names) - set(LEVEL)
        assert not other, f"{m} imports {sorted(other)} (the bag layer: pkm_msgs_py, mcap, yaml only)"


def test_no_module_imports_a_private_name_of_another():
    bad = sorted({line for m in SOURCES for line in _private_imports(m, TREES[m])})
    assert not bad, ("private names used across modules (make them public or move the code):\n"
                     + "\n".join(bad))


NODE_MODULES = sorted(m for m, p in SOURCES.items() if p.name.endswith("_node.py"))


def test_every_node_is_checked():
    assert {"pkm_plant.plant_node", "pkm_shaper.shaper_node", "pkm_controller.controller_node",
            "bringup_scripts.graph.recorder_node"} <= set(NODE_MODULES)


@pytest.mark.parametrize("node", NODE_MODULES)
def test_node_modules_are_thin_shells(node):
    """A node module stays a readable shell (docs/architecture.md): at most 150 lines, a class
    docstring, the ros2/examples main() pattern; its logic lives in a ROS-free core."""
    path = SOURCES[node]
    tree = TREES[node]
    assert len(path.read_text().splitlines()) <= NODE_MAX_LINES, f"{node}: move logic into its ROS-free core"
    classes = [n for n in tree.body if isinstance(n, ast.ClassDef)]
    assert classes and all(ast.get_docstring(c) for c in classes), f"{node}: a node class without a docstring"
    if not node.startswith("bringup_scripts"):      # a `ros2 run` entry point: the ros2/examples main()
        assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body)


def test_the_checks_fail_on_planted_faults():
    """Each check above, given the real graph with one fault planted, reports exactly it."""
    def planted(a, b):
        graph = {m: set(t) for m, t in GRAPH.items()}
        graph[a].add(b)
        return graph

    def new_violations(graph):
        return sorted(set(_bringup_violations(graph)) - set(_bringup_violations(GRAPH)))

    # an upward import: the bag layer reading the reports
    up = planted("bringup_scripts.recording.bag", "bringup_scripts.reports.recording_report")
    assert new_violations(up) == [
        "bringup_scripts.recording.bag (recording) -> bringup_scripts.reports.recording_report (reports)"]
    # sideways: two subpackages of one level; into the command layer
    assert len(new_violations(planted("bringup_scripts.studies.table",
                                      "bringup_scripts.identification.calibration"))) == 1
    assert len(new_violations(planted("bringup_scripts.simulation.runner",
                                      "bringup_scripts.commands.common"))) == 1
    # a cycle: b -> a for an existing edge a -> b
    a = "bringup_scripts.recording.bag"
    b = sorted(t for t in GRAPH[a] if t.startswith("bringup_scripts"))[0]
    cycles = _cycles(planted(b, a))
    assert len(cycles) == 1 and {a, b} <= set(cycles[0])
    # a private import, as a name and as an attribute of an imported module
    tree = ast.parse("from bringup_scripts.recording.bag import BagWriter, _write_metadata\n"
                     "import bringup_scripts.graph.bringup as g\n"
                     "def f():\n    return g._GoalClient, g.compose\n")
    assert _private_imports("bringup_scripts.identification.calibration", tree) == [
        "bringup_scripts.identification.calibration: _write_metadata from bringup_scripts.recording.bag",
        "bringup_scripts.identification.calibration: g._GoalClient of bringup_scripts.graph.bringup"]
    # its own private names are the module's business
    assert _private_imports("bringup_scripts.recording.bag", ast.parse("from bringup_scripts.recording.bag "
                                                                        "import _x\n")) == []
    # argparse and a ROS import in the bag layer
    assert "argparse" in _imported_names("bringup_scripts.reports.x", ast.parse("import argparse\n"))
    ros = ast.parse("from rclpy.node import Node\n")
    assert _external_roots("bringup_scripts.recording.x", ros) == {"rclpy"}


# ----------------------------------------------------------------------------- a repository that stands alone
SKIP_DIRS = {".git", ".venv", "build", "install", "log", "results", "__pycache__", ".pytest_cache",
             ".ruff_cache"}
TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".txt", ".cfg", ".toml", ".ini", ".xml", ".json", ".urdf",
                 ".launch"}


def _text_files():
    import os

    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in SKIP_DIRS and not d.endswith(".egg-info")]
        for f in files:
            path = Path(folder) / f
            if path.suffix in TEXT_SUFFIXES or f in ("Makefile", "LICENSE"):
                yield path


#: What a file outside the repository is cited as (split so that this file does not cite it): the
#: design card by name or by section number (either spelling), the shared folder.
OUTSIDE = ("DESIGN" + ".md", "DESIGN" + " §", "shared" + "/", "STYLE" + ".md", "esign" + " section",
           "esign" + " §")


def test_nothing_cites_a_file_outside_the_repository():
    bad = []
    for path in _text_files():
        text = path.read_text(errors="replace")
        bad += [f"{path.relative_to(ROOT)}: {word}" for word in OUTSIDE if word in text]
    assert not bad, ("citations of files that a clone does not have (docs/design-notes.md holds the "
                     "design):\n" + "\n".join(bad))


def test_readme_examples_use_files_in_the_repository_or_made_by_an_earlier_example():
    """Every file a README example reads (--params, --plant-params, campaign run SPEC, a docs/ or
    bringup_scripts/ path) is in the repository, or an earlier example writes it (--out)."""
    made: set[str] = set()
    missing = []
    for line in (ROOT / "README.md").read_text().splitlines():
        words = line.split("#", 1)[0].split()
        if ".venv/bin/pkm" not in words:
            continue
        for i, w in enumerate(words[:-1]):
            arg = words[i + 1]
            if w == "--out":
                made.add(arg)
                made.add(str(Path(arg).with_suffix("")) + "_recording/")   # pkm calibrate's recording
            elif w in ("--params", "--plant-params") or (w == "run" and "campaign" in words):
                if arg not in made and not (ROOT / arg).exists():
                    missing.append(line.strip())
        missing += [line.strip() for w in words if w.startswith(("docs/", "bringup_scripts/"))
                    and w not in made and not (ROOT / w).exists()]
    assert not missing, "README examples that need a file nothing provides:\n" + "\n".join(missing)
