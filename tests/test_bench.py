"""`rsip bench --quick` runs, prints the table and writes parseable JSON/CSV (no timing checks)."""

import csv
import importlib
import json
import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rsip import bench
from rsip.cli import main

EXPECTED = [
    "CP quadrature: M, one state",
    "CP quadrature: C, one state",
    "CP quadrature: G, one state",
    "CP quadrature: forward dynamics, one state",
    "CP quadrature: forward dynamics, batch of",
    "CP closed form: forward dynamics, one state",
    "SP: forward dynamics, one state",
    "SP: forward dynamics, batch of",
    "Fig. 5 step 2 s, CP",
    "Fig. 5 step 2 s, SP",
    "Fig. 5 step 2 s, chain N=20",
    "open loop 2 s, CP: real-time factor",
    "open loop 2 s, SP: real-time factor",
    "open loop 2 s, chain N=20: real-time factor",
    "zero-dynamics sweep (721 angles), CP: wall time",
    "zero-dynamics sweep (721 angles), SP",
    "quick reproduction",
    "chain N=20 settle: tip error vs elastica",
    "peer PyElastica",
    "peer SoRoMoX",
    "peer jsrm",
]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    import contextlib
    import io

    buf = io.StringIO()
    before = set(sys.modules)
    with contextlib.redirect_stdout(buf):
        rc = main(["bench", "--quick", "--out", str(out)])
    # modules the run imported from the checkout outside the package and the installed libraries (a
    # virtual environment may lie in the checkout): the peers' harness must not be one
    repo, pkg = Path(__file__).resolve().parent.parent, Path(bench.__file__).resolve().parent

    def from_checkout(f):
        f = Path(f).resolve()
        return repo in f.parents and pkg not in f.parents and "site-packages" not in f.parts

    outside = sorted(m for m in set(sys.modules) - before
                     if (f := getattr(sys.modules[m], "__file__", None)) and from_checkout(f))
    return rc, buf.getvalue(), out, outside


def _has(text_or_names, key):
    if isinstance(text_or_names, str):
        return key in text_or_names
    return any(n.startswith(key) for n in text_or_names)


def test_quick_bench_prints_table(quick_run):
    rc, text, *_ = quick_run
    assert rc == 0
    assert "load average" in text
    missing = [k for k in EXPECTED if not _has(text, k) and not _has(text, k.replace("PyElastica", "pyelastica")
                                                                     .replace("SoRoMoX", "soromox"))]
    assert not missing, f"rows missing from the table: {missing}\n{text}"


