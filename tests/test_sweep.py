"""Parameter sweeps (rsip.sweep): validation, expansion, executors, resumption, lost workers.

Kept fast: tiny sweeps of cheap recorders (the chain's blue-sky angle, ~0.05 s a run; CP's
critical angle, ~0.5 s a run).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from rsip.registry import model_names
from rsip.sweep import (
    RECORDERS,
    execute_run,
    load_spec,
    parse_spec,
    read_table,
    register_recorder,
    run_key,
    run_sweep,
    sweep_main,
)

ROOT = Path(__file__).resolve().parents[1]

CHAIN_SPEC = {
    "name": "chain_small",
    "record": ["theta_star", "n_equilibria_at"],
    "base": {"model": "chain", "options": {"n_links": 11}},
    "axes": [{"name": "dm", "start": 0.0, "stop": 0.4, "num": 5}, {"name": "k", "values": [0.8, 1.2]}],
}

# CP's critical angle; k = 5 has no fold: a NumericalError row (the sweep goes on)
CP_SPEC = {
    "name": "cp_small",
    "record": ["theta_star", "n_stable_at"],
    "base": {"model": "cp", "options": {"theta_rd": 0.5}},
    "axes": [{"name": "dm", "values": [0.0, 0.3]}, {"name": "k", "values": [1.0, 5.0]}],
}


def cp_grid(n: int, name: str = "cp_grid") -> dict:
    return {"name": name, "record": ["theta_star"], "base": {"model": "cp"},
            "axes": [{"name": "dm", "start": 0.0, "stop": 0.5, "num": n}]}


def table(path: Path, drop=("wall_s",)) -> list[tuple]:
    """The CSV's rows (strings, without the wall-time column), sorted: a table up to row order."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return sorted(tuple((k, v) for k, v in r.items() if k not in drop) for r in rows)


def write_toml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as c:
        yield c


# --- the description --------------------------------------------------------------------------
def test_expansion_grids_lists_random_groups():
    data = {
        "name": "x", "seed": 3, "record": ["theta_star"],
        "base": {"model": "cp", "params": {"beta": 0.2}, "options": {"theta_rd": 1.2}},
        "axes": [
            {"name": "dm", "start": 0.0, "stop": 0.2, "step": 0.05},
            {"name": "k", "start": 0.5, "stop": 2.0, "num": 3, "spacing": "log"},
            {"name": "m", "random": "uniform", "low": 0.9, "high": 1.1, "num": 4, "group": "mc"},
            {"name": "beta_r", "random": "normal", "mean": 0.5, "std": 0.01, "num": 4, "group": "mc"},
        ],
    }
    spec = parse_spec(data)
    dm, k, m, br = spec.axes
    assert dm.values == pytest.approx((0.0, 0.05, 0.1, 0.15, 0.2))
    assert k.values == pytest.approx((0.5, 1.0, 2.0))
    assert len(m) == len(br) == 4 and all(0.9 <= v <= 1.1 for v in m.values)
    assert len(spec.runs) == 5 * 3 * 4  # the "mc" group is zipped
    # the zipped axes move together; the last block varies fastest
    assert [(r.values["m"], r.values["beta_r"]) for r in spec.runs[:4]] == list(zip(m.values, br.values))
    # seeded draws: the same file gives the same runs and keys; another seed other draws
    assert [r.run_id for r in parse_spec(data).runs] == [r.run_id for r in spec.runs]
    assert parse_spec({**data, "seed": 4}).axes[2].values != m.values
    assert len({r.run_id for r in spec.runs}) == len(spec.runs)
    # the key is the hash of the full scenario: base values and defaults are in it
    r0 = spec.runs[0]
    assert r0.scenario["params"]["beta"] == 0.2 and r0.scenario["options"]["theta_rd"] == 1.2
    assert r0.scenario["options"]["n_links"] >= 2  # a default filled in
    assert r0.run_id == run_key(r0.scenario)
    changed = parse_spec({**data, "base": {"model": "cp", "params": {"beta": 0.3}}})
    assert not {r.run_id for r in changed.runs} & {r.run_id for r in spec.runs}


def test_integer_axes_and_model_axis():
    spec = parse_spec({"name": "i", "record": ["theta_star"],
                       "axes": [{"name": "model", "values": ["cp", "chain"]},
                                {"name": "n_links", "start": 5, "stop": 20, "num": 4}]})
    assert spec.axes[1].values == (5, 10, 15, 20)
    # "cp" is an alias: the runs carry the registry's name (rsip.registry)
    assert [r.scenario["model"] for r in spec.runs] == ["CP"] * 4 + ["chain"] * 4
    assert all(isinstance(r.scenario["options"]["n_links"], int) for r in spec.runs)


