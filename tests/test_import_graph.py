"""No import cycles inside a package: every relative import, at the top of a module or inside a function (a lazy
import that hides a cycle counts too), read from the source with `ast`."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("flatport", "calib", "reconstruct", "data_synth", "cli")


def _runtime_nodes(tree):
    """Every node of `tree` but those under `if TYPE_CHECKING:` (annotations only: never imported at run time)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if (
                isinstance(child, ast.If)
                and getattr(child.test, "id", getattr(child.test, "attr", "")) == "TYPE_CHECKING"
            ):
                stack.extend(child.orelse)
            else:
                stack.append(child)


def _edges(package):
    """module -> the modules of the same package it imports relatively (anywhere in its source that runs)."""
    folder = ROOT / package
    names = {p.stem for p in folder.glob("*.py")}
    edges = {}
    for path in folder.glob("*.py"):
        deps = set()
        for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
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
    typed = ast.parse(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import a\nfrom . import b\n"
    )
    assert [
        a.name
        for n in _runtime_nodes(typed)
        if isinstance(n, ast.ImportFrom) and n.level == 1
        for a in n.names
    ] == ["b"]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycles(package):
    assert _cycle(_edges(package)) is None


# ---------------------------------------------------------------- layering: nothing imports a layer above it

# flatport (core) <- {calib, reconstruct} <- data_synth <- cli: the packages each one must not import, in any
# form (at the top of a module or inside a function, `import`, `from`, importlib.import_module or __import__).
# The core is flatport's own modules; its folder flatport/io is a layer above calib (flatport/io/__init__.py).
ABOVE = {
    "flatport": ("calib", "reconstruct", "data_synth", "cli", "io"),
    "flatport/io": ("reconstruct", "data_synth", "cli"),
    "calib": ("data_synth", "cli"),
    "reconstruct": ("data_synth", "cli"),
    "data_synth": ("cli",),
}


def _imported(tree):
    """(line, dotted name) of every module `tree` imports absolutely, including by importlib / __import__."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in ("import_module", "__import__"):
                out += [
                    (node.lineno, a.value)
                    for a in node.args
                    if isinstance(a, ast.Constant) and isinstance(a.value, str)
                ]
    return out


def _upward(package):
    folder = ROOT / package
    bad = []
    for path in sorted(folder.glob("*.py")):
        for line, name in _imported(ast.parse(path.read_text(encoding="utf-8"))):
            parts = name.split(".")
            if parts[0] == "flatport" and len(parts) > 1 and parts[1] in ABOVE[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    return bad


def test_the_layering_check_finds_an_upward_import():
    src = "def f():\n    import importlib\n    return importlib.import_module('flatport.reconstruct')\n"
    assert _imported(ast.parse(src))[-1] == (3, "flatport.reconstruct")
    assert (1, "flatport.cli.main") in _imported(ast.parse("from flatport.cli import main\n"))


@pytest.mark.parametrize("package", sorted(ABOVE))
def test_nothing_imports_a_layer_above_it(package):
    assert _upward(package) == []
