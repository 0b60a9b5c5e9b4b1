"""The one progress protocol (:mod:`rsip.progress`) on every long call of the package.

For each call a ``progress(done, total, what)`` callable gets a ``done`` that never decreases,
stays in ``[0, total]`` and ends at ``total`` on success; ``progress=True`` (no terminal here)
prints nothing; a value that is none of False, None, True or a callable is a ``ValueError``
naming the argument; nothing goes to stdout. Library diagnostics are log records, which the
command line shows on stderr.
"""

from __future__ import annotations

import argparse
import logging
import math
import subprocess
import sys

import numpy as np
import pytest
from short_scenarios import STEP_TOML

from rsip import CurvatureModel, simulate
from rsip.mujoco import Chain
from rsip.params import PAPER
from rsip.references import step_reference
from rsip.transfer import monte_carlo, plan_orders_on_chain, transfer_study

KP, KD = 10.0, math.sqrt(21.0)  # Fig. 5's LQR gains



class Seen:
    """A progress callable that keeps its calls."""

    def __init__(self):
        self.calls: list[tuple[float, float, str]] = []

    def __call__(self, done, total, what):
        self.calls.append((done, total, what))

    def check(self, total: float) -> list[float]:
        """The protocol's promises over the calls; the ``done`` values."""
        assert self.calls, "progress was never called"
        done = [c[0] for c in self.calls]
        assert all(isinstance(c[2], str) for c in self.calls)
        assert {c[1] for c in self.calls} == {total}
        assert all(b >= a for a, b in zip(done, done[1:])), done
        assert all(0.0 <= d <= total for d in done), done
        assert done[-1] == total
        return done


# ---- rsip.simulate: seconds simulated since t0 -----------------------------------------------------
X0 = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("backend, hold", [("reference", False), ("compiled", False), ("compiled", True)])
def test_simulate_reports_the_seconds_simulated_since_t0(backend, hold, capsys):
    seen = Seen()
    extra = {"controller": lambda t, q, qd: 0.0, "control_period": 0.05} if hold else {}
    traj = simulate(CurvatureModel(PAPER), t0=0.5, t_final=1.5, x0=X0, progress=seen, backend=backend, **extra)
    assert traj.meta["backend"] == backend
    done = seen.check(total=1.0)
    assert len(set(done)) >= 5  # it reports as the run goes, not once at the end
    assert capsys.readouterr().out == ""


def test_simulate_progress_true_without_a_terminal_writes_nothing(capsys):
    simulate(CurvatureModel(PAPER), t_final=0.5, x0=X0, progress=True, backend="reference")
    assert capsys.readouterr() == ("", "")


# ---- Chain.simulate: both loops, and rsip.simulate on a chain ---------------------------------------
@pytest.mark.parametrize("backend", ["native", "python"])
def test_chain_reports_the_seconds_simulated(backend, capsys):
    chain = Chain(PAPER, 6)
    seen = Seen()
    traj = chain.simulate(t_final=0.2, backend=backend, progress=seen)
    assert traj.meta["loop"] == backend
    assert len(set(seen.check(total=0.2))) >= 5
    assert capsys.readouterr().out == ""  # (stderr: rsip.fast's notice when it compiled the loop)
    chain.simulate(t_final=0.2, backend=backend, progress=True)
    assert capsys.readouterr() == ("", "")


def test_chain_progress_does_not_change_the_native_run():
    chain = Chain(PAPER, 6)
    quiet = chain.simulate(t_final=0.2, q0=[0.3, 0.0, 0.0], backend="native")
    seen = Seen()
    loud = chain.simulate(t_final=0.2, q0=[0.3, 0.0, 0.0], backend="native", progress=seen)
    assert len(seen.calls) > 1
    assert np.array_equal(quiet.qpos, loud.qpos) and np.array_equal(quiet.qvel, loud.qvel)


def test_simulate_on_a_chain_takes_a_progress_callable(capsys):
    seen = Seen()
    simulate(Chain(PAPER, 6), t_final=0.2, progress=seen)
    seen.check(total=0.2)
    assert capsys.readouterr().out == ""


# ---- the studies: runs and samples ----------------------------------------------------------------
def test_transfer_study_reports_the_runs(capsys):
    seen = Seen()
    study = transfer_study(["CP"], controllers=["exact", "paper"], reference=step_reference(0.5, 0.5), kp=KP,
                           kd=KD, t_final=1.0, progress=seen)
    assert seen.check(total=2.0) == [1.0, 2.0]
    for (_, _, what), row in zip(seen.calls, study.rows):
        assert what.startswith(f"CP / {row['controller']}: ")
    transfer_study(["CP"], controllers="exact", reference=step_reference(0.5, 0.5), kp=KP, kd=KD, t_final=1.0,
                   progress=True)
    assert capsys.readouterr().out == ""


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    p = tmp_path_factory.mktemp("scn") / "quick_step.toml"
    p.write_text(STEP_TOML)
    return str(p)


def test_monte_carlo_reports_the_samples_those_read_back_included(scenario, tmp_path, capsys):
    kw = {"design": "CP", "plant": "CP", "uncertainty": {"k": "+-10%"}, "seed": 3, "controller": "exact",
          "scenario": scenario, "t_final": 1.0, "out": tmp_path}
    first = Seen()
    monte_carlo(samples=2, progress=first, **kw)
    assert first.check(total=2.0) == [0.0, 1.0, 2.0]  # the note (nothing done yet), then a sample each
    assert "2 samples, 0 already done, 2 to run" in first.calls[0][2]
    again = Seen()
    study = monte_carlo(samples=3, progress=again, **kw)
    assert study.meta["samples_run"] == 1
    assert again.check(total=3.0) == [0.0, 2.0, 3.0]
    assert "3 samples, 2 already done, 1 to run" in again.calls[0][2]
    assert again.calls[-1][2].startswith("sample 2 (k = ")
    assert capsys.readouterr().out == ""


