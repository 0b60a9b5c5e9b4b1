"""The dynamics contract of :mod:`rsip.models.base`, checked on every model with the same code.

``M(q) qdd + C(q, qd) qd + G(q) + K q + D qd = A(q) tau``: each model below must have a symmetric
positive (semi)definite ``M``, a skew-symmetric ``Mdot - 2 C``, ``G = grad U_g``, a potential
Hessian equal to the derivative of ``G + K q``, an energy balance ``E - E0 = W_in - W_diss`` along
its simulated trajectories, and batched methods equal to loops of single calls.

The tip-mass models (``Params().rho == 0``, the paper's) have a bare ``M`` that is only positive
*semi*definite: it is singular on a curve through the straight rod (``tests/test_cp.py``). The
definiteness is therefore asserted on ``model.regularized`` (the model that ``forward_dynamics`` and
:func:`rsip.simulate` integrate) and semidefiniteness on the bare model; every other identity is
checked on both views.

The MuJoCo chain has no analytic ``M(q)`` in its reduced view; what applies to it is checked at the
end: generalized forces against finite differences of MuJoCo's potential energy, the potential
Hessian against second differences, the energy balance that its trajectories record (first order
in the timestep), and its batched functions against loops.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel
from rsip.mujoco import Chain
from rsip.params import PAPER, Params
from rsip.sim import simulate
from tolerances import FD_REL

# --- tolerances of this file (finite differences: FD_REL from tests/tolerances.py) ------------
BATCH_REL = 1e-11  # a batch against a loop of single calls: the same arithmetic up to rounding
HESS_FD2_REL = 1e-5  # second differences of U (step 1e-4: truncation ~1e-8, rounding ~1e-8)
ENERGY_BALANCE_REL = 1e-6  # E - E0 = W_in - W_diss along a Radau run at rtol 1e-7, atol 1e-9
CHAIN_BALANCE_REL = 2e-3  # the chain's discrete balance is first order: ~8e-4 at 0.25 ms (1 s run)

H_FD = 1e-6  # central-difference step [rad] for first derivatives
H_FD2 = 1e-4  # step for second differences of the potential

# --- the models ------------------------------------------------------------------------------
# The SE(3) models use a coarse discretisation (4 intervals, 2 Gauss points, Magnus order 4) so
# that their scipy run fits the time budget; every identity holds for any discretisation.
_SE3 = {"intervals": 4, "gauss": 2, "magnus": 4}
MODELS = {
    "CP-n2": lambda: CurvatureModel(Params()),
    "CP-n3": lambda: CurvatureModel(replace(Params(), n=3)),
    "SP-planar": lambda: StrainModel(Params()),
    "SP-se3": lambda: StrainModel(Params(), formulation="se3", **_SE3),
    "SP-3d": lambda: StrainModel(
        Params(), modes={"kx": 0, "ky": 1, "kz": 1}, gravity_direction=[0.3, -0.8, 0.5], **_SE3
    ),
}
_BUILT: dict[str, object] = {}


def _model(name: str):
    if name not in _BUILT:
        _BUILT[name] = MODELS[name]()
    return _BUILT[name]


@pytest.fixture(params=sorted(MODELS), ids=sorted(MODELS))
def model(request):
    return _model(request.param)


def test_models_are_what_their_ids_say():
    formulations = {name: getattr(_model(name), "formulation", None) for name in MODELS}
    assert formulations["SP-planar"] == "se2"
    assert formulations["SP-se3"] == formulations["SP-3d"] == "se3"
    assert _model("CP-n3").nq == 4 and _model("SP-3d").nq == 6
    assert all(_model(name).params.rho == 0.0 for name in MODELS)  # the paper's tip-mass robot


def _views(model):
    """The bare model and, where it differs (``rho = 0``), the regularized one."""
    reg = model.regularized
    return (model,) if reg is model else (model, reg)


def _states(model, k: int = 3, *, seed: int = 0):
    """``k`` seeded states with moderate angles and rates, ``|q|, |qd| <= 1``: ``(k, nq)`` each."""
    rng = np.random.default_rng(seed)
    q, qd = rng.uniform(-1.0, 1.0, (2, k, model.nq))
    return q, qd


def _fd(f, q, h=H_FD):
    """Central differences of ``f`` at the batch ``q (k, nq)``: ``(k, *f.shape[1:], nq)``."""
    cols = []
    for e in np.eye(q.shape[-1]):
        cols.append((f(q + h * e) - f(q - h * e)) / (2 * h))
    return np.stack(cols, axis=-1)


def _scale(a) -> float:
    return 1.0 + float(np.max(np.abs(a)))


# --- identities of the analytic models --------------------------------------------------------
def test_mass_matrix_symmetric_and_positive_definite(model):
    q, _ = _states(model, 5)
    q = np.concatenate([q, np.zeros((1, model.nq))])  # the straight rod: on the singular curve
    M = model.mass_matrix(q)
    np.testing.assert_allclose(M, np.swapaxes(M, -1, -2), rtol=0, atol=1e-14 * _scale(M))
    lam = np.linalg.eigvalsh(M)
    assert np.all(lam > -1e-12 * np.abs(M).max())  # semidefinite (singular where rho = 0)
    Mr = model.regularized.mass_matrix(q)
    np.testing.assert_allclose(Mr, np.swapaxes(Mr, -1, -2), rtol=0, atol=1e-14 * _scale(Mr))
    assert np.all(np.linalg.eigvalsh(Mr) > 0.0)
    np.linalg.cholesky(Mr)  # raises if not positive definite


def test_mdot_minus_2c_is_skew_symmetric(model):
    q, qd = _states(model, seed=1)
    for m in _views(model):
        Mdot = (m.mass_matrix(q + H_FD * qd) - m.mass_matrix(q - H_FD * qd)) / (2 * H_FD)
        S = Mdot - 2.0 * m.coriolis_matrix(q, qd)
        np.testing.assert_allclose(S, -np.swapaxes(S, -1, -2), rtol=0, atol=FD_REL * _scale(Mdot),
                                   err_msg=m.name)


def test_gravity_is_the_gradient_of_the_gravity_potential(model):
    q, _ = _states(model, seed=2)
    for m in _views(model):
        G = m.gravity(q)
        np.testing.assert_allclose(G, _fd(m.gravity_potential, q), rtol=0, atol=FD_REL * _scale(G),
                                   err_msg=m.name)


def test_potential_hessian_is_the_derivative_of_g_plus_kq(model):
    """``potential_hessian = d(G + K q)/dq`` (eq. 32), symmetric, and equal to the second
    differences of ``U = U_g + q^T K q / 2`` (an independent route: no ``G`` involved)."""
    q, _ = _states(model, seed=3)
    for m in _views(model):
        H = m.potential_hessian(q)
        K = m.stiffness_matrix()
        dF = _fd(lambda x, m=m: m.gravity(x) + x @ K.T, q)
        np.testing.assert_allclose(H, dF, rtol=0, atol=FD_REL * _scale(H), err_msg=m.name)
        np.testing.assert_allclose(H, np.swapaxes(H, -1, -2), rtol=0, atol=FD_REL * _scale(H))
        n = m.nq
        E = np.eye(n) * H_FD2
        U = m.potential_energy
        H2 = np.empty_like(H)
        for i in range(n):
            for j in range(n):
                ei, ej = E[i], E[j]
                H2[:, i, j] = (U(q + ei + ej) - U(q + ei - ej) - U(q - ei + ej) + U(q - ei - ej)) / (
                    4 * H_FD2**2
                )
        np.testing.assert_allclose(H, H2, rtol=0, atol=HESS_FD2_REL * _scale(H), err_msg=m.name)


def test_forward_dynamics_solves_the_equation_of_motion(model):
    q, qd = _states(model, seed=4)
    """``M qdd + C qd + G = A tau - K q - D qd`` with the terms of :attr:`regularized` (which
    ``forward_dynamics`` integrates), on both backends."""
    tau = np.array([0.3, -0.2, 0.5])
    m = model.regularized
    rhs = m.generalized_force(q, qd, tau)
    for backend in ("numpy", "auto"):
        qdd = model.forward_dynamics(q, qd, tau, backend=backend)
        lhs = (np.einsum("kij,kj->ki", m.mass_matrix(q), qdd) + m.gravity(q)
               + np.einsum("kij,kj->ki", m.coriolis_matrix(q, qd), qd))
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-9 * _scale(lhs), err_msg=backend)


def _open_loop_torque(t, q, qd):
    """A state-independent input, so that the input work is not zero."""
    return 0.3 * np.sin(7.0 * t)


def test_energy_balance_of_an_open_loop_run_with_damping(model):
    """``E - E0 = W_in - W_diss`` (the trajectory's energies are those of ``model.regularized``)."""
    rng = np.random.default_rng(5)
    x0 = np.concatenate([rng.uniform(-0.5, 0.5, model.nq), rng.uniform(-0.5, 0.5, model.nq)])
    t_final = 0.2 if getattr(model, "formulation", None) == "se3" else 0.3  # se3: the slow formulation
    tr = simulate(model, t_final=t_final, x0=x0, controller=_open_loop_torque, backend="reference", dt_out=0.02)
    assert tr.t[-1] == pytest.approx(t_final)
    dE = tr.energy - tr.energy[0]
    balance = tr.work_in - tr.dissipated
    scale = np.max(np.abs(dE)) + tr.dissipated[-1] + np.max(np.abs(tr.work_in))
    assert tr.dissipated[-1] > 1e-3 and np.max(np.abs(tr.work_in)) > 1e-5  # neither term is idle
    assert np.all(np.diff(tr.dissipated) >= 0.0)
    np.testing.assert_allclose(dE, balance, rtol=0, atol=ENERGY_BALANCE_REL * scale)


def _call(model, method: str, q, qd, tau, dm):
    """One contract method on a state ``(nq,)`` or a batch ``(k, nq)`` (payload ``dm`` alike)."""
    s = np.array([0.0, 0.4, 1.0])
    return {
        "mass_matrix": lambda: model.mass_matrix(q, dm=dm),
        "coriolis_matrix": lambda: model.coriolis_matrix(q, qd, dm=dm),
        "gravity": lambda: model.gravity(q, dm=dm),
        "gravity_potential": lambda: model.gravity_potential(q, dm=dm),
        "gravity_jacobian": lambda: model.gravity_jacobian(q, dm=dm),
        "potential_hessian": lambda: model.potential_hessian(q, dm=dm),
        "kinetic_energy": lambda: model.kinetic_energy(q, qd, dm=dm),
        "potential_energy": lambda: model.potential_energy(q, dm=dm),
        "elastic_potential": lambda: model.elastic_potential(q),
        "generalized_force": lambda: model.generalized_force(q, qd, tau),
        "forward_dynamics": lambda: model.forward_dynamics(q, qd, tau, dm=dm),
        "forward_dynamics_numpy": lambda: model.forward_dynamics(q, qd, tau, dm=dm, backend="numpy"),
        "dynamics_terms": lambda: model.dynamics_terms(q, qd, dm=dm),
        "backbone": lambda: model.backbone(q, s),
        "tip_position": lambda: model.tip_position(q),
    }[method]()


BATCH_METHODS = (
    "mass_matrix", "coriolis_matrix", "gravity", "gravity_potential", "gravity_jacobian",
    "potential_hessian", "kinetic_energy", "potential_energy", "elastic_potential",
    "generalized_force", "forward_dynamics", "forward_dynamics_numpy", "dynamics_terms",
    "backbone", "tip_position",
)


@pytest.mark.parametrize("method", BATCH_METHODS)
def test_batch_equals_loop(model, method):
    """Every method on a ``(k, nq)`` batch (payloads ``(k,)`` where it takes ``dm``) equals ``k``
    single calls."""
    q, qd = _states(model, seed=6)
    tau = np.array([0.3, -0.2, 0.5])
    dm = np.array([0.0, 0.1, 0.35])
    batch = _call(model, method, q, qd, tau, dm)
    single = [_call(model, method, q[i], qd[i], tau[i], dm[i]) for i in range(len(q))]
    if isinstance(batch, tuple):  # dynamics_terms: (M, C qd, G)
        batch = np.concatenate([np.reshape(a, (len(q), -1)) for a in batch], axis=1)
        single = [np.concatenate([np.ravel(a) for a in terms]) for terms in single]
    single = np.stack(single)
    assert batch.shape == single.shape, method
    rtol = BATCH_REL
    if method in ("gravity_jacobian", "potential_hessian"):
        rtol = BATCH_REL / H_FD  # SP's are central differences: rounding divided by the step
    elif method.startswith("forward_dynamics"):
        # the solve turns rounding differences into cond(M) times as large ones (the regularized
        # tip-mass M is nearly singular on a curve: cond ~ 2e9 at these states for CP n = 3)
        cond = np.linalg.cond(model.regularized.mass_matrix(q, dm=dm)).max()
        rtol = max(BATCH_REL, 1e-14 * cond)
    np.testing.assert_allclose(batch, single, rtol=rtol, atol=BATCH_REL * _scale(single))


# --- the MuJoCo chain's reduced view ----------------------------------------------------------
N_LINKS = 5


@pytest.fixture(scope="module")
def chain():
    return Chain(PAPER, N_LINKS, timestep=2.5e-4)


def _chain_potential(chain, qpos) -> float:
    return chain.energy(qpos, np.zeros(chain.n_links))[1]


def test_chain_generalized_forces_are_minus_the_gradient_of_its_potential(chain):
    rng = np.random.default_rng(7)
    for qpos in rng.uniform(-1.0, 1.0, (3, N_LINKS)):
        f = chain.generalized_forces(qpos)
        grad = np.array([(_chain_potential(chain, qpos + H_FD * e) - _chain_potential(chain, qpos - H_FD * e))
                         / (2 * H_FD) for e in np.eye(N_LINKS)])
        np.testing.assert_allclose(f, -grad, rtol=0, atol=FD_REL * _scale(f))


def test_chain_potential_hessian_is_the_second_difference_of_its_potential(chain):
    qpos = np.random.default_rng(8).uniform(-1.0, 1.0, N_LINKS)
    H = chain.potential_hessian(qpos)
    assert H.shape == (N_LINKS - 1, N_LINKS - 1)
    E = np.eye(N_LINKS) * H_FD2
    V = lambda x: _chain_potential(chain, x)  # noqa: E731
    H2 = np.array([[(V(qpos + E[i] + E[j]) - V(qpos + E[i] - E[j]) - V(qpos - E[i] + E[j])
                     + V(qpos - E[i] - E[j])) / (4 * H_FD2**2) for j in range(1, N_LINKS)]
                   for i in range(1, N_LINKS)])
    np.testing.assert_allclose(H, H2, rtol=0, atol=HESS_FD2_REL * _scale(H))


def _chain_balance_error(chain) -> tuple[float, float]:
    x0 = np.array([0.3, 0.5, -0.4, 0.0, 0.0, 0.0])  # reduced (CP) state [q, qd]
    tr = simulate(chain, t_final=1.0, x0=x0, controller=_open_loop_torque)
    assert tr.meta["backend"] == "mujoco" and tr.qpos.shape == (len(tr.t), N_LINKS)
    err = tr.energy - tr.energy[0] - (tr.work_in - tr.dissipated)
    return float(np.max(np.abs(err))), float(tr.dissipated[-1] + np.max(np.abs(tr.work_in)))


def test_chain_trajectory_energy_balance_is_first_order_in_the_step(chain):
    """The chain records ``W_in = sum h tau qvel_0^+`` and ``W_diss = sum h qvel^+ . D qvel^+``:
    ``E - E0 = W_in - W_diss`` holds to first order in the timestep."""
    fine, scale = _chain_balance_error(chain)
    coarse, _ = _chain_balance_error(Chain(PAPER, N_LINKS, timestep=1e-3))
    assert scale > 1.0  # the balance is not trivially small
    assert fine < CHAIN_BALANCE_REL * scale
    assert coarse / fine == pytest.approx(4.0, rel=0.2)


def test_chain_batch_equals_loop(chain):
    rng = np.random.default_rng(9)
    q = rng.uniform(-1.0, 1.0, (3, PAPER.nq))
    qpos, qvel = rng.uniform(-1.0, 1.0, (2, 3, N_LINKS))
    tip_angles = rng.uniform(-3.0, 3.0, 3)
    batched = {
        "qpos_from_reduced": (chain.qpos_from_reduced(q), [chain.qpos_from_reduced(x) for x in q]),
        "reduced_coordinates": (chain.reduced_coordinates(qpos),
                                [chain.reduced_coordinates(x) for x in qpos]),
        "reduced_velocities": (chain.reduced_velocities(qvel), [chain.reduced_velocities(x) for x in qvel]),
        "link_angles": (chain.link_angles(qpos), [chain.link_angles(x) for x in qpos]),
        "backbone": (chain.backbone(qpos), [chain.backbone(x) for x in qpos]),
        "full_state": (chain.full_state(qpos, qvel), [chain.full_state(a, b)[0] for a, b in zip(qpos, qvel)]),
    }
    for part in range(3):  # base angle, its derivative, link angles
        batched[f"shooting_function[{part}]"] = (
            chain.shooting_function(tip_angles, dm=0.1)[part],
            [chain.shooting_function(np.array(a), dm=0.1)[part] for a in tip_angles],
        )
    for name, (batch, single) in batched.items():
        single = np.stack(single)
        assert batch.shape == single.shape, name
        np.testing.assert_allclose(batch, single, rtol=BATCH_REL, atol=BATCH_REL * _scale(single),
                                   err_msg=name)
    # the reduced view is exact on the shapes the chain samples
    np.testing.assert_allclose(chain.reduced_coordinates(chain.qpos_from_reduced(q)), q, rtol=0, atol=1e-12)
