"""The kernel warm-up and the kernel cache (:mod:`rsip.sim.warmup`, :func:`rsip.fast.cache_dir`).

* After ``python -m rsip.sim.warmup`` nothing the public API runs compiles: a child process runs
  the warm-up and lists every (compiled function, signature) it holds; a second, fresh child
  calls each compiled entry point through the public API (CP and SP simulate, continuous and
  under a hold, the sampled robust law, a Python controller under a hold, the chain's compiled
  loop, forward dynamics of every batch size class, the compiled statics) with numba's compile
  events counted, and lists what each call used. A call that compiles, or that uses a
  specialisation the warm-up does not make, fails, named.
* The cache folder is keyed on the compiled sources only, and importing rsip writes nothing.
"""

from __future__ import annotations

import ast
import importlib
import itertools
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import rsip
from rsip import fast

PKG = Path(rsip.__file__).resolve().parent

_NUMBA_DECORATORS = {"njit", "jit", "cfunc", "vectorize", "guvectorize", "stencil", "generated_jit"}


def _compiles(tree: ast.AST) -> bool:
    """Whether a module applies a numba decorator (``@njit(...)``, ``njit(...)(f)``, ``numba.jit``)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "numba":
            names |= {a.asname or a.name for a in node.names if a.name in _NUMBA_DECORATORS}
    for node in ast.walk(tree):
        f = node.func if isinstance(node, ast.Call) else node if isinstance(node, (ast.Name, ast.Attribute)) else None
        if isinstance(f, ast.Name) and f.id in names:
            return True
        if (isinstance(f, ast.Attribute) and f.attr in _NUMBA_DECORATORS and isinstance(f.value, ast.Name)
                and f.value.id == "numba"):
            return True
    return False


def test_every_compiled_source_is_listed():
    """Every file with numba code is in the key, and so is the file of the named layouts that the
    compiled code takes (a change of a field there changes the compiled types); nothing else."""
    found = {str(f.relative_to(PKG)) for f in PKG.rglob("*.py") if _compiles(ast.parse(f.read_text(), str(f)))}
    assert found | {"fast/layout.py"} == set(fast.COMPILED_SOURCES)


def test_the_compiled_code_detector_sees_what_it_looks_for():
    hits = ["from numba import njit\n@njit(cache=True)\ndef f(x):\n    return x\n",
            "from numba import njit\ng = njit(cache=True, inline='always')(abs)\n",
            "import numba\n@numba.jit(nopython=True)\ndef f(x):\n    return x\n",
            "from numba import cfunc as c\n@c('float64(float64)')\ndef f(x):\n    return x\n"]
    misses = ["import numba\nprint(numba.__version__)\n", "def njit(f):\n    return f\n@njit\ndef f():\n    pass\n",
              '"""numba compiles :func:`njit` code."""\n']
    assert [_compiles(ast.parse(s)) for s in hits] == [True] * len(hits)
    assert [_compiles(ast.parse(s)) for s in misses] == [False] * len(misses)


def _frozen(value) -> bool:
    """Whether numba would freeze ``value`` into machine code when compiled code reads it as a global."""
    if isinstance(value, (bool, int, float, complex, np.number, np.ndarray)):
        return True
    return isinstance(value, tuple) and all(_frozen(v) for v in value)


def test_constants_the_compiled_code_imports_are_part_of_the_key():
    """A number or array a compiled source imports from another rsip module is frozen into its
    machine code: that module must be compiled or in :data:`rsip.fast.COMPILED_CONSTANTS`."""
    keyed = {str(Path(p).with_suffix("")).replace("/", ".") for p in fast.COMPILED_SOURCES + fast.COMPILED_CONSTANTS}
    bad, seen = [], 0
    for rel in fast.COMPILED_SOURCES:
        importlib.import_module("rsip." + rel[:-3].replace("/", "."))  # its imports resolve
        for node in ast.walk(ast.parse((PKG / rel).read_text())):
            if not (isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "rsip"):
                continue
            mod = importlib.import_module(node.module)
            for alias in node.names:
                value = getattr(mod, alias.name)
                if _frozen(value):
                    seen += 1
                    owner = node.module[len("rsip."):] if node.module != "rsip" else ""
                    if owner not in keyed:
                        bad.append(f"{rel}: {alias.name} from {node.module}")
    assert bad == []
    assert seen > 0  # the compiled code does import constants (SINGULAR_RCOND, FASTMATH's limits)


_CACHE_NAME = "import rsip.fast; print(rsip.fast.cache_dir().name)"


def _cache_name(root: Path, env: dict) -> str:
    res = subprocess.run([sys.executable, "-c", _CACHE_NAME], cwd=root, env={**env, "PYTHONPATH": str(root)},
                         capture_output=True, text=True, timeout=120, check=True)
    return res.stdout.strip()


def test_the_cache_is_keyed_on_the_compiled_sources_only(tmp_path):
    """The kernel folder of a copy of the package keeps its name when code numba does not compile
    changes (the drivers), and takes a new one when a compiled source or a constant it reads does."""
    root = tmp_path / "pkg"
    shutil.copytree(PKG, root / "rsip", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONDONTWRITEBYTECODE": "1"}

    def edit(rel: str) -> None:
        with open(root / "rsip" / rel, "a") as f:
            f.write("\n# an edit\n")

    first = _cache_name(root, env)
    assert first.startswith("kernels-")
    for driver in ("sim/compiled.py", "sim/warmup.py", "sim/api.py", "fast/dispatch.py", "fast/__init__.py"):
        edit(driver)
    assert _cache_name(root, env) == first
    edit("fast/cp.py")
    second = _cache_name(root, env)
    edit("_numerics.py")
    assert len({first, second, _cache_name(root, env)}) == 3
    assert not (tmp_path / "cache").exists()  # asking for the folder's name makes nothing
    # every listed file is part of the key (the folder's name is this hash of the package folder)
    keys = {fast._source_key(root / "rsip")}
    for rel in fast.COMPILED_SOURCES + fast.COMPILED_CONSTANTS:
        edit(rel)
        keys.add(fast._source_key(root / "rsip"))
    assert len(keys) == 1 + len(fast.COMPILED_SOURCES + fast.COMPILED_CONSTANTS)


_IMPORT_ALL = textwrap.dedent("""
    import importlib, json, os, pkgutil, sys
    import rsip
    for m in sorted(m.name for m in pkgutil.walk_packages(rsip.__path__, "rsip.") if not m.name.endswith("__main__")):
        importlib.import_module(m)
    from rsip import fast
    before = sorted(str(p) for p in __import__("pathlib").Path(sys.argv[1]).rglob("*"))
    from rsip.fast.mathx import sincos  # a small kernel: compiled, then cached
    sincos(0.5)
    print(json.dumps({"before": before, "dir": str(fast.cache_dir()), "exists": fast.cache_dir().is_dir(),
                      "cached": sorted(p.name for p in fast.cache_dir().rglob("*.nbi"))}))
