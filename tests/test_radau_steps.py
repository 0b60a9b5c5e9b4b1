"""Step control of the compiled Radau IIA (rsip.fast.radau) on the curvature hierarchy.

The Legendre CP(n >= 4) under the collocated PFL puts a rounding floor under its accelerations
(the light rod is the only inertia of the higher curvature modes, ``cond M ~ 1e8 .. 1e10``); the
integrator must neither reject its steps on that floor nor lose the tolerance it was given.
Steps are counted, not timed."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rsip import CurvatureModel, simulate
from rsip.fast import radau
from rsip.references import step_reference
from rsip.scenario import load_scenario

REJECTED_PER_ACCEPTED = 0.25  # the most rejected steps per accepted one on the hierarchy


def _fig5(n: int, t_step: float):
    """Legendre CP(n) of the Fig. 5 step scenario (its gains and initial rest), stepped at ``t_step``."""
    scn = load_scenario("fig5_step")
    model = CurvatureModel(replace(scn.params, n=n), basis="legendre")
    ref = step_reference(amplitude=scn.build_reference().amplitude, t_step=t_step)
    return model, scn.initial_state(model, ref), lambda: scn.build_controller(model, ref)


@pytest.mark.parametrize(("n", "t_final", "t_step"), [(5, 4.0, 15.0), (4, 4.0, 1.0)], ids=["rest", "snap"])
def test_few_rejections_on_the_hierarchy(n, t_final, t_step):
    """At the scenario's tolerances (rtol 1e-7, atol 1e-9) the compiled run rejects at most a
    quarter as many steps as it accepts, at rest (where the Newton increments sit on the
    rounding floor) and through the snap after the step."""
    model, x0, controller = _fig5(n, t_step)
    tr = simulate(model, x0=x0, controller=controller(), t_final=t_final, dt_out=0.01, backend="compiled")
    steps, rejected = tr.meta["steps"], tr.meta["rejected"]
    assert steps > 100  # a run long enough for the ratio to mean something
    assert rejected <= REJECTED_PER_ACCEPTED * steps, (steps, rejected)


def test_compiled_agrees_with_scipy_through_the_snap():
    """Legendre CP(4) through a snap: the compiled run agrees with scipy's Radau on the numpy
    terms (the reference backend) at the same tolerance, and both with a compiled run at a
    100x tighter tolerance, to the tolerance's level."""
    model, x0, controller = _fig5(4, 0.2)
    kw = {"x0": x0, "t_final": 1.2, "dt_out": 0.05, "rtol": 1e-7, "atol": 1e-9}
    a = simulate(model, controller=controller(), backend="compiled", **kw)
    b = simulate(model, controller=controller(), backend="reference", **kw)
    tight = simulate(model, controller=controller(), backend="compiled", **{**kw, "rtol": 1e-9, "atol": 1e-11})
    assert a.meta["engine"] == "compiled" and b.meta["engine"] == "scipy"
    assert np.ptp(a.q[:, 0]) > 1.0  # the base swings through the step: the check is not at rest
    for run in (a, b):
        # at rtol 1e-5 the compiled run misses both bounds (3.5e-6 rad, 8e-7 m)
        np.testing.assert_allclose(run.q, tight.q, rtol=0, atol=1e-6)
        np.testing.assert_allclose(run.tip, tight.tip, rtol=0, atol=2e-7)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-5 * max(1.0, np.abs(b.tau).max()))


@pytest.mark.parametrize("rtol", [1e-3, 1e-5, 1e-7, 1e-9, 1e-11, 1e-13])
def test_newton_tolerance_is_radau5_absolute_level(rtol):
    """``fnewt`` in units of the user's scale ``atol + rtol |y|`` is radau5.f's stopping level on
    its own tolerance ``rtol' = 0.1 rtol^(2/3)``, ``atol' = rtol' atol / rtol`` (the same
    absolute increment), within Hairer & Wanner's recommended ``[1e-2, 1e-1]`` at every ``rtol``
    (where scipy's ``rtol^(1/2)`` is ``3e-4`` at ``rtol = 1e-7``)."""
    atol = rtol * 1e-2
    r5 = 0.1 * rtol ** (2.0 / 3.0)
    a5 = r5 * atol / rtol
    fnewt5 = max(10.0 * np.finfo(float).eps / r5, min(0.03, r5**0.5))
    y = np.array([0.0, 1e-3, 1.0, 1e3])
    np.testing.assert_allclose(radau.newton_tolerance(rtol) * (atol + rtol * y), fnewt5 * (a5 + r5 * y),
                               rtol=1e-12)
    assert 1e-2 <= radau.newton_tolerance(rtol) <= 1e-1


def test_pauses_keep_the_step_control_memory(monkeypatch):
    """The compiled run paused every few steps (Ctrl-C checks) is the uninterrupted one: the
    Newton rate and the predictive controller's memory travel in the carry."""
    from rsip.sim import compiled as engine

    model, x0, controller = _fig5(4, 0.2)
    kw = {"x0": x0, "t_final": 0.6, "dt_out": 0.05, "backend": "compiled"}
    ref = simulate(model, controller=controller(), **kw)
    monkeypatch.setattr(engine, "PAUSE_STEPS", 5)
    paused = simulate(model, controller=controller(), **kw)
    assert ref.meta["steps"] > 50
    assert paused.meta["steps"] == ref.meta["steps"] and paused.meta["rejected"] == ref.meta["rejected"]
    np.testing.assert_array_equal(paused.q, ref.q)
    np.testing.assert_array_equal(paused.qd, ref.qd)
