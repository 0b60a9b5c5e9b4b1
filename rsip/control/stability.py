"""Discrete-time stability of the sampled collocated base loop: :func:`discrete_stability_limit`.

The base channel of a collocated PFL (eq. 44-45) once the passive coordinates are eliminated is a
double integrator ``J_plant thdd = tau - b``; a sampled controller that assumes the inertia
``J_model`` drives it through a zero-order hold of period ``T``, optionally with the disturbance
observer and the model-following loop of :mod:`rsip.control.robust`. The one-sample map
(:func:`sampled_loop_matrix`) and its spectral radius say whether the loop is stable, and for which
ratios ``J_model / J_plant``, hub inertias and periods.

It lives with the controllers because they ask it before a run
(:meth:`rsip.control.robust.RobustPFL.check_plant`); :mod:`rsip.analysis.actuation` re-exports it
beside the other diagnoses of the base channel.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from rsip.errors import DesignWarning, NumericalError
from rsip.params import validate_range

__all__ = ["StabilityLimit", "base_inertia", "check_sampled_loop", "discrete_stability_limit", "sampled_loop_matrix",
           "spectral_radius"]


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


def spectral_radius(ratio: float, kp: float, kd: float, period: float, observer_gain: float = 0.0,
                    bandwidth: float = 0.0) -> float:
    """Largest ``|eigenvalue|`` of :func:`sampled_loop_matrix` (the loop is stable when ``< 1``): one
    eigenvalue problem of size 2 to 7, the cheap test that :func:`discrete_stability_limit` refines."""
    return float(np.max(np.abs(np.linalg.eigvals(sampled_loop_matrix(ratio, kp, kd, period, observer_gain, bandwidth)))))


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
        return spectral_radius(x, kp, kd, period, g, w) < 1.0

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
    rho = spectral_radius(r, kp, kd, period, g, w)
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
        return spectral_radius(r, kp, kd, T, g, w) < 1.0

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


# --------------------------------------------------------------------------------------------
# Before a run: the sampled loop of a controller on a plant
# --------------------------------------------------------------------------------------------
def base_inertia(plant, x=None, *, dm: float | None = None) -> float | None:
    """The inertia [kg m^2] that the base torque of ``plant`` drives at the state ``x = [q, qd]``
    (the plant's coordinates; None: at rest, straight and upright), the Schur complement
    ``1 / [M^-1]_00`` of eq. (44):

    * a model of the dynamics contract: of the mass matrix of the system it integrates,
      ``plant.regularized``, with the payload ``dm`` (None: ``params.dm``);
    * a plant with an exact PFL (``pfl_torque(v)``, ``reset(q=, qd=)``: the MuJoCo chain): the one
      its integrator's step sees, ``M + h D`` (:meth:`rsip.mujoco.Chain.pfl_torque` is affine in
      ``v`` with that slope; :func:`rsip.analysis.actuation.effective_base_inertia` with
      ``discrete_time=True`` is the dense route). This sets the chain's state to ``x`` (every run
      starts from its own).

    None where it cannot be evaluated (a singular or non-finite mass matrix, a state of another
    shape, a plant of neither kind)."""
    try:
        if hasattr(plant, "pfl_torque") and hasattr(plant, "reset"):
            nq = plant.params.nq
            x = np.zeros(2 * nq) if x is None else np.asarray(x, dtype=float).reshape(-1)
            if x.shape != (2 * nq,):
                return None
            if dm is not None:
                plant.set_payload(float(dm), set_const=False)
            plant.reset(q=x[:nq], qd=x[nq:])
            J = plant.pfl_torque(1.0) - plant.pfl_torque(0.0)  # tau = J v + b
        elif hasattr(plant, "mass_matrix") and hasattr(plant, "nq"):
            nq = plant.nq
            x = np.zeros(2 * nq) if x is None else np.asarray(x, dtype=float).reshape(-1)
            if x.shape != (2 * nq,):
                return None
            dyn = getattr(plant, "regularized", plant)
            M = np.asarray(dyn.mass_matrix(x[:nq], dm=dm), dtype=float)
            J = 1.0 / np.linalg.solve(M, np.eye(nq)[0])[0]
        else:
            return None
    except (ValueError, ArithmeticError, NumericalError, np.linalg.LinAlgError):
        return None
    J = float(J)
    return J if math.isfinite(J) and J > 0.0 else None


def check_sampled_loop(who: str, plant_name: str, J_model: float, J_plant: float, kp: float, kd: float,
                       period: float, *, observer_gain: float = 0.0, bandwidth: float = 0.0,
                       advice: str = "") -> StabilityLimit | None:
    """Warn with :class:`~rsip.errors.DesignWarning` when the sampled base loop of ``who`` (a
    controller that assumes ``J_model``) on ``plant_name`` (base inertia ``J_plant``) is predicted
    unstable (:func:`spectral_radius` ``>= 1``); the message names the ratio ``J_model / J_plant``
    and both bounds of the stable ratios (:func:`discrete_stability_limit`), the smallest hub
    inertia that would make it stable and ``advice``. Returns the limit when it warned, else None
    (one eigenvalue problem: cheap enough for every run)."""
    r = J_model / J_plant
    if spectral_radius(r, kp, kd, period, observer_gain, bandwidth) < 1.0:
        return None
    lim = discrete_stability_limit(J_model, J_plant, kp, kd, period, observer_gain=observer_gain,
                                   bandwidth=bandwidth)
    bounds = (f"{lim.min_stable_ratio:.4g} < J_model / J_plant < {lim.max_stable_ratio:.4g}"
              if math.isfinite(lim.max_stable_ratio) else f"J_model / J_plant > {lim.min_stable_ratio:.4g}")
    hub = (f"; a hub inertia J_r >= {lim.min_hub_inertia:.3g} kg m^2 known to both would make it stable"
           if 0.0 < lim.min_hub_inertia < math.inf else "")
    loop = f"kp = {kp:g}, kd = {kd:g}, period T = {period:g} s"
    if observer_gain > 0.0:
        loop += f", observer_gain = {observer_gain:g}"
    if bandwidth > 0.0:
        loop += f", bandwidth = {bandwidth:g} rad/s"
    warnings.warn(f"{who} on {plant_name}: the sampled base loop is predicted unstable (spectral radius "
                  f"{lim.spectral_radius:.4g} >= 1): J_model / J_plant = {r:.4g} (J_model = {J_model:.4g}, "
                  f"J_plant = {J_plant:.4g} kg m^2 at the initial state), stable only for {bounds} at {loop} "
                  f"(rsip.analysis.actuation.discrete_stability_limit){hub}{advice}", DesignWarning, stacklevel=5)
    return lim
