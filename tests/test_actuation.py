"""Realistic actuation on the analytic plants: the hub inertia ``Params.J_r``,
the motor limit ``Params.tau_max`` and the zero-order hold ``simulate(..., control_period=)``.

Physics first: the energy balance with the hub's kinetic energy, CP = SP with the same hub, the
sampled closed loop against its exact discrete recurrence (matrix exponential of the linearised
plant), the saturated torque the plant applies, and the defaults unchanged.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import linalg

from rsip.control import CollocatedPFL
from rsip.control.pfl import linear_error
from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel, cp_sp_scaling, sp_from_cp
from rsip.params import Params
from rsip.references import step_reference
from rsip.sim import simulate

ENERGY_BALANCE_REL = 1e-6  # as tests/test_contract.py: E - E0 = W_in - W_diss at rtol 1e-7, atol 1e-9
REL_CP = 1e-9  # SP vs CP matrices (tests/test_sp.py)
TIP_TRAJ = 1e-6  # SP vs CP tip over an open-loop run [m] (tests/test_sp.py)
ZOH_REL = 1e-3  # sampled states against the linear recurrence, relative to the amplitude (1e-4 rad)
BACKENDS = ("reference", "compiled")
J_R = 0.05  # kg m^2: a geared hub, comparable to the rod's own base inertia


@pytest.fixture
def rng():
    return np.random.default_rng(14)


def _torque(t, q, qd):
    """State-independent, so that the input work is not zero."""
    return 0.3 * math.sin(7.0 * t)


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


# --- the hub inertia in the model --------------------------------------------------------------
@pytest.mark.parametrize("cls", [CurvatureModel, StrainModel])
def test_hub_inertia_adds_to_the_base_entry_of_M_only(cls, rng):
    q = rng.uniform(-1.0, 1.0, (7, 3))
    qd = rng.uniform(-1.0, 1.0, (7, 3))
    a, b = cls(Params()), cls(Params(J_r=J_R))
    dM = b.mass_matrix(q) - a.mass_matrix(q)
    expect = np.zeros((3, 3))
    expect[0, 0] = J_R
    np.testing.assert_allclose(dM, np.broadcast_to(expect, dM.shape), rtol=0, atol=1e-14)
    np.testing.assert_allclose(b.regularized.mass_matrix(q) - a.regularized.mass_matrix(q), dM, atol=1e-14)
    # everything else is the hub-free robot's
    np.testing.assert_array_equal(b.coriolis_matrix(q, qd), a.coriolis_matrix(q, qd))
    np.testing.assert_array_equal(b.gravity(q), a.gravity(q))
    np.testing.assert_allclose(b.kinetic_energy(q, qd) - a.kinetic_energy(q, qd), 0.5 * J_R * qd[:, 0] ** 2,
                               rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("cls", [CurvatureModel, StrainModel])
@pytest.mark.parametrize("n", [1, 100])  # one state; a batch (the CP blocked kernel's size class)
def test_compiled_forward_dynamics_has_the_hub(cls, n, rng):
    m = cls(Params(J_r=J_R))
    q = rng.uniform(-0.6, 0.6, (n, 3))
    qd = rng.uniform(-0.6, 0.6, (n, 3))
    tau = rng.uniform(-1.0, 1.0, n)
    if n == 1:
        q, qd, tau = q[0], qd[0], float(tau[0])
    ref = m.forward_dynamics(q, qd, tau, backend="numpy")
    np.testing.assert_allclose(m.forward_dynamics(q, qd, tau, backend="compiled"), ref, rtol=1e-9, atol=1e-10)
    # and the numpy answer is M(J_r) qdd = f of the hub-free terms
    dyn = cls(Params()).regularized
    M, c, G = dyn.dynamics_terms(q, qd)
    M = np.array(M)
    M[..., 0, 0] += J_R
    f = dyn.generalized_force(q, qd, tau) - c - G
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", M, ref), f, rtol=1e-10, atol=1e-12)


# --- (a) energy balance with the hub -----------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("loop", ["pfl", "held"])
def test_energy_balance_with_hub_inertia(backend, loop):
    """``E - E0 = W_in - W_diss`` with ``E`` including ``J_r thd_r^2 / 2``, on a damped, forced run:
    the paper's controller (continuous), or an open-loop torque under a 10 ms hold."""
    model = CurvatureModel(Params(J_r=J_R))
    rng = np.random.default_rng(5)
    x0 = np.concatenate([rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.5, 0.5, 3)])
    if loop == "pfl":
        kw = {"controller": CollocatedPFL(model, reference=step_reference(t_step=0.3), kp=10.0, kd=math.sqrt(21.0))}
    else:
        kw = {"controller": _torque, "control_period": 0.01}
    tr = simulate(model, t_final=1.0, x0=x0, backend=backend, dt_out=0.02, **kw)
    assert tr.meta["backend"] == backend
    bare = CurvatureModel(Params()).regularized
    kin = bare.kinetic_energy(tr.q, tr.qd) + 0.5 * J_R * tr.qd[:, 0] ** 2
    np.testing.assert_allclose(tr.kinetic, kin, rtol=1e-9, atol=1e-12)
    dE = tr.energy - tr.energy[0]
    balance = tr.work_in - tr.dissipated
    scale = np.max(np.abs(dE)) + tr.dissipated[-1] + np.max(np.abs(tr.work_in))
    assert tr.dissipated[-1] > 1e-3 and np.max(np.abs(tr.work_in)) > 1e-3
    assert np.max(0.5 * J_R * tr.qd[:, 0] ** 2) > 1e-3 * scale  # the hub's share is not negligible
    np.testing.assert_allclose(dE, balance, rtol=0, atol=ENERGY_BALANCE_REL * scale)


