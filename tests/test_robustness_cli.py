"""The command line under failure: file modes, one-line errors with nothing left
behind, scenarios of the wrong kind, interrupted ``reproduce``, bad ``--only``, bad sweep rows,
corrupt trajectories."""

from __future__ import annotations

import json
import logging
import os
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from child_lines import Lines

from rsip.cli import main

ROOT = Path(__file__).resolve().parents[1]


def error_lines(err: str, command: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith(f"rsip {command}:")]


def assert_one_line_error(err: str, command: str, *needles: str) -> None:
    assert "Traceback" not in err, err
    lines = error_lines(err, command)
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], lines[0]


# --- 1. file modes follow the umask --------------------------------------------------------------
@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_atomic_files_get_the_mode_open_would_give(tmp_path, mask):
    from rsip.figures import save_figure
    from rsip.io import atomic_write_text

    import matplotlib.pyplot as plt

    old = os.umask(mask)
    try:
        written = [atomic_write_text(tmp_path / "a.txt", "x")]
        fig = plt.figure()
        written += save_figure(fig, tmp_path / "fig", formats=("png",))
        plt.close(fig)
        with open(tmp_path / "plain.txt", "w") as fh:  # the reference: what open() gives
            fh.write("x")
    finally:
        os.umask(old)
    want = 0o666 & ~mask
    assert stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode) == want
    for p in written:
        assert stat.S_IMODE(Path(p).stat().st_mode) == want, (p, oct(Path(p).stat().st_mode))


# --- 2. one line, status 2, nothing half-written ------------------------------------------------
def _failing_after_a_write(monkeypatch, exc):
    """critical_angle runs after `rsip equilibria` has written its npz/csv/png: make it fail."""
    import rsip.analysis

    def boom(*a, **k):
        raise exc

    monkeypatch.setattr(rsip.analysis, "critical_angle", boom)


def test_numerical_error_midway_leaves_no_files_and_no_new_folder(tmp_path, capsys, monkeypatch):
    from rsip.errors import NumericalError

    _failing_after_a_write(monkeypatch, NumericalError("no positive saddle-node angle",
                                                       where="critical_angle"))
    out = tmp_path / "new" / "e1"
    assert main(["equilibria", "--out", str(out)]) == 2
    assert_one_line_error(capsys.readouterr().err, "equilibria",
                          "error: critical_angle: no positive saddle-node")
    assert not (tmp_path / "new").exists()  # the folders it created are gone with the files


def test_failure_in_an_existing_folder_removes_only_its_own_files(tmp_path, capsys, monkeypatch):
    from rsip.errors import RsipError

    keep = tmp_path / "notes.txt"
    keep.write_text("mine")
    _failing_after_a_write(monkeypatch, RsipError("went wrong"))
    assert main(["equilibria", "--out", str(tmp_path)]) == 2
    assert_one_line_error(capsys.readouterr().err, "equilibria", "went wrong")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_os_error_and_interrupt_are_handled_the_same_way(tmp_path, capsys, monkeypatch):
    _failing_after_a_write(monkeypatch, OSError(28, "No space left on device", "x.npz"))
    assert main(["equilibria", "--out", str(tmp_path / "a")]) == 2
    assert_one_line_error(capsys.readouterr().err, "equilibria", "No space left on device")
    _failing_after_a_write(monkeypatch, KeyboardInterrupt())
    assert main(["equilibria", "--out", str(tmp_path / "b")]) == 130
    assert_one_line_error(capsys.readouterr().err, "equilibria", "interrupted")
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments_create_no_folder(tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["equilibria", "--model", "XX", "--out", str(out)]) == 2
    assert_one_line_error(capsys.readouterr().err, "equilibria", "--model")
    assert main(["simulate", "--t-final", "-1", "--out", str(out)]) == 2
    assert_one_line_error(capsys.readouterr().err, "simulate")
    assert not out.exists()


# --- 3. a scenario of the wrong kind is refused before anything runs ----------------------------
def test_pick_place_refuses_a_reference_scenario(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["pick-place", "fig5_step", "--out", str(out)]) == 2
    assert_one_line_error(capsys.readouterr().err, "pick-place", "fig5_step", "'reference'", "'pick_place'")
    assert not out.exists()


