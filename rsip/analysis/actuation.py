"""Why a controller designed on CP/SP does or does not transfer to the MuJoCo chain.

Three diagnoses of the collocated base channel, each comparable across CP, SP and the chain:

* :func:`effective_base_inertia`: the inertia the base torque drives once the passive
  coordinates are eliminated, the Schur complement ``J = M11 - M12 M22^-1 M21 = 1 / [M^-1]_00``
  of eq. (44). CP's is ~1.4e-3 kg m^2 at the Fig. 5 state; the chain's is only its first link's
  (6e-8 at N = 21), so every torque error of the model becomes a large base acceleration.
* :func:`static_torque_error`: the model's static base torque ``G_0 + (K q)_0`` (what the PFL
  feeds forward at rest) at the chain's own equilibria, minus the torque that holds the chain
  there: the steady offset a model-based PFL leaves, ``error / (J kp)`` at small hub inertia.
* :func:`discrete_stability_limit`: the sampled collocated loop on the base channel, a double
  integrator ``J_plant thdd = tau - b`` under a zero-order hold of period ``T``, driven by a PFL
  that assumes ``J_model`` (PD + feed-forward, eq. 45), optionally with the disturbance observer
  of :mod:`rsip.control.robust`: spectral radius, the largest stable ratio ``J_model / J_plant``,
  the smallest hub inertia ``J_r`` (added to both) and the longest period at which it is stable.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

# the sampled loop's stability lives with the controllers, which ask it before a run; re-exported
from rsip.control.stability import StabilityLimit, discrete_stability_limit, sampled_loop_matrix
from rsip.params import validate_payload, validate_range

__all__ = ["StabilityLimit", "StaticTorqueError", "discrete_stability_limit", "effective_base_inertia",
           "sampled_loop_matrix", "static_torque_error"]


# --------------------------------------------------------------------------------------------
# Effective base inertia
# --------------------------------------------------------------------------------------------
def _schur(M: np.ndarray) -> np.ndarray:
    """``M11 - M12 M22^-1 M21`` of ``M (..., n, n)`` (the base is coordinate 0), ``(...,)``."""
    m12 = M[..., 0, 1:]
    sol = np.linalg.solve(M[..., 1:, 1:], m12[..., :, None])[..., 0]
    return M[..., 0, 0] - np.sum(m12 * sol, axis=-1)


def effective_base_inertia(plant, q=None, qpos=None, *, dm: float | None = None,
                           discrete_time: bool = False):
    """Effective inertia of the base channel, ``M11 - M12 M22^-1 M21`` [kg m^2].

    Args:
      plant: a model of the dynamics contract (CP, SP: its ``mass_matrix``, the hub inertia
        ``J_r`` included where the model has it) or a :class:`rsip.mujoco.Chain` (MuJoCo's
        ``mj_fullM``, the base armature included).
      q: the model's coordinates ``(..., nq)``; for a chain, CP coordinates that it samples
        (:meth:`~rsip.mujoco.Chain.qpos_from_reduced`). Default: straight and upright.
      qpos: chain only: joint angles ``(n_links,)`` (not with ``q``).
      dm: payload [kg] of a model (default its ``params.dm``); the chain uses its current payload.
      discrete_time: chain only: the Schur complement of the implicit integrator's metric
        ``M + h D`` (``+ h^2 K`` for ``integrator="discrete"``), the inertia one MuJoCo step
        sees (the one :meth:`~rsip.mujoco.Chain.pfl_torque` inverts).

    Returns:
      a float, or ``(...,)`` for a batch of model states.
    """
    if hasattr(plant, "pfl_torque") and hasattr(plant, "model"):  # the MuJoCo chain
        if q is not None and qpos is not None:
            raise ValueError("give either q (reduced coordinates) or qpos (joint angles), not both")
        m = plant.model
        if q is not None:
            qpos = plant.qpos_from_reduced(np.asarray(q, dtype=float).reshape(-1))
        qpos = np.zeros(m.nq) if qpos is None else np.asarray(qpos, dtype=float).reshape(-1)
        if qpos.shape != (m.nq,) or not np.all(np.isfinite(qpos)):
            raise ValueError(f"qpos must be {m.nq} finite joint angles, got shape {qpos.shape}")
        d = mujoco.MjData(m)
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        if discrete_time:
            h = m.opt.timestep
            extra = h * m.dof_damping
            if getattr(plant, "integrator", None) == "discrete":
                extra = extra + h * h * m.jnt_stiffness
            M[np.diag_indices(m.nv)] += extra
        return float(_schur(M))
    if qpos is not None:
        raise ValueError("qpos is for a rsip.mujoco.Chain; give a model's coordinates as q")
    if discrete_time:
        raise ValueError("discrete_time is for a rsip.mujoco.Chain (a model has no integrator step)")
    if not hasattr(plant, "mass_matrix") or not hasattr(plant, "nq"):
        raise ValueError(f"plant must be a model of the dynamics contract or a rsip.mujoco.Chain, got "
                         f"{type(plant).__name__}")
    q = np.zeros(plant.nq) if q is None else np.asarray(q, dtype=float)
    if q.shape[-1:] != (plant.nq,):
        raise ValueError(f"q must have shape (..., {plant.nq}), got {q.shape}")
    J = _schur(np.asarray(plant.mass_matrix(q, dm=dm), dtype=float))
    return float(J) if np.ndim(J) == 0 else J


# --------------------------------------------------------------------------------------------
# Static base-torque error
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StaticTorqueError:
    """The model's static base torque at one of the chain's equilibria.

    Attributes:
      theta_rd: base angle [rad]; dm: payload [kg]; tip_angle: the chain's last-link angle [rad]
        (names the branch); stable: the chain's equilibrium is stable.
      q: the chain's equilibrium in fitted CP coordinates ``(1 + n,)``.
      tau_chain: torque that holds the chain's base there [N m].
      tau_model: the model's ``G_0(q) + (K q)_0`` at ``q`` [N m] (with the model's payload ``dm``).
      error: ``tau_model - tau_chain`` [N m].
      passive_residual: ``max |G_i + (K q)_i|`` over the model's passive rows at ``q`` [N m]:
        how far ``q`` is from the model's own equilibrium.
      tau_pfl: the static torque the collocated PFL (eq. 44) feeds forward there, ``G_1 + (K q)_1
        - M12 M22^-1 (G_2 + (K q)_2)`` (at rest, ``v = 0``) [N m]; pfl_error: ``tau_pfl -
        tau_chain``. At rest the paper's PFL holds the chain's base at about ``theta_rd +
        pfl_error / (kp J)`` (``J`` the model's effective base inertia, :func:`effective_base_inertia`;
        0.052 rad for N = 21, J_r = 0.1, kp = 10 at theta_rd = pi/2, measured: 0.054).
    """

    theta_rd: float
    dm: float
    tip_angle: float
    stable: bool
    q: np.ndarray
    tau_chain: float
    tau_model: float
    error: float
    passive_residual: float
    tau_pfl: float
    pfl_error: float


def static_torque_error(model, chain, theta_rd: float, dm: float | None = None) -> tuple[StaticTorqueError, ...]:
    """The model's static base torque minus the chain's, at each of the chain's equilibria with
    the base held at ``theta_rd`` and payload ``dm`` (sorted by tip angle, as
    :meth:`rsip.mujoco.Chain.static_equilibria`).

    ``model``: CP or SP with the chain's ``nq`` coordinates (the chain's fit, ``params.n``).
    ``dm`` [kg]: the payload of both (``None``, the default: the chain's ``params.dm``)."""
    theta_rd = validate_range("theta_rd", theta_rd, lo=-1e3, hi=1e3)
    dm = validate_payload(chain.params.dm if dm is None else dm)
    if not hasattr(model, "gravity") or not hasattr(model, "stiffness_matrix"):
        raise ValueError(f"model must follow the dynamics contract, got {type(model).__name__}")
    K = np.asarray(model.stiffness_matrix(), dtype=float)
    out = []
    for eq in chain.static_equilibria(theta_rd, dm):
        q = np.asarray(eq.reduced, dtype=float)
        if q.shape != (model.nq,):
            raise ValueError(f"the chain's reduced coordinates have {q.size} entries, the model {model.nq}: "
                             "build both from the same Params (n)")
        static = np.asarray(model.gravity(q, dm=dm), dtype=float) + K @ q
        M = np.asarray(model.mass_matrix(q, dm=dm), dtype=float)
        tau_pfl = float(static[0] - M[0, 1:] @ np.linalg.solve(M[1:, 1:], static[1:]))
        out.append(StaticTorqueError(theta_rd=theta_rd, dm=dm, tip_angle=float(eq.tip_angle), stable=bool(eq.stable),
                                     q=q, tau_chain=float(eq.base_torque), tau_model=float(static[0]),
                                     error=float(static[0] - eq.base_torque),
                                     passive_residual=float(np.max(np.abs(static[1:]))), tau_pfl=tau_pfl,
                                     pfl_error=float(tau_pfl - eq.base_torque)))
    return tuple(out)
