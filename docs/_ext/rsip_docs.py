"""Sphinx extension of rsip's documentation: the API pages, the results data, rsip cross-references.

Three jobs, each connected to one Sphinx event:

1. **API pages** (``builder-inited``): one page per public module of ``rsip`` (no part of its
   dotted name starts with ``_``), written to ``docs/api/generated/``. A page carries the module
   docstring, a summary table and the documentation of every name in the module's ``__all__``.
   A name that another public module defines is listed with a link to that module's page, so that
   each object has exactly one description and one anchor.
2. **Results** (``builder-inited``): the pages under ``results/`` quote numbers from the files the
   code writes (``summary.json``, ``convergence_study.json``, ``transfer.json``, ``bench.json``)
   and show its figures. :func:`results_dir` finds them (see there) and copies them to
   ``docs/_generated/results/``; the role ``:rsip:`` and the directives ``rsip-table``,
   ``rsip-figure`` and ``rsip-source`` render them. A key that is missing is a build warning, so
   ``sphinx-build -W`` fails when the code stops writing a number that a page quotes.
3. **Cross-references** (``missing-reference``): a reference to ``rsip.X`` resolves to the page
   of the module that defines ``X`` (``rsip.Params`` to ``rsip.params.Params``); one that resolves
   nowhere is a warning, so a broken reference to rsip's own API fails the build. References to
   other projects go through intersphinx (offline inventories in ``docs/_intersphinx``).
"""

from __future__ import annotations

import importlib
import inspect
import json
import math
import os
import pkgutil
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.parsers.rst import directives
from sphinx.application import Sphinx
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective, SphinxRole

LOG = logging.getLogger("rsip_docs")
DOCS = Path(__file__).resolve().parent.parent
REPO = DOCS.parent
GENERATED = DOCS / "_generated"
API_DIR = DOCS / "api" / "generated"

# The stages of `rsip reproduce` whose files the results pages read (the videos are not needed).
RESULT_STAGES = "fig2,fig3,fig4,fig5,pick_place,convergence,transfer"
RESULT_FILES = ("summary.json", "convergence_study.json", "transfer.json")