def test_quick_bench_writes_json_and_csv(quick_run):
    _, _, out, _ = quick_run
    data = json.loads((out / "bench.json").read_text())
    meta, rows = data["meta"], data["rows"]
    assert meta["quick"] is True
    assert len(meta["loadavg_start"]) == 3 and len(meta["loadavg_end"]) == 3
    names = [r["name"] for r in rows]
    assert len(names) == len(set(names)), "row names must be unique"
    for r in rows:
        assert set(r) >= {"name", "value", "lo", "hi", "unit", "note", "group"}
        if r["value"] is None:  # a state, not a number: the note says why
            assert r["note"], r
        else:
            assert math.isfinite(r["value"]) and r["lo"] <= r["value"] <= r["hi"], r
    # every measured row of the per-call group is a number
    assert all(r["value"] is not None for r in rows if r["group"] == "per call")
    with (out / "bench.csv").open(newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [t["name"] for t in table] == names
    for t in table:
        if t["value"]:
            float(t["value"])
    md = (out / "bench.md").read_text()
    assert "| benchmark | median |" in md and "load average" in md
    # no row failed outright
    failed = [r for r in rows if r["note"].startswith("failed")]
    assert not failed, failed


# --- the peers' harness (benchmarks/peers of the checkout; the peers themselves are never run in tests) --

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture()
def harness(monkeypatch):
    # the checkout's benchmarks/ is not part of the package: importable with the checkout on sys.path
    assert bench.checkout() == REPO, "the tests run from a source checkout"
    monkeypatch.syspath_prepend(str(REPO))
    yield importlib.import_module("benchmarks.peers.harness")
    for name in [m for m in sys.modules if m == "benchmarks" or m.startswith("benchmarks.")]:
        del sys.modules[name]


def test_quick_bench_ran_the_peers_program_without_importing_it(quick_run):
    _, _, out, outside = quick_run
    rows = json.loads((out / "bench.json").read_text())["rows"]
    # the chain's settle rows are measured by the checkout's program, in its own process
    assert any(r["name"].startswith("chain N=20 settle") and r["value"] is not None for r in rows)
    assert outside == []


def test_peer_harness_lives_in_the_checkout_not_in_the_package(harness):
    # the package keeps rsip's own rows and the peers' interpreter; the harness is benchmarks/peers/harness.py
    moved = ("_peer_json", "_peer_version", "_settle_time", "_settle_tol", "_elastica_error", "_chain_settle",
             "_pe_settle", "_pyelastica_rows", "_soromox_rows", "_jsrm_row", "peer_rows", "SETTLE_TOL",
             "SETTLE_THETA", "_SOROMOX_WALL", "_PE_SEARCH")
    assert [n for n in moved if hasattr(bench, n)] == []
    assert [n for n in moved if not hasattr(harness, n)] == []
    assert Path(harness.__file__) == REPO / "benchmarks" / "peers" / "harness.py"
    assert harness.CHECKOUT == REPO and bench.PEERS_VENV_DEFAULT == REPO / ".peers-venv"
    assert not hasattr(bench, "load_peer_harness")
    assert not (REPO / "scripts" / "peers").exists() and not (REPO / "scripts" / "bench.py").exists()


def test_no_absolute_paths_of_a_machine_in_the_package_or_benchmarks():
    # the peers' environment is found relative to the checkout or through the environment variables
    hits = []
    for folder in ("rsip", "scripts", "benchmarks"):
        for f in sorted((REPO / folder).rglob("*")):
            if f.suffix in (".py", ".sh", ".toml") and f.is_file():
                text = f.read_text(errors="replace")
                hits += [f"{f.relative_to(REPO)}: {w}" for w in ("/work/", "/root/", "/home/", "/tmp/") if w in text]
    assert hits == []


def test_installed_location_gives_one_peer_row_saying_why(monkeypatch):
    monkeypatch.setattr(bench, "checkout", lambda: None)  # as from a wheel: no benchmarks/ beside rsip
    assert bench.peers_python() is None
    py, why = bench._peers_python()
    assert py is None and "benchmarks/peers" in why and "source checkout" in why
    (row,) = bench._peer_group_rows(quick=True, repeat=1, log=lambda m: None, t_sim=2.0)
    assert (row.name, row.group) == ("peers", "peers") and math.isnan(row.value)
    assert row.note == why


def _fake_checkout(root: Path, program: str) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "pyproject.toml").write_text("")
    (root / "benchmarks" / "peers").mkdir(parents=True)
    (root / "benchmarks" / "__init__.py").write_text("")
    (root / "benchmarks" / "peers" / "__init__.py").write_text("")
    if program:
        (root / "benchmarks" / "peers" / "bench_peers.py").write_text(textwrap.dedent(program))
    return root


def test_peer_rows_come_from_the_checkouts_program(monkeypatch, tmp_path):
    # a stand-in program: the arguments rsip bench passes, its progress lines and its JSON rows
    root = _fake_checkout(tmp_path, """
        import json, sys
        from pathlib import Path
        args = sys.argv[1:]
        out = Path(args[args.index("--out") + 1])
        print("peers [     0 s]: stand-in running", file=sys.stderr, flush=True)
        print("table on stdout, not read")
        rows = [{"name": "peer stand-in", "value": None, "lo": None, "hi": None, "unit": "-",
                 "note": " ".join(args[2:]), "group": "peers"},
                {"name": "stand-in ratio", "value": 0.5, "lo": 0.25, "hi": 1.0, "unit": "x", "note": "",
                 "group": "peers"}]
        out.with_suffix(".json").write_text(json.dumps({"meta": {}, "rows": rows}))
    """)
    monkeypatch.setattr(bench, "checkout", lambda: root)
    logs = []
    rows = bench._peer_group_rows(quick=True, repeat=2, log=logs.append, t_sim=7.5)
    assert [r.name for r in rows] == ["peer stand-in", "stand-in ratio"]
    assert math.isnan(rows[0].value) and rows[0].note == "--repeat 2 --t-sim 7.5 --quick"
    assert (rows[1].value, rows[1].lo, rows[1].hi, rows[1].unit) == (0.5, 0.25, 1.0, "x")
    assert logs == ["peers [     0 s]: stand-in running"]
    assert "benchmarks" not in sys.modules


