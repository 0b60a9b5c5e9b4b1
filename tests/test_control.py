"""Collocated PFL (paper Section IV, eqs. 43-45): gains, exact linearisation, tracking error
dynamics, the step's snap and its gain threshold (Fig. 5b), singular ``M22`` and ``det M = 0``.

Horizons are short (the simulator costs ~1 s per simulated second); the full-length Fig. 5 runs
are reported by the issue's closing note, not repeated here.
"""

import math

import numpy as np
import pytest
from scipy import linalg

from rsip import CurvatureModel, simulate
from rsip.control import CollocatedPFL, linear_error, lqr_gains
from rsip.planning import detect_snaps, equilibrium_state
from rsip.planning.pick_place import _newton
from rsip.references import arctan_reference, constant_reference, step_reference

EXACT_REL = 1e-12  # thdd_r = v at a state: per unit of cond(M) (rounding is amplified by cond M)
TRACK_ABS = 1e-6  # rad, simulated tracking error against the linear error dynamics (rtol 1e-8)
ZD_REL = 2e-2  # zero dynamics against their linearisation for a 1e-3 rad perturbation
# Step (Fig. 5b) from rest on the theta_0 < 0 branch at theta_rd = 0, LQR Q = diag(q1, 1), R = 1.
# Bisection (40 s horizon) puts the snap threshold at q1* in (1.79, 1.80) (kp* in (1.338, 1.342),
# kd* ~ 1.918): q1 = 1.79 settles on its branch, q1 = 1.80 snaps 11.5 s after the step. Near q1* the rod
# lingers at the saddle and snaps late (q1 = 4: 5.9 s after the step, q1 = 100: 2.2 s), so the
# tests keep well away from it on both sides.
Q1_NO_SNAP = 1.0  # the default weights: no snap
Q1_SNAP = 100.0  # kp = 10, kd = sqrt(21) (the Fig. 5 scenarios' weights): snaps ~2.2 s after the step
T_STEP = 0.3
M22_SINGULAR_THETA0 = 8.98681910  # tip-mass CP: M22 singular at q_sip = [8.98682, 0]


@pytest.fixture(scope="module")
def cp():
    return CurvatureModel()


@pytest.fixture(scope="module")
def x0_a(cp):
    """Rest on the stable theta_0 < 0 equilibrium at theta_rd = 0."""
    return equilibrium_state(cp, 0.0, branch=-1)


def _sp_model():
    try:
        from rsip.models.sp import StrainModel
    except ImportError:
        return None
    return StrainModel()


# --- gains ---------------------------------------------------------------------------------
def test_lqr_closed_form():
    kp, kd = lqr_gains()
    assert kp == pytest.approx(1.0, rel=1e-12) and kd == pytest.approx(math.sqrt(3.0), rel=1e-12)
    for q1, q2, r in ((100.0, 1.0, 1.0), (2.0, 0.5, 3.0), (1.0, 0.0, 0.1)):
        kp, kd = lqr_gains([q1, q2], r)
        assert kp == pytest.approx(math.sqrt(q1 / r), rel=1e-10)
        assert kd == pytest.approx(math.sqrt(q2 / r + 2 * math.sqrt(q1 / r)), rel=1e-10)
    # a full Q: the gain solves the Riccati equation
    Q = np.array([[2.0, 0.3], [0.3, 1.0]])
    kp, kd = lqr_gains(Q, 0.5)
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    P = linalg.solve_continuous_are(A, B, Q, np.array([[0.5]]))
    np.testing.assert_allclose([kp, kd], (B.T @ P / 0.5)[0], rtol=1e-12)


def test_gain_options(cp):
    c = CollocatedPFL(cp, reference=step_reference())
    assert c.gains == pytest.approx((1.0, math.sqrt(3.0)), rel=1e-12)
    assert c.breakpoints == (15.0,)
    assert CollocatedPFL(cp, reference=step_reference(), kp=10.0, kd=4.58).gains == (10.0, 4.58)
    assert CollocatedPFL(cp, reference=0.5).reference(3.0) == (0.5, 0.0, 0.0)  # a number is a constant
    assert c.batched and c.wants_payload


