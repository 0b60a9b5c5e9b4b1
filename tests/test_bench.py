"""`rsip bench --quick` runs, prints the table and writes parseable JSON/CSV (no timing checks)."""

import csv
import json
import math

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


# --- peer helpers (the peers themselves are never run in tests) -----------------------------------


def test_settle_time_and_tolerance():
    t = np.arange(0.0, 6.0 + 1e-9, 0.01)
    tip = np.stack([np.exp(-3.0 * t), np.zeros_like(t)], axis=-1)
    ts = bench._settle_time(t, tip, 1e-4)
    # |tip - tip[-1]| = exp(-3 t) - exp(-18) drops below 1e-4 at t = ln(1e4) / 3
    assert abs(ts - math.log(1e4) / 3.0) <= 0.011
    # still moving by more than tol within the last second: not settled
    assert math.isnan(bench._settle_time(t, tip, 1e-8))
    assert bench._settle_tol(1.1e-3) == bench.SETTLE_TOL
    assert bench._settle_tol(1.7e-4) == pytest.approx(1.7e-5)
    assert bench._settle_tol(math.nan) == bench.SETTLE_TOL


def test_pe_settle_scales_wall_time_and_measures_error():
    class Sol:
        stable = True
        tip = np.array([0.0, -1.0])

    t = np.arange(0.0, 4.0 + 1e-9, 0.01)
    samples = np.stack([t, 1e-3 * np.exp(-4.0 * t), -1.0 + 0 * t], axis=-1)
    data = {"samples": samples.tolist(), "wall_s": 8.0, "t_final": 4.0, "tip": [3e-4, -1.0]}
    ts, wall, err = bench._pe_settle(data, [Sol()], 1e-4)
    assert 0.5 < ts < 0.7 and wall == pytest.approx(2.0 * ts) and err == pytest.approx(3e-4)


def test_peer_failure_is_reported_not_skipped(tmp_path):
    import sys

    data, res = bench._peer_json(sys.executable, "no_such_peer_script.py", [], timeout=60)
    assert data is None and res["rc"] != 0
    assert "no_such_peer_script" in bench._err_text(res)


def test_peer_rows_without_peers_interpreter(monkeypatch):
    monkeypatch.setenv("RSIP_PEERS_PYTHON", "/nonexistent/python")
    assert bench.peers_python() is None
    monkeypatch.setattr(bench, "_pyelastica_rows", lambda *a, **k: [])
    rows = bench._peer_rows([], None, quick=True, repeat=1, log=lambda m: None)
    assert {r.name for r in rows} == {"peer pyelastica", "peer soromox", "peer jsrm"}
    assert all(r.note.startswith("not available") and math.isnan(r.value) for r in rows)


def test_peer_quick_rows_say_not_run():
    (row,) = bench._soromox_rows("python", "0.5.0", [], True, lambda m: None, 60.0)
    assert "not run in --quick" in row.note and math.isnan(row.value)
    assert "not run" in bench._jsrm_row("0.0.18").note
