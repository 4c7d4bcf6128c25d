"""The package's import graph: no cycle, imports at module top, and the layers point one way.

Every ``import`` / ``from ... import`` of a ``taravln_local`` module counts, also the ones inside
functions (a lazy import hides a cycle, it does not remove it) and the ones under ``if TYPE_CHECKING:``
(a cycle that only type checkers follow still means neither module can be read without the other).
``from pkg import name`` is an edge to ``pkg.name`` when that is a module, else to ``pkg`` itself.

- No cycle among the package's modules.
- Our own modules are imported at module top: a function-level import is kept only where the module it
  imports needs a heavy optional library when imported, or where :data:`LAZY_IMPORTS_ALLOWED` says why.
- Three dependencies that would run the wrong way (:data:`FORBIDDEN`) stay absent.
- Every module file name (and package name) is used once in the tree.

Optional libraries (the ``video`` extra's PyAV) are imported only where declared and only inside functions,
and the package -- ``prepare --check`` included -- works with the library blocked; ``prepare`` then says
which extra to install.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pytest
from a2a_builders import write_episode

import taravln_local

ROOT = Path(taravln_local.__file__).resolve().parent

#: libraries too heavy (or too optional) for ``import taravln_local``: a module that needs one at import
#: time may be imported lazily, inside the function that needs it
HEAVY = {"torch", "transformers", "httpx", "matplotlib", "av", "bert_score", "xgrammar", "bitsandbytes",
         "accelerate"}

#: function-level imports of our own modules that have no heavy reason, by importing module: why each stays
LAZY_IMPORTS_ALLOWED = {
}

#: (importer prefix, imported prefix, why that direction is wrong): no module under the first may import one
#: under the second, at any level, type-only imports included
FORBIDDEN = [
    ("taravln_local.report", "taravln_local.backends",
     "a report reads output folders; it names runs from their config, never from backend code"),
    ("taravln_local.config", "taravln_local.runner",
     "the configuration is read before a runner exists; choices the runner offers belong to the config"),
    ("taravln_local.data", "taravln_local.protocol",
     "episodes and frames come before any evaluator revision (the horizons live in timecode.py)"),
]


@dataclass(frozen=True)
class Edge:
    target: str  # the imported module (or the package, for a name that is not a module)
    line: int
    in_function: bool  # inside a def (or lambda): runs when called, not at import
    type_only: bool  # under ``if TYPE_CHECKING:``: never runs


def module_names() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
           (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _targets(node: ast.Import | ast.ImportFrom, package: str, modules: set[str]) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        anchor = package.split(".")
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join(anchor + ([base] if base else []))
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]


def edges_of(path: Path, name: str, modules: set[str]) -> list[Edge]:
    """Every import in ``path`` of another module of ``modules``, with where it sits."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found: list[Edge] = []

    def visit(node: ast.AST, in_function: bool, type_only: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for body in child.body:
                    visit_one(body, in_function, True)
                for other in child.orelse:
                    visit_one(other, in_function, type_only)
            else:
                visit_one(child, in_function, type_only)

    def visit_one(child: ast.AST, in_function: bool, type_only: bool) -> None:
        if isinstance(child, (ast.Import, ast.ImportFrom)):
            found.extend(Edge(t, child.lineno, in_function, type_only) for t in _targets(child, package, modules)
                         if t in modules and t != name)
        in_function = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        visit(child, in_function, type_only)

    visit(ast.parse(path.read_text(encoding="utf-8")), False, False)
    return found


def imports_of(path: Path, name: str, modules: set[str]) -> set[str]:
    return {e.target for e in edges_of(path, name, modules)}


def package_graph() -> dict[str, list[Edge]]:
    modules = module_names()
    return {name: edges_of(path, name, set(modules)) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 = on the stack, 2 = done
    stack: list[str] = []

    def dfs(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                cycle = dfs(nxt)
                if cycle:
                    return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = dfs(node)
            if cycle:
                return cycle
    return None


def test_the_package_import_graph_has_no_cycle_type_only_imports_included():
    graph = {name: {e.target for e in edges} for name, edges in package_graph().items()}
    assert len(graph) > 40 and graph["taravln_local.commands.run_command"]  # the walk saw the package
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_edge_finder_tells_module_top_function_and_type_only_imports_apart(tmp_path):
    pkg = tmp_path / "p"
    pkg.mkdir()
    src = pkg / "m.py"
    src.write_text("from typing import TYPE_CHECKING\nimport p.a\nif TYPE_CHECKING:\n    from p import b\n"
                   "else:\n    from . import c\ndef f():\n    from .a import x\n    if TYPE_CHECKING:\n"
                   "        import p.b\n")
    edges = edges_of(src, "p.m", {"p", "p.a", "p.b", "p.c", "p.m"})
    assert [(e.target, e.line, e.in_function, e.type_only) for e in edges] == [
        ("p.a", 2, False, False), ("p.b", 4, False, True), ("p.c", 6, False, False),
        ("p.a", 8, True, False), ("p.b", 10, True, True)]


def heavy_at_import(graph: dict[str, list[Edge]], paths: dict[str, Path]) -> set[str]:
    """Modules whose import needs a :data:`HEAVY` library: directly, or through a module-top import of ours."""
    direct = set()
    for name, path in paths.items():
        for node in ast.parse(path.read_text(encoding="utf-8")).body:  # module top only
            libs = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                   [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            if any(lib.split(".")[0] in HEAVY for lib in libs):
                direct.add(name)
    heavy, grew = set(direct), True
    while grew:
        grew = False
        for name, edges in graph.items():
            if name not in heavy and any(e.target in heavy for e in edges if not e.in_function and not e.type_only):
                heavy.add(name)
                grew = True
    return heavy


def test_our_modules_are_imported_at_module_top_unless_a_heavy_library_needs_laziness():
    graph, paths = package_graph(), module_names()
    heavy = heavy_at_import(graph, paths)
    lazy = [(name, e) for name, edges in graph.items() for e in edges if e.in_function and not e.type_only]
    wrong = [f"{name}:{e.line} imports {e.target} inside a function; import it at module top (or say why in "
             "LAZY_IMPORTS_ALLOWED)" for name, e in lazy if e.target not in heavy and name not in LAZY_IMPORTS_ALLOWED]
    assert not wrong, "\n".join(wrong)
    stale = set(LAZY_IMPORTS_ALLOWED) - {name for name, _ in lazy}
    assert not stale, f"no function-level import left in {sorted(stale)}: remove it from LAZY_IMPORTS_ALLOWED"


@pytest.mark.parametrize("importer, imported, why", FORBIDDEN, ids=[f"{a}-{b}".replace("taravln_local.", "")
                                                                    for a, b, _ in FORBIDDEN])
def test_a_wrong_way_dependency_is_absent(importer: str, imported: str, why: str):
    def under(name: str, prefix: str) -> bool:
        return name == prefix or name.startswith(prefix + ".")

    found = {f"{name}:{e.line} imports {e.target}" for name, edges in package_graph().items() for e in edges
             if under(name, importer) and under(e.target, imported)}
    assert not found, f"{why}:\n" + "\n".join(sorted(found))


def test_every_module_name_is_used_once_in_the_tree():
    names = Counter(name.rsplit(".", 1)[-1] for name in module_names() if name != "taravln_local")
    twice = sorted(n for n, count in names.items() if count > 1)
    assert not twice, f"module / package names used more than once: {twice}"


# Optional libraries: the core package imports without them. Each may be imported only by the modules named
# here, and only inside a function (a module-level import would make ``import taravln_local...`` need it).
OPTIONAL_IMPORTERS = {"av": {"taravln_local.recordings.frames"}}


def optional_imports(path: Path) -> list[tuple[str, int, bool]]:
    """``(library, line, at_module_level)`` for every import of an :data:`OPTIONAL_IMPORTERS` library."""
    found = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            names = []
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and not child.level:
                names = [child.module or ""]
            for name in names:
                top = name.split(".")[0]
                if top in OPTIONAL_IMPORTERS:
                    found.append((top, child.lineno, not in_function))
            visit(child, inner)

    visit(ast.parse(path.read_text(encoding="utf-8")), False)
    return found


def test_the_video_library_is_imported_only_by_the_frame_sampler_and_only_inside_functions():
    seen = []
    for name, path in module_names().items():
        for lib, line, top_level in optional_imports(path):
            seen.append((lib, name))
            assert name in OPTIONAL_IMPORTERS[lib], f"{name}:{line} imports {lib}; only {OPTIONAL_IMPORTERS[lib]} may"
            assert not top_level, f"{name}:{line} imports {lib} at module level: the package would need it"
    assert ("av", "taravln_local.recordings.frames") in seen  # the walk found the one place


def test_the_optional_import_finder_tells_module_level_from_function_level(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("import av\ntry:\n    from av.video import frame\nexcept ImportError:\n    pass\n"
                   "def f():\n    import av\n")
    assert optional_imports(src) == [("av", 1, True), ("av", 3, True), ("av", 7, False)]


BLOCK_AV = """
import sys
class NoAV:
    def find_spec(self, name, path=None, target=None):
        if name == "av" or name.startswith("av."):
            raise ImportError("No module named 'av' (blocked by the test)")
sys.meta_path.insert(0, NoAV())
sys.modules.pop("av", None)
import taravln_local, taravln_local.eval.cli, taravln_local.commands.run_command, taravln_local.commands.prepare_command
import taravln_local.recordings.frames, taravln_local.recordings.example
assert "av" not in sys.modules
sys.exit(taravln_local.eval.cli.main(sys.argv[1:]))
"""


def _without_av(*args: str):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parent.parent),
                                                        os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-c", BLOCK_AV, *args], capture_output=True, text=True, env=env,
                          timeout=60, check=False)


def test_without_pyav_the_package_imports_and_prepare_names_the_extra(tmp_path):
    labels = tmp_path / "l.jsonl"
    labels.write_text(json.dumps({"episode_id": "farm_1", "video": "a.mp4", "instruction": "Go.", "length": -1.0,
                                  "label": [{"time_range": [0, 999], "action": "[STOP]"}]}) + "\n")
    proc = _without_av("prepare", "--videos", str(tmp_path), "--labels", str(labels),
                       "--output_path", str(tmp_path / "ds"))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [("error: prepare decodes videos with PyAV, which is not installed: "
                                                 "pip install 'taravln_local[video]' (or pip install av)")]
    assert not (tmp_path / "ds").exists()
    # --check needs no video library
    write_episode(tmp_path / "authors", "farm_1", [(0, 2.0, "[FORWARD]"), (2.0, 999, "[STOP]")])
    proc = _without_av("prepare", "--output_path", str(tmp_path / "authors"), "--check")
    assert proc.returncode == 0, proc.stderr
    assert "check: 1 episode: 1 ok" in proc.stdout
