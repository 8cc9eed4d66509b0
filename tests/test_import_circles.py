"""No import circle among the package's modules, counting the imports inside functions (issue 32, item 1).

A function-level import closes a circle at run time but leaves it in the code: a reader cannot
tell which module stands on which. Every module of ``meshlab_rnn`` is parsed with :mod:`ast`;
an edge ``A -> B`` is any ``import`` or ``from ... import`` in ``A``, at any depth, that names the
module ``B`` (or a name defined in ``B``), and any ``importlib.import_module("meshlab_rnn.B")``. The package a module lies in is not an edge of its
own: importing ``cli.base`` runs ``cli/__init__.py``, but ``base`` uses nothing of it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import meshlab_rnn

ROOT = Path(meshlab_rnn.__file__).parent



def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        parts = p.relative_to(ROOT.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def imported_from(node: ast.ImportFrom, package: str) -> str:
    """The module a ``from ... import`` in a module of ``package`` names, relative levels resolved."""
    if not node.level:
        return node.module or ""
    base = package.split(".")
    base = ".".join(base[: len(base) - (node.level - 1)])
    return f"{base}.{node.module}" if node.module else base


def import_graph() -> dict[str, dict[str, set[str]]]:
    """``{module: {imported module: names taken}}`` over every import statement of every module."""
    mods = _modules()
    graph: dict[str, dict[str, set[str]]] = {m: {} for m in mods}

    def known(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [(a.name, a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                where = imported_from(node, package)
                for a in node.names:  # a submodule, else a name of the module ``where``
                    targets.append((f"{where}.{a.name}" if f"{where}.{a.name}" in mods else where, a.name))
            elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
                # importlib.import_module("meshlab_rnn.x") / __import__: an import all the same
                fn = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                if fn in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                    targets = [(node.args[0].value, f"import_module({node.args[0].value!r})")]
            for target, name in targets:
                t = known(target)
                if t is not None and t != mod and t.startswith("meshlab_rnn"):
                    graph[mod].setdefault(t, set()).add(name)
    return graph


def circles(graph) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _describe(graph, comp) -> str:
    return "; ".join(f"{a} -> {b}: {', '.join(sorted(graph[a][b]))}" for a in sorted(comp) for b in sorted(graph[a])
                     if b in comp)


def test_the_graph_sees_imports_inside_functions_and_relative_ones():
    g = import_graph()
    # cli/parser.py imports the command modules inside a function only (the lazy dispatch)
    assert {"meshlab_rnn.cli.apply", "meshlab_rnn.cli.model", "meshlab_rnn.cli.inspect"} <= set(g["meshlab_rnn.cli.parser"])
    assert "meshlab_rnn.cli.base" in g["meshlab_rnn.cli.apply"] and "UsageError" in g["meshlab_rnn.cli.apply"]["meshlab_rnn.cli.base"]
    assert "meshlab_rnn.batch" in g["meshlab_rnn.cli.apply"]  # ``from ..batch import`` inside cmd_batch
    # a made-up circle is found, and named
    toy = {"a": {"b": {"x"}}, "b": {"c": {"y"}}, "c": {"a": {"z"}}, "d": {"a": {"w"}}}
    assert circles(toy) == [{"a", "b", "c"}] and "c -> a: z" in _describe(toy, {"a", "b", "c"})


def test_no_import_circle_among_the_packages_modules():
    g = import_graph()
    found = circles(g)
    assert not found, "import circles: " + " | ".join(_describe(g, c) for c in found)
    # the last one ran through the mixture, the router and models/ (issue 32): each now stands on the one below
    assert "meshlab_rnn.routing" not in g["meshlab_rnn.mixture"] and "meshlab_rnn.models" not in g["meshlab_rnn.routing"]
    # the command-line package was one (cli.py <-> _cli_model.py, _cli_inspect.py): base imports no command
    assert not any(m.startswith("meshlab_rnn.cli") for c in found for m in c)
    assert not any(b.startswith("meshlab_rnn.cli.") and b != "meshlab_rnn.cli.base" for b in g["meshlab_rnn.cli.base"])
