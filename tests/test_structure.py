"""The import structure of the five packages (docs/architecture.md), read from the source.

Every .py file of pkm_msgs_py, pkm_controller, pkm_plant, pkm_shaper and bringup_scripts is
parsed with ``ast``; every import in it (module level or inside a function, absolute or
relative, and ``__import__`` / ``importlib.import_module`` of a constant name) that names a
module of the workspace is an edge of the module graph. The graph must have no cycle, and
an edge between packages must go down the order

    pkm_msgs_py  <  pkm_controller, pkm_plant (same level: neither imports the other)
                 <  pkm_shaper  <  bringup_scripts

Inside bringup_scripts the command layer (cli.py, commands/) is on top: nothing imports
cli.py, and the libraries (analysis/, logs/, runner.py) neither import the command layer
nor parse arguments.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LEVEL = {"pkm_msgs_py": 0, "pkm_controller": 1, "pkm_plant": 1, "pkm_shaper": 2, "bringup_scripts": 3}
LIBRARIES = ("bringup_scripts.analysis", "bringup_scripts.campaign", "bringup_scripts.logs",
             "bringup_scripts.runner")
COMMAND_LAYER = ("bringup_scripts.cli", "bringup_scripts.commands")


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


def _resolve(name: str) -> str | None:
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
        targets = {_resolve(n) for n in _imported_names(module, tree)}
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
    assert "bringup_scripts.analysis.refine" in GRAPH["bringup_scripts.commands.study"]
    assert "bringup_scripts.logs.bag" in GRAPH["bringup_scripts.logs"]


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


def test_nothing_imports_the_cli():
    users = sorted(m for m, targets in GRAPH.items() if "bringup_scripts.cli" in targets)
    assert not users, f"cli.py is the dispatcher only; imported by {users}"


@pytest.mark.parametrize("library", LIBRARIES)
def test_libraries_do_not_import_the_command_layer_or_argparse(library):
    for module, path in SOURCES.items():
        if module != library and not module.startswith(library + "."):
            continue
        up = sorted(t for t in GRAPH[module] if t.startswith(COMMAND_LAYER))
        assert not up, f"{module} imports the command layer: {up}"
        names = _imported_names(module, ast.parse(path.read_text()))
        assert "argparse" not in names, f"{module} parses arguments (that belongs in commands/)"


@pytest.mark.parametrize("node", ["pkm_plant/pkm_plant/plant_node.py", "pkm_shaper/pkm_shaper/shaper_node.py",
                                  "pkm_controller/pkm_controller/controller_node.py"])
def test_node_modules_are_thin_shells(node):
    """A node module stays a readable shell (docs/architecture.md): at most 150 lines, a class
    docstring, the ros2/examples main() pattern; its logic lives in a ROS-free core."""
    path = ROOT / node
    tree = ast.parse(path.read_text())
    assert len(path.read_text().splitlines()) <= 150, f"{node}: move logic into its ROS-free core"
    classes = [n for n in tree.body if isinstance(n, ast.ClassDef)]
    assert classes and all(ast.get_docstring(c) for c in classes), f"{node}: a node class without a docstring"
    assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body)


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


#: What a file outside the repository is cited as (split so that this file does not cite it).
OUTSIDE = ("DESIGN" + ".md", "shared" + "/", "STYLE" + ".md")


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