def test_a_failing_peers_program_gives_one_failed_row_naming_it(monkeypatch, tmp_path):
    root = _fake_checkout(tmp_path, "import sys; print('the harness broke', file=sys.stderr); sys.exit(2)")
    monkeypatch.setattr(bench, "checkout", lambda: root)
    (row,) = bench._peer_group_rows(quick=True, repeat=1, log=lambda m: None, t_sim=2.0)
    assert row.name == "peers" and math.isnan(row.value)
    assert row.note.startswith("failed:") and "benchmarks.peers.bench_peers" in row.note
    assert "the harness broke" in row.note
    # a checkout whose benchmarks/peers lacks the program: the error names the module
    root2 = _fake_checkout(tmp_path / "other", "")
    monkeypatch.setattr(bench, "checkout", lambda: root2)
    (row,) = bench._peer_group_rows(quick=True, repeat=1, log=lambda m: None, t_sim=2.0)
    assert row.note.startswith("failed:") and "No module named benchmarks.peers.bench_peers" in row.note


def test_settle_time_and_tolerance(harness):
    t = np.arange(0.0, 6.0 + 1e-9, 0.01)
    tip = np.stack([np.exp(-3.0 * t), np.zeros_like(t)], axis=-1)
    ts = harness._settle_time(t, tip, 1e-4)
    # |tip - tip[-1]| = exp(-3 t) - exp(-18) drops below 1e-4 at t = ln(1e4) / 3
    assert abs(ts - math.log(1e4) / 3.0) <= 0.011
    # still moving by more than tol within the last second: not settled
    assert math.isnan(harness._settle_time(t, tip, 1e-8))
    assert harness._settle_tol(1.1e-3) == harness.SETTLE_TOL
    assert harness._settle_tol(1.7e-4) == pytest.approx(1.7e-5)
    assert harness._settle_tol(math.nan) == harness.SETTLE_TOL


def test_pe_settle_scales_wall_time_and_measures_error(harness):
    class Sol:
        stable = True
        tip = np.array([0.0, -1.0])

    t = np.arange(0.0, 4.0 + 1e-9, 0.01)
    samples = np.stack([t, 1e-3 * np.exp(-4.0 * t), -1.0 + 0 * t], axis=-1)
    data = {"samples": samples.tolist(), "wall_s": 8.0, "t_final": 4.0, "tip": [3e-4, -1.0]}
    ts, wall, err = harness._pe_settle(data, [Sol()], 1e-4)
    assert 0.5 < ts < 0.7 and wall == pytest.approx(2.0 * ts) and err == pytest.approx(3e-4)


def test_peer_failure_is_reported_not_skipped(harness):
    data, res = harness._peer_json(sys.executable, "no_such_peer_script.py", [], timeout=60)
    assert data is None and res["rc"] != 0
    assert "no_such_peer_script" in bench._err_text(res)


def test_peer_rows_without_peers_interpreter(monkeypatch, harness):
    monkeypatch.setenv("RSIP_PEERS_PYTHON", "/nonexistent/python")
    assert bench.peers_python() is None
    monkeypatch.setattr(harness, "_pyelastica_rows", lambda *a, **k: [])
    rows = harness.peer_rows([], None, quick=True, repeat=1, log=lambda m: None, t_sim=2.0)
    assert {r.name for r in rows} == {"peer pyelastica", "peer soromox", "peer jsrm"}
    assert all(r.note.startswith("not available") and "RSIP_PEERS_PYTHON" in r.note and math.isnan(r.value)
               for r in rows)


def test_peer_quick_rows_say_not_run(harness):
    (row,) = harness._soromox_rows("python", "0.5.0", [], True, lambda m: None, 60.0)
    assert "not run in --quick" in row.note and math.isnan(row.value)
    assert "not run" in harness._jsrm_row("0.0.18").note
