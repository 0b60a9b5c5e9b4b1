"""The installed package stands alone: importing it writes no file and sets no environment variable
but the documented rendering default (``MUJOCO_GL=egl`` when unset), and it never loads code from
outside itself (the peers' harness of ``rsip bench`` is a program of the checkout, run as a child)."""

import ast
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import rsip

PKG = Path(rsip.__file__).resolve().parent

# Every module of the package, imported in a fresh interpreter; prints the environment's changes.
_IMPORT_ALL = textwrap.dedent("""
    import importlib, json, os, pkgutil, sys
    before = dict(os.environ)
    import rsip
    names = sorted(m.name for m in pkgutil.walk_packages(rsip.__path__, "rsip.") if not m.name.endswith("__main__"))
    for name in names:
        importlib.import_module(name)
    keys = set(before) | set(os.environ)
    print(json.dumps({"modules": names, "rsip": rsip.__file__,
                      "changed": {k: [before.get(k), os.environ.get(k)] for k in sorted(keys)
                                  if before.get(k) != os.environ.get(k)}}))
""")

# What MuJoCo itself sets when imported with a given MUJOCO_GL (its EGL backend sets PYOPENGL_PLATFORM).
_IMPORT_MUJOCO = textwrap.dedent("""
    import json, os
    before = dict(os.environ)
    import mujoco
    keys = set(before) | set(os.environ)
    print(json.dumps({k: [before.get(k), os.environ.get(k)] for k in sorted(keys)
                      if before.get(k) != os.environ.get(k)}))
""")


def _files(*roots: Path) -> list[str]:
    return sorted(str(p) for r in roots for p in r.rglob("*") if not p.is_dir())


def _fresh(code: str, tmp_path: Path, **env_set) -> tuple[dict, list[str]]:
    """Run ``code`` in a fresh interpreter in an empty folder, with an empty HOME and TMPDIR and no
    MUJOCO_GL unless given; ``(its JSON output, the files that appeared there)``."""
    cwd, home, tmp = (tmp_path / d for d in ("cwd", "home", "tmp"))
    for d in (cwd, home, tmp):
        d.mkdir(parents=True, exist_ok=True)
    # no cache or config folders given: the defaults, under HOME, are where a file would appear
    drop = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "XDG_CACHE_HOME", "XDG_CONFIG_HOME", "MPLCONFIGDIR",
            "NUMBA_CACHE_DIR")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    # the package this test imported (cwd is not the checkout), bytecode caches not written
    env.update(HOME=str(home), TMPDIR=str(tmp), PYTHONPATH=str(PKG.parent), PYTHONDONTWRITEBYTECODE="1",
               **env_set)
    before = _files(cwd, home, tmp)
    res = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1]), sorted(set(_files(cwd, home, tmp)) - set(before))


@pytest.mark.parametrize("preset", [None, "disable"])
def test_importing_every_module_writes_no_file_and_sets_only_mujoco_gl(tmp_path, preset):
    gl = {} if preset is None else {"MUJOCO_GL": preset}
    out, new_files = _fresh(_IMPORT_ALL, tmp_path / "rsip", **gl)
    assert Path(out["rsip"]).resolve().parent == PKG
    assert {"rsip.render", "rsip.mujoco", "rsip.bench", "rsip.cli"} <= set(out["modules"])
    assert new_files == []
    # rsip sets MUJOCO_GL=egl when it is unset and keeps a user's value; anything else that changed
    # is what MuJoCo does by itself when imported with that value
    expected = {"MUJOCO_GL": [None, "egl"]} if preset is None else {}
    mujoco_own, _ = _fresh(_IMPORT_MUJOCO, tmp_path / "mujoco", MUJOCO_GL=preset or "egl")
    expected.update(mujoco_own)
    assert out["changed"] == expected


_LOADERS = {"spec_from_file_location", "SourceFileLoader", "run_path", "run_module", "load_source",
            "load_module", "exec_module", "module_from_spec"}


def _path_loads(tree: ast.AST) -> list[str]:
    """Calls that load code by file path or widen the import path, in one module's syntax tree."""
    hits = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
        if name in _LOADERS:
            hits.append(f"{name} (line {node.lineno})")
        # sys.path.insert / append / extend
        if (isinstance(f, ast.Attribute) and f.attr in ("insert", "append", "extend")
                and isinstance(f.value, ast.Attribute) and f.value.attr == "path"
                and isinstance(f.value.value, ast.Name) and f.value.value.id == "sys"):
            hits.append(f"sys.path.{f.attr} (line {node.lineno})")
    return hits


def test_the_package_loads_no_code_by_path():
    hits = []
    for f in sorted(PKG.rglob("*.py")):
        hits += [f"{f.relative_to(PKG.parent)}: {h}" for h in _path_loads(ast.parse(f.read_text(), str(f)))]
    assert hits == []


def test_the_path_load_detector_sees_what_it_looks_for():
    code = textwrap.dedent("""
        import importlib.util, runpy, sys
        spec = importlib.util.spec_from_file_location("h", "/x/harness.py")
        runpy.run_path("script.py")
        sys.path.insert(0, "..")
    """)
    assert len(_path_loads(ast.parse(code))) == 3
    assert _path_loads(ast.parse("import importlib\nimportlib.import_module('rsip.render')\n")) == []