""")


def test_importing_rsip_writes_nothing_until_a_kernel_is_cached(tmp_path):
    """Importing every module (the compiled ones too) creates no folder or file; the kernel
    folder appears when numba first caches a kernel there."""
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(HOME=str(home), PYTHONDONTWRITEBYTECODE="1", MPLCONFIGDIR=str(tmp_path / "mpl"))
    res = subprocess.run([sys.executable, "-c", _IMPORT_ALL, str(home)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["before"] == []
    assert Path(out["dir"]).is_relative_to(home / ".cache" / "rsip")
    assert out["exists"] and any(n.startswith("mathx.sincos") for n in out["cached"])


# --- no compile after the warm-up ------------------------------------------------------------------
_HELD = textwrap.dedent("""
    import json, sys
    from numba.core.registry import CPUDispatcher

    def held():
        '''Every (compiled function of rsip, signature) this process holds.'''
        out = set()
        for mod in [m for n, m in list(sys.modules.items()) if n.startswith("rsip.") and m is not None]:
            for name, obj in list(vars(mod).items()):
                if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == mod.__name__:
                    out |= {f"{mod.__name__}.{name}{tuple(str(a) for a in sig)}" for sig in obj.overloads}
        return out
""")

_WARM = _HELD + textwrap.dedent("""
    from rsip.sim import warmup
    warmup.warmup(parallel=False, progress=False)
    print(json.dumps(sorted(held())))
