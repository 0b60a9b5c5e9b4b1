"""The actuation diagnosis, the controller that transfers, the calibrated plan.

Each diagnosis is checked against an independent route (the Schur complement against the inverse
mass matrix and against MuJoCo's exact PFL torque; the stability limit against the closed form
and a simulated sampled loop run by the controller itself); the controller and the plan are
checked on plants that differ from their model."""

from __future__ import annotations

import math
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from rsip.analysis.actuation import (
    discrete_stability_limit,
    effective_base_inertia,
    sampled_loop_matrix,
    static_torque_error,
)
from rsip.control import CollocatedPFL, robust_controller
from rsip.control.robust import RobustPFL
from rsip.models.cp import CurvatureModel
from rsip.mujoco import Chain, ExactPFL
from rsip.params import Params
from rsip.planning import calibrate_fold, calibrated_plan, plan_pick_and_place, plant_rest_state
from rsip.references import step_reference

KP, KD, T = 10.0, math.sqrt(21.0), 1e-3
Q_FIG5 = np.array([0.0, -6.187540988312083, 6.872018639035516])  # the Fig. 5 initial state (fig5_step.toml)


@pytest.fixture(scope="module")
def cp():
    return CurvatureModel(Params())


# --- effective base inertia -------------------------------------------------------------------
def test_schur_complement_is_the_inverse_of_the_inverse_mass_matrix_entry(cp):
    rng = np.random.default_rng(0)
    qs = np.r_[[Q_FIG5], rng.uniform(-3, 3, (4, 3))]
    J = effective_base_inertia(cp, qs)
    M = cp.mass_matrix(qs)
    np.testing.assert_allclose(J, 1.0 / np.linalg.inv(M)[:, 0, 0], rtol=1e-10)
    assert effective_base_inertia(cp, qs[0]) == pytest.approx(J[0], rel=1e-14)
    assert 1e-3 < J[0] < 2e-3  # the 1.4e-3 kg m^2


def test_chain_inertia_against_mujoco_routes():
    chain = Chain(Params(), n_links=11)
    J = effective_base_inertia(chain, Q_FIG5)
    qpos = chain.qpos_from_reduced(Q_FIG5)
    assert effective_base_inertia(chain, qpos=qpos) == J
    # route 2: the inverse of MuJoCo's full mass matrix
    m, d = chain.model, mujoco.MjData(chain.model)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    assert J == pytest.approx(1.0 / np.linalg.inv(M)[0, 0], rel=1e-8)
    # route 3: the exact PFL's torque is affine in v with slope J (continuous time: the dense
    # eq. 44; one MuJoCo step: the sparse pfl_torque on the integrator's metric M + h D)
    chain.reset(qpos=qpos)
    slope = chain.pfl_torque_dense(1.0, discrete_time=False) - chain.pfl_torque_dense(0.0, discrete_time=False)
    assert slope == pytest.approx(J, rel=1e-6)
    J_step = effective_base_inertia(chain, Q_FIG5, discrete_time=True)
    assert chain.pfl_torque(1.0) - chain.pfl_torque(0.0) == pytest.approx(J_step, rel=1e-6)
    assert J < 1e-6 < J_step  # the first link alone, against what one damped 1 ms step drives
    # a hub inertia (the base's armature) adds exactly itself
    chain.model.dof_armature[0] += 0.01
    assert effective_base_inertia(chain, Q_FIG5) == pytest.approx(J + 0.01, rel=1e-9)


def test_inertia_bad_input(cp):
    with pytest.raises(ValueError, match="qpos is for a rsip.mujoco.Chain"):
        effective_base_inertia(cp, qpos=np.zeros(3))
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 3\)"):
        effective_base_inertia(cp, np.zeros(4))
    with pytest.raises(ValueError, match="plant must be"):
        effective_base_inertia(object())


