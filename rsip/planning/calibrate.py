"""A pick-and-place plan that transfers: calibrate on the plant what the model gets wrong.

A plan made on CP (:func:`rsip.planning.plan_pick_and_place`) fixes two hold angles from CP's
statics: ``theta_rd1`` puts the unloaded rod's unique rest tip at the pick point, ``theta_rd2``
the loaded one's at the place point, and the snap comes where CP's loaded branch folds,
``theta_rd*(m_obj) = 2.025 rad``. The converged rod (the MuJoCo chain) has other statics: its
fold is at 1.853 rad, and its rest tip at CP's ``theta_rd2`` lies 13 mm from CP's place point
(N = 41). Since the place phase holds the base where the loaded rod has a single equilibrium,
the final tip depends on ``theta_rd2`` and the plant's statics only, never on the snap's timing:
the place error on the plant is a statics error.

Two things a user can measure on the real plant fix it:

* :func:`calibrate_fold`: a slow ramp of the base (under the plant's own base servo) with the
  payload held, and the snap detected in the measured motion (:func:`rsip.planning.detect_snaps`):
  the plant's fold angle, which says when the snap comes (``t_fold``) and bounds where the hold
  angles may go (they must stay on the single-equilibrium side of it).
* :func:`calibrated_plan`: the hold angles re-chosen on the plant's rest states, the tip of its
  unique stable equilibrium at ``theta_rd`` (for the chain, :meth:`rsip.mujoco.Chain.
  static_equilibria`; on a real rig, the measured rest tip), by a 1-D search along that curve
  for the point nearest the user's pick and place points. The plan keeps the CP plan's task
  (grasp time, sigmoid, ramp rate, hold) and its model; only the angles, the rest states and the
  fold come from the plant.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize

from rsip.params import validate_payload, validate_range
from rsip.planning.pick_place import PickPlacePlan, equilibrium_state
from rsip.planning.snap import detect_snaps
from rsip.references import RampReference

__all__ = ["FoldCalibration", "calibrate_fold", "calibrated_plan", "plant_rest_state"]


def _is_chain(plant) -> bool:
    return hasattr(plant, "static_equilibria") and hasattr(plant, "pfl_torque")


def plant_rest_state(plant, theta_rd: float, dm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The plant's unique stable rest state with the base held at ``theta_rd`` and payload ``dm``
    [kg] (``None``: the plant's ``params.dm``): ``(q, tip)``, ``q`` in CP coordinates ``(nq,)`` (the
    chain's fitted ones), ``tip (2,)`` [m].

    ``plant``: a :class:`rsip.mujoco.Chain` (its statics) or a model (its zero-dynamics
    equilibria). ValueError if ``theta_rd`` is not in the plant's single-equilibrium region."""
    theta_rd = validate_range("theta_rd", theta_rd, lo=-math.pi, hi=math.pi)
    dm = validate_payload(plant.params.dm if dm is None else dm)
    if _is_chain(plant):
        stable = [e for e in plant.static_equilibria(theta_rd, dm) if e.stable]
        if len(stable) != 1:
            raise ValueError(f"theta_rd = {theta_rd:.4f}: the chain has {len(stable)} stable equilibria at "
                             f"dm = {dm} (a hold angle needs exactly one)")
        return np.asarray(stable[0].reduced, dtype=float), np.asarray(stable[0].tip, dtype=float)
    q = equilibrium_state(plant, theta_rd, dm=dm)[: plant.nq]
    return q, np.asarray(plant.tip_position(q), dtype=float)


@dataclass(frozen=True, eq=False)
class FoldCalibration:
    """A fold measured on the plant by a slow ramp (:func:`calibrate_fold`).

    Attributes:
      theta_fold: base angle at the snap's onset [rad] (the fold, late by the ramp's delay of
        the jump, ``~ rate^(2/3)``); critical_angle: ``|theta_fold|``.
      snap_time, onset_time: the snap's zero crossing and onset [s].
      theta_from, theta_to, rate, dm: the ramp [rad, rad/s] and the payload [kg].
      trajectory: the measured run.
    """

    theta_fold: float
    snap_time: float
    onset_time: float
    theta_from: float
    theta_to: float
    rate: float
    dm: float
    trajectory: Any

    @property
    def critical_angle(self) -> float:
        return abs(self.theta_fold)


