"""The documentation cannot rot: the README's Python blocks and the gallery's examples run, and no
development history (numbered issues) is left in the code, the tests or the pages.

Every Python block of the README runs as written in a fresh interpreter (the quick start is what
a new user types first). Every gallery example (``docs/examples/plot_*.py``, executed again by
the docs build) runs to the end with a non-interactive matplotlib. The history lives in
``CHANGELOG.md``; a reference to a numbered issue anywhere else goes stale.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
EXAMPLES = sorted((ROOT / "docs" / "examples").glob("plot_*.py"))
README_LINES = 150
# the word "issue" (or "issues") followed by a number, optionally with "#", in any case
ISSUE_NUMBER = re.compile(r"\bissues?\s*#?\s*\d+", re.IGNORECASE)
SCANNED = ("rsip", "tests", "docs")
SKIPPED_DIRS = {"_build", "_generated", "generated", "gallery", "__pycache__"}
GENERATED_FILES = {"docs/api/index.rst", "docs/sg_execution_times.rst"}  # written by the docs build
TEXT_SUFFIXES = {".py", ".md", ".rst", ".toml", ".txt", ".css", ".cfg", ""}


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


def _run(code_or_path: str | Path, tmp_path: Path, timeout: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    args = [str(code_or_path)] if isinstance(code_or_path, Path) else ["-c", code_or_path]
    return subprocess.run([sys.executable, *args], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=timeout, check=False)


def test_readme_is_short_and_has_a_quick_start():
    text = README.read_text()
    assert len(text.splitlines()) <= README_LINES
    blocks = _python_blocks(text)
    assert blocks, "the README has no Python block"
    assert len(blocks[0].strip().splitlines()) <= 15, "the quick start is at most 15 lines"


@pytest.mark.parametrize("i", range(len(_python_blocks(README.read_text()))))
def test_readme_python_block_runs(i, tmp_path):
    block = _python_blocks(README.read_text())[i]
    res = _run(block, tmp_path, timeout=300)
    assert res.returncode == 0, f"README block {i} failed:\n{block}\n{res.stderr[-3000:]}"


def _page_blocks() -> list[tuple[str, int, str]]:
    pages = sorted(p for p in (ROOT / "docs").rglob("*.md") if not SKIPPED_DIRS & set(p.parts))
    return [(str(p.relative_to(ROOT)), i, b) for p in pages for i, b in enumerate(_python_blocks(p.read_text()))]


@pytest.mark.slow
@pytest.mark.parametrize("page, i, block", _page_blocks(), ids=[f"{p}:{i}" for p, i, _ in _page_blocks()])
def test_docs_page_python_block_runs(page, i, block, tmp_path):
    res = _run(block, tmp_path, timeout=300)
    assert res.returncode == 0, f"{page}, block {i} failed:\n{block}\n{res.stderr[-3000:]}"


def test_every_public_name_has_an_api_entry():
    """The API pages (written by docs/_ext/rsip_docs.py) describe or link every name in the
    ``__all__`` of every public module."""
    pytest.importorskip("sphinx", reason="the docs extra (pip install -e '.[docs]') is not installed")
    import importlib

    sys.path.insert(0, str(ROOT / "docs" / "_ext"))
    try:
        import rsip_docs
    finally:
        sys.path.pop(0)
    mods = rsip_docs.public_modules()
    assert "rsip" in mods and "rsip.models.cp" in mods and not any("._" in m for m in mods)
    for m in mods:
        page = rsip_docs.module_page(m, set(mods))
        for name in getattr(importlib.import_module(m), "__all__", None) or []:
            assert re.search(rf"(auto\w+:: {re.escape(name)}$|``{re.escape(name)}``)", page, re.MULTILINE), (m, name)


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_gallery_example_runs(example, tmp_path):
    res = _run(example, tmp_path, timeout=600)
    assert res.returncode == 0, f"{example.name} failed:\n{res.stderr[-3000:]}"


def test_gallery_has_enough_examples():
    assert len(EXAMPLES) >= 8
    for path in EXAMPLES:
        doc = path.read_text().split('"""')[1]
        assert doc.strip().splitlines()[1].startswith("==="), f"{path.name}: a gallery title"


def _scanned_files():
    yield README
    for top in SCANNED:
        for path in (ROOT / top).rglob("*"):
            rel = path.relative_to(ROOT)
            if any(part in SKIPPED_DIRS for part in rel.parts) or rel.as_posix() in GENERATED_FILES:
                continue
            if path.is_file() and path.suffix in TEXT_SUFFIXES:
                yield path


def test_the_pattern_finds_issue_numbers():
    word = "issue"  # the examples are built here, so that this file does not match itself
    for text in (f"{word} 14", f"{word.title()} 3", f"{word}s 14 and 15", f"{word.upper()} #7",
                 f"({word} 15, item 1)"):
        assert ISSUE_NUMBER.search(text), text
    for text in ("an issue with the fold", "issued 3 times", "tissue 4"):
        assert not ISSUE_NUMBER.search(text), text


def test_no_issue_numbers_in_code_tests_docs_or_readme():
    hits = []
    for path in _scanned_files():
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if ISSUE_NUMBER.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not hits, "history belongs in CHANGELOG.md:\n" + "\n".join(hits)