# --- static torque error -----------------------------------------------------------------------
def test_static_torque_error_against_mujoco_forces(cp):
    chain = Chain(Params(), n_links=11)
    rows = static_torque_error(cp, chain, 0.0)
    assert len(rows) == 3
    straight = [r for r in rows if abs(r.tip_angle) < 1e-9]
    assert len(straight) == 1 and abs(straight[0].error) < 1e-12  # both hold the upright rod with 0
    bent = sorted((r for r in rows if r.stable), key=lambda r: r.tip_angle)
    assert bent[0].error == pytest.approx(-bent[1].error, rel=1e-9)  # mirror symmetry
    for r, eq in zip(rows, chain.static_equilibria(0.0)):
        # the holding torque from MuJoCo's generalized forces (not the statics recurrence)
        assert r.tau_chain == pytest.approx(-chain.generalized_forces(eq.qpos)[0], abs=1e-9)
        K = cp.stiffness_matrix()
        assert r.tau_model == pytest.approx((cp.gravity(r.q) + K @ r.q)[0], rel=1e-12)
    assert abs(bent[0].error) > 0.05  # the mismatch the paper's PFL turns into an offset [N m]


# --- discrete stability limit ------------------------------------------------------------------
def test_stability_limit_closed_form_without_observer():
    # z^2 + a1 z + a0 of the sampled PD on a double integrator: Jury's 1 - a1 + a0 > 0 is the
    # binding edge, r < 2 / (kd T)
    lim = discrete_stability_limit(1.4e-3, 6e-8, KP, KD, T)
    assert lim.max_stable_ratio == pytest.approx(2.0 / (KD * T), rel=1e-9)
    assert not lim.stable and lim.ratio == pytest.approx(1.4e-3 / 6e-8)
    # the smallest hub inertia that brings the ratio to the edge, and the period at which it is stable
    J = lim.min_hub_inertia
    assert (1.4e-3 + J) / (6e-8 + J) == pytest.approx(lim.max_stable_ratio, rel=1e-6)
    assert lim.max_period == pytest.approx(2.0 / (KD * lim.ratio), rel=1e-6)
    assert discrete_stability_limit(1.4e-3 + 0.01, 0.01, KP, KD, T).stable


class _Inertia:
    """The base channel as a model: ``M = diag(J, 1)``, no coupling, no bias."""

    nq = 2

    def __init__(self, J):
        self.J = J
        self.params = SimpleNamespace(dm=0.0, tau_max=math.inf)

    @property
    def regularized(self):
        return self

    def input_matrix(self):
        return np.array([[1.0], [0.0]])

    def forward_dynamics(self, q, qd, tau, dm=None):
        return np.array([tau / self.J, 0.0])


def _run_sampled(ratio, g, n=400, J_plant=1.0, bw=0.0):
    """RobustPFL on the model ``J = ratio J_plant`` driving the double integrator ``J_plant thdd =
    tau`` under the hold (integrated exactly per sample): ``|x_k|`` over the samples."""
    ctrl = RobustPFL(_Inertia(ratio * J_plant), reference=0.0, kp=KP, kd=KD, control_period=T,
                     observer_gain=g, bandwidth=bw)
    th, thd, out = 0.1, 0.0, []
    for k in range(n):
        u = ctrl(k * T, np.array([th, 0.0]), np.array([thd, 0.0])) / J_plant
        th, thd = th + T * thd + 0.5 * T * T * u, thd + T * u
        out.append(math.hypot(th, thd))
    return np.array(out)


def _run_double_integrator(ctrl, J, n, disturbance=lambda t: 0.0, th0=0.0):
    """``J thdd = tau + d(t)`` under the hold, integrated exactly per sample for a ``d`` held
    too (``d`` sampled at the start of each interval): the base angles at the samples."""
    th, thd, out = th0, 0.0, []
    for k in range(n):
        t = k * T
        out.append(th)
        u = (ctrl(t, np.array([th, 0.0]), np.array([thd, 0.0])) + disturbance(t)) / J
        th, thd = th + T * thd + 0.5 * T * T * u, thd + T * u
    return np.array(out)


