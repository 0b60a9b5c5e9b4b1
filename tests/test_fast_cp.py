"""The compiled path (rsip.fast) against its numpy/scipy oracles: CP kernel, forward dynamics,
the compiled Radau IIA integrator with the collocated PFL, failures and fallbacks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rsip import CurvatureModel, Params, SimulationError, simulate
from rsip.control import CollocatedPFL
from rsip.control.payload import SigmoidPayload
from rsip.errors import NumericalError
from rsip.fast import UnsupportedModel
from rsip.fast import cp as fcp
from rsip.fast import radau
from rsip.params import PAPER
from rsip.references import arctan_reference, ramp_reference, sine_reference, step_reference

KERNEL_REL = 1e-12

MODELS = {
    "tip": CurvatureModel(PAPER),
    "regularized": CurvatureModel(PAPER).regularized,
    "rod": CurvatureModel(Params(rho=0.3)),
    "rod_phi_L": CurvatureModel(Params(rho=0.2, L=0.6, phi=0.3, dm=0.1)),
    "cubic": CurvatureModel(Params(n=3, rho=0.1)),
    "coarse": CurvatureModel(PAPER, panels=3, per_panel=9).regularized,
}


def _terms(model, q, qd, dm):
    nq = model.nq
    M, c, G = np.empty((nq, nq)), np.empty(nq), np.empty(nq)
    fcp.terms(q, qd, dm, fcp.pack(model), M, c, G)
    return M, c, G


@pytest.mark.parametrize("name", list(MODELS))
def test_cp_kernel_matches_numpy(name):
    model = MODELS[name]
    rng = np.random.default_rng(3)
    states = [np.zeros((2, model.nq)), np.full((2, model.nq), 1e-9)]
    states += [rng.uniform(-r, r, (2, model.nq)) for r in (0.5, 3.0, 10.0)]
    for q, qd in states:
        for dm in (0.0, 0.3):
            M, c, G = _terms(model, q, qd, dm)
            M0, c0, G0 = model.dynamics_terms(q, qd, dm=dm)
            sc = np.abs(M0).max()
            np.testing.assert_allclose(M, M0, rtol=0, atol=KERNEL_REL * sc)
            np.testing.assert_allclose(c, c0, rtol=0, atol=KERNEL_REL * max(np.abs(c0).max(), sc * 1e-3))
            np.testing.assert_allclose(G, G0, rtol=0, atol=KERNEL_REL * np.abs(G0).max())
            U = fcp.gravity_potential(q, dm, fcp.pack(model))
            assert abs(U - model.gravity_potential(q, dm=dm)) <= KERNEL_REL * 10.0 * (1 + abs(U))


def test_cp_pack_refuses_the_closed_form_route():
    with pytest.raises(UnsupportedModel, match="quadrature"):
        fcp.pack(CurvatureModel(Params(rho=0.1), route="closed_form"))
    with pytest.raises(UnsupportedModel, match="CurvatureModel"):
        fcp.pack(object())


def test_compiled_forward_dynamics_matches_numpy_single_and_batched():
    model = CurvatureModel(Params(rho=0.05))
    rng = np.random.default_rng(0)
    q, qd = rng.uniform(-2, 2, (2, 3))
    a = model.forward_dynamics(q, qd, 0.3, dm=0.2, backend="compiled")
    b = model.forward_dynamics(q, qd, 0.3, dm=0.2, backend="numpy")
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
    Q, QD = rng.uniform(-3, 3, (2, 600, 3))  # above the parallel threshold
    T = rng.uniform(-1, 1, 600)
    a = model.forward_dynamics(Q, QD, T, dm=0.4, backend="compiled")
    b = model.forward_dynamics(Q, QD, T, dm=0.4, backend="numpy")
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())
    # a payload per state: each row as its own single-state call
    DM = rng.uniform(0, 0.5, 600)
    a = model.forward_dynamics(Q, QD, T, dm=DM, backend="compiled")
    for i in (0, 17, 599):
        b = model.forward_dynamics(Q[i], QD[i], T[i], dm=float(DM[i]), backend="numpy")
        np.testing.assert_allclose(a[i], b, rtol=1e-9, atol=1e-9 * np.abs(b).max())
    # broadcasting: one q against many qd
    a = model.forward_dynamics(Q[0], QD[:5], T[:5], backend="compiled")
    b = model.forward_dynamics(np.repeat(Q[:1], 5, axis=0), QD[:5], T[:5], backend="numpy")
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * np.abs(b).max())


def test_compiled_forward_dynamics_reports_a_singular_mass_matrix():
    tip_only = CurvatureModel(PAPER, regularization=0.0)  # M singular at q = 0
    with pytest.raises(NumericalError, match="singular"):
        tip_only.forward_dynamics(np.zeros(3), np.zeros(3), 0.0, backend="compiled")
    with pytest.raises(NumericalError, match="state 1 of the batch"):
        tip_only.forward_dynamics(np.array([[0.3, 0.5, 1.0], [0.0, 0.0, 0.0]]), np.zeros((2, 3)), 0.0,
                                  backend="compiled")
    with pytest.raises(ValueError, match="backend"):
        tip_only.forward_dynamics(np.zeros(3), np.zeros(3), 0.0, backend="fortran")
    with pytest.raises(ValueError, match="quadrature"):
        CurvatureModel(Params(rho=0.1), route="closed_form").forward_dynamics(
            np.zeros(3), np.zeros(3), 0.0, backend="compiled")


def test_radau_tableau_diagonalises_inverse_A():
    tab = radau.TABLEAU
    T, TI = tab[0:3], tab[3:6]
    gam, a, b = tab[6]
    Ai = np.linalg.inv(radau._A)
    np.testing.assert_allclose(TI @ Ai @ T, [[gam, 0, 0], [0, a, -b], [0, b, a]], atol=1e-12)
    assert gam == pytest.approx(3 + 3 ** (2 / 3) - 3 ** (1 / 3), rel=1e-14)  # Hairer-Wanner IV.8
    # collocation conditions of Radau IIA (order 5): A c^(k-1) = c^k / k, k = 1..3
    for k in (1, 2, 3):
        np.testing.assert_allclose(radau._A @ radau._C ** (k - 1), radau._C**k / k, atol=1e-15)


X0 = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("model", [CurvatureModel(PAPER), CurvatureModel(Params(rho=0.1, dm=0.2))],
                         ids=["tip_mass", "rod"])
def test_compiled_open_loop_matches_scipy_tight(model):
    kw = dict(t_final=1.5, x0=X0, dt_out=0.05, rtol=1e-9, atol=1e-11)
    a = simulate(model, backend="compiled", **kw)
    b = simulate(model, backend="reference", **kw)
    assert a.meta["engine"] == "compiled" and b.meta["engine"] == "scipy"
    np.testing.assert_allclose(a.t, b.t)
    np.testing.assert_allclose(a.q, b.q, atol=1e-7)
    np.testing.assert_allclose(a.qd, b.qd, atol=1e-6 * max(1.0, np.abs(b.qd).max()))
    np.testing.assert_allclose(a.tip, b.tip, atol=1e-8)
    for k in ("kinetic", "potential", "work_in", "dissipated"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), atol=1e-7)


def test_compiled_error_decreases_with_tolerance():
    """Global error against a tight scipy run falls with rtol (the error control works)."""
    model = CurvatureModel(Params(rho=0.1))
    # 0.5 s: the reference backend integrates the NumPy terms (~15x slower per step than before)
    ref = simulate(model, t_final=0.5, x0=X0, dt_out=0.25, rtol=1e-11, atol=1e-13, backend="reference")
    errs = []
    for rtol in (1e-5, 1e-7, 1e-9):
        tr = simulate(model, t_final=0.5, x0=X0, dt_out=0.25, rtol=rtol, atol=rtol * 1e-2, backend="compiled")
        errs.append(np.abs(tr.q - ref.q).max())
    assert errs[0] > 10 * errs[1] > 100 * errs[2] and errs[2] < 1e-7, errs


def test_compiled_energy_balance_and_dense_output():
    model = CurvatureModel(Params(rho=0.05))
    ctrl = CollocatedPFL(model, reference=sine_reference(amplitude=0.5, frequency=0.5))
    tr = simulate(model, t_final=4.0, x0=X0, controller=ctrl, dt_out=0.01, rtol=1e-9, atol=1e-11,
                  backend="compiled")
    bal = (tr.energy - tr.energy[0]) - (tr.work_in - tr.dissipated)
    assert np.abs(bal).max() < 1e-6 * max(1.0, np.abs(tr.work_in).max())
    coarse = simulate(model, t_final=4.0, x0=X0, controller=CollocatedPFL(model, reference=ctrl.reference),
                      dt_out=0.25, rtol=1e-9, atol=1e-11, backend="compiled")
    np.testing.assert_allclose(coarse.q, tr.q[::25], atol=1e-7)  # dense output at other steps


@pytest.mark.parametrize("ref", [step_reference(1.0, 0.5), arctan_reference(t_shift=1.0, rate=3.0),
                                 ramp_reference(0.0, 0.8, t_start=0.3, rate=1.0),
                                 step_reference(1.0, 0.5, smooth=0.4)],
                         ids=["step", "arctan", "ramp", "smooth_step"])
def test_compiled_pfl_matches_scipy(ref):
    model = CurvatureModel(PAPER) if ref.__class__.__name__ == "StepReference" else CurvatureModel(Params(rho=0.1))
    kw = dict(t_final=1.5, x0=X0, dt_out=0.05, rtol=1e-9, atol=1e-11)
    ca = CollocatedPFL(model, reference=ref, kp=10.0, kd=4.0, torque_limit=5.0)
    cb = CollocatedPFL(model, reference=ref, kp=10.0, kd=4.0, torque_limit=5.0)
    a = simulate(model, controller=ca, backend="compiled", **kw)
    # exact linearisation (eq. 45): until the torque limit first acts, theta_r - theta_rd follows
    # e'' + kd e' + kp e = 0 from x0, with the reference's jumps carried across its breakpoints
    assert ca.log.n_saturated > 0 and ca.log.n_damped == 0
    t_sat = min(ca.log.saturated_times)
    free = a.t < t_sat - 1e-9
    assert a.t[free][-1] > 0.5  # a long unsaturated stretch, across at least one breakpoint or bend
    e_pred = _pd_error_solution(ref, a.t[free], X0[0], X0[3], kp=10.0, kd=4.0)
    e_run = a.q[free, 0] - ref(a.t[free])[0]
    assert np.ptp(e_run) > 0.1  # the error moves: the check is not a constant against a constant
    np.testing.assert_allclose(e_run, e_pred, rtol=0, atol=1e-6)
    # once the motor saturates the error equation no longer holds (the check can see a violation)
    sat = a.t > t_sat + 0.1
    e_sat = _pd_error_solution(ref, a.t[sat], X0[0], X0[3], kp=10.0, kd=4.0)
    assert np.max(np.abs(a.q[sat, 0] - ref(a.t[sat])[0] - e_sat)) > 1e-2
    b = simulate(model, controller=cb, backend="reference", **kw)
    np.testing.assert_allclose(a.q, b.q, atol=2e-6)
    np.testing.assert_allclose(a.tau, b.tau, atol=1e-4 * max(1.0, np.abs(b.tau).max()))
    assert ca.log.n_calls > 100 and (ca.log.n_saturated > 0) == (cb.log.n_saturated > 0)


def _pd_error_solution(ref, t, th0, thd0, *, kp, kd):
    """``e(t) = theta_r(t) - theta_rd(t)`` of ``e'' + kd e' + kp e = 0`` (an independent route:
    ``scipy.linalg.expm`` of the closed loop), from ``theta_r(0) = th0``, ``theta_r'(0) = thd0``,
    piecewise between the reference's breakpoints: at each one ``theta_r, theta_r'`` are
    continuous, so ``e, e'`` jump by minus the reference's jumps. ``t`` sorted, ``(nt,)``."""
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0], [-kp, -kd]])
    r0 = ref(0.0)
    x = np.array([th0 - float(r0[0]), thd0 - float(r0[1])])
    t_prev = 0.0
    out = np.empty(len(t))
    stops = sorted(b for b in getattr(ref, "breakpoints", ()) if 0.0 < b)
    for i, ti in enumerate(t):
        while stops and stops[0] <= ti:
            tb = stops.pop(0)
            x = expm(A * (tb - t_prev)) @ x
            left, right = ref(np.nextafter(tb, -np.inf)), ref(np.nextafter(tb, np.inf))
            x = x - np.array([float(right[0] - left[0]), float(right[1] - left[1])])
            t_prev = tb
        out[i] = (expm(A * (ti - t_prev)) @ x)[0]
    return out


def test_compiled_payload_sigmoid_matches_scipy():
    model = CurvatureModel(PAPER)
    pay = SigmoidPayload(m_obj=0.3, a=4.0, t_act=0.7)
    kw = dict(t_final=1.5, x0=X0, dt_out=0.05, rtol=1e-9, atol=1e-11, payload=pay)
    a = simulate(model, controller=CollocatedPFL(model, reference=0.3), backend="compiled", **kw)
    b = simulate(model, controller=CollocatedPFL(model, reference=0.3), backend="reference", **kw)
    np.testing.assert_allclose(a.dm, b.dm, atol=1e-15)
    np.testing.assert_allclose(a.q, b.q, atol=1e-6)


def test_cp_controller_on_other_plant_is_not_the_same_kernel():
    plant = CurvatureModel(Params(rho=0.1))
    ctrl_model = CurvatureModel(Params(rho=0.12))
    kw = dict(t_final=1.0, x0=X0, dt_out=0.05, rtol=1e-9, atol=1e-11)
    a = simulate(plant, controller=CollocatedPFL(ctrl_model, reference=0.5), backend="compiled", **kw)
    b = simulate(plant, controller=CollocatedPFL(ctrl_model, reference=0.5), backend="reference", **kw)
    np.testing.assert_allclose(a.q, b.q, atol=1e-6)


def test_auto_falls_back_and_compiled_refuses_with_the_reason():
    model = CurvatureModel(PAPER)

    def ev(t, x):
        return x[0] - 0.25

    tr = simulate(model, t_final=0.5, x0=X0, events=[ev])
    assert tr.meta["engine"] == "scipy"
    with pytest.raises(ValueError, match="event"):
        simulate(model, t_final=0.5, x0=X0, events=[ev], backend="compiled")
    with pytest.raises(ValueError, match="Python callable"):
        simulate(model, t_final=0.5, x0=X0, controller=lambda t, q, qd: 0.0, backend="compiled")
    with pytest.raises(ValueError, match="method"):
        simulate(model, t_final=0.5, x0=X0, method="BDF", backend="compiled")
    with pytest.raises(ValueError, match="backend must be"):
        simulate(model, t_final=0.5, x0=X0, backend="gpu")
    assert simulate(model, t_final=0.5, x0=X0).meta["engine"] == "compiled"


def test_compiled_failure_reports_time_and_partial_trajectory():
    """Tip-mass model without regularization: M turns singular during the fall."""
    model = CurvatureModel(PAPER, regularization=0.0)
    x0 = np.array([0.3, 0.01, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(SimulationError) as ei:
        simulate(model, t_final=5.0, x0=x0, backend="compiled")
    err = ei.value
    assert "compiled Radau" in str(err) and ("singular" in str(err) or "step size" in str(err))
    assert err.trajectory is not None and 0.0 <= err.t < 5.0
    assert len(err.trajectory.t) >= 1 and np.all(np.isfinite(err.trajectory.q))


def test_compiled_progress_callback():
    seen = []
    simulate(CurvatureModel(PAPER), t_final=1.0, x0=X0, progress=lambda done, total, what: seen.append((done, total)),
             backend="compiled")
    done = [d for d, _ in seen]
    assert len(seen) >= 9 and done[-1] == 1.0 and all(np.diff(done) > 0) and {t for _, t in seen} == {1.0}
    assert math.isfinite(done[0])


def test_batch_major_cp_kernel_matches_per_state_kernel():
    """The blocked batch kernel (rho = 0) against the per-state kernel, ragged last block."""
    from rsip.fast import closed_loop

    dyn = CurvatureModel(Params(dm=0.1, phi=0.2)).regularized
    rng = np.random.default_rng(5)
    n = 1000 + 7
    Q, QD = rng.uniform(-4, 4, (2, n, 3))
    T = rng.normal(size=(n, 1))
    DM = rng.uniform(0, 0.4, n)
    dyn.forward_dynamics(Q[:2], QD[:2], T[:2, 0])  # builds the packed constants
    kind, data, A, K, D = dyn._fast_consts
    a, b = np.empty((n, 3)), np.empty((n, 3))
    assert fcp.forward_batch_blocks(data, Q, QD, T, DM, A, K, D, a) == -1
    assert closed_loop.forward_batch(kind, data, Q, QD, T, DM, A, K, D, b) == -1
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * np.abs(b).max())
    tip = CurvatureModel(PAPER, regularization=0.0)
    Q[500] = 0.0
    tip.forward_dynamics(Q[:2], QD[:2], T[:2, 0])
    kind, data, A, K, D = tip._fast_consts
    assert fcp.forward_batch_blocks(data, Q, QD, T, DM, A, K, D, a) == 500  # singular M at q = 0


def test_models_offer_their_compiled_form():
    """The model packs itself; the kernel module's pack only asks it."""
    model = CurvatureModel(Params(rho=0.1))
    kind, data = model.compiled_form()
    assert kind == 0
    for a, b in zip(data[:8], fcp.pack(model)[:8]):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(UnsupportedModel, match="quadrature"):
        CurvatureModel(Params(rho=0.1), route="closed_form").compiled_form()
    k1, k2 = model.compiled_kernel(), model.compiled_kernel()
    assert k1 is k2 and all(a.flags.c_contiguous and a.flags.writeable for a in k1.data[:8])