def test_energy_balance_with_hub_inertia_on_sp():
    model = StrainModel(Params(J_r=J_R))
    x0 = np.array([0.3, 0.8, -0.6, 0.4, 0.0, 0.5])
    tr = simulate(model, t_final=1.0, x0=x0, controller=_torque, backend="compiled", dt_out=0.02,
                  control_period=0.01)
    dE = tr.energy - tr.energy[0]
    scale = np.max(np.abs(dE)) + tr.dissipated[-1] + np.max(np.abs(tr.work_in))
    np.testing.assert_allclose(dE, tr.work_in - tr.dissipated, rtol=0, atol=ENERGY_BALANCE_REL * scale)


# --- (b) CP = SP with the same hub ------------------------------------------------------------
def test_cp_equals_sp_with_hub_inertia(rng):
    p = Params(J_r=J_R, L=1.3)
    cp, sp = CurvatureModel(p), StrainModel(p)
    T = cp_sp_scaling(p.L, p.n)
    th = rng.uniform(-2.0, 2.0, (20, 3))
    q = sp_from_cp(th, p.L)
    assert _rel(sp.mass_matrix(q), T.T @ cp.mass_matrix(th) @ T) < REL_CP
    assert _rel(sp.regularized.mass_matrix(q), T.T @ cp.regularized.mass_matrix(th) @ T) < REL_CP


@pytest.mark.parametrize("backend", BACKENDS)
def test_cp_and_sp_trajectories_agree_with_hub_inertia(backend):
    """A 3 s forced run of the tip-mass robot with a hub: CP and SP tips agree to TIP_TRAJ, while
    the hub moves them by far more than that."""
    p = Params(J_r=J_R)
    cp, sp = CurvatureModel(p), StrainModel(p)
    x0 = np.array([0.3, 1.0, -0.5, 0.0, 0.5, 0.0])
    x0_sp = np.concatenate([sp_from_cp(x0[:3], p.L), sp_from_cp(x0[3:], p.L)])
    t_final = 3.0 if backend == "compiled" else 1.0
    kw = {"controller": _torque, "control_period": 0.01, "backend": backend}
    tc = simulate(cp, t_final=t_final, x0=x0, **kw)
    ts = simulate(sp, t_final=t_final, x0=x0_sp, **kw)
    np.testing.assert_array_equal(tc.t, ts.t)
    assert np.max(np.abs(tc.tip - ts.tip)) < TIP_TRAJ
    bare = simulate(CurvatureModel(Params()), t_final=t_final, x0=x0, **kw)
    assert np.max(np.abs(bare.tip - tc.tip)) > 1e3 * TIP_TRAJ


