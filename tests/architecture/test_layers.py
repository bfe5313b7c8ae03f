"""The package is a staircase: each layer imports only from itself and the layers below.

Read from the source with ``ast`` (nothing is imported): every ``magfit`` import must go
to the same layer or a lower one, the modules of one layer must not import each other in
a circle, and a function-local import is allowed only for an optional third-party
dependency (never for a magfit module, whose dependencies must be visible at the top).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "magfit"
#: Bottom to top.
LAYERS = (
    "core",
    "io",
    "attitude",
    "analysis",
    "methods",
    "studies",
    "outputs",
    "live",
    "batch",
    "cli",
)
#: Third-party modules that may be imported inside a function: optional extras, or heavy
#: modules a command needs only sometimes (start-up time).
LOCAL_OK = {
    "matplotlib",
    "pygeomag",
    "rosbags",
    "pyulog",
    "tqdm",
    "pandas",
    "yaml",
    "scipy",
    "threadpoolctl",
    "pyarrow",
    "dask",
    "distributed",
    "fsspec",
    "serial",
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in SRC.rglob("*.py"):
        parts = path.relative_to(SRC.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


MODULES = _modules()


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if len(parts) < 2 or parts[1] not in LAYERS:
        return None  # the facade (magfit/__init__.py, __main__.py)
    return LAYERS.index(parts[1])


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """(module, line, inside a function) for every import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    local = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            nodes = (n for n in ast.walk(node) if isinstance(n, (ast.Import, ast.ImportFrom)))
            local.update(id(n) for n in nodes)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno, id(node) in local) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: use absolute magfit imports"
            base = node.module or ""
            for a in node.names:
                full = f"{base}.{a.name}"
                out.append((full if full in MODULES else base, node.lineno, id(node) in local))
    return out


def _edges() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for module, path in MODULES.items():
        for target, _, _ in _imports(path):
            if target.split(".")[0] == "magfit" and target in MODULES and target != module:
                graph[module].add(target)
    return graph


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_staircase(module):
    mine = _layer(module)
    if mine is None:
        return
    for target, line, _ in _imports(MODULES[module]):
        if target.split(".")[0] != "magfit":
            continue
        theirs = _layer(target)
        assert theirs is not None and theirs <= mine, (
            f"{module}:{line} imports {target}, which is a layer above ({LAYERS[mine]})"
        )


@pytest.mark.parametrize("module", sorted(MODULES))
def test_function_local_imports_are_optional_dependencies_only(module):
    for target, line, local in _imports(MODULES[module]):
        if local:
            top = target.split(".")[0]
            assert top in LOCAL_OK, f"{module}:{line}: move `import {target}` to module level"


def test_no_import_cycles():
    graph = _edges()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = [*stack[stack.index(nxt) :], nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_every_subpackage_is_a_known_layer():
    found = {p.name for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert found == set(LAYERS)