@pytest.mark.parametrize("kw, match", [
    ({"kp": 1.0}, "both kp and kd"),
    ({"kp": 1.0, "kd": 1.0, "R": 2.0}, "not both"),
    ({"kp": -1.0, "kd": 1.0}, "kp"),
    ({"Q": [[1.0, 2.0], [0.0, 1.0]]}, "symmetric"),
    ({"Q": [0.0, 1.0]}, "Q\\[0, 0\\]"),
    ({"Q": [1.0, 1.0, 1.0]}, "Q must be"),
    ({"R": 0.0}, "R"),
    ({"torque_limit": 0.0}, "torque_limit"),
    ({"rcond_tol": 1e-3}, "must not exceed rcond_warn"),
])
def test_bad_arguments(cp, kw, match):
    with pytest.raises(ValueError, match=match):
        CollocatedPFL(cp, reference=step_reference(), **kw)
    with pytest.raises(ValueError, match="reference"):
        CollocatedPFL(cp, reference="step")


# --- the law -----------------------------------------------------------------------------------
@pytest.mark.parametrize("dm", [0.0, 0.3])
def test_linearisation_is_exact_at_random_states(cp, dm):
    """With plant == controller model, forward dynamics under eq. (44) give thdd_r = v (eq. 45)."""
    rng = np.random.default_rng(5)
    ctrl = CollocatedPFL(cp, reference=step_reference(0.8, 0.5), Q=[4.0, 1.0])
    q = np.column_stack([rng.uniform(-math.pi, math.pi, 40), rng.uniform(-7, 7, (40, 2))])
    qd = rng.normal(0.0, 2.0, (40, 3))
    tau = ctrl(1.0, q, qd, dm=dm)
    assert tau.shape == (40,)
    np.testing.assert_allclose(tau, [ctrl(1.0, q[i], qd[i], dm=dm) for i in range(40)], rtol=1e-10)
    qdd = cp.forward_dynamics(q, qd, tau, dm=dm)
    v = ctrl.outer_loop(1.0, q[:, 0], qd[:, 0])
    cond = np.linalg.cond(cp.regularized.mass_matrix(q, dm=dm))
    assert np.all(np.abs(qdd[:, 0] - v) < EXACT_REL * cond * (1.0 + np.abs(v)))
    assert ctrl.log.n_calls == 80 and ctrl.log.n_damped == 0


def test_torque_limit_is_reported(cp, x0_a):
    ctrl = CollocatedPFL(cp, reference=step_reference(1.5, 0.0), kp=100.0, kd=20.0, torque_limit=2.0)
    tau = ctrl(0.1, x0_a[:3], x0_a[3:])
    assert tau == 2.0
    assert ctrl.log.n_saturated == 1 and ctrl.log.summary()["saturated_intervals"] == [(0.1, 0.1)]


# --- closed loop -------------------------------------------------------------------------------
def _step_run(model, x0, q1, t_final):
    ctrl = CollocatedPFL(model, reference=step_reference(math.pi / 2, T_STEP), Q=[q1, 1.0])
    traj = simulate(model, t_final=t_final, x0=x0, controller=ctrl)
    return ctrl, traj


def _check_tracking(ctrl, traj):
    e = ctrl.tracking_error(traj)
    before = traj.t < T_STEP
    assert np.abs(e[before]).max() < TRACK_ABS
    after = traj.t >= T_STEP
    pred = linear_error(traj.t[after] - T_STEP, math.pi / 2, 0.0, *ctrl.gains)
    assert np.abs(e[after] - pred).max() < TRACK_ABS


