"""Realistic actuation on the MuJoCo chain: the hub inertia ``J_r`` as the
base hinge's armature, the motor's torque limit, the zero-order hold of the controller, what a
controller measures (fit order, seeded noise), and the compiled controller path against the
Python one."""

import math

import mujoco
import numpy as np
import pytest

from rsip.control import CollocatedPFL
from rsip.models.cp import CurvatureModel
from rsip.mujoco import Chain, ExactPFL, Measurement
from rsip.params import PAPER
from rsip.references import step_reference

PATHS_AGREE = 1e-9  # compiled against Python controller path, joint angles [rad]


def _schur(chain: Chain, qpos) -> float:
    """``M11 - M12 M22^-1 M21`` of the chain at ``qpos`` from ``mj_fullM`` [kg m^2]."""
    d = mujoco.MjData(chain.model)
    d.qpos[:] = qpos
    mujoco.mj_forward(chain.model, d)
    M = np.zeros((chain.model.nv, chain.model.nv))
    mujoco.mj_fullM(chain.model, d, M)
    return float(M[0, 0] - M[0, 1:] @ np.linalg.solve(M[1:, 1:], M[1:, 0]))


def _fig5_step_controller(t_step: float = 1.0) -> CollocatedPFL:
    return CollocatedPFL(CurvatureModel(PAPER), reference=step_reference(t_step=t_step), kp=10.0,
                         kd=math.sqrt(21.0))


def _initial_qpos(chain: Chain) -> np.ndarray:
    """The stable ``theta_0 < 0`` equilibrium at ``theta_rd = 0`` (Fig. 5's initial state)."""
    return next(e for e in chain.static_equilibria(0.0) if e.stable and e.reduced[1] < 0.0).qpos


# --- hub inertia J_r -------------------------------------------------------------------------
def test_J_r_is_the_base_armature_and_adds_exactly_to_the_effective_base_inertia():
    qpos = Chain(PAPER, 21).qpos_from_reduced([0.4, -1.0, 0.3])
    plain, hub = Chain(PAPER, 21), Chain(PAPER.replace(J_r=0.01), 21)
    assert hub.model.dof_armature[0] == 0.01 and np.all(hub.model.dof_armature[1:] == 0.0)
    s0, s1 = _schur(plain, qpos), _schur(hub, qpos)
    assert s0 < 1e-6  # the light rod: only the first link's inertia
    assert s1 - s0 == pytest.approx(0.01, rel=1e-12)


def test_kinetic_energy_includes_the_hub():
    chain = Chain(PAPER.replace(J_r=0.2), 11)
    qpos = chain.qpos_from_reduced([0.3, 0.5, 0.1])
    qvel = np.linspace(0.5, -0.2, 11)
    kin_hub, _ = chain.energy(qpos, qvel)
    kin_plain, _ = Chain(PAPER, 11).energy(qpos, qvel)
    assert kin_hub - kin_plain == pytest.approx(0.5 * 0.2 * qvel[0] ** 2, rel=1e-12)


@pytest.mark.parametrize("J_r", [0.01, 0.1])
def test_energy_balance_with_J_r_and_the_controller_on(J_r):
    """Work in = dKE + dPE + dissipated with the hub's kinetic energy, to the discrete tolerance
    of test_chain's balance with the controller on (at a smaller step, so that the hub's share
    stands clear of the first-order residual)."""
    chain = Chain(PAPER.replace(J_r=J_r), 11, timestep=1e-4)

    def ref(t):
        return math.sin(2 * t), 2 * math.cos(2 * t), -4 * math.sin(2 * t)

    traj = chain.simulate(t_final=2.0, reference=ref, kp=25.0, kd=10.0, dt_out=0.01)
    balance = traj.energy - traj.energy[0] + traj.dissipated - traj.work_in
    assert np.max(np.abs(balance)) < 1e-3 * np.max(np.abs(traj.work_in))
    # the hub's share is not negligible: without it the same run would not balance
    hub = 0.5 * J_r * traj.qvel[:, 0] ** 2
    assert np.max(np.abs(balance - hub + hub[0])) > 5 * np.max(np.abs(balance))