""")

# Each public entry point into compiled code, called once; the calls are the test's own, not the
# warm-up's, with small, ordinary arguments.
_CALLS = _HELD + textwrap.dedent("""
    import warnings
    import numpy as np
    from numba.core import event
    from rsip import simulate
    from rsip.analysis import zero_dynamics_equilibria
    from rsip.control import CollocatedPFL
    from rsip.control.payload import SigmoidPayload
    from rsip.control.robust import robust_controller
    from rsip.models.cp import CurvatureModel
    from rsip.models.sp import StrainModel
    from rsip.mujoco import Chain
    from rsip.params import Params
    from rsip.references import arctan_reference, step_reference

    warnings.simplefilter("ignore")
    compiled = []

    class Count(event.Listener):
        def on_start(self, ev):
            d = ev.data["dispatcher"]
            compiled.append(f"{d.py_func.__module__}.{d.py_func.__qualname__}{ev.data['args']}")

        def on_end(self, ev):
            pass

    def calls():
        ref = arctan_reference(t_shift=0.0)
        for name, m in (("CP", CurvatureModel(Params())), ("SP", StrainModel(Params()))):
            x0 = np.zeros(2 * m.nq)
            x0[0] = 0.2
            pfl = CollocatedPFL(m, reference=ref)
            yield f"{name} simulate open loop", lambda: simulate(m, t_final=0.01, x0=x0)
            yield f"{name} simulate PFL", lambda: simulate(m, t_final=0.01, x0=x0, controller=pfl)
            yield f"{name} simulate PFL, sigmoid payload", lambda: simulate(
                m, t_final=0.01, x0=x0, controller=pfl, payload=SigmoidPayload(m_obj=0.1, a=5.0, t_act=0.005))
            yield f"{name} simulate PFL held", lambda: simulate(m, t_final=0.01, x0=x0, controller=pfl,
                                                                control_period=0.002)
            rob = robust_controller(m, reference=step_reference(0.3, 0.004), kp=20.0, kd=8.0)
            yield f"{name} simulate robust PFL", lambda: simulate(m, t_final=0.01, x0=x0, controller=rob)
            yield f"{name} robust PFL, Python law", lambda: (rob.reset(), rob(0.0, x0[:m.nq], x0[m.nq:]))
            yield f"{name} simulate Python controller held", lambda: simulate(
                m, t_final=0.01, x0=x0, controller=lambda t, q, qd: -q[0], control_period=0.002)
            dyn = m.regularized
            q = np.full(dyn.nq, 0.1)
            yield f"{name} forward dynamics, one state", lambda: dyn.forward_dynamics(q, 0 * q, 0.5)
            for n in (5, 300, 5000):
                Q = np.tile(q, (n, 1))
                yield f"{name} forward dynamics, {n} states", lambda: dyn.forward_dynamics(Q, q, 0.5)
                yield f"{name} forward dynamics, {n} states, (n,) torques", lambda: dyn.forward_dynamics(
                    Q, np.zeros_like(Q), np.zeros(n))
            yield f"{name} statics", lambda: zero_dynamics_equilibria(m, 0.4)
        rod = CurvatureModel(Params(rho=0.05)).regularized
        q = np.full(rod.nq, 0.1)
        yield "CP rod forward dynamics, one state", lambda: rod.forward_dynamics(q, q, 0.0)
        for n in (5, 300):
            yield f"CP rod forward dynamics, {n} states", lambda: rod.forward_dynamics(np.tile(q, (n, 1)), q, 0.0)
        chain = Chain(Params(), n_links=11)
        for name, m in (("CP", CurvatureModel(Params())), ("SP", StrainModel(Params()))):
            yield f"chain, {name} PFL", lambda: simulate(chain, t_final=0.01, controller=CollocatedPFL(m, reference=ref))
        yield "chain, robust PFL", lambda: simulate(chain, t_final=0.01, controller=robust_controller(
            CurvatureModel(Params()), reference=ref, kp=20.0, kd=8.0))

    event.register("numba:compile", Count())
    report = {}
    for label, call in calls():
        before = held()
        compiled.clear()
        call()
        report[label] = {"compiled": list(compiled), "used": sorted(held() - before)}
    print(json.dumps(report))