def calibrate_fold(plant, *, theta_from: float, theta_to: float, dm: float | None = None, rate: float = 0.02,
                   t_settle: float = 5.0, kp: float = 1.0, kd: float = math.sqrt(3.0),
                   dt_out: float = 0.01) -> FoldCalibration:
    """Measure the plant's fold: ramp the base from ``theta_from`` to ``theta_to`` at ``rate``
    with the payload ``dm`` [kg] held (``None``: the plant's ``params.dm``), and find the snap in
    the measured motion.

    The run starts at rest in the plant's unique equilibrium at ``theta_from``, holds it for
    ``t_settle`` [s], ramps, and holds ``theta_to`` for 5 s. The base follows the ramp under the
    plant's base servo: on a :class:`rsip.mujoco.Chain` its exact PFL, on a model the collocated
    PFL of that model, both with the PD gains ``kp, kd`` of eq. (45).

    Raises:
      ValueError: bad arguments, ``theta_from`` not in a single-equilibrium region, or no snap
        on the ramp (then the ramp does not cross a fold).
    """
    theta_from = validate_range("theta_from", theta_from, lo=-math.pi, hi=math.pi)
    theta_to = validate_range("theta_to", theta_to, lo=-math.pi, hi=math.pi)
    if theta_from == theta_to:
        raise ValueError("theta_from and theta_to must differ (the ramp must move)")
    dm = validate_range("dm", plant.params.dm if dm is None else dm, lo=0.0, hi=1e3)
    rate = validate_range("rate", rate, lo=0.0, lo_open=True, hi=10.0)
    t_settle = validate_range("t_settle", t_settle, lo=0.0, hi=1e4)
    ref = RampReference(start=theta_from, end=theta_to, t_start=t_settle, rate=rate)
    t_final = round(ref.t_end + 5.0, 2)
    q0, _ = plant_rest_state(plant, theta_from, dm)
    if _is_chain(plant):
        stable = [e for e in plant.static_equilibria(theta_from, dm) if e.stable]
        tr = plant.simulate(t_final=t_final, reference=ref, kp=kp, kd=kd, payload=dm, qpos0=stable[0].qpos,
                            dt_out=dt_out)
    else:
        from rsip.control import CollocatedPFL
        from rsip.sim import simulate

        ctrl = CollocatedPFL(plant, reference=ref, kp=kp, kd=kd)
        tr = simulate(plant, t_final=t_final, x0=np.r_[q0, np.zeros(plant.nq)], controller=ctrl, payload=dm,
                      dt_out=dt_out)
    snaps = [s for s in detect_snaps(tr) if s.time >= t_settle]
    if not snaps:
        raise ValueError(f"no snap while ramping theta_rd from {theta_from:.4f} to {theta_to:.4f} rad at dm = {dm}: "
                         "the ramp crosses no fold (ramp farther)")
    s = snaps[0]
    i = int(np.searchsorted(tr.t, s.t_onset))
    return FoldCalibration(theta_fold=float(tr.q[min(i, len(tr.t) - 1), 0]), snap_time=float(s.time),
                           onset_time=float(s.t_onset), theta_from=theta_from, theta_to=theta_to, rate=rate, dm=dm,
                           trajectory=tr)


def _nearest_rest(plant, target, dm, lo, hi, sign) -> tuple[float, np.ndarray, np.ndarray, float]:
    """Hold angle in ``sign * [lo, hi]`` whose rest tip is nearest ``target``: (theta, q, tip, d)."""

    def dist(a):
        return float(np.linalg.norm(plant_rest_state(plant, sign * a, dm)[1] - target))

    grid = np.linspace(lo, hi, 13)
    d = [dist(a) for a in grid]
    k = int(np.argmin(d))
    a_lo, a_hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    res = optimize.minimize_scalar(dist, bounds=(a_lo, a_hi), method="bounded", options={"xatol": 1e-7})
    th = float(sign * res.x)
    q, tip = plant_rest_state(plant, th, dm)
    return th, q, tip, float(np.linalg.norm(tip - target))


