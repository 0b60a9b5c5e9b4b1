"""Sweeps that leave nothing behind and refuse nothing valid: no process outlives a killed sweep,
an unreachable scheduler writes no output, ``tau_max = inf`` (the Params default) is a valid value,
and run sizes and executor arguments are bounded before anything runs.

Every test is bounded in time: processes are waited for with deadlines and killed in ``finally``.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from rsip.params import Params
from rsip.sweep import (
    execute_run,
    load_spec,
    parse_spec,
    read_table,
    register_recorder,
    run_sweep,
    sweep_main,
)

ROOT = Path(__file__).resolve().parents[1]
MARKER_DIR = Path(tempfile.gettempdir())

CP_ONE = {"name": "one", "record": ["theta_star"], "base": {"model": "cp"},
          "axes": [{"name": "dm", "values": [0.0, 0.1]}]}


@register_recorder("test_hold_gil")
def hold_gil_recorder(ctx):
    """Test only: writes a marker (named by the option seed and its pid), then sums a range of
    10^15 integers in one C call, which never releases the GIL (hours): only the kernel ends it."""
    (MARKER_DIR / f"rsip_sweep_hold_{ctx.options['seed']}_{os.getpid()}").touch()
    return float(sum(range(10**15)))


# --- nothing outlives a killed sweep ----------------------------------------------------------------
def _session(sid: int) -> dict[int, str]:
    """The live (not zombie) processes of session ``sid``: ``{pid: command line}`` (Linux /proc)."""
    found = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        # fields after the parenthesised command: state ppid pgrp session ...
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[3]) == sid and fields[0] != "Z":
            found[int(d.name)] = cmd.strip()[:160]
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_sigkilled_sweep_leaves_no_process(tmp_path):
    """SIGKILL of the sweep ends its forkserver, its resource tracker and its workers, even workers
    whose run holds the GIL (a thread of theirs could not act): the kernel's parent-death signals."""
    seed = int.from_bytes(os.urandom(4), "little")
    spec = tmp_path / "s.toml"
    spec.write_text(f'name = "held"\nrecord = ["test_hold_gil"]\n[base]\nmodel = "cp"\n[base.options]\n'
                    f'seed = {seed}\n[[axes]]\nname = "dm"\nvalues = [0.0, 0.1]\n')
    code = ("import sys; import test_sweep_reliability; from rsip.sweep import sweep_main; "
            f"sys.exit(sweep_main([{str(spec)!r}, '--out', {str(tmp_path / 'out')!r}, '--workers', '2', "
            "'--quiet']))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests"),
                                                        os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    markers = f"rsip_sweep_hold_{seed}_*"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list(MARKER_DIR.glob(markers))) == 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        workers = {int(p.name.rsplit("_", 1)[1]) for p in MARKER_DIR.glob(markers)}
        assert len(workers) == 2, "both runs should have started"
        before = _session(proc.pid)
        # the sweep, its two workers, the forkserver and the resource tracker
        assert workers <= set(before) and len(before) >= 5, before
        proc.kill()
        proc.wait(timeout=30)
        deadline = time.monotonic() + 20
        left = _session(proc.pid)
        while left and time.monotonic() < deadline:
            time.sleep(0.1)
            left = _session(proc.pid)
        assert not left, f"left running after SIGKILL of the sweep: {left}"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in _session(proc.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.wait(timeout=30)
        proc.stderr.close()
        for p in MARKER_DIR.glob(markers):
            p.unlink(missing_ok=True)


@pytest.mark.skipif(os.name != "posix", reason="passes a pipe's file descriptor to a child")
def test_a_worker_exits_when_its_lifeline_closes():
    """The portable tie (any platform, any start method): a process watching the read end of a
    pipe exits as soon as the last write end closes, while its main thread sleeps."""
    r, w = os.pipe()
    code = ("import sys, time; from multiprocessing.connection import Connection; "
            "from rsip.sweep.lifeline import watch_parent_pipe; "
            "watch_parent_pipe(Connection(int(sys.argv[1]), writable=False)); "
            "print('watching', flush=True); time.sleep(120)")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", code, str(r)], pass_fds=(r,), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    os.close(r)
    try:
        assert proc.stdout.readline().strip() == "watching", proc.stderr.read()
        t0 = time.monotonic()
        os.close(w)
        w = None
        rc = proc.wait(timeout=30)
        assert time.monotonic() - t0 < 20
        assert rc == 128 + signal.SIGKILL  # as if killed: rsip.sweep.lifeline.ORPHAN_EXIT_STATUS
    finally:
        if w is not None:
            os.close(w)
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()


# --- an unreachable scheduler leaves nothing ----------------------------------------------------------
@pytest.fixture
def dead_address():
    """A loopback address where nothing listens: a bound socket that never listens (connecting
    is refused), held for the test so that no other process takes the port."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    try:
        yield f"tcp://127.0.0.1:{s.getsockname()[1]}"
    finally:
        s.close()


def test_unreachable_scheduler_creates_no_output_folder(tmp_path, dead_address):
    out = tmp_path / "D"
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="cannot connect to the Dask scheduler") as info:
        run_sweep(CP_ONE, out=out, scheduler=dead_address, connect_timeout=1.5, progress=False)
    assert time.monotonic() - t0 < 20  # the timeout, not the 30 s default
    assert dead_address in str(info.value) and "connect_timeout" in str(info.value)
    assert not out.exists()


def test_unreachable_scheduler_leaves_an_existing_folder_as_it_was(tmp_path, dead_address):
    out = tmp_path / "D"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="cannot connect"):
        run_sweep(CP_ONE, out=out, scheduler=dead_address, connect_timeout=1.0, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_unreachable_scheduler_is_refused_before_distributed_starts(tmp_path, dead_address, monkeypatch):
    """The refused connection is found by a plain socket probe: distributed's client (whose event-loop
    thread has its own fixed 10 s start limit, exceeded on a busy machine) is never built."""
    distributed = pytest.importorskip("distributed")

    def no_client(*a, **k):
        raise AssertionError("distributed.Client was built for an address where nothing listens")

    monkeypatch.setattr(distributed, "Client", no_client)
    with pytest.raises(ValueError, match="cannot connect to the Dask scheduler") as info:
        run_sweep(CP_ONE, out=tmp_path / "D", scheduler=dead_address, connect_timeout=1.0, progress=False)
    assert "ConnectionRefusedError" in str(info.value)
    assert not (tmp_path / "D").exists()


def test_unusable_scheduler_address_creates_no_output_folder(tmp_path):
    out = tmp_path / "D"
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="not a usable scheduler address") as info:
        run_sweep(CP_ONE, out=out, scheduler="127.0.0.1", progress=False)  # no port
    assert time.monotonic() - t0 < 20 and "'127.0.0.1'" in str(info.value)
    assert not out.exists()


def test_unreachable_scheduler_on_the_command_line(tmp_path, dead_address, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('name = "s"\nrecord = ["theta_star"]\n[[axes]]\nname = "dm"\nvalues = [0.0]\n')
    out = tmp_path / "D"
    rc = sweep_main([str(spec), "--scheduler", dead_address, "--out", str(out), "--connect-timeout", "1",
                     "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert dead_address in err and "within 1 s" in err, err
    assert not out.exists()


@pytest.mark.parametrize("kw, name", [
    ({"connect_timeout": 0.0}, "connect_timeout"),
    ({"connect_timeout": -1.0}, "connect_timeout"),
    ({"connect_timeout": math.nan}, "connect_timeout"),
    ({"connect_timeout": math.inf}, "connect_timeout"),
    ({"connect_timeout": "5"}, "connect_timeout"),
    ({"connect_timeout": True}, "connect_timeout"),
    ({"workers": 10**6}, "workers"),
    ({"workers": 0}, "workers"),
    ({"retries": 10**9}, "retries"),
])
def test_executor_arguments_are_bounded_before_anything_is_written(tmp_path, kw, name):
    out = tmp_path / "D"
    with pytest.raises(ValueError, match=name) as info:
        run_sweep(CP_ONE, out=out, progress=False, **kw)
    assert "[" in str(info.value) or "(" in str(info.value)  # the valid range is named
    assert not out.exists()


# --- tau_max = inf, the documented default ------------------------------------------------------------
def _toml(body: str, tmp_path: Path) -> Path:
    p = tmp_path / "s.toml"
    p.write_text('name = "inf"\nrecord = ["theta_star"]\n[base]\nmodel = "cp"\n' + body)
    return p


def test_tau_max_inf_is_the_default_scenario(tmp_path):
    assert math.isinf(Params().tau_max)  # the documented default
    axis = '[[axes]]\nname = "dm"\nvalues = [0.0, 0.1]\n'
    plain = load_spec(_toml(axis, tmp_path))
    for given in ("tau_max = inf", "tau_max = +inf", 'tau_max = "inf"'):
        spec = load_spec(_toml(f"[base.params]\n{given}\n{axis}", tmp_path))
        assert math.isinf(spec.params["tau_max"])
        # the full scenario, hence the run key, is the default one: inf is what Params holds anyway
        assert [r.run_id for r in spec.runs] == [r.run_id for r in plain.runs]


def test_tau_max_axis_with_inf(tmp_path):
    spec = load_spec(_toml('[[axes]]\nname = "tau_max"\nvalues = [2.0, inf]\n', tmp_path))
    assert spec.axes[0].values == (2.0, math.inf)
    plain = parse_spec({**CP_ONE, "axes": [{"name": "dm", "values": [0.0]}]})
    assert spec.runs[1].run_id == plain.runs[0].run_id  # dm = 0 and no limit: the default run
    assert spec.runs[1].scenario["params"]["tau_max"] == math.inf
    # the string spelling of a JSON-made mapping too
    same = parse_spec({**CP_ONE, "axes": [{"name": "tau_max", "values": [2.0, "inf"]}]})
    assert [r.run_id for r in same.runs] == [r.run_id for r in spec.runs]


@pytest.mark.parametrize("value, message", [
    ("-inf", "tau_max"), ("nan", "tau_max"), ('"abc"', "tau_max"), ("0.0", "tau_max"),
])
def test_tau_max_bad_values_are_refused(tmp_path, value, message):
    with pytest.raises(ValueError, match=message):
        load_spec(_toml(f"[base.params]\ntau_max = {value}\n[[axes]]\nname = \"dm\"\nvalues = [0.0]\n", tmp_path))


def test_finite_fields_still_refuse_inf(tmp_path):
    with pytest.raises(ValueError, match="'base.params.k' must be finite"):
        load_spec(_toml('[base.params]\nk = inf\n[[axes]]\nname = "dm"\nvalues = [0.0]\n', tmp_path))
    with pytest.raises(ValueError, match="must be a number"):
        load_spec(_toml('[base.params]\nk = "inf"\n[[axes]]\nname = "dm"\nvalues = [0.0]\n', tmp_path))


def test_tau_max_inf_runs_and_round_trips(tmp_path):
    """A torque limit does not move a static fold: the blue-sky angle of the chain is the same
    with tau_max = 50 N m and with no limit, and inf comes back from the table as inf."""
    spec = {"name": "inf_chain", "record": ["theta_star"], "base": {"model": "chain", "options": {"n_links": 6}},
            "axes": [{"name": "tau_max", "values": [50.0, math.inf]}]}
    res = run_sweep(spec, out=tmp_path / "o", workers=1, progress=False, plots=False)
    assert res.complete and res.n_error == 0, [r["error"] for r in res.rows]
    rows = read_table(res.csv_path)
    assert [r["tau_max"] for r in rows] == [50.0, math.inf]
    assert rows[0]["theta_star"] == pytest.approx(rows[1]["theta_star"], abs=1e-12)
    # and a run with inf in its scenario executes in-process as well
    run = parse_spec(spec).runs[1]
    row = execute_run({"run_id": run.run_id, "index": 1, "values": run.values, "scenario": run.scenario,
                       "record": ["theta_star"]})
    assert row["status"] == "ok" and row["record"]["theta_star"] == pytest.approx(rows[1]["theta_star"])


# --- run sizes are bounded before anything runs --------------------------------------------------------
def test_chain_rollout_batch_too_large_is_refused_before_running(tmp_path):
    spec = {"name": "big", "record": ["chain_drift"],
            "base": {"model": "chain", "options": {"rollout_batch": 100_000, "rollout_steps": 10_000_000}},
            "axes": [{"name": "dm", "values": [0.0]}]}
    with pytest.raises(ValueError, match="rollout_batch") as info:
        run_sweep(spec, out=tmp_path / "o", progress=False)
    assert "rollout_steps" in str(info.value) and "run 0" in str(info.value)
    assert not (tmp_path / "o").exists()
    # the defaults stay well inside the bound
    assert parse_spec({**spec, "base": {"model": "chain"}}).runs