def test_model_following_keeps_the_nominal_response_through_a_jump():
    # a step of 0.5 rad at 0.2005 s (between samples) on the exact double integrator: with the
    # model-following loop the error still follows the nominal edd + kd ed + kp e = 0 from the jump
    from scipy.linalg import expm

    from rsip.references import step_reference

    J, n = 1.0, 3000
    ref = step_reference(amplitude=0.5, t_step=0.2005)
    errs = {}
    for bw in (0.0, 100.0):
        ctrl = RobustPFL(_Inertia(J), reference=ref, kp=KP, kd=KD, control_period=T, bandwidth=bw)
        th = _run_double_integrator(ctrl, J, n)
        t = T * np.arange(n)
        after = t > 0.2005
        A = np.array([[0.0, 1.0], [-KP, -KD]])
        # the first sample after the jump sees e = 0.5 at rest: the nominal error from there
        k0 = int(np.argmax(after))
        e_nom = np.array([(expm(A * (tk - t[k0])) @ [0.5, 0.0])[0] for tk in t[after]])
        errs[bw] = np.max(np.abs((0.5 - th[after]) - e_nom))
    assert errs[100.0] < 2e-3 * 0.5  # the hold's own deviation, not a fight with the jump
    assert errs[100.0] <= 1.5 * errs[0.0] + 1e-6


def test_model_following_rejects_a_ramp_disturbance_by_the_stiffer_loop():
    # an unmodelled torque ramp d = c t: the observer alone leaves ~ c T / (J kp) (its one-sample
    # lag through the PD of eq. 45); model following with w leaves ~ c T / (J (kp + w^2))
    J, n, c, w = 1.0, 20000, 0.5, 30.0
    tail = {}
    for bw in (0.0, w):
        ctrl = RobustPFL(_Inertia(J), reference=0.0, kp=KP, kd=KD, control_period=T, bandwidth=bw)
        th = _run_double_integrator(ctrl, J, n, disturbance=lambda t: c * t)
        tail[bw] = abs(th[-1])
    assert tail[0.0] == pytest.approx(c * T / (J * KP), rel=1e-3)
    assert tail[0.0] / tail[w] == pytest.approx((KP + w * w) / KP, rel=1e-3)


@pytest.mark.parametrize("g, bw", [(0.0, 0.0), (1.0, 0.0), (0.5, 0.0), (0.0, 100.0), (1.0, 100.0), (1.0, 400.0)])
def test_stability_limit_against_the_simulated_sampled_loop(g, bw):
    lim = discrete_stability_limit(1.0, 1.0, KP, KD, T, observer_gain=g, bandwidth=bw)
    r_max = lim.max_stable_ratio
    if g and not bw:
        assert r_max == pytest.approx(2.0 / g, rel=0.01)  # the observer's pole 1 - g r
    if bw and not g:  # the reference model is autonomous: the loop is the PD of gains kp + w^2, kd + 2 w
        stiff = discrete_stability_limit(1.0, 1.0, KP + bw * bw, KD + 2 * bw, T)
        assert r_max == pytest.approx(stiff.max_stable_ratio, rel=1e-9)
    for factor, grows in ((0.9, False), (1.1, True)):
        r = factor * r_max
        x = _run_sampled(r, g, bw=bw)
        assert (x[-1] > 10 * x[0]) == grows
        if grows:  # the growth per sample is the spectral radius
            rho = np.max(np.abs(np.linalg.eigvals(sampled_loop_matrix(r, KP, KD, T, g, bw))))
            assert (x[-1] / x[-101]) ** (1 / 100) == pytest.approx(rho, rel=1e-3)


def test_stability_limit_bad_input():
    with pytest.raises(ValueError, match="J_plant"):
        discrete_stability_limit(1.0, 0.0, KP, KD, T)
    with pytest.raises(ValueError, match="observer_gain"):
        discrete_stability_limit(1.0, 1.0, KP, KD, T, observer_gain=2.0)


# --- the controller that transfers -------------------------------------------------------------
def test_robust_controller_terms_are_eq_44(cp):
    ctrl = robust_controller(cp, reference=0.0, kp=KP, kd=KD)
    q, qd = np.array([0.3, -2.0, 1.5]), np.array([0.2, -0.1, 0.4])
    J, b = ctrl.model_terms(q, qd)
    pfl = CollocatedPFL(cp, reference=0.0, kp=KP, kd=KD)
    schur, bias, _ = pfl._blocks(q, qd, None)
    assert J == pytest.approx(float(schur), rel=1e-8)
    assert b == pytest.approx(float(bias), rel=1e-8, abs=1e-12)
    # first sample: no observer history, so it is the paper's law
    v = KP * (0.0 - q[0]) + KD * (0.0 - qd[0])
    assert ctrl(0.0, q, qd) == pytest.approx(J * v + b, rel=1e-12)
    assert ctrl(0.0, q, qd) == ctrl(0.0, q, qd)  # the same sample again: held
    with pytest.raises(ValueError, match="time went back"):
        ctrl(-1.0, q, qd)
    ctrl.reset()
    assert ctrl.n_calls == 0 and ctrl.disturbance == 0.0