def test_open_loop_chain_with_J_r_converges_at_second_order_in_N():
    p = PAPER.replace(J_r=0.01)
    tips = {n: Chain(p, n).simulate(t_final=2.0, q0=[0.5, 1.0, 0.0]).tip for n in (11, 21, 41)}
    d1 = np.max(np.linalg.norm(tips[11] - tips[21], axis=1))
    d2 = np.max(np.linalg.norm(tips[21] - tips[41], axis=1))
    assert d2 < 1e-3 and d1 / d2 == pytest.approx(4.0, rel=0.25)
    plain = Chain(PAPER, 41).simulate(t_final=2.0, q0=[0.5, 1.0, 0.0]).tip
    assert np.max(np.linalg.norm(plain - tips[41], axis=1)) > 20 * d2  # J_r's effect is resolved


# --- torque limit ----------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["exact", "controller"])
def test_saturation_is_respected_and_the_balance_uses_the_applied_torque(kind):
    """The recorded torque never exceeds tau_max, and the energy balance with the recorded
    (applied) torque closes at first order in the step (it would not with the commanded one)."""
    p = PAPER.replace(J_r=0.01, tau_max=0.3)
    errs = []
    for dt in (5e-4, 1e-4):
        chain = Chain(p, 11, timestep=dt)
        lo, hi = chain.model.actuator_ctrlrange[0]
        assert (lo, hi) == (-0.3, 0.3) and chain.model.actuator_ctrllimited[0]
        ref = step_reference(t_step=0.2)
        if kind == "exact":
            ctrl = ExactPFL(chain, reference=ref, kp=10.0, kd=math.sqrt(21.0))
        else:
            ctrl = CollocatedPFL(CurvatureModel(p), reference=ref, kp=10.0, kd=math.sqrt(21.0))
        traj = chain.simulate(t_final=1.5, controller=ctrl, dt_out=5e-4)
        assert np.max(np.abs(traj.tau)) <= 0.3
        assert np.count_nonzero(np.abs(traj.tau) == 0.3) > 10 and traj.meta["n_saturated"] > 100
        balance = traj.energy - traj.energy[0] + traj.dissipated - traj.work_in
        errs.append(np.max(np.abs(balance)))
    assert errs[1] < 2e-3 * np.max(np.abs(traj.work_in))
    assert errs[0] / errs[1] == pytest.approx(5.0, rel=0.3)


def test_no_limit_by_default():
    chain = Chain(PAPER, 6)
    assert not chain.model.actuator_ctrllimited[0]
    traj = chain.simulate(t_final=0.3, reference=step_reference(t_step=0.1), kp=100.0, kd=20.0)
    assert traj.meta["n_saturated"] == 0


# --- zero-order hold -------------------------------------------------------------------------
class _Recorder:
    """A controller that records its calls ``(t, q, qd)`` and returns a torque that changes at
    every call."""

    def __init__(self, control_period=None):
        self.calls = []
        self.resets = 0
        if control_period is not None:
            self.control_period = control_period

    def reset(self):
        self.resets += 1
        self.calls.clear()

    def __call__(self, t, q, qd):
        self.calls.append((t, np.array(q), np.array(qd)))
        return 0.01 * math.sin(50.0 * t) - 0.02 * q[0]