def test_compiled_pfl_uses_the_controller_models_hub():
    """The exact collocated PFL (eq. 44) of a model with J_r on a plant with the same J_r: the base
    error follows ``e'' + kd e' + kp e = 0``. The controller's model is CP and the plant SP, so the
    compiled law evaluates its own model's terms (with the hub); without the hub it does not track."""
    p = Params(J_r=J_R)
    sp = StrainModel(p)
    x0_cp = np.array([0.2, 0.5, -0.3, 0.0, 0.0, 0.0])
    x0 = np.concatenate([sp_from_cp(x0_cp[:3], p.L), sp_from_cp(x0_cp[3:], p.L)])
    kp, kd = 10.0, math.sqrt(21.0)
    errs = {}
    for J in (J_R, 0.0):
        ctrl = CollocatedPFL(CurvatureModel(Params(J_r=J)), reference=0.0, kp=kp, kd=kd)
        tr = simulate(sp, t_final=2.0, x0=x0, controller=ctrl, backend="compiled")
        ideal = linear_error(tr.t, x0[0], 0.0, kp, kd)
        errs[J] = np.max(np.abs(tr.q[:, 0] - ideal))
    assert errs[J_R] < 1e-5
    assert errs[0.0] > 100 * errs[J_R]


# --- (c) the zero-order hold against its discrete recurrence ------------------------------------
def _linear_zoh(model, T):
    """``Ad, Bd`` of the plant linearised at rest, ``x_{k+1} = Ad x_k + Bd tau_k`` exactly for
    a constant ``tau`` over ``[t_k, t_k + T]`` (zero gravity: the linearisation is ``M0 qdd + D qd
    + K q = e_0 tau``). The augmented exponential ``expm([[A, B], [0, 0]] T)`` gives both."""
    nq = model.nq
    dyn = model.regularized
    M0 = dyn.mass_matrix(np.zeros(nq))
    Mi = np.linalg.inv(M0)
    A = np.zeros((2 * nq, 2 * nq))
    A[:nq, nq:] = np.eye(nq)
    A[nq:, :nq] = -Mi @ dyn.stiffness_matrix()
    A[nq:, nq:] = -Mi @ dyn.damping_matrix()
    B = np.zeros(2 * nq)
    B[nq:] = Mi[:, 0]
    aug = np.zeros((2 * nq + 1, 2 * nq + 1))
    aug[: 2 * nq, : 2 * nq] = A
    aug[: 2 * nq, -1] = B
    E = linalg.expm(aug * T)
    return E[: 2 * nq, : 2 * nq], E[: 2 * nq, -1]


class _SampledFeedback:
    """A sampled state feedback with internal state (the number and times of its calls)."""

    def __init__(self, gain, period=None):
        self.gain = np.asarray(gain, dtype=float)
        self.calls = []
        self.resets = 0
        if period is not None:
            self.control_period = period

    def reset(self):
        self.resets += 1
        self.calls = []

    def __call__(self, t, q, qd):
        self.calls.append(t)
        return float(-self.gain @ np.concatenate([q, qd]))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("how", ["argument", "attribute"])
def test_zero_order_hold_matches_the_discrete_recurrence(backend, how):
    """CP at zero gravity, small amplitude (1e-4 rad), with a hub: the sampled states of the held
    closed loop follow ``x_{k+1} = (Ad - Bd K) x_k`` of the exact discretisation; the continuous
    loop (no hold) does not, at this period."""
    model = CurvatureModel(Params(g=0.0, rho=0.5, J_r=0.02))
    T, n = 0.05, 30
    gain = np.array([3.0, 0.5, 0.2, 1.0, 0.0, 0.0])
    x0 = 1e-4 * np.array([1.0, -0.5, 0.8, 0.0, 0.3, 0.0])
    Ad, Bd = _linear_zoh(model, T)
    xs = [x0]
    for _ in range(n):
        xs.append(Ad @ xs[-1] - Bd * (gain @ xs[-1]))
    xs = np.array(xs)
    ctrl = _SampledFeedback(gain, period=T if how == "attribute" else None)
    kw = {"control_period": T} if how == "argument" else {}
    tr = simulate(model, t_final=n * T, x0=x0, controller=ctrl, backend=backend, dt_out=T / 5, rtol=1e-9,
                  atol=1e-13, **kw)
    assert tr.meta["backend"] == backend and tr.meta["control_period"] == T
    idx = np.arange(0, len(tr.t), 5)
    np.testing.assert_allclose(tr.t[idx], T * np.arange(n + 1), atol=1e-12)
    x = np.concatenate([tr.q, tr.qd], axis=1)[idx]
    amp = np.max(np.abs(xs))
    assert np.max(np.abs(x - xs)) < ZOH_REL * amp
    # one call per sample, in order, at t_k; reset once at the start
    assert ctrl.resets == 1
    np.testing.assert_allclose(ctrl.calls, T * np.arange(n), atol=1e-12)
    # the held torque: piecewise constant, the controller's value at the sample, right-continuous
    u = -(xs[:-1] @ gain)
    held = tr.tau[:-1, 0].reshape(n, 5)
    np.testing.assert_array_equal(held, np.repeat(held[:, :1], 5, axis=1))
    np.testing.assert_allclose(held[:, 0], u, rtol=ZOH_REL, atol=ZOH_REL * np.max(np.abs(u)))
    # the same feedback in continuous time is a different loop at this period
    cont = simulate(model, t_final=n * T, x0=x0, controller=lambda t, q, qd: float(-gain @ np.concatenate([q, qd])),
                    dt_out=T / 5, rtol=1e-9, atol=1e-13)
    xc = np.concatenate([cont.q, cont.qd], axis=1)[idx]
    assert np.max(np.abs(xc - xs)) > 20 * ZOH_REL * amp