def test_load_scenario_checks_the_kind():
    from rsip.scenario import load_scenario, scenario_names

    assert load_scenario("pick_place", kind="pick_place").kind == "pick_place"
    refs = scenario_names(kind="reference")
    assert "fig5_step" in refs and "pick_place" not in refs
    with pytest.raises(ValueError, match="pick_place.toml is a 'pick_place' scenario.*needs a 'reference'"):
        load_scenario("pick_place", kind="reference")
    with pytest.raises(ValueError, match="kind must be one of"):
        load_scenario("pick_place", kind="pickplace")


# --- 4. interrupting reproduce -------------------------------------------------------------------
DRIVER = textwrap.dedent("""
    import sys, time
    from rsip import reproduce as R
    from rsip.io import atomic_path, atomic_write_text

    def fast(ctx):
        atomic_write_text(ctx.out / "fast.txt", "done")
        ctx.summary["fast"] = {"value": 1}

    def slow(ctx):
        atomic_write_text(ctx.out / "slow_first_half.txt", "half")
        ctx.summary["slow"] = {"partial": True}
        with atomic_path(ctx.out / "video_step.mp4") as tmp:  # a video being encoded
            tmp.write_bytes(b"partial")
            print("READY", flush=True)
            time.sleep(120)

    R.STAGES["fig2"], R.STAGES["fig3"] = fast, slow
    from rsip.cli import main
    sys.exit(main(["reproduce", "--only", "fig2,fig3,fig4", "--out", sys.argv[1]]))
""")