@pytest.mark.parametrize("how", ["argument", "attribute"])
def test_zero_order_hold_calls_once_per_block_and_holds_the_torque(how):
    chain = Chain(PAPER, 11)
    h = chain.model.opt.timestep
    if how == "argument":
        ctrl = _Recorder()
        traj = chain.simulate(t_final=0.2, controller=ctrl, dt_out=h, control_period=5 * h)
    else:
        ctrl = _Recorder(control_period=5 * h)
        traj = chain.simulate(t_final=0.2, controller=ctrl, dt_out=h)
    assert ctrl.resets == 1  # a held controller with reset() is reset once per run
    n_steps = 200
    assert len(ctrl.calls) == n_steps // 5 + 1
    assert np.allclose([c[0] for c in ctrl.calls], 5 * h * np.arange(n_steps // 5 + 1), rtol=0, atol=1e-12)
    tau = traj.tau[:, 0]
    blocks = tau[:n_steps].reshape(-1, 5)
    assert np.all(blocks == blocks[:, :1])
    assert np.all(np.diff(blocks[:, 0]) != 0.0)  # and it does change from block to block
    # each call saw the state at its sample time
    for t, q, qd in ctrl.calls[:5]:
        i = round(t / h)
        assert np.allclose(q, traj.q[i], atol=1e-14) and np.allclose(qd, traj.qd[i], atol=1e-14)
    assert traj.meta["control_period"] == pytest.approx(5 * h)


def test_control_period_must_be_a_multiple_of_the_timestep():
    chain = Chain(PAPER, 6)
    with pytest.raises(ValueError, match="control_period"):
        chain.simulate(t_final=0.1, controller=_Recorder(), control_period=2.5e-3 + 1e-4)
    with pytest.raises(ValueError, match="control_period"):
        chain.simulate(t_final=0.1, controller=_Recorder(), control_period=-1e-3)


# --- measurement -----------------------------------------------------------------------------
def test_fit_of_order_3_is_exact_on_a_cubic_shape():
    q = np.array([0.3, -1.2, 0.8, 0.5])  # kappa quadratic in s: alpha cubic
    qpos = Chain(PAPER.replace(n=3), 21).qpos_from_reduced(q)
    chain = Chain(PAPER, 21)  # its own order is 2; the fit order is an argument
    assert np.allclose(chain.reduced_coordinates(qpos, n=3), q, rtol=0, atol=1e-12)
    assert np.allclose(chain.reduced_velocities(2 * qpos, n=3), 2 * q, rtol=0, atol=1e-12)
    low = chain.reduced_coordinates(qpos, n=2)
    assert low.shape == (3,) and np.max(np.abs(low - q[:3])) > 1e-2  # order 2 cannot fit it
    with pytest.raises(ValueError, match="fit order"):
        chain.reduced_coordinates(qpos, n=21)


class _Model:
    def __init__(self, n):
        self.params = PAPER.replace(n=n)


def test_measurement_order_defaults_to_the_controller_models():
    chain = Chain(PAPER, 11)
    ctrl = _Recorder()
    ctrl.model = _Model(3)
    chain.simulate(t_final=0.01, controller=ctrl)
    assert ctrl.calls[0][1].shape == (4,)
    ctrl = _Recorder()
    chain.simulate(t_final=0.01, controller=ctrl)
    assert ctrl.calls[0][1].shape == (3,)
    ctrl.model = _Model(3)
    chain.simulate(t_final=0.01, controller=ctrl, measurement=Measurement(n=4))
    assert ctrl.calls[-1][1].shape == (5,)


def _seen(chain, measurement, q0=(0.4, -0.8, 0.2)):
    ctrl = _Recorder()
    traj = chain.simulate(t_final=0.05, controller=ctrl, q0=list(q0), measurement=measurement, dt_out=1e-3)
    q = np.array([c[1] for c in ctrl.calls])
    qd = np.array([c[2] for c in ctrl.calls])
    return q, qd, traj


def test_noise_is_reproducible_with_the_seed_and_absent_at_zero():
    chain = Chain(PAPER, 11)
    q_a, qd_a, traj = _seen(chain, Measurement(noise_q=0.01, noise_qd=0.1, seed=7))
    q_b, qd_b, _ = _seen(chain, Measurement(noise_q=0.01, noise_qd=0.1, seed=7))
    q_c, _, _ = _seen(chain, Measurement(noise_q=0.01, noise_qd=0.1, seed=8))
    assert np.array_equal(q_a, q_b) and np.array_equal(qd_a, qd_b)
    assert not np.allclose(q_a, q_c)
    q0, qd0, traj0 = _seen(chain, Measurement())
    assert np.allclose(q0, traj0.q, rtol=0, atol=1e-14) and np.allclose(qd0, traj0.qd, rtol=0, atol=1e-14)
    # the noise is what was asked for: std over 51 samples x 3 coordinates
    dq, dqd = q_a - traj.q, qd_a - traj.qd
    assert 0.007 < np.std(dq) < 0.013 and 0.07 < np.std(dqd) < 0.13


def test_bad_measurements_are_refused_by_name():
    for kw, name in (({"n": 0}, "Measurement.n"), ({"noise_q": -1.0}, "noise_q"),
                     ({"noise_qd": math.nan}, "noise_qd"), ({"seed": -1}, "seed")):
        with pytest.raises(ValueError, match=name):
            Measurement(**kw)
    with pytest.raises(ValueError, match="measurement"):
        Chain(PAPER, 6).simulate(t_final=0.01, controller=_Recorder(), measurement={"n": 2})


def test_exact_pfl_ignores_the_measurement():
    chain = Chain(PAPER, 11)
    ref = step_reference(t_step=0.1)
    a = chain.simulate(t_final=0.3, reference=ref, kp=10.0, kd=4.0)
    b = chain.simulate(t_final=0.3, reference=ref, kp=10.0, kd=4.0, measurement=Measurement(noise_q=0.1))
    assert np.array_equal(a.qpos, b.qpos)


# --- compiled controller path ----------------------------------------------------------------
def test_compiled_controller_path_matches_the_python_path():
    chain = Chain(PAPER.replace(J_r=0.01), 21)
    qpos0 = _initial_qpos(chain)
    meas = Measurement(noise_q=1e-3, noise_qd=1e-2, seed=1)
    runs = {}
    for backend in ("compiled", "reference"):
        ctrl = _fig5_step_controller()
        traj = chain.simulate(t_final=2.0, controller=ctrl, qpos0=qpos0, measurement=meas, backend=backend,
                              control_period=2e-3)
        runs[backend] = (traj, ctrl.log)
    (a, log_a), (b, log_b) = runs["compiled"], runs["reference"]
    assert a.meta["controller_backend"] == "compiled" and b.meta["controller_backend"] == "python"
    assert np.max(np.abs(a.qpos - b.qpos)) < PATHS_AGREE
    assert np.max(np.abs(a.tau - b.tau)) < 1e3 * PATHS_AGREE
    assert np.max(np.abs(b.q[:, 0] - b.q[0, 0])) > 1.0  # the step was taken
    assert log_a.n_calls == log_b.n_calls == 1001
    assert log_a.min_rcond == pytest.approx(log_b.min_rcond, rel=1e-9)


def test_compiled_path_is_the_default_and_logs_saturation():
    chain = Chain(PAPER, 11)
    ctrl = CollocatedPFL(CurvatureModel(PAPER), reference=step_reference(t_step=0.1), kp=10.0, kd=4.0,
                         torque_limit=0.05)
    traj = chain.simulate(t_final=0.5, controller=ctrl)
    assert traj.meta["controller_backend"] == "compiled"
    assert ctrl.log.n_calls == 501 and ctrl.log.n_saturated > 0
    assert np.max(np.abs(traj.tau)) <= 0.05


def test_compiled_backend_refuses_a_plain_callable_by_name():
    with pytest.raises(ValueError, match="backend='compiled'"):
        Chain(PAPER, 6).simulate(t_final=0.01, controller=_Recorder(), backend="compiled")
    traj = Chain(PAPER, 6).simulate(t_final=0.01, controller=_Recorder())
    assert traj.meta["controller_backend"] == "python"


def test_compiled_sp_controller_on_the_chain_matches_its_python_law():
    from rsip.models.sp import StrainModel

    chain = Chain(PAPER, 11)
    qpos0 = _initial_qpos(chain)
    runs = []
    for backend in ("compiled", "reference"):
        ctrl = CollocatedPFL(StrainModel(PAPER), reference=step_reference(t_step=0.2), kp=10.0,
                             kd=math.sqrt(21.0))
        runs.append((chain.simulate(t_final=0.5, controller=ctrl, qpos0=qpos0, backend=backend), ctrl.log))
    (a, log_a), (b, log_b) = runs
    assert a.meta["controller_backend"] == "compiled"
    assert np.max(np.abs(a.qpos - b.qpos)) < PATHS_AGREE
    assert log_a.n_calls == log_b.n_calls == 501


@pytest.mark.parametrize("nq", [2, 3, 5])
def test_chain_loop_scratch_is_the_engines_work_layout(nq):
    """chain_loop makes closed_loop.control's work arrays inside the call; their layout must stay
    the compiled engine's."""
    from rsip.fast.chain_loop import scratch
    from rsip.sim.compiled import _work

    assert [a.shape for a in scratch(nq)] == [a.shape for a in _work(nq)]
