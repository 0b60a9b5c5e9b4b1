"""The simulator: contract, events, failures with partial results, the Trajectory object."""

from __future__ import annotations

import numpy as np
import pytest

from rsip import CurvatureModel, Params, SimulationError, Trajectory, simulate

MODEL = CurvatureModel(Params(rho=0.05))
X0 = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_sampling_and_round_trip(tmp_path):
    tr = simulate(MODEL, t_final=0.5, x0=X0, dt_out=0.1)
    np.testing.assert_allclose(tr.t, [0, 0.1, 0.2, 0.3, 0.4, 0.5], atol=1e-12)
    assert tr.q.shape == (6, 3) and tr.tip.shape == (6, 2) and tr.tau.shape == (6, 1)
    np.testing.assert_allclose(tr.q[0], X0[:3])
    np.testing.assert_allclose(tr.tip, MODEL.tip_position(tr.q))
    path = tmp_path / "traj.npz"
    tr.save(path)
    back = Trajectory.load(path)
    for k in Trajectory._ARRAYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(tr, k))
    assert back.meta["params"]["rho"] == 0.05
    fig = tr.plot()
    assert len(fig.axes) == 4


def test_matches_solve_ivp_reference():
    """Same ODE through scipy's solve_ivp (an independent driver) at tight tolerance."""
    from scipy.integrate import solve_ivp

    def f(t, y):
        return np.concatenate([y[3:], MODEL.forward_dynamics(y[:3], y[3:], np.sin(t))])

    ref = solve_ivp(f, (0, 1.0), X0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=[1.0])
    tr = simulate(MODEL, t_final=1.0, x0=X0, controller=lambda t, q, qd: np.sin(t), dt_out=0.5)
    np.testing.assert_allclose(tr.q[-1], ref.y[:3, -1], atol=1e-6)


def test_controller_payload_and_breakpoints():
    calls = []

    class Ctrl:
        wants_payload = True
        breakpoints = (0.25,)

        def __call__(self, t, q, qd, *, dm):
            calls.append(dm)
            return 1.0 if t >= 0.25 else 0.0

    tr = simulate(MODEL, t_final=0.5, x0=X0, controller=Ctrl(), payload=lambda t: 0.1 * t, dt_out=0.05)
    assert calls and max(calls) <= 0.05 + 1e-12
    np.testing.assert_allclose(tr.dm, 0.1 * tr.t)
    assert tr.tau[-1, 0] == 1.0 and tr.tau[0, 0] == 0.0


def test_terminal_event_located():
    def base_crosses(t, x):
        return x[0] - 0.5

    base_crosses.terminal = True
    tr = simulate(MODEL, t_final=5.0, x0=X0, events=[base_crosses], dt_out=0.01)
    tc = tr.events["base_crosses"][0]
    assert tr.t[-1] == pytest.approx(tc)
    assert tr.q[-1, 0] == pytest.approx(0.5, abs=1e-7)


def test_failure_keeps_partial_trajectory():
    def bad(t, q, qd):
        return np.nan if t > 0.3 else 0.0

    with pytest.raises(SimulationError) as info:
        simulate(MODEL, t_final=1.0, x0=X0, controller=bad, dt_out=0.05)
    err = info.value
    assert 0.25 <= err.t <= 0.35 + 1e-9
    assert err.trajectory is not None and len(err.trajectory) >= 5
    assert np.all(np.isfinite(err.trajectory.q))


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(t_final=-1.0, x0=X0), "t_final"),
        (dict(t_final=1.0, x0=X0[:3]), "x0"),
        (dict(t_final=1.0, x0=X0, method="Euler"), "method"),
        (dict(t_final=1.0, x0=X0, dt_out=0.0), "dt_out"),
        (dict(t_final=1.0, x0=X0, payload="heavy"), "payload"),
    ],
)
def test_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        simulate(MODEL, **kw)


# --- backends: one vocabulary, and a reference backend independent of the compiled one ----------
def test_reference_backend_never_calls_the_compiled_kernels(monkeypatch):
    """The reference backend integrates the NumPy terms: with the compiled forward dynamics
    broken it still runs, and it agrees with the compiled backend (two implementations)."""
    from rsip.models import base

    def broken():
        raise AssertionError("the reference backend called the compiled forward dynamics")

    kw = dict(t_final=0.3, x0=X0, dt_out=0.1, rtol=1e-10, atol=1e-12)
    compiled = simulate(MODEL, backend="compiled", **kw)
    monkeypatch.setattr(base, "_fast_forward", broken)
    ref = simulate(MODEL, backend="reference", **kw)
    assert ref.meta["backend"] == "reference" and compiled.meta["backend"] == "compiled"
    np.testing.assert_allclose(ref.q, compiled.q, rtol=0, atol=1e-7)
    with pytest.raises(AssertionError, match="compiled forward dynamics"):
        MODEL.forward_dynamics(X0[:3], X0[3:], 0.0, backend="compiled")
    with pytest.raises(AssertionError, match="compiled forward dynamics"):  # auto's scipy fallback uses it
        simulate(MODEL, controller=lambda t, q, qd: 0.0, **kw)


def test_backend_vocabulary_and_no_engine_keyword():
    kw = dict(t_final=0.05, x0=X0, dt_out=0.05)
    a = simulate(MODEL, backend="reference", **kw)
    assert a.meta["backend"] == "reference" and a.meta["engine"] == "scipy"
    c = simulate(MODEL, backend="compiled", **kw)
    assert c.meta["backend"] == c.meta["engine"] == "compiled"
    for value in ("scipy", "compiled"):  # simulate's keyword is backend= only
        with pytest.raises(TypeError, match="unexpected keyword argument 'engine'"):
            simulate(MODEL, engine=value, **kw)
    for value in ("fortran", "scipy"):
        with pytest.raises(ValueError, match=r"backend must be one of \('auto', 'compiled', 'reference'\)"):
            simulate(MODEL, backend=value, **kw)


def test_forward_dynamics_takes_backend_only():
    q, qd = X0[:3], X0[3:]
    with pytest.raises(TypeError, match="engine"):
        MODEL.forward_dynamics(q, qd, 0.1, engine="numpy")
    with pytest.raises(ValueError, match="backend must be one of"):
        MODEL.forward_dynamics(q, qd, 0.1, backend="scipy")


def test_trajectory_and_payload_live_in_low_modules():
    import importlib

    from rsip.control.payload import SigmoidPayload

    mod = importlib.import_module
    assert mod("rsip.sim").Trajectory is mod("rsip.sim.trajectory").Trajectory is Trajectory
    assert mod("rsip.control").SigmoidPayload is SigmoidPayload
    assert "SigmoidPayload" not in mod("rsip.planning.pick_place").__all__  # the planner does not re-export it
