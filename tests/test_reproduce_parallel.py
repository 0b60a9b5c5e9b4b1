"""``reproduce(workers=2)``: the detached stages in a second process, the outputs those of one.

The stages are stand-ins (files, summary entries, figures, log lines, a failure, a dying process,
a slow stage to interrupt), so that each check takes seconds; the side lane's stages finish out
of the stages' order on purpose. One process (``workers=1``) is the reference.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rsip import reproduce as R

ROOT = Path(__file__).resolve().parents[1]

STAND_INS = textwrap.dedent('''
    import os, time
    from rsip.io import atomic_write_text

    def stage(name, seconds, *, figure=True, runs=None, reads=None):
        def run(ctx):
            ctx.log(f"  {name} working")
            time.sleep(seconds)
            if reads is not None:
                ctx.summary[name + "_saw"] = sorted(ctx.runs.get(reads, {}))
            atomic_write_text(ctx.out / f"{name}.txt", name)
            ctx.summary[name] = {"value": len(name), "list": [1.5, name]}
            ctx.summary[name + "_extra"] = name.upper()
            if figure:
                atomic_write_text(ctx.out / f"{name}_fig.png", "not a png")  # the report embeds it
                ctx.figures.append((f"{name}_fig", f"caption of {name}"))
            if runs is not None:
                ctx.runs[runs] = {name: 1}
            ctx.log(f"  {name} finished")
        return run

    def failing(ctx):
        atomic_write_text(ctx.out / "transfer_partial.txt", "half")
        ctx.summary["transfer"] = {"partial": True}
        raise RuntimeError("stand-in failure")

    def dying(ctx):
        atomic_write_text(ctx.out / "convergence_partial.txt", "half")
        os._exit(3)

    def stand_ins(R, **extra):
        R.STAGES.update({
            "fig2": stage("fig2", 0.05), "fig3": stage("fig3", 0.4), "fig4": stage("fig4", 0.05, runs="zd_maps"),
            "fig5": stage("fig5", 0.05, runs="fig5"), "pick_place": stage("pick_place", 0.05, reads="zd_maps"),
            "convergence": stage("convergence", 0.1), "transfer": stage("transfer", 0.1),
            "videos": stage("videos", 0.05, reads="fig5", figure=False)})
        R.STAGES.update(extra)
''')


@pytest.fixture()
def stand_ins(monkeypatch):
    """:data:`rsip.reproduce.STAGES` replaced by the stand-ins (restored afterwards)."""
    ns: dict = {}
    exec(STAND_INS, ns)  # noqa: S102 - the same source runs in the interrupt tests' child
    for name in list(R.STAGES):
        monkeypatch.setitem(R.STAGES, name, R.STAGES[name])
    ns["stand_ins"](R)
    return ns


def _run(out: Path, workers: int, capfd, **kwargs):
    out.mkdir(parents=True, exist_ok=True)
    try:
        summary = R.reproduce(out=out, workers=workers, **kwargs)
        error = None
    except Exception as exc:  # noqa: BLE001 - compared between the two runs
        summary, error = json.loads((out / "summary.json").read_text()), exc
    err = capfd.readouterr().err
    return summary, error, err


def _log(err: str) -> list[str]:
    """The log lines without their times (and the stage times in ``done in``)."""
    lines = [re.sub(r"^\[\s*[\d.]+ s\] ", "", ln) for ln in err.splitlines()]
    return [re.sub(r" in [\d.]+ s(;|$)", r" in <t> s\1", ln) for ln in lines]


def _same_log(one: str, two: str, tmp_path: Path) -> bool:
    """The logs of the runs into ``tmp_path / "one"`` and ``"two"`` agree but for times and folder."""
    return _log(one.replace(str(tmp_path / "one"), "<out>")) == _log(two.replace(str(tmp_path / "two"), "<out>"))


def _files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.name not in ("summary.json", "report.md",
                                                                                   "index.html")}


def _without_times(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "timings_s"}


def test_the_lanes():
    names = list(R.STAGES)
    assert R._lanes(names, 1) == (names, [])
    here, side = R._lanes(names, 2)
    assert side == ["convergence", "transfer"] and here == [n for n in names if n not in side]
    assert R._lanes(["convergence", "transfer"], 2) == (["transfer"], ["convergence"])
    assert R._lanes(["convergence"], 2) == (["convergence"], [])
    assert R._lanes(["fig2", "videos"], 2) == (["fig2", "videos"], [])
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(ValueError, match="workers must be an integer >= 1"):
            R.reproduce(out=Path("unused"), workers=bad)


def test_two_processes_write_what_one_writes(stand_ins, tmp_path, capfd):
    one, e1, log1 = _run(tmp_path / "one", 1, capfd)
    two, e2, log2 = _run(tmp_path / "two", 2, capfd)
    assert e1 is None and e2 is None
    assert list(one) == list(two)  # the same entries in the same order
    assert _without_times(one) == _without_times(two)
    assert list(one["timings_s"]) == list(two["timings_s"]) == list(R.STAGES)
    assert json.loads((tmp_path / "two" / "summary.json").read_text())["stages"] == {n: "done" for n in R.STAGES}
    assert (tmp_path / "one" / "report.md").read_text() == (tmp_path / "two" / "report.md").read_text()
    assert _files(tmp_path / "one") == _files(tmp_path / "two")
    assert _same_log(log1, log2, tmp_path), (log1, log2)
    assert two["pick_place_saw"] == ["fig4"] and two["videos_saw"] == ["fig5"]  # the shared runs


def test_the_side_process_runs_beside_this_one(stand_ins, tmp_path, capfd):
    """The side lane's stages start at once (their log times are those of the job's start), while
    their lines are printed in the stages' order."""
    _, error, err = _run(tmp_path, 2, capfd, only=["fig3", "convergence", "videos"])
    assert error is None
    times = {m.group(2): float(m.group(1)) for m in re.finditer(r"^\[\s*([\d.]+) s\] stage \d/3: (\w+)$", err, re.M)}
    assert times["convergence"] < times["fig3"] + 0.3  # started with fig3 (0.4 s), not after it
    order = [m.group(1) for m in re.finditer(r"stage \d/3: (\w+)$", err, re.M)]
    assert order == ["fig3", "convergence", "videos"]


