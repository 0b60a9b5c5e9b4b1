"""Robustness of the simulator and its compiled engine: tolerances, step cap,
interruptible compiled runs, corrupt trajectory files, controller contract, PFL failures,
compile notices and the warm-up entry point."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from child_lines import Lines

from rsip import CurvatureModel, Params, SimulationError, Trajectory, simulate
from rsip.control import CollocatedPFL
from rsip.params import PAPER

MODEL = CurvatureModel(Params())
X0 = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
BACKENDS = ["reference", "compiled"]


# --- tolerances (items 1, 2) -------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kw, name", [
    (dict(rtol=float("inf")), "rtol"),
    (dict(rtol=float("nan")), "rtol"),
    (dict(rtol=1e300), "rtol"),
    (dict(rtol=1e-20), "rtol"),
    (dict(rtol=0.0), "rtol"),
    (dict(rtol=-1e-6), "rtol"),
    (dict(atol=float("inf")), "atol"),
    (dict(atol=1e-20), "atol"),
    (dict(atol=10.0), "atol"),
    (dict(atol=np.array([1e-9, 1e-9])), "atol"),
    (dict(atol="1e-9"), "atol"),
])
def test_absurd_tolerances_are_refused_naming_the_argument(backend, kw, name, monkeypatch):
    """Refused before any work: no compiled plan, no integrator, no evaluation of the model."""
    import importlib

    from rsip.sim import compiled as fast_engine

    sim_module = importlib.import_module("rsip.sim.api")  # the module of rsip.simulate

    def started(*args, **kwargs):
        raise AssertionError("the run started before the tolerances were checked")

    monkeypatch.setattr(fast_engine, "compiled_plan", started)
    monkeypatch.setattr(fast_engine, "simulate_compiled", started)
    monkeypatch.setattr(sim_module, "integrate", None)  # any use of scipy's integrators fails
    for method in ("forward_dynamics", "mass_matrix", "gravity"):
        monkeypatch.setattr(type(MODEL), method, started)
    with pytest.raises(ValueError, match=name) as info:
        simulate(MODEL, t_final=1.0, x0=X0, backend=backend, **kw)
    assert str(list(kw.values())[0])[:3] in str(info.value) or "array" in str(info.value)


@pytest.mark.parametrize("backend", BACKENDS)
def test_tolerances_at_the_edges_of_the_range_run(backend):
    tr = simulate(MODEL, t_final=0.01, x0=X0, backend=backend, rtol=1e-13, atol=1e-16, dt_out=0.05)
    assert tr.meta["backend"] == backend and np.all(np.isfinite(tr.q))
    tr = simulate(MODEL, t_final=0.05, x0=X0, backend=backend, rtol=0.1, atol=1.0, dt_out=0.05)
    assert np.abs(tr.q).max() < 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_step_cap_raises_simulation_error_with_partial_trajectory(backend):
    with pytest.raises(SimulationError, match="maximum number of steps") as info:
        simulate(MODEL, t_final=2.0, x0=X0, backend=backend, max_steps=10, dt_out=0.001)
    err = info.value
    assert 0.0 < err.t < 2.0 and err.x is not None and np.all(np.isfinite(err.x))
    assert err.trajectory is not None and 1 <= len(err.trajectory) and err.trajectory.t[-1] <= err.t + 1e-12


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "10"])
def test_max_steps_is_validated(bad):
    with pytest.raises(ValueError, match="max_steps"):
        simulate(MODEL, t_final=0.1, x0=X0, max_steps=bad)


def test_compiled_pauses_do_not_change_the_result(monkeypatch):
    """The compiled integrator stops every PAUSE_STEPS steps and resumes exactly."""
    from rsip.sim import compiled as engine

    kw = dict(t_final=1.0, x0=X0, dt_out=0.01, backend="compiled", rtol=1e-9, atol=1e-11)
    ctrl = CollocatedPFL(MODEL, reference=0.5)
    ref = simulate(MODEL, controller=ctrl, **kw)
    monkeypatch.setattr(engine, "PAUSE_STEPS", 7)
    ctrl2 = CollocatedPFL(MODEL, reference=0.5)
    paused = simulate(MODEL, controller=ctrl2, **kw)
    assert ref.meta["steps"] > 50
    np.testing.assert_array_equal(paused.q, ref.q)
    np.testing.assert_array_equal(paused.qd, ref.qd)
    np.testing.assert_array_equal(paused.work_in, ref.work_in)
    assert paused.meta["steps"] == ref.meta["steps"] and paused.meta["rejected"] == ref.meta["rejected"]
    assert ctrl2.log.n_calls == ctrl.log.n_calls


def test_sigint_interrupts_a_long_compiled_run():
    """Ctrl-C reaches Python while the compiled integrator runs (it returns every segment). The
    child says when its long run is inside the integrator (after the first paused segment), and
    counts the segments that start after that: the interrupt must end the run within a couple of
    them, not at its end (10^8 steps, 5 * 10^4 segments)."""
    code = textwrap.dedent("""
        import sys, numpy as np
        from rsip import CurvatureModel, Params, simulate
        from rsip.fast import radau
        m = CurvatureModel(Params())
        x0 = [0.3, 0, 0, 0, 0, 0]
        simulate(m, t_final=0.01, x0=x0, backend="compiled")  # compiled / loaded before the signal
        segment, seen = radau.integrate_segment, []

        def counted(*args):
            out = segment(*args)
            seen.append(out[0])
            if len(seen) == 1:
                print("in the integrator", flush=True)  # the parent sends SIGINT now
            return out

        radau.integrate_segment = counted
        try:
            # max_step bounds the run below: >= 1e8 steps, minutes of work
            simulate(m, t_final=1e3, x0=x0, backend="compiled", max_step=1e-5, max_steps=10**9, dt_out=10.0)
        except KeyboardInterrupt:
            print(f"interrupted after {len(seen) - 1} more segment(s)", flush=True)
            sys.exit(3)
        sys.exit(0)
    """)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    out, err = Lines(proc.stdout), Lines(proc.stderr)
    try:
        line = out.next(timeout=300)  # a cold numba cache compiles first
        assert line is not None and line.strip() == "in the integrator", (line, err.rest(10))
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)  # the whole run would take minutes
        tail = out.rest(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert rc == 3, (rc, tail, err.rest(10)[-2000:])
    (more,) = [int(w) for w in tail.split() if w.isdigit()]
    assert "interrupted after" in tail and more <= 2, tail


# --- corrupt files (item 3) ----------------------------------------------------------------------
@pytest.fixture()
def saved(tmp_path):
    tr = simulate(MODEL, t_final=0.2, x0=X0, dt_out=0.02)
    path = tmp_path / "good.npz"
    tr.save(path)
    return tr, path


def _rewrite(src, dst, change):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    np.savez_compressed(dst, **arrays)


def test_load_truncated_empty_and_crc_damaged_files(saved, tmp_path):
    _, path = saved
    data = path.read_bytes()
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(data[: len(data) // 2])
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all" * 10)
    crc = tmp_path / "crc.npz"
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(crc, "w", zipfile.ZIP_STORED) as zout:
        for info in zin.infolist():
            zout.writestr(info.filename, zin.read(info.filename))
    with zipfile.ZipFile(crc, "r") as z:  # flip a stored byte behind the zip's back
        off = z.getinfo("q.npy").header_offset
    raw = bytearray(crc.read_bytes())
    raw[off + 100] ^= 0x55
    crc.write_bytes(bytes(raw))
    for f in (empty, trunc, junk, crc):
        with pytest.raises(ValueError, match=str(f.name)):
            Trajectory.load(f)
    with pytest.raises(FileNotFoundError):
        Trajectory.load(tmp_path / "missing.npz")


@pytest.mark.parametrize("change, words", [
    (lambda a: a.update(q=a["q"][:5]), ["q", "(5, 3)", "11"]),
    (lambda a: a.pop("tau"), ["missing", "tau"]),
    (lambda a: a.update(qd=a["qd"][:, :2]), ["qd", "(11, 2)", "(11, 3)"]),
    (lambda a: a.update(tip=a["tip"][:, :1]), ["tip", "(11, 1)"]),
    (lambda a: a.update(kinetic=a["kinetic"][:-1]), ["kinetic", "(10,)"]),
    (lambda a: a.update(t=a["t"][:, None]), ["t", "1-D"]),
    (lambda a: a["potential"].__setitem__(3, np.nan), ["potential", "non-finite"]),
    (lambda a: a.update(t=a["t"][::-1].copy()), ["increasing"]),
    (lambda a: a.update(meta_json=np.array("{not json")), ["meta_json"]),
    (lambda a: a.update(tau=np.array(["a"] * 11)), ["tau", "dtype"]),
])
def test_load_inconsistent_arrays_names_file_and_problem(saved, tmp_path, change, words):
    _, path = saved
    bad = tmp_path / "bad.npz"
    _rewrite(path, bad, change)
    with pytest.raises(ValueError) as info:
        Trajectory.load(bad)
    msg = str(info.value)
    assert "bad.npz" in msg
    for w in words:
        assert w in msg, (w, msg)


def test_load_round_trip_still_works(saved):
    tr, path = saved
    back = Trajectory.load(path)
    for k in Trajectory._ARRAYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(tr, k))


# --- controller contract (item 4) and PFL failures (item 5) ----------------------------------------
def test_controller_with_wrong_shape_is_named():
    def three_inputs(t, q, qd):
        return np.zeros(3)

    with pytest.raises(ValueError) as info:
        simulate(MODEL, t_final=0.1, x0=X0, controller=three_inputs, backend="reference")
    msg = str(info.value)
    assert "three_inputs" in msg and "(3,)" in msg and "t = 0" in msg and "(1,)" in msg


def test_controller_returning_garbage_is_named():
    with pytest.raises(ValueError, match="returned 'x'"):
        simulate(MODEL, t_final=0.1, x0=X0, controller=lambda t, q, qd: "x", backend="reference")


def test_pfl_floating_point_error_becomes_simulation_error():
    """A reference that turns non-finite at t = 0.3: CollocatedPFL raises FloatingPointError."""
    def ref(t):
        th = np.where(np.asarray(t) > 0.3, np.nan, 0.2)
        return th, 0.0 * th, 0.0 * th

    ctrl = CollocatedPFL(MODEL, reference=ref)
    with pytest.raises(SimulationError, match="FloatingPointError") as info:
        simulate(MODEL, t_final=1.0, x0=X0, controller=ctrl, dt_out=0.05)
    err = info.value
    assert 0.0 < err.t <= 0.3 + 1e-9
    assert err.x is not None and err.x.shape == (6,) and np.all(np.isfinite(err.x))
    assert err.trajectory is not None and len(err.trajectory) >= 1 and err.trajectory.t[-1] <= 0.3
    assert isinstance(err.__cause__, FloatingPointError)


# --- compile notice and warm-up (item 6) ---------------------------------------------------------
def test_no_compile_notice_when_warm(capsys):
    def run(model):
        simulate(model, t_final=0.01, x0=X0, backend="compiled")
        model.forward_dynamics(X0[:3], X0[3:], 0.0, backend="compiled")
        model.forward_dynamics(np.tile(X0[:3], (100, 1)), np.zeros((100, 3)), 0.0, backend="compiled")

    run(MODEL)  # compiles here if the cache is cold (and may say so)
    capsys.readouterr()
    run(CurvatureModel(PAPER))
    assert "compiling" not in capsys.readouterr().err


def test_compile_notice_announces_a_real_compile(caplog):
    """A numba function compiled inside the block is announced (warnings of the ``rsip.fast``
    logger), with its duration; the same block once warm says nothing."""
    from numba import njit

    from rsip.fast import _warm, compile_notice

    @njit
    def fresh(x):
        return x + 1

    with caplog.at_level(logging.WARNING, logger="rsip.fast"):
        with compile_notice(0, "test-entry"):
            fresh(1.0)
        said = [(r.name, r.levelno, r.getMessage()) for r in caplog.records]
        assert [s[:2] for s in said] == [("rsip.fast", logging.WARNING)] * 2
        assert "rsip: compiling the CP kernels" in said[0][2] and "done in" in said[1][2]
        assert (("CP", "test-entry")) in _warm
        caplog.clear()
        with compile_notice(0, "test-entry"):
            fresh(2.0)
        assert caplog.records == []
    _warm.discard(("CP", "test-entry"))


def test_compile_notice_reaches_stderr_where_logging_is_not_configured():
    """A program that configures no logging still sees the notice on stderr (Python's last-resort
    handler), and nothing on stdout."""
    code = ("from numba import njit\nfrom rsip.fast import compile_notice\n"
            "@njit\ndef fresh(x):\n    return x + 1\n"
            "with compile_notice(0, 'test-entry'):\n    fresh(1.0)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout == ""
    assert "rsip: compiling the CP kernels" in res.stderr and "done in" in res.stderr


def test_warmup_entry_point_and_argument_checks():
    from rsip.sim import warmup

    with pytest.raises(ValueError, match="groups"):
        warmup.warmup(("XP",))
    walls = warmup.warmup(("CP",), parallel=False, progress=False)
    assert set(walls) == {"CP", "total"} and walls["total"] >= walls["CP"] >= 0.0
    assert warmup.main(["--groups", "SP", "--serial", "--quiet"]) == 0
