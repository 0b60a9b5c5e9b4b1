"""`rsip bench --quick` runs, prints the table and writes parseable JSON/CSV (no timing checks)."""

import csv
import json
import math
import sys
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
    with contextlib.redirect_stdout(buf):
        rc = main(["bench", "--quick", "--out", str(out)])
    return rc, buf.getvalue(), out


def _has(text_or_names, key):
    if isinstance(text_or_names, str):
        return key in text_or_names
    return any(n.startswith(key) for n in text_or_names)


def test_quick_bench_prints_table(quick_run):
    rc, text, _ = quick_run
    assert rc == 0
    assert "load average" in text
    missing = [k for k in EXPECTED if not _has(text, k) and not _has(text, k.replace("PyElastica", "pyelastica")
                                                                     .replace("SoRoMoX", "soromox"))]
    assert not missing, f"rows missing from the table: {missing}\n{text}"


def test_quick_bench_writes_json_and_csv(quick_run):
    _, _, out = quick_run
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


# --- the peers' harness (scripts/peers/harness.py; the peers themselves are never run in tests) ----------

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture()
def harness():
    mod = bench.load_peer_harness()
    assert mod is not None, "the tests run from a source checkout"
    return mod


def test_peer_harness_lives_in_the_checkout_not_in_the_package(harness):
    # the package keeps rsip's own rows and the hook; the peers' harness is scripts/peers/harness.py
    moved = ("_peer_json", "_peer_version", "_settle_time", "_settle_tol", "_elastica_error", "_chain_settle",
             "_pe_settle", "_pyelastica_rows", "_soromox_rows", "_jsrm_row", "_peer_rows", "SETTLE_TOL",
             "SETTLE_THETA", "_SOROMOX_WALL", "_PE_SEARCH")
    assert [n for n in moved if hasattr(bench, n)] == []
    assert [n for n in moved if n != "_peer_rows" and not hasattr(harness, n)] == []
    assert Path(harness.__file__) == REPO / "scripts" / "peers" / "harness.py"
    assert harness.CHECKOUT == REPO and harness.PEERS_VENV_DEFAULT == REPO / ".peers-venv"
    assert bench.load_peer_harness() is harness  # loaded once, then reused
    assert bench.PEERS_VENV_DEFAULT == harness.PEERS_VENV_DEFAULT  # defined once, by the harness


def test_no_absolute_paths_of_a_machine_in_the_package_or_scripts():
    # the peers' environment is found relative to the checkout or through the environment variables
    hits = []
    for folder in ("rsip", "scripts"):
        for f in sorted((REPO / folder).rglob("*")):
            if f.suffix in (".py", ".sh", ".toml") and f.is_file():
                text = f.read_text(errors="replace")
                hits += [f"{f.relative_to(REPO)}: {w}" for w in ("/work/", "/root/", "/home/", "/tmp/") if w in text]
    assert hits == []


def test_installed_location_gives_one_peer_row_saying_why(monkeypatch):
    monkeypatch.setattr(bench, "checkout", lambda: None)  # as from a wheel: no scripts/peers beside rsip
    assert bench.load_peer_harness() is None
    assert bench.peers_python() is None
    py, why = bench._peers_python()
    assert py is None and "scripts/peers" in why and "source checkout" in why
    (row,) = bench._peer_group_rows([], None, quick=True, repeat=1, log=lambda m: None, t_sim=2.0)
    assert (row.name, row.group) == ("peers", "peers") and math.isnan(row.value)
    assert row.note == why
    with pytest.raises(AttributeError, match="PEERS_VENV_DEFAULT"):
        bench.PEERS_VENV_DEFAULT  # noqa: B018


def test_checkout_without_the_harness_file_names_it(monkeypatch, tmp_path):
    (tmp_path / "scripts" / "peers").mkdir(parents=True)
    monkeypatch.setattr(bench, "checkout", lambda: tmp_path)
    with pytest.raises(FileNotFoundError, match=r"scripts/peers/harness\.py"):
        bench.load_peer_harness()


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
    assert bench.peers_python() is None and harness.peers_python() is None
    monkeypatch.setattr(harness, "_pyelastica_rows", lambda *a, **k: [])
    rows = bench._peer_group_rows([], None, quick=True, repeat=1, log=lambda m: None, t_sim=2.0)
    assert {r.name for r in rows} == {"peer pyelastica", "peer soromox", "peer jsrm"}
    assert all(r.note.startswith("not available") and "RSIP_PEERS_PYTHON" in r.note and math.isnan(r.value)
               for r in rows)


def test_peer_quick_rows_say_not_run(harness):
    (row,) = harness._soromox_rows("python", "0.5.0", [], True, lambda m: None, 60.0)
    assert "not run in --quick" in row.note and math.isnan(row.value)
    assert "not run" in harness._jsrm_row("0.0.18").note