def calibrated_plan(plan: PickPlacePlan, plant, *, fold: FoldCalibration | None = None, margin: float = 0.05,
                    theta_max: float = math.pi) -> PickPlacePlan:
    """``plan`` with its hold angles and fold re-made on ``plant`` (see the module documentation).

    Args:
      plan: a plan from :func:`rsip.planning.plan_pick_and_place` (its task, targets and model).
      plant: a :class:`rsip.mujoco.Chain` or a model.
      fold: the plant's loaded fold from :func:`calibrate_fold` (payload ``plan.m_obj``); None:
        the chain's statics (:meth:`~rsip.mujoco.Chain.blue_sky_angle`) or the model's
        critical angle.
      margin: the hold angles keep ``|theta_rd| >= fold + margin`` [rad] (the unloaded pick angle:
        the plant's unloaded fold + margin).

    Returns:
      a :class:`PickPlacePlan` whose ``theta_rd1, theta_rd2, reference, x0, q_pick, q_place,
      pick_point, place_point`` (the plant's rest tips), offsets to the user's points,
      ``critical_*``, ``theta_fold`` and ``t_fold`` come from the plant; ``predicted_delay`` is
      nan (the normal form is the model's) and the branch arrays are empty.
    """
    if not isinstance(plan, PickPlacePlan):
        raise ValueError(f"plan must be a PickPlacePlan, got {type(plan).__name__}")  # noqa: TRY004
    margin = validate_range("margin", margin, lo=0.0, hi=1.0)
    if _is_chain(plant):
        crit0 = float(plant.blue_sky_angle(0.0))
        crit_m = float(plant.blue_sky_angle(plan.m_obj))
    else:
        from rsip.analysis import critical_angle

        crit0 = float(critical_angle(plant, dm=0.0))
        crit_m = float(critical_angle(plant, dm=plan.m_obj))
    if fold is not None:
        if not isinstance(fold, FoldCalibration):
            raise ValueError(f"fold must be a FoldCalibration, got {type(fold).__name__}")  # noqa: TRY004
        if abs(fold.dm - plan.m_obj) > 1e-12:
            raise ValueError(f"fold was calibrated at dm = {fold.dm}, the plan's payload is m_obj = {plan.m_obj}")
        crit_m = fold.critical_angle
    if not (math.isfinite(crit0) and math.isfinite(crit_m)):
        raise ValueError(f"the plant has no fold (theta* = {crit0}, {crit_m}): nothing to snap through")
    s = int(np.sign(plan.theta_rd1))
    pick_t = plan.pick_target if plan.pick_target is not None else plan.pick_point
    place_t = plan.place_target if plan.place_target is not None else plan.place_point
    th1, q1, tip1, d1 = _nearest_rest(plant, np.asarray(pick_t), 0.0, crit0 + margin, theta_max, s)
    th2, q2, tip2, d2 = _nearest_rest(plant, np.asarray(place_t), plan.m_obj, crit_m + margin, theta_max, -s)
    reference = RampReference(start=th1, end=th2, t_start=plan.t_act, rate=plan.rate)
    theta_fold = -s * crit_m
    hold = plan.t_final - plan.reference.t_end
    nq = q1.shape[0]
    return dataclasses.replace(
        plan, theta_rd1=th1, theta_rd2=th2, critical_unloaded=crit0, critical_loaded=crit_m, theta_fold=theta_fold,
        t_fold=reference.time_at(theta_fold), predicted_delay=math.nan, reference=reference,
        x0=np.r_[q1, np.zeros(nq)], t_final=reference.t_end + hold, q_pick=q1, q_place=q2,
        pick_point=tip1, place_point=tip2, pick_target=None if plan.pick_target is None else np.asarray(pick_t),
        place_target=None if plan.place_target is None else np.asarray(place_t), pick_offset=d1, place_offset=d2,
        q_fold=np.full(nq, math.nan), fold_normal_form={}, branch_thetas=np.zeros(0), branch_qs=np.zeros((0, nq)))
