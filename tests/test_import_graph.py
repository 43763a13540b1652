"""No import cycles inside a package: every relative import, at the top of a module or inside a function (a lazy
import that hides a cycle counts too), read from the source with `ast`."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("flatport", "calib", "reconstruct", "data_synth", "cli")


def _edges(package):
    """module -> the modules of the same package it imports relatively (anywhere in its source)."""
    folder = ROOT / package
    names = {p.stem for p in folder.glob("*.py")}
    edges = {}
    for path in folder.glob("*.py"):
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    deps.add(node.module.split(".")[0])
                else:
                    deps |= {a.name for a in node.names}
        edges[path.stem] = (deps & names) - {path.stem}
    return edges


def _cycle(edges):
    """One import cycle as a list of modules (first = last), or None."""
    state = {}

    def visit(v, path):
        state[v] = "open"
        for w in sorted(edges[v]):
            if state.get(w) == "open":
                return path[path.index(w) :] + [w]
            if w not in state:
                found = visit(w, path + [w])
                if found:
                    return found
        state[v] = "done"
        return None

    for v in sorted(edges):
        if v not in state:
            found = visit(v, [v])
            if found:
                return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycles(package):
    assert _cycle(_edges(package)) is None
