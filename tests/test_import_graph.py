"""The package's import graph has no cycle: every module can be understood (and imported) bottom-up.

Every ``import`` / ``from ... import`` of a ``taravln_local`` module counts, also the ones inside
functions (a lazy import hides a cycle, it does not remove it); only ``if TYPE_CHECKING:`` blocks,
which never run, are left out. ``from pkg import name`` is an edge to ``pkg.name`` when that is a
module, else to ``pkg`` itself.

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
from pathlib import Path

from a2a_builders import write_episode

import taravln_local

ROOT = Path(taravln_local.__file__).resolve().parent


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


def imports_of(path: Path, name: str, modules: set[str]) -> set[str]:
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for other in child.orelse:
                    visit(other)
                continue
            if isinstance(child, ast.Import):
                found.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = package.split(".")
                    anchor = anchor[: len(anchor) - (child.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                for alias in child.names:
                    sub = f"{base}.{alias.name}"
                    found.add(sub if sub in modules else base)
            visit(child)

    visit(ast.parse(path.read_text(encoding="utf-8")))
    return {m for m in found if m in modules and m != name}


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


def test_the_package_import_graph_has_no_cycle():
    modules = module_names()
    graph = {name: imports_of(path, name, set(modules)) for name, path in modules.items()}
    assert len(graph) > 40 and graph["taravln_local.pipeline"]  # the walk saw the package
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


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
import taravln_local, taravln_local.eval.cli, taravln_local.pipeline, taravln_local.recordings.command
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
