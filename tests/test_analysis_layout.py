"""The layout of rsip.analysis / rsip.planning: imports point downwards, the continuation
core and the validators sit at the bottom, the names that moved stay importable where they were,
and each moved helper is one definition."""

import ast
import importlib
import json
from pathlib import Path

import numpy as np
import pytest

import rsip

ROOT = Path(rsip.__file__).parent


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(path: Path, known: set[str]) -> set[str]:
    """The rsip modules ``path`` imports anywhere (function level included, ``if TYPE_CHECKING:``
    blocks left out); ``from pkg import sub`` counts as an import of ``pkg.sub`` when that is a module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "rsip")
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "rsip":
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if sub in known else node.module)
    return out


def _graph():
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    known = set(files)
    return {m: _imports(p, known) for m, p in files.items()}


SCOPE = ("rsip._check", "rsip.io", "rsip.params", "rsip.errors", "rsip.analysis", "rsip.planning")


def test_no_import_cycle_among_analysis_planning_and_their_helpers():
    g = _graph()
    nodes = {m for m in g if any(m == s or m.startswith(s + ".") for s in SCOPE)}
    state: dict[str, int] = {}

    def visit(m, path):
        state[m] = 1
        for d in sorted(g[m] & nodes):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(d):] + [d]))
            if d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(nodes):
        if m not in state:
            visit(m, [m])


@pytest.mark.parametrize(("module", "allowed"), [
    ("rsip.analysis.continuation", {"rsip.errors"}),
    ("rsip._check", {"rsip.params"}),
])
def test_the_bottom_modules_import_nothing_above_them(module, allowed):
    g = _graph()
    assert g[module] <= allowed, g[module] - allowed


def test_names_that_moved_are_importable_where_they_were_and_defined_once():
    import rsip._check as chk
    from rsip import io
    from rsip.analysis import problems, results

    stability = importlib.import_module("rsip.analysis.stability")  # rsip.analysis.stability is the function

    for name in ("check_model", "check_payload", "check_angle", "check_real", "REQUIRED_METHODS"):
        assert getattr(stability, name) is getattr(chk, name)
    assert stability.potential_hessian is problems.potential_hessian
    assert stability.load_npz is io.load_npz and stability.save_npz is io.save_npz
    assert stability.save_csv is io.atomic_write_csv
    eq = importlib.import_module("rsip.analysis.equilibria")
    for name in eq.__all__:
        assert hasattr(eq, name), name
    assert eq.EquilibriumMap is results.EquilibriumMap and eq.check_load is problems.check_load
    for pkg in ("rsip.analysis", "rsip.planning"):
        mod = importlib.import_module(pkg)
        missing = [n for n in mod.__all__ if not hasattr(mod, n)]
        assert not missing, (pkg, missing)


def test_save_npz_writes_exactly_the_given_path_and_reads_back(tmp_path):
    from rsip.io import load_npz, save_npz

    p = tmp_path / "table.dat"  # not .npz: numpy alone would write table.dat.npz
    save_npz(p, {"a": np.arange(3.0)}, {"n": np.int64(3), "x": np.float64(0.1), "v": np.ones(2), "path": p})
    assert p.exists() and not (tmp_path / "table.dat.npz").exists()
    assert [f.name for f in tmp_path.iterdir()] == ["table.dat"]  # no temporary left
    arrays, meta = load_npz(p)
    np.testing.assert_array_equal(arrays["a"], np.arange(3.0))
    assert meta == {"n": 3, "x": 0.1, "v": [1.0, 1.0], "path": str(p)}
    assert json.dumps(meta)  # plain JSON types only