def _env():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("MUJOCO_GL", "egl")
    return env


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_reproduce_writes_a_summary_and_no_half_stage(tmp_path, sig):
    out = tmp_path / "out"
    out.mkdir()
    stale = out / ".video_step.mp4.ab12_z9x.mp4"  # what a SIGTERM-killed earlier run left
    stale.write_bytes(b"old")
    unrelated = out / ".keepme"
    unrelated.write_text("not a temporary file")
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    proc = subprocess.Popen([sys.executable, str(driver), str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path)
    try:
        assert proc.stdout.readline().strip() == "READY"
        assert not stale.exists()  # cleaned at the start
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    lines = error_lines(err, "reproduce")
    assert len(lines) == 1 and "interrupted" in lines[0] and "fig3" in lines[0], err
    assert sig.name in lines[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] == {"stage": "fig3", "signal": sig.name}
    assert s["stages"] == {"fig2": "done", "fig3": "interrupted", "fig4": "not run"}
    assert s["fast"] == {"value": 1} and "slow" not in s
    names = sorted(p.name for p in out.iterdir())
    # fig2's file stays, nothing of fig3 (neither its finished file nor the video in flight)
    assert names == [".keepme", "fast.txt", "index.html", "report.md", "summary.json"], names
    assert "fig3" in (out / "report.md").read_text()


REAL_STAGE_DRIVER = textwrap.dedent("""
    import os, sys
    import rsip.analysis as A

    real, calls = A.trace_torque_equilibria, []

    def traced(*args, **kwargs):
        # fig2's second trace runs after the stage wrote its files: say so, then keep tracing
        # (real work, a bounded number of times) until the signal arrives inside it
        calls.append(1)
        if len(calls) == 2:
            print("IN_STAGE " + ",".join(sorted(os.listdir(sys.argv[1]))), flush=True)
            for _ in range(1000):
                real(*args, **dict(kwargs, cache=False))
            print("NOT_INTERRUPTED", flush=True)
        return real(*args, **kwargs)

    A.trace_torque_equilibria = traced
    from rsip.cli import main
    sys.exit(main(["reproduce", "--quick", "--only", "fig2,fig3", "--out", sys.argv[1]]))
""")


def test_sigint_during_a_real_stage(tmp_path):
    """`--quick --only fig2,fig3` interrupted inside fig2's own computation (its second torque
    trace, after the stage wrote its data and figure): no fig2 file left, a summary, status 130.
    The child says when it is there (a handshake), so the signal cannot land in another stage."""
    out = tmp_path / "out"
    driver = tmp_path / "driver.py"
    driver.write_text(REAL_STAGE_DRIVER)
    proc = subprocess.Popen([sys.executable, str(driver), str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path)
    stdout, stderr = Lines(proc.stdout), Lines(proc.stderr)
    try:
        line, _ = stdout.until("IN_STAGE", timeout=300)  # a cold numba cache compiles first
        written = line.split()[1].split(",")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130, stderr.rest(10)
        rest, err = stdout.rest(10), stderr.rest(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert "NOT_INTERRUPTED" not in rest
    # the stage had written its files when the signal came
    assert {"fig2_torque_equilibria.npz", "fig2_torque_equilibria.csv", "fig2_torque_equilibria.png"} <= set(written)
    assert "Traceback" not in err, err
    assert len(error_lines(err, "reproduce")) == 1, err
    assert "stage 2/2" not in err  # fig3 never started
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] == {"stage": "fig2", "signal": "SIGINT"}
    assert s["stages"] == {"fig2": "interrupted", "fig3": "not run"}
    assert not list(out.glob("fig2*")) and not list(out.glob(".*"))


def _masked_interrupt():
    """What a video writer raises when the Ctrl-C also killed its ffmpeg: an error from the
    clean-up, raised while the KeyboardInterrupt was being handled."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt:
        raise RuntimeError("Error writing 'video_step.mp4': ffmpeg exited with 255") from None


def test_an_interrupt_masked_by_a_cleanup_error_still_stops_reproduce(tmp_path, monkeypatch):
    from rsip import reproduce as R
    from rsip.io import atomic_write_text

    def stage(ctx):
        atomic_write_text(ctx.out / "part.txt", "x")
        _masked_interrupt()

    def never(ctx):
        raise AssertionError("the run must stop at the interrupt")

    monkeypatch.setitem(R.STAGES, "videos", stage)
    monkeypatch.setitem(R.STAGES, "fig2", never)
    with pytest.raises(R.ReproduceInterrupted, match="in stage videos") as info:
        R.reproduce(out=tmp_path, only=["videos", "fig2"])
    assert info.value.stage == "videos" and info.value.done == []
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["stages"] == {"videos": "interrupted", "fig2": "not run"}
    assert not (tmp_path / "part.txt").exists()


def test_an_interrupt_masked_by_a_cleanup_error_is_an_interrupt_on_the_command_line(tmp_path, capsys,
                                                                                   monkeypatch):
    import rsip.analysis

    monkeypatch.setattr(rsip.analysis, "critical_angle", lambda *a, **k: _masked_interrupt())
    assert main(["equilibria", "--out", str(tmp_path / "e")]) == 130
    assert_one_line_error(capsys.readouterr().err, "equilibria", "interrupted")
    assert not (tmp_path / "e").exists()


def test_remove_stale_temp_files(tmp_path):
    from rsip.io import atomic_path, remove_stale_temp_files

    stale = [".fig2.png.abcdefgh.png", ".video_step.mp4.k_9x2y1z.mp4", ".summary.json.00000000.json",
             ".a.npz.zzzzzzzz.npz"]
    keep = [".gitignore", ".hidden.txt", "fig.png", ".fig.png.abc.png", ".a.npz.zzzzzzzz.csv",
            ".x.1234.deadbeef.tmp"]
    for n in stale + keep:
        (tmp_path / n).write_text("x")
    with atomic_path(tmp_path / "real.npz") as tmp:  # the pattern is atomic_path's own
        assert remove_stale_temp_files(tmp_path) and not tmp.exists()
        tmp.write_text("y")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(keep + ["real.npz"])


# --- 5. --only -----------------------------------------------------------------------------------
VALID = "fig2, fig3, fig4, fig5, pick_place, convergence, transfer, videos"


@pytest.mark.parametrize("only, needles", [("", ("empty stage name", VALID)),
                                           ("fig2,", ("empty stage name", VALID)),
                                           (" , ", ("empty stage name", VALID)),
                                           ("fig9", ("'fig9'", VALID)),
                                           ("fig2,fig2", ("'fig2'", "more than once"))])
def test_bad_only_is_rejected_naming_the_stages(tmp_path, capsys, only, needles):
    out = tmp_path / "r"
    assert main(["reproduce", "--quick", "--out", str(out), "--only", only]) == 2
    assert_one_line_error(capsys.readouterr().err, "reproduce", *needles)
    assert not out.exists()


def test_reproduce_rejects_an_empty_stage_list(tmp_path):
    from rsip.reproduce import reproduce

    with pytest.raises(ValueError, match="empty stage name"):
        reproduce(out=tmp_path, only=[])
    assert list(tmp_path.iterdir()) == []


# --- 6. sweep rows are validated on resume --------------------------------------------------------
TINY_SWEEP = {"name": "tiny", "record": ["theta_star", "n_equilibria_at"],
              "base": {"model": "chain", "options": {"n_links": 5}},
              "axes": [{"name": "dm", "values": [0.0, 0.2, 0.4]}]}


@pytest.mark.parametrize("corrupt", [
    lambda row: {**row, "record": {}},
    lambda row: {**row, "record": {k: None for k in row["record"]}},
    lambda row: {**row, "record": {"theta_star": row["record"]["theta_star"]}},
    lambda row: {k: v for k, v in row.items() if k != "record"},
])
def test_sweep_never_counts_a_bad_ok_row(tmp_path, caplog, corrupt):
    from rsip.sweep import run_sweep

    first = run_sweep(TINY_SWEEP, out=tmp_path, workers=1, progress=False, plots=False)
    assert first.complete and first.n_error == 0
    path = sorted((tmp_path / "runs").glob("*.json"))[0]
    good = json.loads(path.read_text())
    path.write_text(json.dumps(corrupt(good)))
    with caplog.at_level(logging.WARNING, logger="rsip"):
        again = run_sweep(TINY_SWEEP, out=tmp_path, workers=1, progress=False, plots=False)
    err = "\n".join(r.getMessage() for r in caplog.records if r.levelno == logging.WARNING)
    assert path.name in err and "not valid rows" in err, err  # a warning even with progress=False
    assert again.n_done_now == 1 and again.n_skipped == 2 and again.complete
    fresh = json.loads(path.read_text())
    assert fresh["status"] == "ok" and fresh["record"].keys() == good["record"].keys()
    assert fresh["record"]["theta_star"] == pytest.approx(good["record"]["theta_star"], abs=1e-12)


def test_a_bad_row_is_left_out_of_the_table(tmp_path):
    from rsip.sweep import _read_rows

    runs = tmp_path / "runs"
    runs.mkdir()
    ok = {"run_id": "a", "index": 0, "values": {"dm": 0.0}, "record": {"theta_star": 1.5}, "status": "ok",
          "error": "", "wall_s": 0.1}
    (runs / "a.json").write_text(json.dumps(ok))
    (runs / "b.json").write_text(json.dumps({**ok, "run_id": "b", "record": {}}))
    (runs / "c.json").write_text(json.dumps({**ok, "run_id": "c", "status": "error", "error": "x",
                                             "record": {"theta_star": None}}))
    (runs / "d.json").write_text('{"run_id": "d", "sta')
    rows, bad = _read_rows(runs, ["theta_star"])
    assert sorted(rows) == ["a", "c"]
    assert [b.split(":")[0] for b in bad] == ["b.json", "d.json"]


# --- 7. a corrupt trajectory -----------------------------------------------------------------------
def test_render_of_a_truncated_trajectory(tmp_path, capsys):
    import numpy as np

    good = tmp_path / "t.npz"
    np.savez(good, t=np.linspace(0, 1, 50), x=np.zeros((50, 6)))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    video = tmp_path / "v" / "out.mp4"
    assert main(["render", str(bad), "--video", str(video)]) == 2
    assert_one_line_error(capsys.readouterr().err, "render", "bad.npz")
    assert not video.parent.exists()