def test_compiled_sampled_pfl_matches_the_reference_backend():
    """The paper's controller under a 10 ms hold: the compiled sampled loop (in compiled code)
    against the reference backend (Python controller, scipy segments)."""
    model = CurvatureModel(Params(J_r=0.01))
    x0 = np.array([0.0, 0.4, -0.2, 0.0, 0.0, 0.0])
    runs = {}
    for backend in BACKENDS:
        ctrl = CollocatedPFL(model, reference=step_reference(t_step=0.05), kp=10.0, kd=math.sqrt(21.0))
        runs[backend] = (simulate(model, t_final=0.6, x0=x0, controller=ctrl, backend=backend,
                                  control_period=0.01), ctrl)
    (a, ca), (b, cb) = runs["reference"], runs["compiled"]
    assert b.meta["backend"] == "compiled" and b.meta["samples"] == a.meta["samples"] == 60
    assert np.max(np.abs(a.tip - b.tip)) < 1e-6
    np.testing.assert_allclose(a.tau, b.tau, rtol=1e-5, atol=1e-6)
    assert cb.log.n_calls == 60  # the compiled law ran once per sample
    # piecewise constant between samples
    k = np.floor(b.t[:-1] / 0.01 + 1e-9).astype(int)
    for j in np.unique(k):
        assert np.ptp(b.tau[:-1, 0][k == j]) == 0.0


# --- (d) saturation by the plant -------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_saturation_by_the_plant(backend):
    """``|tau| <= tau_max`` in the record, active, the energy balance holds with the applied torque,
    and the run differs from the unsaturated one."""
    x0 = np.array([0.0, 0.4, -0.2, 0.0, 0.0, 0.0])
    out = {}
    for lim in (0.3, math.inf):
        model = CurvatureModel(Params(tau_max=lim))
        ctrl = CollocatedPFL(model, reference=step_reference(t_step=0.05), kp=10.0, kd=math.sqrt(21.0))
        out[lim] = simulate(model, t_final=0.5, x0=x0, controller=ctrl, backend=backend)
    sat, free = out[0.3], out[math.inf]
    assert np.max(np.abs(free.tau)) > 1.0
    assert np.max(np.abs(sat.tau)) == pytest.approx(0.3, abs=0.0)
    assert np.max(np.abs(sat.q[:, 0] - free.q[:, 0])) > 1e-2
    dE = sat.energy - sat.energy[0]
    scale = np.max(np.abs(dE)) + sat.dissipated[-1] + np.max(np.abs(sat.work_in))
    np.testing.assert_allclose(dE, sat.work_in - sat.dissipated, rtol=0, atol=ENERGY_BALANCE_REL * scale)


@pytest.mark.parametrize(("backend", "period"), [("reference", None), ("auto", None), ("reference", 0.05),
                                               ("compiled", 0.05)])
def test_saturated_command_equals_the_limit_applied(backend, period):
    """A command of 2 N m on a 0.3 N m motor is the same run as a command of 0.3 N m (a Python
    controller: ``auto`` runs it under scipy around the compiled forward dynamics)."""
    model = CurvatureModel(Params(tau_max=0.3))
    x0 = np.array([0.1, 0.3, 0.0, 0.0, 0.0, 0.0])
    a = simulate(model, t_final=0.5, x0=x0, controller=lambda t, q, qd: 2.0, backend=backend, control_period=period)
    b = simulate(model, t_final=0.5, x0=x0, controller=lambda t, q, qd: 0.3, backend=backend, control_period=period)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau, np.full_like(a.tau, 0.3))