def test_a_damaged_sample_file_is_a_logged_warning(scenario, tmp_path, caplog):
    kw = {"design": "CP", "plant": "CP", "uncertainty": {"k": "+-10%"}, "seed": 3, "controller": "exact",
          "scenario": scenario, "t_final": 1.0, "out": tmp_path}
    monte_carlo(samples=1, **kw)
    (path,) = (tmp_path / "monte_carlo_samples").glob("*-0.json")
    path.write_text("{not json")
    with caplog.at_level(logging.WARNING, logger="rsip"):
        study = monte_carlo(samples=1, **kw)
    assert study.meta["samples_run"] == 1
    (rec,) = [r for r in caplog.records if "not valid rows" in r.getMessage()]
    assert rec.name == "rsip.transfer.monte_carlo" and rec.levelno == logging.WARNING and path.name in rec.getMessage()


# ---- bad values ------------------------------------------------------------------------------------
CALLS = {
    "simulate": lambda p: simulate(CurvatureModel(PAPER), t_final=0.1, progress=p, backend="reference"),
    "simulate on a chain": lambda p: simulate(Chain(PAPER, 6), t_final=0.1, progress=p),
    "Chain.simulate": lambda p: Chain(PAPER, 6).simulate(t_final=0.1, progress=p),
    "transfer_study": lambda p: transfer_study(["CP"], controllers="exact", reference=step_reference(0.5, 0.5),
                                               kp=KP, kd=KD, t_final=1.0, progress=p),
    "monte_carlo": lambda p: monte_carlo(design="CP", plant="CP", uncertainty={"k": "+-10%"}, samples=1, seed=0,
                                         controller="exact", t_final=1.0, progress=p),
    "plan_orders_on_chain": lambda p: plan_orders_on_chain((2,), progress=p),
}


@pytest.mark.parametrize("call", CALLS, ids=list(CALLS))
@pytest.mark.parametrize("bad", [3, "yes", 0.5])
def test_a_bad_progress_value_is_refused_naming_it(call, bad, capsys):
    with pytest.raises(ValueError, match=r"progress must be False or None \(silent\), True"):
        CALLS[call](bad)
    assert capsys.readouterr().out == ""


# ---- the adapter to lines, and logging ------------------------------------------------------------
def test_as_lines_writes_an_update_with_its_count_and_a_message_as_it_is():
    from rsip.progress import as_lines

    out = []
    line = as_lines(out.append, "transfer")
    line(0.0, 3.0, "transfer: 3 runs")  # a message: the count did not move
    line(1.0, 3.0, "CP / exact: tracked")
    line(1.0, 3.0, "")  # nothing to say
    line(2.5, 3.0, "")
    assert out == ["transfer: 3 runs", "transfer [1/3] CP / exact: tracked", "transfer [2.5/3]"]


def test_importing_rsip_writes_nothing_and_configures_no_handler():
    code = ("import logging, rsip, rsip.cli, rsip.transfer, rsip.sweep, rsip.mujoco; "
            "log = logging.getLogger('rsip'); "
            "assert all(isinstance(h, logging.NullHandler) for h in log.handlers), log.handlers; "
            "assert not logging.getLogger().handlers")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert (res.stdout, res.stderr) == ("", "")


def test_the_command_line_shows_the_library_log_on_stderr(capsys):
    from rsip import cli

    def command(args):
        logging.getLogger("rsip.sweep.run").warning("sweep: 1 row file(s) in x are not valid rows")
        logging.getLogger("rsip.transfer.study").info("an info line")
        logging.getLogger("rsip.transfer.study").debug("a debug line")
        return 0

    assert cli._run_command(argparse.Namespace(command="test", func=command)) == 0
    out, err = capsys.readouterr()
    assert out == "" and err == "sweep: 1 row file(s) in x are not valid rows\nan info line\n"
    assert not logging.getLogger("rsip").handlers  # removed again after the command


def test_rsip_transfer_writes_a_line_per_run_on_stderr_and_none_with_json(tmp_path, capsys):
    from rsip.cli import main

    argv = ["transfer", "--plants", "CP", "--controller", "exact,paper", "--t-final", "1.0", "--out", str(tmp_path)]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    runs = [line for line in err.splitlines() if line.startswith("transfer [")]
    assert [r.split(":")[0] for r in runs] == ["transfer [1/2] CP / exact", "transfer [2/2] CP / paper"], err
    assert "transfer [" not in out
    assert main([*argv, "--json"]) == 0
    assert "transfer [" not in capsys.readouterr().err


@pytest.mark.parametrize("hold", [False, True])
def test_progress_does_not_change_a_compiled_run(hold):
    """Reporting progress pauses the compiled integrator, which resumes exactly: the trajectory of
    a closed-loop run through a snap is the one of the quiet run, bit for bit."""
    from rsip.control import CollocatedPFL

    model = CurvatureModel(PAPER)
    ctrl = CollocatedPFL(model, reference=step_reference(amplitude=1.2, t_step=0.3), kp=30.0, kd=10.0)
    extra = {"control_period": 2e-3} if hold else {}
    quiet = simulate(model, t_final=2.0, x0=X0, controller=ctrl, backend="compiled", **extra)
    seen = Seen()
    loud = simulate(model, t_final=2.0, x0=X0, controller=ctrl, backend="compiled", progress=seen, **extra)
    assert len(set(seen.check(total=2.0))) >= 5
    assert quiet.meta["steps"] == loud.meta["steps"]
    for name in ("q", "qd", "tau", "work_in"):
        assert np.array_equal(getattr(quiet, name), getattr(loud, name)), name
