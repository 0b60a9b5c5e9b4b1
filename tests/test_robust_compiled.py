"""The compiled form of the robust controller: the same law as its Python one.

:class:`rsip.control.robust.RobustPFL` runs in compiled code on the MuJoCo chain
(:mod:`rsip.fast.chain_loop`, once per sample) and on CP/SP under a zero-order hold
(:func:`rsip.fast.radau.integrate_sampled`). Each compiled run is checked against the Python law
on the same plant and the same integrator (the slow, plain oracle), for every nominal-inertia
option, with the observer filtered and with the controller's own torque limit active."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rsip import simulate
from rsip.control import CollocatedPFL, robust_controller
from rsip.control.robust import RobustPFL
from rsip.errors import UnsupportedModel
from rsip.fast import closed_loop
from rsip.fast.chain_loop import chain_plan
from rsip.sim.compiled import compiled_plan
from rsip.models.cp import CurvatureModel
from rsip.mujoco import Chain
from rsip.params import Params
from rsip.references import step_reference

KP, KD, T = 10.0, math.sqrt(21.0), 1e-3
Q_FIG5 = np.array([0.0, -6.187540988312083, 6.872018639035516])  # the Fig. 5 initial state
AGREE = 1e-9  # compiled against Python law, angles [rad] (both routes do the same float operations)


class _PythonOnly:
    """A RobustPFL seen without its compiled form: the driver then calls its Python law once per
    sample, the compiled integrator doing each held segment (the oracle on the same integrator)."""

    wants_payload = True

    def __init__(self, ctrl: RobustPFL) -> None:
        self.ctrl = ctrl
        self.control_period = ctrl.control_period

    def reset(self) -> None:
        self.ctrl.reset()

    def __call__(self, t, q, qd, *, dm=None):
        return self.ctrl(t, q, qd, dm=dm)


def _ref():
    return step_reference(amplitude=0.5, t_step=0.5)


OPTIONS = [dict(), dict(inertia=None), dict(inertia=2e-3, observer_gain=0.5), dict(torque_limit=0.05), dict(bandwidth=0.0)]


@pytest.mark.parametrize("opts", OPTIONS, ids=["initial", "state", "constant-g0.5", "limited", "no-model-following"])
def test_compiled_robust_law_matches_the_python_law_on_cp_under_a_hold(opts):
    plant = CurvatureModel(Params(J_r=0.01))
    model = CurvatureModel(Params())  # another hub inertia: the observer has work to do
    x0 = np.concatenate([Q_FIG5, np.zeros(3)])
    runs = []
    for python in (False, True):
        ctrl = robust_controller(model, reference=_ref(), kp=KP, kd=KD, **opts)
        run_ctrl = _PythonOnly(ctrl) if python else ctrl
        traj = simulate(plant, t_final=2.0, x0=x0, controller=run_ctrl, backend="compiled")
        runs.append((traj, ctrl.disturbance, ctrl.n_calls))
    (a, d_a, n_a), (b, d_b, n_b) = runs
    assert n_a == n_b == 2000
    assert np.max(np.abs(a.q - b.q)) < AGREE
    assert np.max(np.abs(a.tau - b.tau)) < 1e3 * AGREE
    assert d_a == pytest.approx(d_b, rel=1e-6, abs=1e-12)
    assert np.max(np.abs(b.q[:, 0] - b.q[0, 0])) > 0.3  # the step was taken
    if "torque_limit" in opts:
        assert np.max(np.abs(a.tau)) == pytest.approx(0.05)  # the limit was hit and held


def test_compiled_robust_law_with_the_plant_as_its_model():
    # ctrl_same = 1: the law uses the plant's terms the sampled loop evaluated; the observer sees
    # no model error, so the closed loop is the exact sampled PFL
    plant = CurvatureModel(Params(J_r=0.01))
    x0 = np.concatenate([Q_FIG5, np.zeros(3)])
    ctrl = robust_controller(plant, reference=_ref(), kp=KP, kd=KD)
    assert compiled_plan(plant, controller=ctrl, hold=True).kinds.ctrl_same == 1
    a = simulate(plant, t_final=1.0, x0=x0, controller=ctrl, backend="compiled")
    ctrl_py = robust_controller(plant, reference=_ref(), kp=KP, kd=KD)
    b = simulate(plant, t_final=1.0, x0=x0, controller=_PythonOnly(ctrl_py), backend="compiled")
    assert np.max(np.abs(a.q - b.q)) < AGREE
    assert ctrl.disturbance == pytest.approx(ctrl_py.disturbance, rel=1e-6, abs=1e-12)


def test_compiled_robust_law_matches_the_python_law_on_the_chain():
    chain = Chain(Params(J_r=0.01), 11)
    model = CurvatureModel(Params())
    runs = {}
    for backend in ("compiled", "reference"):
        ctrl = robust_controller(model, reference=_ref(), kp=KP, kd=KD, control_period=chain.model.opt.timestep)
        traj = chain.simulate(t_final=2.0, controller=ctrl, q0=Q_FIG5, backend=backend)
        runs[backend] = (traj, ctrl.disturbance, ctrl.n_calls)
    (a, d_a, n_a), (b, d_b, n_b) = runs["compiled"], runs["reference"]
    assert a.meta["controller_backend"] == "compiled" and b.meta["controller_backend"] == "python"
    assert n_a == n_b == 2001
    assert np.max(np.abs(a.qpos - b.qpos)) < AGREE
    assert np.max(np.abs(a.tau - b.tau)) < 1e3 * AGREE
    assert d_a == pytest.approx(d_b, rel=1e-6, abs=1e-12)
    assert abs(b.q[-1, 0] - 0.5) < 0.05  # it tracks the step


def test_compiled_robust_law_of_an_sp_model_on_the_chain():
    # SP has no one-dot-product range bound: its Python law takes model.forward_dynamics, the
    # compiled one the SP kernel (the kernel agrees with numpy to ~1e-15)
    from rsip.models.sp import StrainModel

    chain = Chain(Params(J_r=0.01), 11)
    runs = []
    for backend in ("compiled", "reference"):
        ctrl = robust_controller(StrainModel(Params()), reference=_ref(), kp=KP, kd=KD)
        runs.append(chain.simulate(t_final=0.8, controller=ctrl, q0=Q_FIG5, backend=backend))
    a, b = runs
    assert a.meta["controller_backend"] == "compiled" and b.meta["controller_backend"] == "python"
    assert np.max(np.abs(a.qpos - b.qpos)) < AGREE


def test_compiled_state_is_fresh_in_every_run():
    # the law's memory lives in the run's context: a second run of the same controller repeats
    # the first exactly (as RobustPFL.reset() makes the Python law do)
    plant = CurvatureModel(Params(J_r=0.01))
    x0 = np.concatenate([Q_FIG5, np.zeros(3)])
    ctrl = robust_controller(CurvatureModel(Params()), reference=_ref(), kp=KP, kd=KD)
    a = simulate(plant, t_final=0.7, x0=x0, controller=ctrl, backend="compiled")
    b = simulate(plant, t_final=0.7, x0=x0, controller=ctrl, backend="compiled")
    assert np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau)
    chain = Chain(Params(J_r=0.01), 6)
    c1 = chain.simulate(t_final=0.3, controller=ctrl, q0=Q_FIG5)
    c2 = chain.simulate(t_final=0.3, controller=ctrl, q0=Q_FIG5)
    assert c1.meta["controller_backend"] == "compiled"
    assert np.array_equal(c1.qpos, c2.qpos)


def test_law_state_is_reset_as_reset_sets_it():
    ctrl = robust_controller(CurvatureModel(Params()), reference=0.0, kp=KP, kd=KD, inertia=3e-3,
                             observer_gain=0.25)
    st = closed_loop.law_state(ctrl.compiled_form(ctrl.model.regularized))
    assert st.shape == (closed_loop.STATE_SIZE,)
    assert st[closed_loop.ST_GAIN] == 0.25 and st[closed_loop.ST_INERTIA] == 3e-3
    assert st[closed_loop.ST_N] == 0 and st[closed_loop.ST_DHAT] == 0 and st[closed_loop.ST_T_PREV] == -math.inf


def test_the_compiled_paths_refuse_what_they_cannot_cover_by_name():
    model = CurvatureModel(Params())
    x0 = np.concatenate([Q_FIG5, np.zeros(3)])
    scalar_ref = RobustPFL(model, reference=lambda t: (0.0, 0.0, 0.0), kp=KP, kd=KD)  # no compiled reference
    with pytest.raises(UnsupportedModel, match="reference function has no compiled form"):
        scalar_ref.compiled_form(model.regularized)
    with pytest.raises(ValueError, match="backend='compiled'.*reference function has no compiled form"):
        Chain(Params(), 6).simulate(t_final=0.01, controller=scalar_ref, backend="compiled")
    # on CP/SP the compiled backend runs it as a Python sampled controller, the integrator compiled
    assert compiled_plan(model, controller=scalar_ref, hold=True).python_controller is scalar_ref
    assert simulate(model, t_final=0.01, x0=x0, controller=scalar_ref, backend="compiled").meta["samples"] == 10

    ok = robust_controller(model, reference=0.0, kp=KP, kd=KD)
    with pytest.raises(UnsupportedModel, match="sampled: it runs only under a zero-order hold"):
        compiled_plan(model, controller=ok, hold=False)

    class Changed(RobustPFL):
        def __call__(self, t, q, qd, *, dm=None):
            return 0.0

    with pytest.raises(UnsupportedModel, match="changes the RobustPFL law"):
        chain_plan(Changed(model, reference=0.0, kp=KP, kd=KD), 3)
    with pytest.raises(ValueError, match="nq = 3, the plant 4"):
        chain_plan(ok, 4)


def test_law_tables_are_public_and_the_collocated_pfl_keeps_its_kind():
    assert closed_loop.LAW_KINDS == {"collocated_pfl": 1, "robust_pfl": 2}
    pfl = CollocatedPFL(CurvatureModel(Params()), reference=step_reference(), kp=KP, kd=KD)
    assert chain_plan(pfl, 3).ctx.kinds.law == 1
    ok = robust_controller(CurvatureModel(Params()), reference=0.0, kp=KP, kd=KD)
    assert chain_plan(ok, 3).ctx.kinds.law == 2


@pytest.mark.parametrize("ref", [lambda t: (0.3, 0.0, 0.0),
                                 lambda t: (0.3 * math.sin(t), 0.3 * math.cos(t), -0.3 * math.sin(t))],
                         ids=["constant-scalars", "math-only"])
def test_python_law_takes_a_scalar_only_reference(ref):
    # a reference that returns scalars for an array of times (or fails on one) is called once per
    # sample: before the fix the reference table raised numpy's AxisError / TypeError
    model = CurvatureModel(Params())
    ctrl = RobustPFL(model, reference=ref, kp=KP, kd=KD, observer_gain=0.0, inertia=None, bandwidth=0.0)
    q, qd = Q_FIG5, np.zeros(3)
    for k in range(3):
        t = k * T
        J, b = ctrl.model_terms(q, qd)
        th, thd, thdd = ref(t)
        v = thdd + KD * (thd - qd[0]) + KP * (th - q[0])
        assert ctrl(t, q, qd) == pytest.approx(J * v + b, rel=1e-12)