@pytest.fixture(scope="module")
def cp_step_default(cp, x0_a):
    return _step_run(cp, x0_a, Q1_NO_SNAP, 4.0)


def test_tracking_follows_linear_error_dynamics_cp(cp_step_default):
    """Default LQR gains (kp = 1, kd = sqrt 3): e'' + kd e' + kp e = 0 after the step; no snap."""
    ctrl, traj = cp_step_default
    _check_tracking(ctrl, traj)
    assert detect_snaps(traj) == []
    assert np.all(traj.q[:, 1] < 0.0)  # stays on its branch
    assert ctrl.log.n_damped == 0


def test_tracking_follows_linear_error_dynamics_sp_with_cp_controller(cp, x0_a, cp_step_default):
    """SP plant (eq. 25) with its own controller and with the CP controller (model mismatch;
    CP and SP are the same robot at L = 1, eq. 42): same error dynamics, same states as CP."""
    sp = _sp_model()
    if sp is None:
        pytest.skip("rsip.models.sp (StrainModel) is not available in this checkout")
    ctrl, traj = _step_run(sp, x0_a, Q1_NO_SNAP, 1.0)
    _check_tracking(ctrl, traj)
    cross = CollocatedPFL(cp, reference=step_reference(math.pi / 2, T_STEP), Q=[Q1_NO_SNAP, 1.0])
    traj_x = simulate(sp, t_final=1.0, x0=x0_a, controller=cross)
    _check_tracking(cross, traj_x)
    assert np.abs(traj_x.q - traj.q).max() < 1e-6
    traj_cp = cp_step_default[1]
    n = len(traj.t)
    np.testing.assert_allclose(traj.t, traj_cp.t[:n], atol=1e-12)
    assert np.abs(traj.q - traj_cp.q[:n]).max() < 1e-6


def test_step_snaps_above_threshold_and_runs_through_det_m_zero(cp, x0_a):
    """Fig. 5(b): the step snaps to the theta_0 > 0 branch; on the way the state crosses the
    tip-mass model's det M = 0 surface several times and the closed loop runs straight through.
    M = B^T diag(m, m, m D^2 / 12) B with B = [J_tip; d alpha(1) / dq], so det M = 0 where det B
    changes sign."""
    ctrl, traj = _step_run(cp, x0_a, Q1_SNAP, 4.5)  # snap at ~2.5 s, ringing through det M = 0
    assert traj.t[-1] == pytest.approx(4.5)
    _check_tracking(ctrl, traj)
    snaps = detect_snaps(traj)
    assert len(snaps) == 1
    ev = snaps[0]
    assert (ev.branch_before, ev.branch_after) == (-1, 1)
    assert T_STEP < ev.time < T_STEP + 3.0
    assert ev.peak_tip_speed > 2.0 and ev.released_energy > 1.0
    B = np.concatenate([cp.tip_jacobian(traj.q), np.tile([[1.0, 1.0, 0.5]], (len(traj.t), 1, 1))], axis=1)
    det = np.linalg.det(B)
    crossings = np.count_nonzero(np.sign(det[1:]) != np.sign(det[:-1]))
    assert crossings >= 2
    assert ctrl.log.n_damped == 0 and np.all(np.isfinite(traj.tau))


def test_arctan_sweeps_without_a_snap(cp):
    """Fig. 5(a): the smooth arctan(t - 15) keeps the rod on the branch it starts on; here the
    fastest part, t in [13, 18.5] (theta_rd from -1.11 to 1.29 rad, up to 1 rad/s), with the Fig. 5
    weights that make the step snap."""
    ref = arctan_reference()
    x0 = equilibrium_state(cp, ref(13.0)[0], branch=-1)
    ctrl = CollocatedPFL(cp, reference=ref, Q=[Q1_SNAP, 1.0])
    traj = simulate(cp, t0=13.0, t_final=18.5, x0=x0, controller=ctrl, dt_out=0.02)
    assert detect_snaps(traj) == []
    assert np.all(traj.q[:, 1] < -1.0)  # theta_0 stays on the negative branch
    e = ctrl.tracking_error(traj)
    pred = linear_error(traj.t - 13.0, e[0], ref(13.0)[1], *ctrl.gains)
    assert np.abs(e - pred).max() < TRACK_ABS


