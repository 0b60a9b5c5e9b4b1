"""`rsip bench --quick` runs, prints the table and writes parseable JSON/CSV (no timing checks)."""

import csv
import json
import math

import pytest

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