""")


def _child(code: str, env: dict) -> object:
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1500,
                         check=False)
    assert res.returncode == 0, res.stderr[-4000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def after_warmup():
    """What the warm-up holds, and what each public call compiled and used in a fresh process
    after it (the cache warm: ``make setup`` ran the warm-up; else the warm-up compiles here)."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    warm = set(_child(_WARM, env))
    return warm, _child(_CALLS, env)


def test_nothing_compiles_after_the_warmup(after_warmup):
    _, report = after_warmup
    compiled = {label: r["compiled"] for label, r in report.items() if r["compiled"]}
    assert compiled == {}


def test_the_warmup_makes_every_specialisation_the_public_api_uses(after_warmup):
    """Independent of what else is in the cache: what each call used is what the warm-up made."""
    warm, report = after_warmup
    missing = {label: sorted(set(r["used"]) - warm) for label, r in report.items() if set(r["used"]) - warm}
    assert missing == {}
    assert any(r["used"] for r in report.values())  # the calls did reach compiled code


# --- large batches in threads (no parallel=True entry point to compile) --------------------------
def test_row_ranges_cover_the_batch_once_in_whole_blocks():
    seen = []

    def rows(s0, s1):
        seen.append((s0, s1))
        return 3 if s0 > 0 else -1  # a failure in every range but the first

    bad = fast.run_rows_in_threads(rows, 1000, 32)
    seen.sort()
    assert seen[0][0] == 0 and seen[-1][1] == 1000
    assert all(a[1] == b[0] for a, b in itertools.pairwise(seen))
    assert all(s0 % 32 == 0 for s0, _ in seen)
    assert len(seen) <= min(fast.worker_count(), 32) and (len(seen) > 1) == (fast.worker_count() > 1)
    assert bad == (seen[1][0] + 3 if len(seen) > 1 else -1)  # the first failing row of all


def test_threaded_batch_forward_dynamics_is_the_per_state_one():
    """A batch large enough for threads (SP, and CP's blocked kernel) against one state at a time."""
    from rsip.fast import dispatch
    from rsip.models.cp import CurvatureModel
    from rsip.models.sp import StrainModel
    from rsip.params import Params

    rng = np.random.default_rng(3)
    for model, n in ((StrainModel(Params()), dispatch._PARALLEL_MIN + 37),
                     (CurvatureModel(Params()), dispatch._PARALLEL_BLOCKS_MIN + 37)):
        dyn = model.regularized
        Q = rng.uniform(-0.4, 0.4, (n, dyn.nq))
        QD = rng.uniform(-1.0, 1.0, (n, dyn.nq))
        tau = rng.normal(size=n)
        batch = dyn.forward_dynamics(Q, QD, tau)
        idx = rng.choice(n, 40, replace=False)
        one = np.array([dyn.forward_dynamics(Q[i], QD[i], float(tau[i])) for i in idx])
        np.testing.assert_allclose(batch[idx], one, rtol=1e-9, atol=1e-9 * np.abs(one).max())


_FORKED = textwrap.dedent("""
    import multiprocessing, numpy as np, sys
    from rsip.models.sp import StrainModel
    from rsip.params import Params
    from rsip.fast import dispatch
    dyn = StrainModel(Params()).regularized
    Q = np.full((dispatch._PARALLEL_MIN + 1, dyn.nq), 0.1)
    dyn.forward_dynamics(Q, Q, 0.0)  # the parent's thread pool exists now

    def child(q):
        q.put(float(dyn.forward_dynamics(Q, Q, 0.0).sum()))

    q = multiprocessing.get_context("fork").Queue()
    p = multiprocessing.get_context("fork").Process(target=child, args=(q,))
    p.start()
    p.join(60)
    print("hung" if p.is_alive() else q.get(timeout=5))
    if p.is_alive():
        p.kill()
""")


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this platform")
def test_a_forked_child_runs_threaded_batches():
    """A child forked after the parent ran a threaded batch has its own threads (an inherited pool
    has none and would wait forever)."""
    res = subprocess.run([sys.executable, "-c", _FORKED], capture_output=True, text=True, timeout=180, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip().splitlines()[-1] != "hung"