# --- (e) defaults unchanged --------------------------------------------------------------------
def _ideal_actuator_run(model, ctrl, x0, t_final, t_out):
    """The closed loop integrated here with scipy, from the plant's terms: ``M qdd = e_0 u(t, q, qd)
    - C qd - G - K q - D qd`` with the controller's own output ``u`` applied as it is, at every
    integrator evaluation (no clip, no hold, no hub term added), piecewise between the
    controller's breakpoints; states at ``t_out``, ``(len(t_out), 2 nq)``."""
    from scipy.integrate import solve_ivp

    dyn = model.regularized
    nq = dyn.nq
    K, D = dyn.stiffness_matrix(), dyn.damping_matrix()
    e0 = np.eye(nq)[0]

    def f(t, x):
        q, qd = x[:nq], x[nq:]
        rhs = e0 * float(ctrl(t, q, qd)) - dyn.coriolis_matrix(q, qd) @ qd - dyn.gravity(q) - K @ q - D @ qd
        return np.concatenate([qd, np.linalg.solve(dyn.mass_matrix(q), rhs)])

    stops = [0.0] + sorted(b for b in ctrl.breakpoints if 0.0 < b < t_final) + [t_final]
    out = np.empty((len(t_out), 2 * nq))
    x = np.asarray(x0, dtype=float)
    for a, b in itertools.pairwise(stops):
        sel = (t_out >= a) & ((t_out <= b) if b == t_final else (t_out < b))
        sol = solve_ivp(f, (a, b), x, method="LSODA", dense_output=True, rtol=1e-9, atol=1e-11)
        assert sol.success, sol.message
        out[sel] = sol.sol(t_out[sel]).T
        x = sol.y[:, -1]
    return out


def test_default_params_have_no_hub_inertia_and_no_motor_limit():
    """The base entry of the default tip-mass ``M`` at the straight rod is the tip section's own
    inertia about the base, ``m_t (L^2 + D^2 / 12)`` (eqs. 7-10 at ``q = 0``), nothing more."""
    p = Params()
    M00 = CurvatureModel(p).mass_matrix(np.zeros(3))[0, 0]
    assert M00 == pytest.approx((p.m + p.dm) * (p.L**2 + p.D**2 / 12.0), rel=1e-13, abs=0.0)
    assert p.J_r == 0.0 and p.tau_max == math.inf


@pytest.mark.parametrize("backend", BACKENDS)
def test_defaults_are_the_ideal_continuous_actuator(backend):
    """``Params()`` with no ``control_period`` is the plant driven by the controller's own torque in
    continuous time: the run equals an integration of the terms that applies that torque directly
    (the torques here reach 1.6 N m and vary fast, so a default motor limit below that or a hold
    would show)."""
    x0 = np.array([0.0, 0.4, -0.2, 0.0, 0.0, 0.0])
    model = CurvatureModel(Params())
    ctrl = CollocatedPFL(model, reference=step_reference(t_step=0.05), kp=10.0, kd=math.sqrt(21.0))
    a = simulate(model, t_final=0.3, x0=x0, controller=ctrl, backend=backend, dt_out=0.01)
    assert "control_period" not in a.meta
    assert np.max(np.abs(a.tau)) > 1.5
    fresh = CollocatedPFL(model, reference=ctrl.reference, kp=10.0, kd=math.sqrt(21.0))
    ref = _ideal_actuator_run(model, fresh, x0, 0.3, a.t)
    np.testing.assert_allclose(a.q, ref[:, :3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.qd, ref[:, 3:], rtol=0, atol=1e-5)
    # the recorded torque is the controller's output at the recorded states, unclipped
    u = np.array([float(fresh(t, q, qd)) for t, q, qd in zip(a.t, a.q, a.qd)])
    np.testing.assert_allclose(a.tau[:, 0], u, rtol=1e-6, atol=1e-9)


# --- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [0.0, -1e-3, math.nan, math.inf, "1e-3", True, 2.0])
def test_bad_control_period_is_named(value):
    with pytest.raises(ValueError, match="control_period"):
        simulate(CurvatureModel(Params()), t_final=1.0, control_period=value)


def test_bad_sampled_controller_period_is_named():
    ctrl = _SampledFeedback(np.zeros(6), period=-1.0)
    with pytest.raises(ValueError, match="control_period"):
        simulate(CurvatureModel(Params()), t_final=1.0, controller=ctrl)


@pytest.mark.parametrize("cls", [CurvatureModel, StrainModel])
def test_measurement_is_refused_on_the_analytic_plants(cls):
    with pytest.raises(ValueError, match="measurement"):
        simulate(cls(Params()), t_final=0.1, measurement=object())