def test_robust_controller_bad_options(cp):
    with pytest.raises(ValueError, match="unknown option"):
        robust_controller(cp, reference=0.0, kp=KP, kd=KD, gain=1.0)
    with pytest.raises(ValueError, match="control_period"):
        robust_controller(cp, reference=0.0, kp=KP, kd=KD, control_period=0.0)
    with pytest.raises(ValueError, match="observer_gain"):
        robust_controller(cp, reference=0.0, kp=KP, kd=KD, observer_gain=1.5)
    with pytest.raises(ValueError, match="inertia must be 'initial'"):
        robust_controller(cp, reference=0.0, kp=KP, kd=KD, inertia="model")
    with pytest.raises(ValueError, match="inertia"):
        robust_controller(cp, reference=0.0, kp=KP, kd=KD, inertia=-1.0)


@pytest.mark.parametrize("inertia", ["initial", None, 2e-3])
def test_robust_controller_nominal_inertia(cp, inertia):
    # the observer off, two samples at two shapes: the applied J is the option's
    ctrl = robust_controller(cp, reference=0.0, kp=KP, kd=KD, observer_gain=0.0, inertia=inertia, bandwidth=0.0)
    qd = np.zeros(3)
    (q0, q1) = (Q_FIG5, np.array([0.2, 4.0, -3.0]))
    J0, _ = ctrl.model_terms(q0, qd)
    J1, b1 = ctrl.model_terms(q1, qd)
    assert abs(J1 - J0) > 0.1 * J0  # the shapes differ enough to tell
    ctrl(0.0, q0, qd)
    v = -KP * q1[0]
    expect = {"initial": J0, None: J1, 2e-3: 2e-3}[inertia]
    assert ctrl(1e-3, q1, qd) == pytest.approx(expect * v + b1, rel=1e-12)


def test_robust_controller_tracks_on_the_chain_where_the_paper_law_does_not(cp):
    # designed on CP without hub inertia, driving the chain with J_r = 0.01 (its base armature):
    # another inertia and other statics. Short run, step at 1 s, 1 kHz (the chain's step).
    ref = step_reference(amplitude=0.5, t_step=1.0)
    chain = Chain(Params(), n_links=11)
    chain.model.dof_armature[0] = 0.01
    q0 = Q_FIG5
    exact = chain.simulate(t_final=4.0, controller=ExactPFL(chain, reference=ref, kp=KP, kd=KD), q0=q0)
    ctrl = robust_controller(cp, reference=ref, kp=KP, kd=KD, control_period=chain.model.opt.timestep)
    robust = chain.simulate(t_final=4.0, controller=ctrl, q0=q0)
    paper = chain.simulate(t_final=4.0, controller=CollocatedPFL(cp, reference=ref, kp=KP, kd=KD), q0=q0)

    def err(tr):
        e = np.abs(ref(tr.t)[0] - tr.q[:, 0])
        return e[tr.t >= 2.0].max(), e[-1]

    e_exact, e_robust, e_paper = err(exact), err(robust), err(paper)
    assert e_robust[0] <= 1.5 * e_exact[0] + 1e-3
    assert e_robust[1] < 2e-3
    assert e_paper[0] > 10 * e_robust[0]  # the paper's law on the same plant


# --- the plan that transfers -------------------------------------------------------------------
@pytest.fixture(scope="module")
def chain11():
    return Chain(Params(), n_links=11)


def test_calibrated_fold_matches_the_chain_statics(chain11):
    fold = calibrate_fold(chain11, theta_from=1.95, theta_to=-2.3, dm=0.3, rate=0.05, t_settle=2.0)
    statics = chain11.blue_sky_angle(0.3)
    # the snap comes late by the ramp's delay of the jump (~ rate^(2/3)): within 0.1 rad at 0.05 rad/s
    assert fold.theta_fold < 0.0
    assert statics - 0.005 < fold.critical_angle < statics + 0.1