def test_zero_dynamics_converge_to_the_analysis_equilibrium(cp):
    """Held theta_rd: the passive coordinates follow the linearised zero dynamics (eq. 46) about
    the equilibrium rsip.analysis predicts, and decay towards it. The simulated (regularized)
    robot's equilibrium is the analysis' one moved by the light rod's gravity (< 1e-2 rad)."""
    x_eq = equilibrium_state(cp, 1.0, branch=-1)
    q = _newton(cp.regularized, x_eq[:3], 0.0)
    assert np.abs(q - x_eq[:3]).max() < 1e-2
    dx = np.r_[0.0, 1e-3, -1e-3]
    ctrl = CollocatedPFL(cp, reference=constant_reference(1.0))
    traj = simulate(cp, t_final=6.0, x0=np.r_[q + dx, np.zeros(3)], controller=ctrl, dt_out=0.05)
    assert np.abs(traj.q[:, 0] - 1.0).max() < 1e-10  # theta_r held exactly
    dyn = cp.regularized
    M22 = dyn.mass_matrix(q)[1:, 1:]
    H22 = dyn.potential_hessian(q)[1:, 1:]
    D22 = dyn.damping_matrix()[1:, 1:]
    A = np.block([[np.zeros((2, 2)), np.eye(2)],
                  [-np.linalg.solve(M22, H22), -np.linalg.solve(M22, D22)]])
    assert np.linalg.eigvals(A).real.max() < -0.1
    z0 = np.r_[dx[1:], 0.0, 0.0]
    pred = np.array([(linalg.expm(A * t) @ z0)[:2] for t in traj.t])
    sim = traj.q[:, 1:] - q[1:]
    assert np.abs(sim - pred).max() < ZD_REL * np.abs(dx).max()
    assert np.linalg.norm(sim[-1]) < 0.5 * np.linalg.norm(dx[1:])


def test_singular_m22_gives_a_finite_torque_and_an_event(cp):
    ctrl = CollocatedPFL(cp, reference=constant_reference(0.0), use_regularized=False)
    q_s = np.array([0.0, M22_SINGULAR_THETA0, 0.0])
    assert ctrl.rcond(q_s) < 1e-12
    tau = ctrl(0.0, q_s, np.array([0.0, 1.0, 0.0]))
    assert np.isfinite(tau)
    assert ctrl.log.n_damped == 1 and ctrl.log.summary()["damped_intervals"] == [(0.0, 0.0)]


@pytest.mark.parametrize("use_regularized", [True, False])
def test_m22_singular_configuration_on_the_path(cp, use_regularized):
    """Through q_sip = [8.987, 0], where the tip-mass M22 is singular: the run completes, torques
    stay finite, and the controller reports the near-singular passage (the regularized model's
    M22 there has rcond ~ 1e-5; the tip-mass model's own goes to 0)."""
    ctrl = CollocatedPFL(cp, reference=constant_reference(0.0), use_regularized=use_regularized)
    q_s = np.array([0.0, M22_SINGULAR_THETA0, 0.0])
    x0 = np.r_[q_s - [0.0, 0.02, 0.0], 0.0, 2.0, 0.0]  # moving through it at 2 rad/s
    traj = simulate(cp, t_final=0.03, x0=x0, controller=ctrl, dt_out=0.002)
    assert traj.t[-1] == pytest.approx(0.03)
    assert np.all(np.isfinite(traj.tau))
    log = ctrl.log.summary()
    assert log["n_near_singular"] > 0
    assert log["min_rcond"] < (1e-4 if use_regularized else 1e-6)
    intervals = log["near_singular_intervals"]
    assert intervals[0][0] <= 0.01 <= intervals[-1][1]
    assert ctrl.conditioning(traj).min() < 1e-4


