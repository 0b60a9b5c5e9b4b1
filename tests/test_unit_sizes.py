"""Units small enough to read at once: no function or method of rsip (numba kernels included) is
longer than 150 lines."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "rsip"
MAX_LINES = 150


def _long_functions(source: str, name: str, limit: int) -> list[str]:
    tree = ast.parse(source, name)
    return [f"{name}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
            for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > limit]


def test_no_function_is_longer_than_the_limit():
    found = [hit for path in sorted(PKG.rglob("*.py"))
             for hit in _long_functions(path.read_text(), str(path.relative_to(PKG.parent)), MAX_LINES)]
    assert not found, "\n".join(found)


def test_the_size_check_sees_a_long_function():
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    src = f"def long_one():\n{body}\n\n\ndef short_one():\n    return 1\n"
    assert _long_functions(src, "m.py", MAX_LINES) == [f"m.py:1 long_one ({MAX_LINES + 1} lines)"]
    assert _long_functions(src, "m.py", MAX_LINES + 1) == []
