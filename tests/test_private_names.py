"""No module of the package uses another module's private names (issue 32, item 3).

A private name used from another module is a public API without a contract. Every module of
``meshlab_rnn`` is parsed with :mod:`ast` and three kinds of use are counted:

* ``from meshlab_rnn.x import _name`` (relative or absolute, at any depth);
* ``x._name`` where ``x`` is a package module bound by an import;
* ``obj._name`` on any other object (an instance, a class, ``stage["clusterer"]``) where
  ``_name`` is defined by another package module but not by this one: a method or attribute of a
  class of another module (``self._name`` and ``cls._name`` count too when the module defines no
  such name: an inherited private, such as ``_check_fitted``, is defined by the base class's module
  and allowed by :data:`INHERITED`).

Dunder names are not private. The module ``_meshset.py`` is private to the package, but the names
it gives ``meshset_filters`` are its public ones.
"""

from __future__ import annotations

import ast

from tests.test_import_circles import _modules, imported_from

#: Private names that a class hands down to the subclasses of other modules (the estimator base's).
INHERITED = {"_check_fitted", "_get_param_names", "_changed_params"}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _defined(tree) -> set[str]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            out.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            out.add(node.attr)
        elif isinstance(node, ast.arg):
            out.add(node.arg)
        elif isinstance(node, ast.alias):
            out.add(node.asname or node.name.split(".")[0])
    return out


def private_uses() -> list[str]:
    """Every use of another module's private name, as ``"module: what"``."""
    mods = _modules()
    trees = {m: ast.parse(p.read_text(), str(p)) for m, p in mods.items()}
    defined = {m: _defined(t) for m, t in trees.items()}
    anywhere = set().union(*defined.values())
    found = []
    for mod, tree in trees.items():
        package = mod if mods[mod].name == "__init__.py" else mod.rpartition(".")[0]
        bound = {}  # local name -> package module it stands for
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                where = imported_from(node, package)
                if not where.startswith("meshlab_rnn"):
                    continue
                for a in node.names:
                    if f"{where}.{a.name}" in mods:
                        bound[a.asname or a.name] = f"{where}.{a.name}"
                    elif _private(a.name) and where != mod:
                        found.append(f"{mod}: from {where} import {a.name}")
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in mods and a.asname:
                        bound[a.asname] = a.name
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and _private(node.attr)):
                continue
            if isinstance(node.value, ast.Name) and node.value.id in bound:
                if bound[node.value.id] != mod:
                    found.append(f"{mod}: {ast.unparse(node)}")
            elif node.attr in anywhere and node.attr not in defined[mod] and node.attr not in INHERITED:
                found.append(f"{mod}: {ast.unparse(node)}")
    return sorted(set(found))


def test_the_check_sees_each_kind_of_private_use(tmp_path, monkeypatch):
    import tests.test_import_circles as circles

    pkg = tmp_path / "meshlab_rnn"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def _helper():\n    pass\n\nclass A:\n    def _method(self):\n        pass\n")
    (pkg / "b.py").write_text(
        "from .a import _helper\nfrom . import a as mod_a\n\n"
        "def f(obj):\n    mod_a._helper()\n    obj._method()\n    obj._unknown_elsewhere()\n"
    )
    monkeypatch.setattr(circles, "ROOT", pkg)
    assert private_uses() == [
        "meshlab_rnn.b: from meshlab_rnn.a import _helper",
        "meshlab_rnn.b: mod_a._helper",
        "meshlab_rnn.b: obj._method",
    ]


def test_no_module_uses_another_modules_private_names():
    found = private_uses()
    assert not found, "private names used across modules:\n" + "\n".join(found)
