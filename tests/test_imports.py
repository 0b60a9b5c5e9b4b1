"""The package's import graph, built from the source (function-level imports included), has no
cycle, and every import points to the importer's own layer or below: the layers are the table under
"Layers" in docs/architecture.md, read here, so the page and this test cannot disagree."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "rsip"
ARCHITECTURE = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def _modules() -> dict[str, Path]:
    mods = {}
    for f in ROOT.rglob("*.py"):
        parts = ("rsip",) + f.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = f
    return mods


def _owner(name: str, mods) -> str | None:
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_nodes(tree: ast.AST):
    """Every node that can run: all of them but the bodies of ``if TYPE_CHECKING:`` (imports
    for annotations only, which never execute)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                todo.extend(child.orelse)
            else:
                todo.append(child)


def import_lines() -> dict[str, dict[str, list[int]]]:
    """``{module: {module it imports: line numbers of those imports}}`` over rsip's own modules:
    every ``import`` statement anywhere in a file that can run (top level and inside functions
    alike; only the type-only imports under ``if TYPE_CHECKING:`` are left out)."""
    mods = _modules()
    graph: dict[str, dict[str, list[int]]] = {m: {} for m in mods}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in _runtime_nodes(ast.parse(path.read_text(), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    source = ".".join(base + ([node.module] if node.module else []))
                else:
                    source = node.module or ""
                # `from pkg import sub` imports the submodule when there is one
                targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in mods else source for a in node.names]
            for t in targets:
                if t == "rsip" or t.startswith("rsip."):
                    owner = _owner(t, mods)
                    if owner and owner != mod:
                        at = graph[mod].setdefault(owner, [])
                        if node.lineno not in at:  # `from x import a, b` is one import
                            at.append(node.lineno)
    return graph


def import_graph() -> dict[str, set[str]]:
    """``{module: modules it imports}``, the edges of :func:`import_lines`."""
    return {mod: set(targets) for mod, targets in import_lines().items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def layer_table(text: str) -> list[tuple[str, list[str]]]:
    """The rows of the one table under ``## Layers`` of a page like docs/architecture.md, bottom
    layer first: ``[(layer, [module names])]``. The names are the backquoted words of the
    ``modules`` column, full dotted names: ``fast.*`` becomes ``rsip.fast.*``; ``rsip`` stays."""
    section = re.search(r"^## Layers\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert section, "docs/architecture.md has no '## Layers' section"
    tables = re.findall(r"(?:^\|.*\n?)+", section.group(1), re.M)
    assert len(tables) == 1, f"the Layers section holds {len(tables)} tables, not one"
    header, rule, *rows = tables[0].strip().splitlines()
    assert [c.strip() for c in header.strip("|").split("|")] == ["layer", "modules", "holds"], header
    assert set(rule) <= set("|-: "), rule
    out = []
    for row in rows:
        layer, modules = (c.strip() for c in row.strip("|").split("|")[:2])
        names = re.findall(r"`([^`]+)`", modules)
        assert layer and names, f"row without a layer or a module: {row}"
        out.append((layer, [n if n == "rsip" or n.startswith("rsip.") else f"rsip.{n}" for n in names]))
    return out


def _matches(name: str, module: str) -> bool:
    """``rsip.x.*`` is the package ``rsip.x`` and every module in it; any other name is one module."""
    if name.endswith(".*"):
        return module == name[:-2] or module.startswith(name[:-1])
    return module == name


def assign_layers(modules, table) -> tuple[dict[str, int], list[str]]:
    """``({module: index of its row in table}, problems)``: a problem is a module that matches no
    row or more than one, or a name in the table that matches no module (a stale entry)."""
    layer_of, problems = {}, []
    for mod in sorted(modules):
        rows = [i for i, (_, names) in enumerate(table) if any(_matches(n, mod) for n in names)]
        if len(rows) == 1:
            layer_of[mod] = rows[0]
        else:
            found = ", ".join(table[i][0] for i in rows) or "no layer"
            problems.append(f"{mod} matches {found}")
    for layer, names in table:
        problems += [f"{n} (layer {layer}) names no module" for n in names
                     if not any(_matches(n, m) for m in modules)]
    return layer_of, problems


def upward_imports(lines: dict[str, dict[str, list[int]]], table) -> list[str]:
    """Every import of a module from a higher layer than the importer's, as
    ``'importer (layer) -> imported (layer), lines ...'``; the layers are assigned by
    :func:`assign_layers`, which must find no problem."""
    layer_of, problems = assign_layers(lines, table)
    assert not problems, "modules and the layer table disagree: " + "; ".join(problems)
    return [f"{mod} ({table[layer_of[mod]][0]}) -> {t} ({table[layer_of[t]][0]}), "
            f"line{'s' if len(at) > 1 else ''} {', '.join(map(str, sorted(at)))}"
            for mod in sorted(lines) for t, at in sorted(lines[mod].items()) if layer_of[t] > layer_of[mod]]


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_function_level_imports_but_not_type_only_ones():
    graph = import_graph()
    assert "rsip.params" in graph["rsip.models.cp"]
    # rsip.planning.pick_place imports rsip.sim inside a function
    assert "rsip.sim" in graph["rsip.planning.pick_place"]
    assert len(graph) > 30
    tree = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import a\nelse:\n    import b\n")
    names = {a.name for n in _runtime_nodes(tree) if isinstance(n, ast.Import) for a in n.names}
    assert names == {"b"}


def test_no_import_cycle_among_rsip_modules():
    graph = import_graph()
    found = cycles(graph)
    detail = "; ".join(
        " <-> ".join(c) + " (edges: " + ", ".join(f"{m}->{t}" for m in c for t in sorted(graph[m] & set(c))) + ")"
        for c in found
    )
    assert not found, f"import cycles: {detail}"


SYNTHETIC = """# Page

## Layers

| layer | modules | holds |
|---|---|---|
| low | `a`, `p.*` | the base |
| high | `b` (a note), `rsip` | the top |

## Next

| layer | modules | holds |
|---|---|---|
| other | `c` | not part of the Layers table |
"""


def test_the_layer_checker_finds_an_upward_import_and_a_module_without_a_layer():
    table = layer_table(SYNTHETIC)
    assert table == [("low", ["rsip.a", "rsip.p.*"]), ("high", ["rsip.b", "rsip"])]
    down = {"rsip": {"rsip.b": [1]}, "rsip.b": {"rsip.a": [2]}, "rsip.a": {"rsip.p.q": [3]}, "rsip.p": {},
            "rsip.p.q": {"rsip.p": [4]}}
    assert upward_imports(down, table) == []
    up = {**down, "rsip.p.q": {"rsip.b": [5, 9]}}
    assert upward_imports(up, table) == ["rsip.p.q (low) -> rsip.b (high), lines 5, 9"]
    stray = {"rsip", "rsip.a", "rsip.b", "rsip.p", "rsip.z"}
    assert assign_layers(stray, table)[1] == ["rsip.z matches no layer"]
    twice = table + [("top", ["rsip.p.q"])]
    assert assign_layers(set(down), twice)[1] == ["rsip.p.q matches low, top"]
    assert assign_layers({"rsip.a", "rsip.p", "rsip"}, table)[1] == ["rsip.b (layer high) names no module"]


def test_every_module_has_one_layer_and_imports_only_its_own_layer_or_below():
    table = layer_table(ARCHITECTURE.read_text())
    found = upward_imports(import_lines(), table)
    assert not found, "imports that point to a higher layer (see docs/architecture.md): " + "; ".join(found)