def test_a_side_stage_that_fails_is_reported_as_in_one_process(stand_ins, tmp_path, capfd):
    R.STAGES["transfer"] = stand_ins["failing"]
    one, e1, log1 = _run(tmp_path / "one", 1, capfd)
    two, e2, log2 = _run(tmp_path / "two", 2, capfd)
    assert "stand-in failure" in str(e1) and str(e1) == str(e2)
    assert _without_times(one) == _without_times(two)
    assert two["stages"]["transfer"] == "failed" and "transfer" not in two
    assert not (tmp_path / "two" / "transfer_partial.txt").exists()  # its file is removed
    assert _files(tmp_path / "one") == _files(tmp_path / "two")
    assert "RuntimeError: stand-in failure" in log2
    assert _same_log(log1, log2, tmp_path)


def test_a_side_process_that_dies_fails_its_stage_and_the_job_goes_on(stand_ins, tmp_path, capfd):
    R.STAGES["convergence"] = stand_ins["dying"]
    summary, error, err = _run(tmp_path, 2, capfd)
    assert "exit status 3" in summary["failures"]["convergence"]
    assert summary["stages"]["convergence"] == summary["stages"]["transfer"] == "failed"
    assert all(summary["stages"][n] == "done" for n in R.STAGES if n not in ("convergence", "transfer"))
    assert error is not None and "convergence" in str(error)


DRIVER = STAND_INS + textwrap.dedent('''
    import sys
    from rsip import reproduce as R

    def slow(ctx):
        atomic_write_text(ctx.out / "slow_first_half.txt", "half")
        ctx.summary["slow"] = {"partial": True}
        print("READY", flush=True)
        time.sleep(120)

    where = sys.argv[2]
    stand_ins(R, **{where: slow})
    if where == "videos":  # the side lane is done before the interrupt
        R.STAGES["videos"] = lambda ctx: (time.sleep(1.0), slow(ctx))
    from rsip.cli import main
    sys.exit(main(["reproduce", "--out", sys.argv[1]]))
''')


@pytest.mark.parametrize("where, sig", [("convergence", signal.SIGINT), ("videos", signal.SIGTERM),
                                         ("transfer", signal.SIGINT)])
def test_an_interrupt_stops_both_processes_and_keeps_finished_stages(tmp_path, where, sig):
    out = tmp_path / "out"
    out.mkdir()
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, str(driver), str(out), where], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        assert proc.stdout.readline().strip() == "READY"
        time.sleep(2.0)  # the other lane's short stages finish meanwhile
        proc.send_signal(sig)  # to the main process only, as `kill` does
        _, err = proc.communicate(timeout=90)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"]["signal"] == sig.name
    stages = s["stages"]
    assert stages[where] == "interrupted" and "slow" not in s
    assert not (out / "slow_first_half.txt").exists()  # the interrupted stage's files are gone
    finished = [n for n, v in stages.items() if v == "done"]
    for n in finished:
        assert (out / f"{n}.txt").exists() and n in s
    for n in (n for n, v in stages.items() if v != "done"):
        assert not (out / f"{n}.txt").exists() and n not in s
    if where == "convergence":  # interrupted in the side process while this one finished its stages
        assert s["interrupted"]["stage"] == "convergence" and stages["transfer"] == "not run"
        assert set(finished) == set(R.STAGES) - {"convergence", "transfer"}
    elif where == "videos":  # the side lane had finished
        assert s["interrupted"]["stage"] == "videos" and set(finished) == set(R.STAGES) - {"videos"}
    else:  # transfer: convergence done in the side process before it
        assert "convergence" in finished and s["interrupted"]["stage"] == "transfer"
    entries = [k for k in s if k in R.STAGES]
    assert entries == [n for n in R.STAGES if n in entries]  # in the stages' order
    report = (out / "report.md").read_text()
    assert where in report
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_a_side_stage_runs_after_this_process_started_a_forkserver(tmp_path):
    """The transfer stage in the second process, after this process started CPython's forkserver
    (as an earlier Monte Carlo study or sweep does): the forked process cannot reach that server,
    so its stages must not start pools of their own."""
    import multiprocessing.forkserver

    multiprocessing.forkserver.ensure_running()
    from rsip.reproduce import reproduce

    summary = reproduce(out=tmp_path, quick=True, only=["fig2", "transfer"], workers=2)
    assert summary["stages"] == {"fig2": "done", "transfer": "done"}
    assert summary["transfer"]["monte_carlo"]["samples"] == 6
