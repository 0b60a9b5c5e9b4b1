"""Why a controller designed on CP/SP does or does not transfer to the MuJoCo chain (issue 14).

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

import math
from dataclasses import dataclass

import mujoco
import numpy as np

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


# --------------------------------------------------------------------------------------------
# Discrete-time stability of the sampled collocated loop
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StabilityLimit:
    """The sampled collocated loop of :func:`discrete_stability_limit`.

    Attributes:
      J_model, J_plant: inertias [kg m^2]; ratio: ``J_model / J_plant``.
      kp, kd, period, observer_gain: the loop's gains [1/s^2, 1/s], sample period [s] and the
        observer's gain (0: none); bandwidth: the model-following ``omega_c`` [rad/s] (0: none).
      spectral_radius: largest ``|eigenvalue|`` of the loop's one-sample map; stable: ``< 1``.
      max_stable_ratio: the largest ``J_model / J_plant`` that is stable at these gains and period
        (the stable ratios are ``(r_min, max_stable_ratio)``; ``inf`` if no upper limit was found
        below 1e12).
      min_stable_ratio: the smallest stable ratio (``0`` without observer; the observer needs
        ``r > 0`` too).
      min_hub_inertia: the smallest ``J_r >= 0`` [kg m^2] which, added to both inertias, makes the
        ratio ``(J_model + J_r) / (J_plant + J_r)`` stable (0 if it already is; ``inf`` if none).
      max_period: the longest sample period [s] at which this ratio is stable (``nan`` if it is
        unstable at every period, ``inf`` if at every period up to 1e3 s).
    """

    J_model: float
    J_plant: float
    ratio: float
    kp: float
    kd: float
    period: float
    observer_gain: float
    spectral_radius: float
    stable: bool
    max_stable_ratio: float
    min_stable_ratio: float
    min_hub_inertia: float
    max_period: float
    bandwidth: float = 0.0


def sampled_loop_matrix(ratio: float, kp: float, kd: float, period: float, observer_gain: float = 0.0,
                        bandwidth: float = 0.0) -> np.ndarray:
    """One-sample map of the sampled collocated base loop (reference 0, exact bias), acting on
    ``[th_k, thd_k]`` without observer, ``(2, 2)``, and on ``[th_k, thd_k, thd_{k-1}, u_{k-1},
    dhat_{k-1}]`` with it, ``(5, 5)`` (``u = tau / J_plant``, ``dhat`` likewise scaled); with the
    model-following loop (``bandwidth`` ``w > 0``) the reference model's ``[e_m, ed_m]`` of the last
    sample follow, ``(4, 4)`` or ``(7, 7)``.

    The plant is the double integrator ``thdd = u`` with ``u`` held over the period ``T``; the
    controller applies ``u_k = r v_k + dhat_k``, ``v_k = -kp th_k - kd thd_k``, ``r = ratio``, where
    the observer (:mod:`rsip.control.robust`) updates ``dhat_k = (1 - g) dhat_{k-1} + g (u_{k-1} -
    r (thd_k - thd_{k-1}) / T)``. Model following adds ``w^2 (e_k - e_m,k) + 2 w (ed_k - ed_m,k)`` to
    ``v_k`` (``e = -th``), with ``e_m,k = exp(A T) e_m,k-1`` the nominal error flowed over one
    sample (:func:`rsip.fast.closed_loop.error_flow`). The reference model is autonomous, so the
    spectrum is that of ``exp(A T)`` (inside the unit circle) and of the loop with the gains
    ``kp + w^2, kd + 2 w``."""
    T, r, g, w = float(period), float(ratio), float(observer_gain), float(bandwidth)
    n = (2 if g == 0.0 else 5) + (2 if w > 0.0 else 0)
    z = np.eye(n)  # z[i]: the linear form of state i in the state
    th, thd = z[0], z[1]
    v = -kp * th - kd * thd
    if w > 0.0:
        from rsip.fast.closed_loop import error_flow

        p00, p01, p10, p11 = error_flow(kp, kd, T)
        em_prev, emd_prev = z[n - 2], z[n - 1]
        em, emd = p00 * em_prev + p01 * emd_prev, p10 * em_prev + p11 * emd_prev
        v = v + w * w * (-th - em) + 2.0 * w * (-thd - emd)
    if g == 0.0:
        u = r * v
        rows = [th + T * thd + 0.5 * T * T * u, thd + T * u]
    else:
        thd_prev, u_prev, dhat_prev = z[2], z[3], z[4]
        dhat = (1.0 - g) * dhat_prev + g * (u_prev - r * (thd - thd_prev) / T)
        u = r * v + dhat
        rows = [th + T * thd + 0.5 * T * T * u, thd + T * u, thd, u, dhat]
    if w > 0.0:
        rows += [em, emd]
    return np.stack(rows)


def _rho(ratio, kp, kd, period, g, w=0.0) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(sampled_loop_matrix(ratio, kp, kd, period, g, w)))))


def _edge(stable_at, lo: float, hi: float, *, log: bool = True, iters: int = 200) -> float:
    """Bisection between ``lo`` (stable) and ``hi`` (unstable) of the stability edge."""
    for _ in range(iters):
        mid = math.sqrt(lo * hi) if log else 0.5 * (lo + hi)
        if stable_at(mid):
            lo = mid
        else:
            hi = mid
        if abs(hi - lo) <= 1e-12 * max(abs(hi), abs(lo)):
            break
    return lo


def discrete_stability_limit(J_model: float, J_plant: float, kp: float, kd: float, period: float, *,
                             observer_gain: float = 0.0, bandwidth: float = 0.0) -> StabilityLimit:
    """Stability of the sampled collocated loop on the base channel.

    A PFL that assumes the base inertia ``J_model`` drives a plant whose effective base inertia is
    ``J_plant`` (a double integrator, the collocated channel once the passive coordinates are
    eliminated; the bias torques taken exact, their error only shifts the equilibrium) through a
    zero-order hold of ``period``. Without observer the base obeys ``thdd = (J_model / J_plant)
    v``: the PD of eq. (45) with its gains scaled by the ratio, sampled; it is stable for ratios
    below an edge that scales as ``~ 4 / (kd T)`` for ``kd T << 1``. With the disturbance observer
    of :func:`rsip.control.robust_controller` (``observer_gain = g``) the observer's own pole
    ``1 - g r`` adds the edge ``r < 2 / g`` whatever the period.

    Args:
      J_model, J_plant: inertias [kg m^2] (> 0).
      kp, kd: PD gains [1/s^2], [1/s] (> 0, >= 0).
      period: sample period [s] (> 0).
      observer_gain: 0 (no observer, the paper's law) or the observer's ``g`` in ``(0, 1]``.
      bandwidth: the robust controller's model-following ``omega_c`` [rad/s] (0: none, the
        default, as the paper's law); it stiffens the loop to the gains ``kp + w^2, kd + 2 w``.

    Returns:
      :class:`StabilityLimit`.
    """
    J_model = validate_range("J_model", J_model, lo=0.0, lo_open=True, hi=1e9)
    J_plant = validate_range("J_plant", J_plant, lo=0.0, lo_open=True, hi=1e9)
    kp = validate_range("kp", kp, lo=0.0, lo_open=True, hi=1e9)
    kd = validate_range("kd", kd, lo=0.0, hi=1e9)
    period = validate_range("period", period, lo=0.0, lo_open=True, hi=1e3)
    g = validate_range("observer_gain", observer_gain, lo=0.0, hi=1.0)
    w = validate_range("bandwidth", bandwidth, lo=0.0, hi=1e9)
    r = J_model / J_plant

    def stable_ratio(x: float) -> bool:
        return _rho(x, kp, kd, period, g, w) < 1.0

    # the stable ratios form one interval: find a stable point, then both edges
    grid = np.logspace(-8, 12, 201)
    ok = [stable_ratio(x) for x in grid]
    if not any(ok):
        r_lo, r_hi = math.nan, math.nan
    else:
        i0 = ok.index(True)
        i1 = len(ok) - 1 - ok[::-1].index(True)
        r_lo = 0.0 if i0 == 0 else _edge(stable_ratio, grid[i0], grid[i0 - 1])
        r_hi = math.inf if i1 == len(ok) - 1 else _edge(stable_ratio, grid[i1], grid[i1 + 1])
    rho = _rho(r, kp, kd, period, g, w)
    # hub inertia: (J_m + x) / (J_p + x) moves monotonically from r to 1 as x grows
    if rho < 1.0:
        j_min = 0.0
    elif math.isnan(r_hi) or not (r_lo < 1.0 < r_hi):
        j_min = math.inf
    else:
        target = r_hi if r > 1.0 else max(r_lo, 0.0)
        j_min = (J_model - target * J_plant) / (target - 1.0) if target != 1.0 else math.inf
        j_min = max(j_min, 0.0) * (1.0 + 1e-9)

    def stable_period(T: float) -> bool:
        return _rho(r, kp, kd, T, g, w) < 1.0

    periods = np.logspace(-12, 3, 151)
    okp = [stable_period(T) for T in periods]
    if not any(okp):
        t_max = math.nan
    else:
        j = len(okp) - 1 - okp[::-1].index(True)
        t_max = math.inf if j == len(okp) - 1 else _edge(stable_period, periods[j], periods[j + 1])
    return StabilityLimit(J_model=J_model, J_plant=J_plant, ratio=r, kp=kp, kd=kd, period=period, observer_gain=g,
                          spectral_radius=rho, stable=rho < 1.0, max_stable_ratio=float(r_hi),
                          min_stable_ratio=float(r_lo), min_hub_inertia=float(j_min), max_period=float(t_max),
                          bandwidth=w)
