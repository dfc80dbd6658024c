"""Repository structure: no import cycles between the project's modules, no people named."""

from __future__ import annotations

import ast
import subprocess

from tests.conftest import REPO

PACKAGES = ("shared", "edge", "companion", "tools")


def _module(path_parts: tuple[str, ...]) -> str:
    parts = list(path_parts)
    parts[-1] = parts[-1].removesuffix(".py")
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> project modules it imports (at any depth: lazy imports count too)."""
    files = {_module(p.relative_to(REPO).parts): p
             for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        for node in ast.walk(ast.parse(path.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for n in names:
                if n in files and n != mod:
                    graph[mod].add(n)
    return graph


def test_no_import_cycles() -> None:
    graph = import_graph()
    # Package __init__ files re-exporting their own modules are not cycles of concepts.
    edges = {m: {d for d in ds if not (m.startswith(d + ".") or d.startswith(m + "."))}
             for m, ds in graph.items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(edges[m]):
            if state.get(d) == 1:
                cycles.append([*stack[stack.index(d):], d])
            elif d not in state:
                visit(d, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [])
    assert cycles == []


def test_code_names_modules_not_people() -> None:
    out = subprocess.run(["git", "grep", "-nE", r"[Ee]ngineer [A-Z]\b"], cwd=REPO,
                         capture_output=True, text=True)
    assert out.stdout == ""