def test_calibrated_plan_holds_where_the_chain_rests_at_the_targets(cp, chain11):
    plan = plan_pick_and_place(cp, theta_rd1=1.7, theta_rd2=-2.2)
    cal = calibrated_plan(plan, chain11)
    assert cal.critical_loaded == pytest.approx(chain11.blue_sky_angle(0.3), rel=1e-12)
    assert abs(cal.theta_rd2) > cal.critical_loaded and np.sign(cal.theta_rd1) == np.sign(plan.theta_rd1)
    _, tip2 = plant_rest_state(chain11, cal.theta_rd2, 0.3)
    np.testing.assert_allclose(tip2, cal.place_point, atol=1e-12)
    # the chain's rest tip at the CP angle is farther from CP's place point than the re-planned one
    _, tip_cp = plant_rest_state(chain11, plan.theta_rd2, 0.3)
    d_cp = np.linalg.norm(tip_cp - plan.place_point)
    assert cal.place_offset < 0.5 * d_cp
    assert cal.t_fold == pytest.approx(plan.t_act + (cal.theta_rd1 - cal.theta_fold) / plan.rate, rel=1e-12)


def test_stability_limit_predicts_the_observer_on_the_chain(cp):
    # at J_r = 0 what one MuJoCo step drives is the one-step inertia (first link + h D of its
    # hinge), not the first link alone: at h = 0.5 ms it is below half CP's, so the dead-beat
    # observer (g = 1, edge r < 2) must diverge and g = 0.5 (edge r < 4) must hold
    from rsip.errors import SimulationError

    h = 5e-4
    chain = Chain(Params(), n_links=11, timestep=h)
    J_model = effective_base_inertia(cp, Q_FIG5)
    J_step = effective_base_inertia(chain, Q_FIG5, discrete_time=True)
    ref = step_reference(amplitude=0.5, t_step=0.2)
    for g in (1.0, 0.5):
        ctrl = robust_controller(cp, reference=ref, kp=KP, kd=KD, control_period=h, observer_gain=g)
        lim = discrete_stability_limit(J_model, J_step, KP, KD, h, observer_gain=g, bandwidth=ctrl.bandwidth)
        if lim.stable:
            tr = chain.simulate(t_final=1.0, controller=ctrl, q0=Q_FIG5)
            assert np.all(np.isfinite(tr.q)) and abs(tr.q[-1, 0] - 0.5) < 0.2
        else:
            with pytest.raises(SimulationError):
                chain.simulate(t_final=1.0, controller=ctrl, q0=Q_FIG5)
    for bw in (0.0, 0.1 / h):
        assert not discrete_stability_limit(J_model, J_step, KP, KD, h, observer_gain=1.0, bandwidth=bw).stable
        assert discrete_stability_limit(J_model, J_step, KP, KD, h, observer_gain=0.5, bandwidth=bw).stable


def test_robust_controller_removes_the_static_error_on_a_perturbed_cp():
    # designed on CP with J_r = 0.01, driving CP with another stiffness and tip mass under the
    # driver's 1 kHz hold (the controller's control_period): the paper's law settles off the
    # reference by the static torque error / (kp J), the observer removes it
    import rsip

    model = CurvatureModel(Params(J_r=0.01))
    plant = CurvatureModel(Params(J_r=0.01, k=1.2, m=1.1))
    ref = step_reference(amplitude=0.3, t_step=0.5)
    x0 = np.r_[Q_FIG5, np.zeros(3)]
    final = {}
    for name, ctrl in (("paper", CollocatedPFL(model, reference=ref, kp=KP, kd=KD)),
                       ("robust", robust_controller(model, reference=ref, kp=KP, kd=KD))):
        tr = rsip.simulate(plant, t_final=5.0, x0=x0, controller=ctrl, control_period=T)
        final[name] = abs(tr.q[-1, 0] - 0.3)
    assert final["robust"] < 1e-3
    assert final["paper"] > 10 * final["robust"]
