"""Reliability of the simulators: no unbounded work, no silent torque, MuJoCo's messages in rsip's.

Each test states what the simulator must refuse or report: a run too large for memory or the
step budget is refused before it allocates, a torque outside the plant's validated range or a
diverging closed loop stops the run early and says so, a hold that is not a sampled controller's
own period is refused, and MuJoCo's warnings reach the SimulationError (never stderr, never a
``MUJOCO_LOG.TXT`` in the working directory).
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pytest

from rsip import CurvatureModel, Params, SimulationError, simulate
from rsip.cli import main
from rsip.control import CollocatedPFL, robust_controller
from rsip.control.base import hold_grid
from rsip.mujoco import Chain, Measurement
from rsip.references import step_reference

MODEL = CurvatureModel(Params())
X0 = np.array([0.3, -0.5, 0.2, 0.0, 0.0, 0.0])
BACKENDS = ("compiled", "reference")


def _chain(n_links: int = 6, **params) -> Chain:
    return Chain(Params(**params), n_links)


# --- a run too large is refused before it allocates --------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kw, name", [
    (dict(t_final=3.0, control_period=1e-9), "control_period"),  # 3e9 samples: 22 GB of hold grid
    (dict(t_final=3.0, control_period=1e-7), "control_period"),  # 3e7 samples: never fits 1e6 steps
    (dict(t_final=3.0, control_period=1e-5, max_steps=100_000), "max_steps"),  # 3e5 samples, 1e5 steps
    (dict(t_final=10.0, dt_out=1e-9), "dt_out"),  # 1e10 output samples
    (dict(t_final=1e7), "t_final"),  # 1e9 output samples at the default dt_out
    (dict(t_final=10.0, max_step=1e-9), "max_step"),  # 1e10 steps at least
])
def test_a_run_too_large_is_refused_before_it_starts(backend, kw, name):
    t = time.perf_counter()
    with pytest.raises(ValueError, match=name):
        simulate(MODEL, x0=X0, backend=backend, **kw)
    assert time.perf_counter() - t < 2.0


def test_the_caps_bound_the_counts_they_name():
    """The caps are the documented numbers, and a run just inside them is accepted by the checks
    (the count is the grid the drivers build: hold_grid's samples, t_final / dt_out + 1 outputs)."""
    from rsip._check import check_outputs, check_samples
    from rsip.sim import MAX_CHAIN_STEPS, MAX_OUTPUTS, MAX_SAMPLES, MAX_VALUES

    assert (MAX_OUTPUTS, MAX_SAMPLES, MAX_CHAIN_STEPS, MAX_VALUES) == (10**6, 10**7, 10**7, 5 * 10**7)
    assert check_outputs(0.0, 1.0, 1.0 / (MAX_OUTPUTS - 1)) == MAX_OUTPUTS
    with pytest.raises(ValueError, match="dt_out"):
        check_outputs(0.0, 1.0, 1.0 / MAX_OUTPUTS)
    assert check_samples(0.0, 1.0, 1e-3) == len(hold_grid(0.0, 1.0, 1e-3)[2]) == 1000
    with pytest.raises(ValueError, match="max_steps = 999"):
        check_samples(0.0, 1.0, 1e-3, max_steps=999)


def test_hold_grid_refuses_an_unbounded_grid():
    with pytest.raises(ValueError, match="period"):
        hold_grid(0.0, 3.0, 1e-9)


@pytest.mark.parametrize("kw, name", [
    (dict(t_final=1e7), "t_final"),  # 1e10 MuJoCo steps (and 1e9 outputs of 6 links)
    (dict(t_final=2000.0, dt_out=1e-3), "dt_out"),  # 2e6 output samples
])
def test_the_chain_refuses_a_run_too_large(kw, name):
    chain = _chain()
    t = time.perf_counter()
    with pytest.raises(ValueError, match=name):
        chain.simulate(**kw)
    assert time.perf_counter() - t < 2.0


def test_the_chain_bounds_its_recorded_joint_values():
    """Outputs times 2 n_links is what the chain records: a long chain at a fine output grid is
    refused by MAX_VALUES although the number of samples is within MAX_OUTPUTS."""
    chain = Chain(Params(), 401)
    with pytest.raises(ValueError, match="recorded values"):
        chain.simulate(t_final=100.0, dt_out=1e-3)  # 1e5 samples x 802 values


@pytest.mark.parametrize("argv, flag", [
    (["simulate", "--dt", "1e-9"], "--dt"),
    (["simulate", "--t-final", "1e7"], "--t-final"),
])
def test_cli_simulate_refuses_a_run_too_large(tmp_path, capsys, argv, flag):
    rc = main(argv + ["--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and flag in err and "output samples" in err
    assert not (tmp_path / "out").exists()


def test_cli_transfer_refuses_a_control_period_too_small(tmp_path, capsys):
    rc = main(["transfer", "--plants", "CP", "--controller", "exact", "--control-period", "1e-9",
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "control_period" in err and "samples" in err


# --- a torque outside the validated range stops the run -----------------------------------------
@pytest.mark.parametrize("kw", [{}, {"control_period": 1e-3}, {"control_period": 1e-3, "backend": "reference"}])
def test_a_torque_beyond_the_validated_range_is_refused(kw):
    """A constant 1e11 N m on the paper's rod (bound ~1e7 N m) used to crawl at 1e-12 s steps."""
    simulate(MODEL, t_final=0.002, x0=X0, controller=lambda t, q, qd: 0.0, **kw)  # compiled/loaded
    t = time.perf_counter()
    with pytest.raises(SimulationError, match=r"1e\+11 N m") as info:
        simulate(MODEL, t_final=0.01, x0=X0, controller=lambda t, q, qd: 1e11, **kw)
    assert time.perf_counter() - t < 10.0
    assert info.value.t == 0.0 and "validated range" in str(info.value)


def test_a_saturated_torque_is_inside_the_range():
    """The bound is on the applied torque: the motor limit clips 1e11 to 2 N m, and the run is the
    one with a constant 2 N m."""
    p = Params(tau_max=2.0)
    kw = dict(t_final=0.2, x0=X0, dt_out=0.05)
    a = simulate(CurvatureModel(p), controller=lambda t, q, qd: 1e11, **kw)
    b = simulate(CurvatureModel(p), controller=lambda t, q, qd: 2.0, **kw)
    np.testing.assert_array_equal(a.tau, b.tau)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-12)


def test_the_torque_bound_scales_with_the_plant():
    from rsip._check import TORQUE_RANGE, torque_bound

    paper = Params()
    assert torque_bound(paper) == pytest.approx(TORQUE_RANGE * paper.g * paper.m * paper.L)
    # ten times the tip mass and ten times the hub inertia's share: ten times the bound
    heavy = Params(m=10.0, J_r=0.0)
    assert torque_bound(heavy) == pytest.approx(10.0 * torque_bound(paper))
    assert torque_bound(Params(k=1e5)) == pytest.approx(TORQUE_RANGE * 1e5)


@pytest.mark.filterwarnings("ignore")  # the design warning of the mismatched hub, where there is one
def test_a_diverging_sampled_loop_on_the_compiled_backend_is_reported_early():
    """A robust controller designed for a 100 times heavier hub on a J_r = 0.01 plant: its torque
    grows ~100-fold per 1 ms sample after the step at 0.5 s. It used to run into max_steps after
    ~30 s and say "loosen rtol/atol"."""
    design = CurvatureModel(Params(J_r=1.0))
    plant = CurvatureModel(Params(J_r=0.01))
    ref = step_reference(amplitude=0.3, t_step=0.5)
    ctrl = robust_controller(design, reference=ref, kp=10.0, kd=4.58)
    simulate(plant, t_final=0.002, x0=np.zeros(6), controller=ctrl, backend="compiled")  # compiled/loaded
    t = time.perf_counter()
    with pytest.raises(SimulationError) as info:
        simulate(plant, t_final=10.0, x0=np.zeros(6), controller=ctrl, backend="compiled")
    wall = time.perf_counter() - t
    msg = str(info.value)
    assert "loosen" not in msg and "diverges" in msg and "validated range" in msg
    assert 0.5 < info.value.t < 0.51 and wall < 8.0
    part = info.value.trajectory
    assert part.t[-1] <= info.value.t + 1e-12 and np.all(np.isfinite(part.q))


@pytest.mark.parametrize("python_law", [False, True])
def test_pauses_of_the_compiled_sampled_loop_keep_the_run(monkeypatch, python_law):
    """The sampled loop returns to Python every SAMPLED_PAUSE_STEPS steps (inside a segment) and
    resumes it: the run is the uninterrupted one (the held torques and the samples identical, the
    state to the integrator's tolerance; only the next segment's first step guess differs)."""
    from rsip.sim import compiled as engine

    plant = CurvatureModel(Params(J_r=0.01))
    x0 = np.array([0.0, 0.4, -0.2, 0.0, 0.0, 0.0])

    def run():
        ctrl = _robust(T=0.02)
        if python_law:  # the same law called from Python once per sample
            law = ctrl

            def ctrl(t, q, qd):
                return law(t, q, qd)

            law.reset()
            ctrl.reset = law.reset
            return simulate(plant, t_final=0.4, x0=x0, controller=ctrl, control_period=0.02, backend="compiled")
        return simulate(plant, t_final=0.4, x0=x0, controller=ctrl, backend="compiled")

    ref = run()
    monkeypatch.setattr(engine, "SAMPLED_PAUSE_STEPS", 3)
    paused = run()
    assert ref.meta["steps"] > 3 * ref.meta["samples"]  # segments of several steps: the pauses fall inside
    assert paused.meta["samples"] == ref.meta["samples"] == 20
    np.testing.assert_allclose(paused.tau, ref.tau, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(paused.q, ref.q, rtol=0, atol=1e-6)


@pytest.mark.parametrize("kw", [{}, {"control_period": 1e-3}])
def test_a_stalled_run_stops_early_and_says_why(kw):
    """A 5e6 N m torque (inside the range) spins the paper's rod up to ~1e5 rad/s within 0.1 ms:
    the steps collapse to ~1e-7 s. The run stops at the pace check (scipy's integrators; the
    compiled segments of a hold), not after 10^6 steps, and says that the state grew."""
    simulate(MODEL, t_final=0.002, x0=X0, controller=lambda t, q, qd: 0.0, **kw)  # compiled/loaded
    t = time.perf_counter()
    with pytest.raises(SimulationError, match="diverges") as info:
        simulate(MODEL, t_final=10.0, x0=X0, controller=lambda t, q, qd: 5e6, **kw)
    assert time.perf_counter() - t < 10.0
    assert "step size collapsed" in str(info.value) and "loosen" not in str(info.value)
    assert info.value.t < 1e-3 and info.value.trajectory is not None


# --- a hold is the sampled controller's own period ----------------------------------------------
def _robust(T: float = 1e-3):
    ref = step_reference(amplitude=0.3, t_step=0.1)
    return robust_controller(CurvatureModel(Params(J_r=0.01)), reference=ref, kp=10.0, kd=4.58, control_period=T)


@pytest.mark.filterwarnings("ignore")  # a design warning for the other period, where there is one
@pytest.mark.parametrize("backend", BACKENDS)
def test_a_hold_other_than_the_controllers_own_period_is_refused(backend):
    plant = CurvatureModel(Params(J_r=0.01))
    with pytest.raises(ValueError, match=r"control_period = 0\.02 s.*control_period = 0\.001 s"):
        simulate(plant, t_final=0.1, x0=np.zeros(6), controller=_robust(), control_period=0.02,
                 backend=backend)
    # its own period, given explicitly, is the same run as the default
    kw = dict(t_final=0.05, x0=np.zeros(6), backend=backend)
    a = simulate(plant, controller=_robust(), control_period=1e-3, **kw)
    b = simulate(plant, controller=_robust(), **kw)
    np.testing.assert_array_equal(a.q, b.q)
    assert a.meta["control_period"] == b.meta["control_period"] == 1e-3


def test_the_chain_refuses_a_hold_other_than_the_controllers_own_period():
    chain = Chain(Params(J_r=0.01), 6)
    with pytest.raises(ValueError, match=r"control_period = 0\.002 s.*control_period = 0\.001 s"):
        chain.simulate(t_final=0.1, controller=_robust(), control_period=2e-3)


# --- MuJoCo's messages go into rsip's errors ----------------------------------------------------
def _no_mujoco_output(tmp_path, capfd) -> None:
    captured = capfd.readouterr()
    assert "WARNING" not in captured.err and "WARNING" not in captured.out
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() is None  # the handler before the run is back


def test_a_torque_mujoco_discards_is_an_error_naming_mujocos_warning(tmp_path, monkeypatch, capfd):
    """Above 1e10 MuJoCo replaces the control by zero (mjWARN_BADCTRL): the run used to go on open
    loop with traj.tau recording the command. A stiff rod (k = 1e5, bound ~1e11 N m) accepts
    2e10 N m, so MuJoCo's check is the one that meets it."""
    monkeypatch.chdir(tmp_path)
    chain = _chain(k=1e5)
    with pytest.raises(SimulationError, match="CTRL") as info:
        chain.simulate(t_final=0.1, controller=lambda t, q, qd: 2e10)
    assert "not applied" in str(info.value) and info.value.t == 0.0
    _no_mujoco_output(tmp_path, capfd)


def test_bad_accelerations_are_reported_with_mujocos_text(tmp_path, monkeypatch, capfd):
    """9e9 N m on a rod with a 1 g tip (bound 1e10 N m) accelerates it beyond 1e10 rad/s^2:
    MuJoCo's mjWARN_BADQACC, in the error and nowhere else."""
    monkeypatch.chdir(tmp_path)
    chain = _chain(m=1e-3, k=1e4)
    with pytest.raises(SimulationError, match="bad accelerations") as info:
        chain.simulate(t_final=0.1, controller=lambda t, q, qd: 9e9)
    assert "QACC" in str(info.value)
    _no_mujoco_output(tmp_path, capfd)


def test_the_chain_refuses_the_paper_rods_torque_beyond_the_range(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SimulationError, match="validated range"):
        simulate(Chain(Params(), 21), t_final=1.0, x0=X0, controller=lambda t, q, qd: 1e11)
    _no_mujoco_output(tmp_path, capfd)


@pytest.mark.parametrize("nthread", [1, 2])
def test_a_rollout_keeps_mujocos_warnings_in_its_result(tmp_path, monkeypatch, capfd, nthread):
    from rsip.mujoco.chain import open_loop_rollout

    monkeypatch.chdir(tmp_path)
    chain = _chain(m=1e-3, k=1e4)
    start = chain.full_state(np.zeros((3, chain.n_links)))
    bad = open_loop_rollout(chain, start, np.full((3, 5, 1), 9e9), nthread=nthread)
    assert len(bad.warnings) == 3 and all("QACC" in w for w in bad.warnings)
    assert open_loop_rollout(chain, start, np.zeros((3, 5, 1)), nthread=nthread).warnings == ()
    _no_mujoco_output(tmp_path, capfd)


def test_mujoco_messages_restores_a_users_handler():
    from rsip.mujoco.chain import mujoco_messages

    seen = []
    mujoco.set_mju_user_warning(seen.append)
    try:
        with mujoco_messages() as caught:
            assert mujoco.get_mju_user_warning() is not seen.append
        assert caught == [] and mujoco.get_mju_user_warning() == seen.append
    finally:
        mujoco.set_mju_user_warning(None)


# --- the chain's reduced view: the measurement and the fit order ------------------------------
@pytest.mark.parametrize("backend", ["auto", "reference"])
def test_a_measurement_of_another_order_is_named(backend):
    chain = Chain(Params(), 21)
    ctrl = CollocatedPFL(CurvatureModel(Params()), reference=0.5, kp=10.0, kd=math.sqrt(21.0))
    with pytest.raises(ValueError, match=r"Measurement\(n=3") as info:
        simulate(chain, t_final=0.1, controller=ctrl, measurement=Measurement(n=3), backend=backend)
    assert "the plant 4" not in str(info.value) and "Measurement(n=2)" in str(info.value)


def test_a_chain_with_fewer_hinges_than_coefficients_is_refused():
    """Chain(Params(n=8), 5) would fit 8 coefficients to 4 hinge angles (under-determined), which
    fit_matrix refuses; the constructor refuses it the same way."""
    with pytest.raises(ValueError, match=r"Params.n = 8.*4 hinges"):
        Chain(Params(n=8), 5)
    chain = Chain(Params(n=4), 5)  # as many coefficients as hinges: a square, exact fit
    with pytest.raises(ValueError, match="fit order"):
        chain.fit_matrix(5)
    B = chain.fit_matrix() @ np.linalg.pinv(chain.fit_matrix())
    np.testing.assert_allclose(B, np.eye(4), atol=1e-9)