def test_model_aliases_give_the_same_runs():
    lower, upper = (parse_spec({**cp_grid(3), "base": {"model": m}}) for m in ("cp", "CP"))
    assert [r.run_id for r in lower.runs] == [r.run_id for r in upper.runs]
    assert lower.model == upper.model == "CP"
    with pytest.raises(ValueError, match="axes.*the value 'CP' is given twice"):
        parse_spec({"name": "m", "record": ["theta_star"], "axes": [{"name": "model", "values": ["cp", "CP"]}]})


BAD = [
    ({"axes": [{"name": "kk", "values": [1.0]}]}, "unknown axis 'kk'"),
    ({"axes": [{"name": "dm", "start": 0.0, "stop": 1.0, "num": 0}]}, "empty range"),
    ({"axes": [{"name": "dm", "start": 0.5, "stop": 0.5, "num": 3}]}, "empty range"),
    ({"axes": [{"name": "dm", "start": 0.0, "stop": 1.0, "step": -0.1}]}, "empty range"),
    ({"axes": [{"name": "dm", "values": []}]}, "empty range"),
    ({"axes": [{"name": "beta", "random": "uniform", "low": 0.2, "high": 0.1, "num": 3, "seed": 1}]},
     "empty range"),
    ({"axes": [{"name": "dm", "values": [0.1, "heavy"]}]}, "values[1]"),
    ({"axes": [{"name": "dm", "start": "0", "stop": 1.0, "num": 3}]}, "'start'"),
    ({"axes": [{"name": "dm", "start": 0.0, "stop": 1.0, "num": 2.5}]}, "'num'"),
    ({"axes": [{"name": "n_links", "values": [10.5]}]}, "n_links"),
    ({"axes": [{"name": "dm", "values": [-0.5]}]}, "Params.dm"),
    ({"axes": [{"name": "theta_rd", "values": [7.0]}]}, "theta_rd"),
    ({"axes": [{"name": "dm", "values": [0.0], "colour": "red"}]}, "'colour'"),
    ({"axes": [{"name": "dm", "random": "uniform", "low": 0.0, "high": 1.0, "num": 3}]}, "seed"),
    ({"axes": [{"name": "dm", "values": [0.0, 0.0]}]}, "twice"),
    ({"axes": [{"name": "dm", "values": [0.0]}, {"name": "dm", "values": [0.1]}]}, "'dm' is given twice"),
    ({"axes": [{"name": "dm", "values": [0.0, 0.1], "group": "g"}, {"name": "k", "values": [1.0], "group": "g"}]},
     "group 'g'"),
    ({"record": ["theta_starr"]}, "unknown recorder 'theta_starr'"),
    ({"record": "theta_star"}, "'record'"),
    ({"record": ["chain_tip_error"], "base": {"model": "chain"}}, "'chain_tip_error'"),
    ({"record": ["snap_time"], "axes": [{"name": "dm", "values": [0.1]}]}, "m_obj"),
    ({"base": {"model": "cpp"}}, "base.model"),
    ({"base": {"params": {"kk": 1.0}}}, "base.params.kk"),
    ({"base": {"params": {"k": "one"}}}, "base.params.k"),
    ({"base": {"params": {"k": -1.0}}}, "Params.k"),
    ({"base": {"options": {"n_links": "many"}}}, "base.options.n_links"),
    ({"base": {"options": {"nlinks": 3}}}, "base.options.nlinks"),
    ({"base": {"solver": "x"}}, "base.solver"),
    ({"sweeps": 1}, "unknown key 'sweeps'"),
    ({"axes": []}, "axes"),
    ({"name": ""}, "'name'"),
]


@pytest.mark.parametrize("change, message", BAD, ids=[m for _, m in BAD])
def test_bad_sweeps_are_rejected_before_running(tmp_path, change, message):
    data = {"name": "bad", "record": ["theta_star"], "base": {"model": "cp"},
            "axes": [{"name": "dm", "values": [0.0]}], **change}
    with pytest.raises(ValueError, match=None) as info:
        run_sweep(data, out=tmp_path / "out", progress=False)
    assert message in str(info.value), str(info.value)
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