# --- 1. API pages ---------------------------------------------------------------------------------
def public_modules() -> list[str]:
    """Dotted names of rsip's public modules, sorted (a module is public when no part starts with _)."""
    import rsip

    names = ["rsip"]
    for info in pkgutil.walk_packages(rsip.__path__, "rsip."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def _first_line(obj: Any) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.strip().split("\n\n")[0].replace("\n", " ")


ABBREVIATIONS = {"fig", "figs", "eq", "eqs", "sec", "secs", "e.g", "i.e", "vs", "ref", "al", "cf", "no"}


def _summary(obj: Any) -> str:
    """The first sentence of a docstring (not cut inside a ``literal``), escaped for a table cell;
    a constant without a docstring of its own has none."""
    if not (inspect.isclass(obj) or inspect.isroutine(obj) or inspect.ismodule(obj) or hasattr(obj, "py_func")):
        return ""
    text = _first_line(obj)
    pos = 0
    while True:
        dot = text.find(". ", pos)
        if dot < 0:
            break
        word = text[:dot].rsplit(" ", 1)[-1].lstrip("(").lower()
        if text[:dot].count("``") % 2 == 0 and word not in ABBREVIATIONS:
            text = text[:dot + 1]
            break
        pos = dot + 2
    if text.count("``") % 2:
        text = text.replace("``", "")
    return _rst_escape(text)


def _defining_module(obj: Any, public: set[str]) -> str | None:
    """The public module whose page describes ``obj`` (a class or function defined there), if any."""
    mod = getattr(obj, "__module__", None)
    if not (inspect.isclass(obj) or inspect.isfunction(obj)) or mod not in public:
        return None
    m = sys.modules.get(mod)
    name = getattr(obj, "__name__", None)
    if m is None or name is None or getattr(m, name, None) is not obj:
        return None
    if name not in (getattr(m, "__all__", None) or []):
        return None
    return mod


def _kind(obj: Any) -> str:
    if inspect.isclass(obj):
        return "exception" if issubclass(obj, BaseException) else "class"
    if inspect.isroutine(obj) or (callable(obj) and hasattr(obj, "py_func")):  # numba's dispatchers too
        return "function"
    return "data"


def module_page(modname: str, public: set[str]) -> str:
    mod = importlib.import_module(modname)
    names = list(getattr(mod, "__all__", None) or [])
    title = f"``{modname}``"
    out = [title, "=" * len(title), "", f".. automodule:: {modname}", "   :no-members:", "",
           f".. currentmodule:: {modname}", ""]
    local, elsewhere = [], []
    for name in names:
        if not hasattr(mod, name):
            LOG.warning(f"{modname}.__all__ names {name!r}, which the module does not define")
            continue
        obj = getattr(mod, name)
        home = _defining_module(obj, public)
        (local if home in (None, modname) else elsewhere).append((name, obj, home))
    if local:
        out += [".. rubric:: Defined here", "", ".. list-table::", "   :widths: 30 70", ""]
        for name, obj, _ in local:
            out += [f"   * - :py:obj:`{name}`", f"     - {_summary(obj)}"]
        out += [""]
    if elsewhere:
        out += [".. rubric:: Re-exported", "", ".. list-table::", "   :widths: 30 70", ""]
        for name, obj, home in elsewhere:
            out += [f"   * - ``{name}``", f"     - :py:obj:`{home}.{name}`: {_summary(obj)}"]
        out += [""]
    for name, obj, _ in local:
        kind = _kind(obj)
        if kind in ("class", "exception"):
            out += [f".. auto{kind}:: {name}", "   :members:", "   :show-inheritance:", ""]
        elif kind == "function":
            out += [f".. autofunction:: {name}", ""]
        else:
            out += [f".. autodata:: {name}", "   :annotation:", ""]
    return "\n".join(out) + "\n"


def _rst_escape(text: str) -> str:
    return text.replace("*", r"\*").replace("|", r"\|")


API_INTRO = """\
API reference
=============

Every public module of ``rsip`` (no part of its dotted name starts with ``_``) has a page: the
module's docstring, then every name in its ``__all__``. The pages are generated from the source
when the documentation is built. A name that a package re-exports from the module that defines it
(``rsip.Params`` is :py:class:`rsip.params.Params`) links to that module's page.

"""


def write_api_pages(app: Sphinx) -> None:
    """Write one page per public module into ``api/generated/`` and ``api/index.rst``, the table of
    them (both generated, not kept in git)."""
    mods = public_modules()
    public = set(mods)
    API_DIR.mkdir(parents=True, exist_ok=True)
    wanted = {f"{m}.rst" for m in mods}
    for stale in API_DIR.glob("*.rst"):
        if stale.name not in wanted:
            stale.unlink()
    table = [".. list-table::", "   :widths: 35 65", "   :header-rows: 1", "", "   * - module", "     - what"]
    for m in mods:
        _write_if_changed(API_DIR / f"{m}.rst", module_page(m, public))
        table += [f"   * - :doc:`{m} <generated/{m}>`", f"     - {_summary(importlib.import_module(m))}"]
    toc = [".. toctree::", "   :hidden:", ""] + [f"   generated/{m}" for m in mods]
    _write_if_changed(API_DIR.parent / "index.rst", API_INTRO + "\n".join(table + [""] + toc) + "\n")


def _write_if_changed(path: Path, text: str) -> None:
    # an unchanged file keeps its time stamp, so that an incremental build does not re-read it
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


# --- 2. results -----------------------------------------------------------------------------------
def _stages_done(folder: Path, stages: str) -> bool:
    """Whether ``folder`` holds a run in which ``stages`` finished."""
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    done = summary.get("stages", {})
    return all(done.get(s) == "done" for s in stages.split(","))


def _complete(folder: Path) -> bool:
    """Whether ``folder`` holds a complete run: every stage the pages read, and their files."""
    return _stages_done(folder, RESULT_STAGES) and all((folder / f).exists() for f in RESULT_FILES)


QUICK_STAGES = "fig2,fig3,fig4,fig5,pick_place,transfer"


def results_dir() -> tuple[Path, str]:
    """The folder of result files for the results pages, and how it was found.

    In order: ``$RSIP_DOCS_RESULTS`` (any folder a complete run wrote); the checkout's ``out/``
    when it holds a complete run (``make reproduce``); else ``docs/_build/results``, written once
    by this build and reused until ``make docs-clean``: the quick main job without its videos
    (``rsip reproduce --quick``, about a minute on two cores), the ``convergence`` stage at full
    resolution into ``full-convergence/`` (about as long; its ``convergence_*`` files replace
    nothing, the quick job does not run that stage) and ``rsip bench --quick``.
    ``RSIP_DOCS_FULL=1`` runs the full job without videos instead (several minutes).
    """
    env = os.environ.get("RSIP_DOCS_RESULTS")
    if env:
        folder = Path(env).resolve()
        if not _complete(folder):
            raise RuntimeError(f"RSIP_DOCS_RESULTS={env}: no complete `rsip reproduce` output there "
                               f"(needs {', '.join(RESULT_FILES)} and the stages {RESULT_STAGES})")
        return folder, f"``$RSIP_DOCS_RESULTS`` ({folder})"
    out = REPO / "out"
    if _complete(out):
        return out, "the checkout's ``out/`` (``make reproduce``)"
    rsip_cli = [sys.executable, "-m", "rsip.cli"]
    if os.environ.get("RSIP_DOCS_FULL", "") not in ("", "0"):
        folder = DOCS / "_build" / "results-full"
        if not _complete(folder):
            _run(rsip_cli + ["reproduce", "--only", RESULT_STAGES, "--out", str(folder)], "the results pages")
        how = "``rsip reproduce`` (the main job without its videos) run by this build"
    else:
        folder = DOCS / "_build" / "results"
        conv = folder / "full-convergence"
        if not _stages_done(conv, "convergence"):
            _run(rsip_cli + ["reproduce", "--only", "convergence", "--out", str(conv)], "the hierarchy page")
        if not _stages_done(folder, QUICK_STAGES):
            _run(rsip_cli + ["reproduce", "--quick", "--only", QUICK_STAGES, "--out", str(folder)],
                 "the results pages")
        for f in list(conv.glob("convergence_*")):
            target = folder / f.name
            if not target.exists() or target.read_bytes() != f.read_bytes():
                shutil.copyfile(f, target)
        how = ("``rsip reproduce --quick`` run by this build (its ``convergence`` stage at full "
               "resolution)")
    if not (folder / "bench.json").exists():
        _run(rsip_cli + ["bench", "--quick", "--out", str(folder)], "the benchmarks page")
    return folder, how


def _run(cmd: list[str], what: str) -> None:
    LOG.info(f"rsip_docs: running {' '.join(cmd[2:])} for {what}")
    t0 = time.perf_counter()
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    LOG.info(f"rsip_docs: done in {time.perf_counter() - t0:.0f} s")


class Results:
    """The loaded result files, by name, and where they came from."""

    def __init__(self, folder: Path, how: str) -> None:
        self.folder, self.how = folder, how
        self.cache: dict[str, Any] = {}

    def load(self, name: str) -> Any:
        if name not in self.cache:
            path = GENERATED / "results" / name
            self.cache[name] = json.loads(path.read_text())
        return self.cache[name]

    def get(self, spec: str) -> Any:
        """``FILE|key|key|...``: the value at that path (list indices are integers; ``[k=v,...]``
        picks the first row of a list of dicts with those values)."""
        name, *keys = [s.strip() for s in spec.split("|")]
        value = self.load(name)
        for key in keys:
            if isinstance(value, list) and key.startswith("[") and key.endswith("]"):
                matches = [r for r in value if isinstance(r, dict) and _match(r, key[1:-1])]
                if not matches:
                    raise KeyError(f"no row with {key[1:-1]}")
                value = matches[0]
            elif isinstance(value, list):
                value = value[int(key)]
            elif isinstance(value, dict):
                value = value[key]
            else:
                raise KeyError(key)
        return value


def copy_results(app: Sphinx) -> None:
    folder, how = results_dir()
    dest = GENERATED / "results"
    dest.mkdir(parents=True, exist_ok=True)
    for f in list(folder.glob("*.json")) + list(folder.glob("*.png")) + list(folder.glob("*.csv")):
        target = dest / f.name
        if not target.exists() or target.read_bytes() != f.read_bytes():
            shutil.copyfile(f, target)
    app.env.rsip_results = Results(folder, how)  # type: ignore[attr-defined]
    app.config.html_context["rsip_results_how"] = how


def _results(env) -> Results:
    res = getattr(env, "rsip_results", None)
    if res is None:
        res = Results(GENERATED / "results", "an earlier build")
        env.rsip_results = res
    return res


def _depend(env, spec: str) -> None:
    """Rebuild the page when the result file it quotes changes (an incremental build after a new run)."""
    path = GENERATED / "results" / spec.split("|")[0].strip()
    if path.exists():
        env.note_dependency(str(path))


def fmt(value: Any, spec: str = "") -> str:
    """Format a number (or a list of numbers) with a format spec; ``None`` and NaN print as a dash."""
    if isinstance(value, (list, tuple)):
        return "(" + ", ".join(fmt(v, spec) for v in value) + ")"
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    scale = 1.0
    if "*" in spec:
        spec, factor = spec.split("*")
        scale = float(factor)
    if isinstance(value, (int, float)) and spec:
        return format(value * scale, spec)
    if isinstance(value, (int, float)) and scale != 1.0:
        return f"{value * scale:g}"
    return str(value)


class ValueRole(SphinxRole):
    """``:rsip:`FILE|key|...;FORMAT``` renders one value of a result file (``FORMAT``: a Python format
    spec, optionally ``*FACTOR`` to scale: ``.2f*1000`` gives millimetres from metres)."""

    def run(self):
        spec, _, form = self.text.partition(";")
        _depend(self.env, spec)
        try:
            value = _results(self.env).get(spec)
            text = fmt(value, form.strip())
        except (KeyError, IndexError, ValueError, TypeError, OSError) as exc:
            LOG.warning(f"rsip role: cannot read {spec!r}: {exc!r}", location=self.get_location())
            text = "?"
        return [nodes.literal(text, text, classes=["rsip-value"])], []


def _parse_columns(text: str) -> list[tuple[str, str, str]]:
    """Lines ``Header = key|key ; format`` -> (header, key path, format)."""
    cols = []
    for line in text.strip().splitlines():
        head, _, rest = line.partition("=")
        path, _, form = rest.partition(";")
        cols.append((head.strip(), path.strip(), form.strip()))
    return cols


def _match(row: dict, where: str) -> bool:
    for cond in [c.strip() for c in where.split(",") if c.strip()]:
        if "=" not in cond:  # a bare key: the row has it
            if cond not in row:
                return False
            continue
        key, _, want = cond.partition("=")
        have = row.get(key.strip())
        if want.strip() == "null":
            if have is not None:
                return False
        elif str(have) != want.strip():
            return False
    return True


def _pick(row: Any, path: str) -> Any:
    value = row
    for key in path.split("|"):
        value = value[int(key)] if isinstance(value, list) else value[key]
    return value


class TableDirective(SphinxDirective):
    """A table of the records of a list in a result file.

    ``.. rsip-table:: FILE|key|...`` (the path to a list of dicts, or to a dict of dicts: its rows
    are then its items, the key available as ``@key``), options ``:where: key=value, ...``
    (filter; ``null`` for ``None``), ``:caption:``, and as content one column a line,
    ``Header = key ; format``.
    """

    required_arguments = 1
    has_content = True
    option_spec = {"where": directives.unchanged, "caption": directives.unchanged}  # noqa: RUF012 (docutils)

    def run(self):
        res = _results(self.env)
        _depend(self.env, self.arguments[0])
        try:
            data = res.get(self.arguments[0])
            if isinstance(data, dict):
                rows = [dict(v, **{"@key": k}) if isinstance(v, dict) else {"@key": k, "@value": v}
                        for k, v in data.items()]
            else:
                rows = list(data)
            rows = [r for r in rows if _match(r, self.options.get("where", ""))]
            cols = _parse_columns("\n".join(self.content))
            body = [[fmt(_pick(r, path), form) for _, path, form in cols] for r in rows]
        except (KeyError, IndexError, ValueError, TypeError, OSError) as exc:
            return [self.state.document.reporter.warning(
                f"rsip-table {self.arguments[0]}: {exc!r}", line=self.lineno)]
        if not body:
            return [self.state.document.reporter.warning(
                f"rsip-table {self.arguments[0]}: no row matches {self.options.get('where')!r}",
                line=self.lineno)]
        table = nodes.table(classes=["rsip-table"])
        group = nodes.tgroup(cols=len(cols))
        table += group
        for _ in cols:
            group += nodes.colspec(colwidth=1)
        head = nodes.thead()
        group += head
        head += self._row([c[0] for c in cols])
        tbody = nodes.tbody()
        group += tbody
        for r in body:
            tbody += self._row(r)
        if "caption" in self.options:
            title = nodes.title(self.options["caption"], self.options["caption"])
            table.insert(0, title)
        return [table]

    @staticmethod
    def _row(cells: list[str]) -> nodes.row:
        row = nodes.row()
        for c in cells:
            entry = nodes.entry()
            entry += nodes.paragraph(c, c)
            row += entry
        return row


class FigureDirective(SphinxDirective):
    """``.. rsip-figure:: NAME.png`` shows a figure of the result folder, with its caption as content."""

    required_arguments = 1
    has_content = True
    option_spec = {"width": directives.unchanged}  # noqa: RUF012 (docutils)

    def run(self):
        name = self.arguments[0]
        _depend(self.env, name)
        if not (GENERATED / "results" / name).exists():
            return [self.state.document.reporter.warning(f"rsip-figure: no {name} in the results",
                                                         line=self.lineno)]
        image = nodes.image(uri=f"/_generated/results/{name}", alt=name, width=self.options.get("width", "100%"))
        figure = nodes.figure("", image)
        if self.content:
            body = nodes.container()
            self.state.nested_parse(self.content, self.content_offset, body)
            first = body.children[0] if body.children else None
            if isinstance(first, nodes.paragraph):
                figure += nodes.caption(first.rawsource, "", *first.children)
                figure += body.children[1:]
            else:
                figure += body.children
        return [figure]


class SourceDirective(SphinxDirective):
    """``.. rsip-source::`` says where the numbers of the page come from."""

    def run(self):
        res = _results(self.env)
        _depend(self.env, "summary.json")
        try:
            summary = res.load("summary.json")
            quick = " (quick settings)" if summary.get("quick") and "quick" not in res.how else ""
        except (OSError, ValueError):
            quick = ""
        text = (f"The numbers and figures on this page are read from the files the code writes "
                f"(``summary.json``, ``convergence_study.json``, ``transfer.json``, ``bench.json``) "
                f"when the documentation is built: this build used {res.how}{quick}. "
                f"After ``make reproduce``, ``make docs`` reads ``out/``.")
        para = nodes.note()
        self.state.nested_parse([text], 0, para)
        return [para]


# --- docstrings ------------------------------------------------------------------------------------
def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _item_text_indent(line: str) -> int | None:
    """Where the text of a bullet or enumerated list item starts, or None for other lines."""
    stripped = line.lstrip()
    for mark in ("- ", "* ", "+ "):
        if stripped.startswith(mark):
            return _indent(line) + 2
    head, dot, _ = stripped.partition(". ")
    if dot and (head.isdigit() or (len(head) == 1 and head.isalpha())):
        return _indent(line) + len(head) + 2
    return None


def separate_blocks(app, what, name, obj, options, lines: list[str]) -> None:
    """Make rsip's plain-text docstrings valid reStructuredText without changing what they say.

    rsip's docstrings are written to be read as text. Three habits of that style are errors in
    reStructuredText, and are mended here: a line that continues an item is indented under it with
    no blank line before ("unexpected indentation": a blank line is put wherever the indentation
    changes, except inside a literal block, an open ````literal```` or a list item's continuation);
    ``|x|`` for an absolute value (a substitution: the bars are escaped); and ``name_`` (a
    reference: the underscore is escaped).
    """
    _mark_formula_blocks(lines)
    out: list[str] = []
    literal_at: int | None = None  # indentation of the paragraph that opened a literal block
    open_literal = False  # inside a ``literal`` that goes on to the next line
    for line in lines:
        if out and line.strip() and out[-1].strip() and open_literal and literal_at is None:
            # a ``literal`` broken over two lines of different indentation: one line again
            text, open_literal = _escape_text(line.strip(), open_literal)
            out[-1] = f"{out[-1].rstrip()} {text}"
            continue
        if out and line.strip() and out[-1].strip() and not open_literal:
            prev = out[-1]
            if literal_at is not None and _indent(line) > literal_at:
                pass
            elif _indent(line) != _indent(prev) and _item_text_indent(prev) != _indent(line) and not (
                    _indent(line) > _indent(prev) and _continues_item(out)):
                out.append("")
            elif _item_text_indent(line) is not None and not _continues_item(out):
                out.append("")  # a list that starts right under a paragraph
        if line.strip():
            if literal_at is not None and _indent(line) <= literal_at:
                literal_at = None
            if literal_at is None:
                line, open_literal = _escape_text(line, open_literal)
            if line.rstrip().endswith("::"):
                literal_at = _indent(line)
        out.append(line)
    lines[:] = out


def _mark_formula_blocks(lines: list[str]) -> None:
    """An indented block after a blank line under a plain paragraph is a formula or code in rsip's
    docstrings: end the paragraph with ``::`` so that it is shown as written (a literal block)."""
    for i in range(2, len(lines)):
        prev, blank, line = lines[i - 2], lines[i - 1], lines[i]
        if blank.strip() or not line.strip() or not prev.strip() or _indent(line) <= _indent(prev):
            continue
        head = prev.lstrip()
        if (head.startswith(("..", ":", "|")) or _item_text_indent(prev) is not None
                or prev.rstrip().endswith("::") or _item_text_indent(line) is not None):
            continue
        # the paragraph's first line decides its indentation; only plain paragraphs qualify
        j = i - 2
        while j > 0 and lines[j - 1].strip() and _indent(lines[j - 1]) == _indent(prev):
            j -= 1
        if j > 0 and lines[j - 1].strip():
            continue
        if prev.count("``") % 2 == 0:
            lines[i - 2] = prev.rstrip() + ("::" if prev.rstrip().endswith(":") else " ::")


SECTIONS = ("Args:", "Arguments:", "Attributes:", "Returns:", "Raises:", "Yields:", "Fields:")


def bullet_sections(app, what, name, obj, options, lines: list[str]) -> None:
    """The entries of an ``Args:``-like section as a bullet list: one item per line at the
    section's indentation, its deeper lines continuing the item (before napoleon, which keeps the
    section as written under its heading)."""
    i = 0
    while i < len(lines):
        if lines[i].strip() not in SECTIONS:
            i += 1
            continue
        head = _indent(lines[i])
        j = i + 1
        base = None
        while j < len(lines) and (not lines[j].strip() or _indent(lines[j]) > head):
            line = lines[j]
            if line.strip():
                base = _indent(line) if base is None else base
                if _indent(line) == base:
                    lines[j] = " " * base + "- " + line.strip()
                elif _indent(line) > base:
                    lines[j] = " " * (base + 2) + line.strip()
            j += 1
        i = j


def drop_type_docstring(app, what, name, obj, options, lines: list[str]) -> None:
    """A constant without a docstring of its own gets its type's (a ``dict``'s): drop it."""
    if what in ("data", "attribute") and obj is not None and not isinstance(obj, type) and lines:
        own = inspect.getdoc(type(obj)) or ""
        if own and "\n".join(lines).strip() == own.strip():
            lines[:] = []


_NAME_UNDERSCORE = re.compile(r"(?<=[A-Za-z0-9])_(?=[\s,.;:)]|$)")


def _escape_text(line: str, open_literal: bool) -> tuple[str, bool]:
    """Escape ``|`` and a trailing ``_`` outside inline literals; return the line and whether a
    literal is still open at its end."""
    parts = line.split("``")
    for i, part in enumerate(parts):
        inside = (i % 2 == 1) != open_literal
        if not inside:
            pieces = part.split("`")  # outside `interpreted text` (roles) only
            for k in range(0, len(pieces), 2):
                pieces[k] = _NAME_UNDERSCORE.sub("\\_", pieces[k].replace("|", "\\|"))
            part = "`".join(pieces)
        parts[i] = part
    return "``".join(parts), open_literal != (len(parts) % 2 == 0)


def _continues_item(out: list[str]) -> bool:
    """Whether the last non-blank block of ``out`` is a list item whose text the next line continues."""
    for line in reversed(out):
        if not line.strip():
            return False
        if _item_text_indent(line) is not None:
            return True
    return False


# --- 3. cross-references ---------------------------------------------------------------------------
def resolve_rsip(app: Sphinx, env, node, contnode):
    """Resolve ``rsip.X`` to the module that defines ``X``; warn when ``rsip.X`` does not exist.

    A target that exists but has no page of its own (a private module, a name outside ``__all__``)
    stays plain text, as Sphinx leaves any unresolved reference; one that names nothing (a renamed or
    removed object) is a warning, so ``-W`` fails on it.
    """
    if node.get("refdomain") != "py":
        return None
    target = "".join(node.get("reftarget", "").split())
    if not target.startswith("rsip.") and target != "rsip":
        return None
    obj, found = _import_target(target)
    if not found:
        LOG.warning(f"reference to {target}, which rsip does not have", location=node)
        return None
    domain = env.get_domain("py")
    if inspect.ismodule(obj):
        canonical = obj.__name__
    else:
        mod, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
        canonical = f"{mod}.{qual}" if isinstance(mod, str) and isinstance(qual, str) else None
    for name in dict.fromkeys(n for n in (target, canonical) if n):
        for typ in ("obj", "mod"):
            ref = domain.resolve_xref(env, node.get("refdoc"), app.builder, typ, name, node, contnode)
            if ref is not None:
                return ref
    return None


def _import_target(target: str) -> tuple[Any, bool]:
    """The object a dotted name refers to, and whether it exists (an instance attribute that a class
    sets in its ``__init__`` or declares as a field counts)."""
    parts = target.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for j, attr in enumerate(parts[i:]):
            if hasattr(obj, attr):
                obj = getattr(obj, attr)
            elif inspect.isclass(obj) and j == len(parts[i:]) - 1 and _declares(obj, attr):
                return None, True
            else:
                return None, False
        return obj, True
    return None, False


def _declares(cls: type, attr: str) -> bool:
    for klass in cls.__mro__:
        if attr in getattr(klass, "__annotations__", {}) or attr in getattr(klass, "__slots__", ()):
            return True
        try:
            if re.search(rf"\bself\.{re.escape(attr)}\s*=", inspect.getsource(klass)):
                return True
        except (OSError, TypeError):
            pass
    return False


def setup(app: Sphinx) -> dict:
    app.connect("builder-inited", write_api_pages)
    app.connect("builder-inited", copy_results)
    app.connect("missing-reference", resolve_rsip)
    app.connect("autodoc-process-docstring", drop_type_docstring, priority=400)  # before napoleon
    app.connect("autodoc-process-docstring", bullet_sections, priority=450)
    app.connect("autodoc-process-docstring", separate_blocks, priority=600)  # after napoleon
    app.add_role("rsip", ValueRole())
    app.add_directive("rsip-table", TableDirective)
    app.add_directive("rsip-figure", FigureDirective)
    app.add_directive("rsip-source", SourceDirective)
    return {"parallel_read_safe": True, "parallel_write_safe": True, "version": "1"}