# --- the controller protocol and the compiled forms ------------------------------------------------
def test_compiled_backend_asks_for_compiled_forms(cp):
    """Only objects that offer a compiled form run compiled; a subclass that changes the law
    (controller, reference or payload) falls back to the reference backend under ``auto``."""
    from rsip.control import Controller, SigmoidPayload
    from rsip.errors import UnsupportedModel
    from rsip.references import ConstantReference

    kw = dict(t_final=0.02, x0=np.array([0.1, 0, 0, 0, 0, 0]), dt_out=0.01)

    class Wrapped(CollocatedPFL):  # a new __call__: the compiled law may no longer be its law
        def __call__(self, t, q, qd, *, dm=None):
            return super().__call__(t, q, qd, dm=dm)

    class Shifted(ConstantReference):
        def __call__(self, t):
            th, thd, thdd = super().__call__(t)
            return th + 0.1, thd, thdd

    class Late(SigmoidPayload):
        def __call__(self, t):
            return super().__call__(np.asarray(t) - 1.0)

    assert simulate(cp, controller=CollocatedPFL(cp, reference=0.1), **kw).meta["backend"] == "compiled"
    for ctrl, pay in [(Wrapped(cp, reference=0.1), None), (CollocatedPFL(cp, reference=Shifted(0.0)), None),
                      (CollocatedPFL(cp, reference=0.1), Late(m_obj=0.1, a=4.0, t_act=0.0)),
                      (lambda t, q, qd: 0.0, None)]:
        assert simulate(cp, controller=ctrl, payload=pay, **kw).meta["backend"] == "scipy"  # auto's fallback
        with pytest.raises(ValueError, match="backend='compiled'"):
            simulate(cp, controller=ctrl, payload=pay, backend="compiled", **kw)
    with pytest.raises(UnsupportedModel, match="no compiled form"):
        Controller().compiled_form(cp)
    assert Controller.wants_payload is False and Controller.batched is False and Controller.breakpoints == ()
    assert isinstance(CollocatedPFL(cp, reference=0.1), Controller)


def test_compiled_and_reference_logs_agree_on_what_they_met(cp):
    """The compiled law's log reaches the controller through ControllerLog.merge."""
    kw = dict(t_final=0.2, x0=np.array([0.1, 0, 0, 0, 0, 0]), dt_out=0.05)
    logs = {}
    for be in ("compiled", "reference"):
        ctrl = CollocatedPFL(cp, reference=0.5, torque_limit=0.01)
        simulate(cp, controller=ctrl, backend=be, **kw)
        logs[be] = ctrl.log
    c, r = logs["compiled"], logs["reference"]
    assert c.n_calls > 0 and c.n_saturated > 0 and r.n_saturated > 0
    assert min(c.saturated_times) == pytest.approx(min(r.saturated_times), abs=5e-3)  # the limit is met ~0.147 s
    assert c.min_rcond == pytest.approx(r.min_rcond, rel=1e-9) and c.n_near_singular > 0


def test_controller_log_merge_keeps_order_cap_and_minimum():
    from rsip.control import ControllerLog

    log = ControllerLog()
    log.merge(n_calls=3, n_saturated=2, saturated_times=[0.1, 0.1, 0.2], min_rcond=0.5, t_min_rcond=0.3)
    log.merge(n_calls=1, min_rcond=0.7, t_min_rcond=0.9, damped_times=np.array([1.0]))
    assert log.n_calls == 4 and log.n_saturated == 2 and log.saturated_times == [0.1, 0.2]
    assert (log.min_rcond, log.t_min_rcond) == (0.5, 0.3) and log.damped_times == [1.0]