def test_bad_file_on_the_command_line(tmp_path, capsys):
    f = write_toml(tmp_path / "s.toml", 'name = "s"\nrecord = ["theta_star"]\n[[axes]]\nname = "dmm"\n'
                   'values = [0.0]\n')
    assert sweep_main([str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "unknown axis 'dmm'" in err and str(f) in err
    g = write_toml(tmp_path / "t.toml", 'name = "s"\nrecord = [\n')
    assert sweep_main([str(g)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_example_sweeps_are_valid():
    fig4 = load_spec(ROOT / "scripts" / "sweep_fig4_payload.toml")
    assert fig4.axes[0].name == "dm" and len(fig4.axes[0]) >= 100 and "theta_star" in fig4.record
    planner = load_spec(ROOT / "scripts" / "sweep_planner.toml")
    assert {a.name for a in planner.axes} == {"m_obj", "k"} and "planner_success" in planner.record


# --- running ----------------------------------------------------------------------------------
def test_local_run_writes_table_plots_and_resumes(tmp_path):
    out = tmp_path / "o"
    seen = []
    res = run_sweep(CHAIN_SPEC, out=out, workers=2, progress=lambda done, total, what: seen.append((done, total, what)))
    counts = [d for d, _, _ in seen]
    assert counts == sorted(counts) and counts[-1] == 10 and {t for _, t, _ in seen} == {10}
    assert any("10 to run" in w for _, _, w in seen) and "0 errors" in seen[-2][2]  # the last: the summary
    assert res.complete and res.n_done_now == 10 and res.n_error == 0
    rows = read_table(out / "results.csv")
    assert [r["index"] for r in rows] == list(range(10))
    assert list(rows[0]) == ["run_id", "index", "dm", "k", "theta_star", "n_equilibria_at", "status", "error",
                             "wall_s"]
    assert all(r["status"] == "ok" and r["wall_s"] > 0 for r in rows)
    assert all(1.2 < r["theta_star"] < 2.5 for r in rows)
    assert {p.name for p in res.plots} == {"dm.png", "k.png"}
    assert all(p.stat().st_size > 5000 for p in res.plots)
    before = table(out / "results.csv", drop=())
    again = run_sweep(CHAIN_SPEC, out=out, workers=2, progress=False)
    assert again.n_done_now == 0 and again.n_skipped == 10
    assert table(out / "results.csv", drop=()) == before  # nothing run again, wall times kept


def test_failed_runs_record_their_error(tmp_path):
    res = run_sweep(CP_SPEC, out=tmp_path, workers=2, progress=False)
    assert res.complete
    by = {(r["dm"], r["k"]): r for r in res.rows}
    from rsip.analysis import critical_angle
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params

    # the paper's robot (k = 1): the sweep's row is the analysis' own answer
    assert by[(0.0, 1.0)]["status"] == "ok"
    assert by[(0.0, 1.0)]["theta_star"] == pytest.approx(critical_angle(CurvatureModel(Params()), dm=0.0), abs=1e-10)
    bad = by[(0.0, 5.0)]
    assert bad["status"] == "error" and bad["theta_star"] is None
    # a NumericalError (or its NoFoldError, where the errors module has it) naming the missing snap
    assert re.search(r"theta_star: (NumericalError|NoFoldError)", bad["error"]) and "no snap" in bad["error"]
    assert bad["n_stable_at"] == 1  # the other recorder of that run still recorded
    assert res.n_error == 1  # (dm = 0.3, k = 5) has a fold near theta_rd = 0


def test_processes_and_dask_give_identical_tables(tmp_path, cluster):
    a = run_sweep(CP_SPEC, out=tmp_path / "proc", executor="processes", workers=2, progress=False)
    b = run_sweep(CP_SPEC, out=tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert a.complete and b.complete and b.n_done_now == 4
    assert table(a.csv_path) == table(b.csv_path)
    assert [r["status"] for r in a.rows].count("error") == 1  # the error row is the same too


GATE_ENV = "RSIP_TEST_SWEEP_GATE"


def _row_files(runs: Path) -> set[str]:
    """The run ids with a row file in ``runs`` (not the writers' hidden temporaries)."""
    return {p.stem for p in runs.glob("*.json") if not p.name.startswith(".")}


@register_recorder("test_gate")
def gate_recorder(ctx):
    """Test only: returns dm. Where the environment names a gate folder (``RSIP_TEST_SWEEP_GATE``,
    with ``gate.json``: ``dm`` and optionally ``rows_dir``, ``rows``), the first run with
    ``dm >= gate dm`` to get there waits until ``rows`` row files are in ``rows_dir``, then
    publishes its process id and dm as ``<folder>/blocked`` (atomically, once: the other runs pass) and
    sleeps until its process is killed: a known point of a sweep for a test to act on."""
    folder = os.environ.get(GATE_ENV)
    if folder:
        gate = json.loads((Path(folder) / "gate.json").read_text())
        if ctx.dm >= gate["dm"] - 1e-12 and not (Path(folder) / "blocked").exists():
            deadline = time.monotonic() + 120
            while gate.get("rows") and len(_row_files(Path(gate["rows_dir"]))) < gate["rows"]:
                assert time.monotonic() < deadline, "the earlier rows never appeared"
                time.sleep(0.01)
            tmp = Path(folder) / f"pid.{os.getpid()}"
            tmp.write_text(json.dumps({"pid": os.getpid(), "dm": ctx.dm}))
            try:
                os.link(tmp, Path(folder) / "blocked")  # exclusive: one run holds the gate
            except FileExistsError:
                return ctx.dm
            time.sleep(600)
    return ctx.dm


@register_recorder("test_pid")
def pid_recorder(ctx):
    """Test only: the process id of the worker that ran the run."""
    return os.getpid()


def _wait_for_gate(folder: Path, timeout: float) -> dict:
    """What the gated run published (its event: ``pid``, ``dm``), waiting at most ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not (folder / "blocked").exists():
        assert time.monotonic() < deadline, "no run reached the gate"
        time.sleep(0.01)
    return json.loads((folder / "blocked").read_text())


def test_killed_sweep_resumes_without_duplicates(tmp_path):
    """The sweep is killed while its third run is in flight and exactly two rows are written (the
    third run holds a gate: known records, no race with the sweep's progress); the re-run does
    the rest, ignores a torn temporary and redoes a truncated row."""
    spec = write_toml(tmp_path / "s.toml", """
name = "kill"
record = ["test_gate"]
[base]
model = "cp"
[[axes]]
name = "dm"
start = 0.0
stop = 0.35
num = 8
""")
    out = tmp_path / "out"
    runs = out / "runs"
    gate = tmp_path / "gate"
    gate.mkdir()
    (gate / "gate.json").write_text(json.dumps({"dm": 0.1, "rows_dir": str(runs), "rows": 2}))
    code = ("import sys, test_sweep; from rsip.sweep import sweep_main; "
            f"sys.exit(sweep_main([{str(spec)!r}, '--out', {str(out)!r}, '--workers', '1', '--quiet']))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")]))
    env[GATE_ENV] = str(gate)
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for_gate(gate, timeout=300)
        assert proc.poll() is None, proc.stderr.read().decode()
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep, its forkserver and its workers
        proc.wait()
    ids = [r.run_id for r in load_spec(spec).runs]
    done = _row_files(runs)
    assert done == set(ids[:2])
    assert not (out / "results.csv").exists()
    # a torn write cannot pass for a row: temporaries are ignored, a truncated file is redone
    (runs / ".deadbeef.123.tmp").write_text('{"run_id": "dead')
    victim = ids[0]
    (runs / f"{victim}.json").write_text('{"run_id": "' + victim + '", "stat')
    res = run_sweep(spec, out=out, workers=2, progress=False)
    assert res.complete and res.n_skipped == 1 and res.n_done_now == 7
    rows = read_table(out / "results.csv")
    assert [r["run_id"] for r in rows] == ids
    assert all(r["status"] == "ok" for r in rows)
    assert [r["test_gate"] for r in rows] == pytest.approx([0.05 * i for i in range(8)])


def test_lost_dask_worker_loses_no_runs(tmp_path, monkeypatch):
    """A worker killed while it runs a sweep's run (that run holds a gate, so the kill cannot land
    on an idle worker or after the end): the run is done again elsewhere, none is lost."""
    from distributed import Client, LocalCluster

    spec = parse_spec({"name": "lost_worker", "record": ["test_gate", "test_pid"], "base": {"model": "cp"},
                       "axes": [{"name": "dm", "start": 0.0, "stop": 0.5, "num": 10}]})
    out = tmp_path / "out"
    gate = tmp_path / "gate"
    gate.mkdir()
    (gate / "gate.json").write_text(json.dumps({"dm": 0.2}))
    monkeypatch.setenv(GATE_ENV, str(gate))  # the workers inherit it; this process never records
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.CRITICAL) as cl, Client(cl) as client:
        client.wait_for_workers(2)
        pids = set(client.run(os.getpid).values())
        killed = []

        def killer():
            held = _wait_for_gate(gate, timeout=120)
            killed.append(held)
            if held["pid"] in pids:  # a worker process of our LocalCluster
                os.kill(held["pid"], signal.SIGKILL)

        th = threading.Thread(target=killer, daemon=True)
        th.start()
        res = run_sweep(spec, out=out, scheduler=cl.scheduler_address, progress=False, retries=2)
        th.join(timeout=10)
    assert len(killed) == 1 and killed[0]["pid"] in pids, (killed, pids)
    assert res.complete and res.n_error == 0, [r["error"] for r in res.rows if r["error"]]
    rows = read_table(out / "results.csv")
    assert [r["run_id"] for r in rows] == [r.run_id for r in spec.runs]
    (gated,) = [r for r in rows if r["dm"] == killed[0]["dm"]]
    assert gated["status"] == "ok" and gated["test_pid"] != killed[0]["pid"]  # done again by another worker


CRASH_DIR = Path(tempfile.gettempdir())


@register_recorder("test_crash", kinds=("chain",))
def crash_recorder(ctx):
    """Test only: kills its worker process at dm = 0.3 always and at dm = 0.2 once (marker file
    named by the option seed); else returns dm."""
    marker = CRASH_DIR / f"rsip_sweep_test_crash_{ctx.options['seed']}"
    if ctx.dm == 0.3 or (ctx.dm == 0.2 and not marker.exists()):
        marker.touch()
        os._exit(3)
    return ctx.dm


def test_crashed_worker_process_is_replaced(tmp_path):
    """A worker process that dies breaks the pool: the runs in flight are retried alone, the
    crashing one becomes an error row, no run is lost. The recorder travels to the workers by
    reference (this module)."""
    seed = int.from_bytes(os.urandom(4), "little")
    marker = CRASH_DIR / f"rsip_sweep_test_crash_{seed}"
    spec = {"name": "crash", "record": ["test_crash", "n_equilibria_at"],
            "base": {"model": "chain", "options": {"n_links": 6, "seed": seed}},
            "axes": [{"name": "dm", "start": 0.0, "stop": 0.5, "num": 6}]}
    try:
        res = run_sweep(spec, out=tmp_path, workers=2, retries=1, progress=False)
    finally:
        marker.unlink(missing_ok=True)
    assert res.complete
    by = {r["dm"]: r for r in res.rows}
    assert by[0.3]["status"] == "error" and "worker process died" in by[0.3]["error"]
    for dm, r in by.items():
        if dm != 0.3:
            assert r["status"] == "ok" and r["test_crash"] == dm, r


# --- recorders --------------------------------------------------------------------------------
def run_one(spec: dict) -> dict:
    s = parse_spec(spec)
    run = s.runs[0]
    return execute_run({"run_id": run.run_id, "index": 0, "values": run.values, "scenario": run.scenario,
                        "record": list(s.record)})


def test_chain_recorders_through_mujoco_rollout():
    row = run_one({"name": "c", "record": ["chain_tip_error", "chain_theta_star_error", "chain_drift",
                                           "n_equilibria_at"],
                   "base": {"model": "cp", "options": {"n_links": 11, "theta_rd": 2.0, "rollout_batch": 4,
                                                        "rollout_steps": 200, "rollout_threads": 2}},
                   "axes": [{"name": "dm", "values": [0.1]}]})
    assert row["status"] == "ok", row["error"]
    rec = row["record"]
    assert 0.0 <= rec["chain_tip_error"] < 0.1  # CP's affine curvature against an 11-link chain
    assert abs(rec["chain_theta_star_error"]) < 0.2
    assert math.isfinite(rec["chain_drift"]) and rec["chain_drift"] >= 0.0
    assert rec["n_equilibria_at"] == 1


def test_planner_recorders_on_a_rejected_plan():
    # theta_rd1 = 1.0 lies inside the multi-equilibrium region: the planner refuses
    row = run_one({"name": "p", "record": ["plan_ok", "planner_success", "place_error"],
                   "base": {"model": "cp", "options": {"theta_rd1": 1.0, "theta_rd2": -2.2}},
                   "axes": [{"name": "m_obj", "values": [0.3]}]})
    assert row["record"]["plan_ok"] == 0 and row["record"]["planner_success"] == 0
    assert row["status"] == "error" and "place_error: ValueError" in row["error"]
    assert "multi-equilibrium region" in row["error"]


def test_every_recorder_is_documented():
    for name, rec in RECORDERS.items():
        assert rec.doc, name
        if name.startswith("test_"):
            continue
        assert set(rec.kinds) <= set(model_names())


def test_check_option(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(json_to_toml(CHAIN_SPEC))
    assert sweep_main([str(f), "--check"]) == 0
    assert "10 runs" in capsys.readouterr().out


def json_to_toml(d: dict) -> str:
    """Enough TOML for the specs above."""
    def val(v):
        return json.dumps(v)

    lines = [f"name = {val(d['name'])}", f"record = {val(d['record'])}", "[base]",
             f"model = {val(d['base']['model'])}"]
    if "options" in d["base"]:
        lines.append("[base.options]")
        lines += [f"{k} = {val(v)}" for k, v in d["base"]["options"].items()]
    for a in d["axes"]:
        lines.append("[[axes]]")
        lines += [f"{k} = {val(v)}" for k, v in a.items()]
    return "\n".join(lines) + "\n"


def test_option_defaults_are_the_library_defaults():
    # each default is defined once: by the function that takes the option
    import inspect

    from rsip.mujoco.chain import DEFAULT_N_LINKS, DEFAULT_TIMESTEP
    from rsip.planning import plan_pick_and_place, run_pick_and_place
    from rsip.scenario import load_scenario
    from rsip.sweep import OPTIONS

    for func, names in ((plan_pick_and_place, ("m_obj", "a", "t_act", "rate", "t_hold", "reach_tol", "margin")),
                        (run_pick_and_place, ("rtol", "atol", "dt_out"))):
        sig = inspect.signature(func)
        for name in names:
            assert OPTIONS[name].default == sig.parameters[name].default, name
    assert OPTIONS["t_hold"].default == 60.0  # the planner's (the sweep said 30 before)
    assert (OPTIONS["n_links"].default, OPTIONS["chain_timestep"].default) == (DEFAULT_N_LINKS, DEFAULT_TIMESTEP)
    task = load_scenario("pick_place").task
    assert list(OPTIONS["pick"].default) == task["pick"] and list(OPTIONS["place"].default) == task["place"]


def test_io_writers_the_store_uses(tmp_path):
    # rsip.io's JSON/CSV writers: one set for the sweep's records and table (and the analysis')
    import numpy as np

    from rsip.io import atomic_write_csv, atomic_write_json, format_cell

    assert [format_cell(v) for v in (None, True, np.bool_(False), 3, np.int64(4), 0.1, np.float64(1 / 3),
                                     [1, 2.5], "a,b")] == ["", "True", "False", "3", "4", "0.1",
                                                           repr(1 / 3), "[1, 2.5]", "a,b"]
    p = atomic_write_json(tmp_path / "r.json", {"x": math.nan, "a": np.arange(2)}, fsync=True)
    assert p.read_text() == '{"x": NaN, "a": [0, 1]}\n'
    with pytest.raises(TypeError):  # default=None: nothing but JSON, and nothing left behind
        atomic_write_json(tmp_path / "bad.json", {"a": object()}, default=None)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["r.json"]
    atomic_write_csv(tmp_path / "t.csv", ["a", "b"], [[0.1, None], [2, "x"]], lineterminator="\r\n")
    assert (tmp_path / "t.csv").read_bytes() == b"a,b\r\n0.1,\r\n2,x\r\n"


def test_results_csv_round_trips_and_keeps_its_format(tmp_path):
    res = run_sweep(CHAIN_SPEC | {"axes": [{"name": "dm", "values": [0.1, 0.2]}]}, out=tmp_path, workers=1,
                    progress=False, plots=False)
    raw = res.csv_path.read_bytes()
    assert raw.count(b"\r\n") == 3 and raw.startswith(b"run_id,index,dm,theta_star,n_equilibria_at,status")
    back = read_table(res.csv_path)
    assert [r["theta_star"] for r in back] == [r["theta_star"] for r in res.rows]  # repr: exact
    assert all(p.read_text().endswith("}\n") for p in (tmp_path / "runs").glob("*.json"))
    assert not [p for p in (tmp_path / "runs").iterdir() if p.name.startswith(".")]
