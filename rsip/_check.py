"""Argument checks shared by :mod:`rsip.analysis`, :mod:`rsip.planning` and the simulators.

Every function that takes a model, a payload, an angle or a count rejects a bad one the same way:
a ``ValueError`` that names the argument and the valid range (STYLE rule 4). The value checks of
the parameters themselves are :func:`rsip.params.validate_range` and
:func:`rsip.params.validate_payload` (the one payload check); the helpers here add what needs a
model (``dm=None`` means ``model.params.dm``) or is specific to arrays of angles.

The size of a run is bounded here too, before anything is allocated: the caps
:data:`MAX_OUTPUTS`, :data:`MAX_VALUES`, :data:`MAX_SAMPLES` and :data:`MAX_CHAIN_STEPS`
(:func:`check_outputs`, :func:`check_samples`, :func:`check_count`), and the validated torque
range of a plant (:func:`torque_bound`), which both simulators refuse to leave.

This module sits at the bottom of the import graph: it imports numpy and :mod:`rsip.params` only.
"""

from __future__ import annotations

import math

import numpy as np

from rsip.params import validate_payload

__all__ = [
    "MAX_CHAIN_STEPS",
    "MAX_LOAD",
    "MAX_OUTPUTS",
    "MAX_SAMPLES",
    "MAX_VALUES",
    "PACE_FACTOR",
    "PACE_FACTOR_DIVERGING",
    "REQUIRED_METHODS",
    "TORQUE_RANGE",
    "check_angle",
    "check_count",
    "check_outputs",
    "check_samples",
    "check_int",
    "check_load_ratio",
    "check_model",
    "check_payload",
    "check_real",
    "grown",
    "load_ratio",
    "pace_exceeded",
    "stall_message",
    "torque_bound",
    "torque_scale",
]

# Largest load ratio (m + dm + rho L) g L / k for which the equilibrium searches are validated: CP and
# SP give the same folds to 1e-10 rad at the paper's rod for dm = 0, 1, 3, 10 kg (load 9.8 ... 108;
# tests/test_robustness_models.py re-checks dm = 10). Heavier loads coil the rod into equilibria
# with curvatures that the seed grid does not resolve (at dm = 1e3 kg no equilibrium is found at
# all, though a minimum always exists), so they are refused instead of answered wrongly. The
# elastica's and the chain's shooting searches use the same bound (beyond it their tip-angle grids
# under-resolve the coiled shapes, and their fold searches return angles of many turns).
MAX_LOAD = 110.0

MAX_OUTPUTS = 1_000_000
"""Most output samples of one run, ``(t_final - t0) / dt_out + 1`` (every plant): the recorded
trajectory then stays below ~0.2 GB for CP/SP (10 s at ``dt_out = 1e-5`` s)."""
MAX_VALUES = 50_000_000
"""Most values of one array a run records or draws in advance (400 MB of float64): output samples
times the state size (``2 n_links`` on the MuJoCo chain), and the chain's sensor noise
(control samples times ``2 (1 + n)``)."""
MAX_SAMPLES = 10_000_000
"""Most controller samples of one zero-order-hold run, ``(t_final - t0) / control_period``. On CP
and SP each sample restarts the integrator, so a run also needs at least as many steps as samples:
more samples than ``max_steps`` are refused as well."""
MAX_CHAIN_STEPS = 10_000_000
"""Most MuJoCo timesteps of one :meth:`rsip.mujoco.Chain.simulate` run, ``t_final / timestep``
(~10^4 s at the default 1 ms step; minutes of wall time)."""
TORQUE_RANGE = 1e6
"""The validated torque range of a plant is ``|tau| <= TORQUE_RANGE * torque_scale(params)``
(:func:`torque_bound`): an applied base torque beyond it is refused by every simulator."""

#: What the analysis uses of a model (the dynamics contract, :mod:`rsip.models.base`).
REQUIRED_METHODS = (
    "gravity",
    "gravity_jacobian",
    "stiffness_matrix",
    "damping_matrix",
    "mass_matrix",
    "input_matrix",
    "potential_energy",
)


def check_model(model) -> None:
    """Raise ``ValueError`` unless ``model`` offers what the analysis needs.

    Needs the methods in :data:`REQUIRED_METHODS`, an integer ``nq >= 2`` and ``params``; the
    first coordinate must be the actuated base angle ``theta_r`` (first column of the input
    matrix ``= e_0``, the ``S^T`` of eq. 31) and the passive stiffness block ``K[1:, 1:]`` must be
    positive definite (otherwise the equilibria are not bounded).
    """
    missing = [name for name in REQUIRED_METHODS if not callable(getattr(model, name, None))]
    for attr in ("nq", "params"):
        if getattr(model, attr, None) is None:
            missing.append(attr)
    if missing:
        raise ValueError(
            f"{type(model).__name__} lacks {', '.join(missing)}: the analysis needs a model with the "
            "dynamics contract of rsip.models.base.DynamicsModel"
        )
    nq = model.nq
    if isinstance(nq, bool) or not isinstance(nq, (int, np.integer)) or nq < 2:
        raise ValueError(f"model.nq must be an integer >= 2 (theta_r plus the soft coordinates), got {nq!r}")
    K = np.asarray(model.stiffness_matrix(), dtype=float)
    if K.shape != (nq, nq):
        raise ValueError(f"model.stiffness_matrix() must be ({nq}, {nq}), got {K.shape}")
    if np.any(K[0, 1:] != 0.0) or np.any(K[1:, 0] != 0.0):
        raise ValueError("the analysis assumes K = diag(k_r, K_22) (eq. 13/29): no elastic coupling of theta_r")
    if np.min(np.linalg.eigvalsh(0.5 * (K[1:, 1:] + K[1:, 1:].T))) <= 0.0:
        raise ValueError("the soft stiffness block K[1:, 1:] must be positive definite (params.k > 0)")
    A = np.asarray(model.input_matrix(), dtype=float)
    e0 = np.eye(nq)[0]
    if A.ndim != 2 or A.shape[0] != nq or not np.allclose(A[:, 0], e0, rtol=0.0, atol=1e-14):
        raise ValueError("the first input of the model must be the base torque acting on theta_r alone (S^T = e_0)")


def check_payload(model, dm) -> float:
    """Return ``dm`` [kg] as a float; ``ValueError`` naming ``dm`` unless it is a finite real
    number in ``[0, DM_MAX]`` (:func:`rsip.params.validate_payload`, the check ``Params.dm`` uses).

    ``None`` means ``model.params.dm``.
    """
    if dm is None:
        dm = model.params.dm
    return validate_payload(dm)


def load_ratio(params, dm: float, *, rho: float | None = None) -> float:
    """``(m + dm + rho L) g L / k``: gravity's torque over the bending stiffness (dimensionless;
    ``inf`` for ``k = 0``). ``rho`` [kg/m]: the line density of the rod solved (default
    ``params.rho``)."""
    rho = params.rho if rho is None else rho
    w = (params.m + dm + rho * params.L) * params.g * params.L
    return w / params.k if params.k > 0.0 else (0.0 if w == 0.0 else math.inf)


def check_load_ratio(params, dm, *, rho: float | None = None) -> float:
    """The one load-range check of every equilibrium and fold search (CP, SP, the chain, the
    elastica): ``dm`` [kg] through :func:`rsip.params.validate_payload` (``None``:
    ``params.dm``), then ``ValueError`` if :func:`load_ratio` exceeds :data:`MAX_LOAD`, naming the
    largest payload that is accepted. Returns ``dm`` as a float."""
    dm = validate_payload(params.dm if dm is None else dm)
    lam = load_ratio(params, dm, rho=rho)
    if not lam <= MAX_LOAD:
        rho_v = params.rho if rho is None else rho
        p = params
        dm_max = MAX_LOAD * p.k / (p.g * p.L) - p.m - rho_v * p.L if p.g * p.L > 0.0 else math.inf
        raise ValueError(
            f"dm = {dm} kg gives the load ratio (m + dm + rho L) g L / k = {lam:.4g} > {MAX_LOAD:g}, "
            "beyond which the equilibrium analysis is not validated (the rod coils into equilibria "
            "the search does not resolve); "
            + (f"for these parameters use dm <= {dm_max:.4g} kg" if dm_max >= 0.0 else
               "these parameters are too soft even without payload (raise k)")
        )
    return dm


def check_angle(name: str, value, *, lo: float = -math.pi, hi: float = math.pi) -> np.ndarray:
    """Angles as a float array; ``ValueError`` if any is non-finite or outside ``[lo, hi]`` (values
    within 1e-12 rad outside are rounding and are clipped onto the interval)."""
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if np.any(a < lo - 1e-12) | np.any(a > hi + 1e-12):
        raise ValueError(f"{name} = {value!r} is out of range; valid range [{lo:.6g}, {hi:.6g}] rad")
    return np.clip(a, lo, hi)


def check_real(name: str, value) -> float:
    """``value`` as a finite float; ``ValueError`` naming ``name`` otherwise (booleans refused)."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a real number, got {value!r}")  # noqa: TRY004
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def check_int(name: str, value, lo: int, hi: int) -> int:
    """``value`` as an int in ``[lo, hi]``; ``ValueError`` naming ``name`` otherwise (booleans and
    floats refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def check_count(subject: str, count: float, cap: int, *, what: str, hint: str, cap_name: str = "") -> int:
    """``count`` (a float, possibly huge or inf) as an int; ``ValueError`` starting with
    ``subject`` (the arguments and their values) when it exceeds ``cap`` (``what``: what is
    counted; ``cap_name``: where the cap is defined; ``hint``: how to fix it). Nothing is allocated."""
    if not count <= cap:  # also catches nan
        where = f" ({cap_name})" if cap_name else ""
        raise ValueError(f"{subject}: the run would need {count:.4g} {what}, more than the cap of "
                         f"{cap:,}{where}; {hint}")
    return int(count)


def check_outputs(t0: float, t_final: float, dt_out: float, *, state_size: int = 0,
                  names: tuple[str, str] = ("t_final", "dt_out")) -> int:
    """The number of output samples of a run on ``[t0, t_final]`` every ``dt_out`` [s] (the grid
    of :func:`rsip.simulate`, ``t_final`` included), checked against :data:`MAX_OUTPUTS` and,
    with ``state_size`` (values recorded per sample), against :data:`MAX_VALUES`. ``ValueError``
    naming ``names = (horizon, interval)``: the arguments as the caller spells them."""
    span = float(t_final) - float(t0)
    ratio = span / float(dt_out)
    n = math.floor(ratio + 1e-9) + 1 if math.isfinite(ratio) else math.inf
    t_name, dt_name = names
    subject = f"{t_name} = {float(t_final):g} s with {dt_name} = {float(dt_out):g} s"
    hint = f"raise {dt_name} or shorten {t_name}"
    check_count(subject, n, MAX_OUTPUTS, what="output samples", hint=hint,
                cap_name="rsip.sim.MAX_OUTPUTS")
    if state_size:
        check_count(subject, n * state_size, MAX_VALUES,
                    what=f"recorded values ({n:.4g} samples x {state_size} per sample)", hint=hint,
                    cap_name="rsip.sim.MAX_VALUES")
    return int(n)


def check_samples(t0: float, t_final: float, period: float, *, name: str = "control_period",
                  max_steps: int | None = None) -> int:
    """The number of zero-order-hold samples ``ceil((t_final - t0) / period)`` (the grid of
    :func:`rsip.control.base.hold_grid`), checked against :data:`MAX_SAMPLES` and, with
    ``max_steps`` (an integrator that restarts at every sample takes at least one step per
    sample), against ``max_steps``. ``ValueError`` naming ``name``."""
    span = float(t_final) - float(t0)
    ratio = span / float(period)
    n = math.ceil(ratio - 1e-9) if math.isfinite(ratio) else math.inf
    hint = f"raise {name} or shorten the run"
    check_count(f"{name} = {float(period):g} s over t_final - t0 = {span:g} s", n, MAX_SAMPLES,
                what="controller samples", hint=hint, cap_name="rsip.sim.MAX_SAMPLES")
    if max_steps is not None and n > max_steps:
        raise ValueError(f"{name} = {period:g} s gives {n:,} controller samples over {span:g} s, and "
                         f"every sample restarts the integrator: more than max_steps = {max_steps:,} "
                         f"steps can never fit; {hint}, or raise max_steps")
    return max(1, int(n))


def torque_scale(params, dm: float | None = None) -> float:
    """A plant's torque scale [N m]: ``max(1 N m, k, k_r, g' (J_r / L + (m + dm + rho L) L))``
    with ``g' = max(g, 1 m/s^2)``, the larger of its elastic torque per radian and the torque that
    gives its inertia about the base (hub included) an acceleration of ``g' / L``. ``dm``: the
    payload [kg], default ``params.dm``."""
    dm = params.dm if dm is None else float(dm)
    g = max(float(params.g), 1.0)
    L = float(params.L)
    inertial = g * (float(params.J_r) / L + (float(params.m) + dm + float(params.rho) * L) * L)
    return max(1.0, float(params.k), float(params.k_r), inertial)


def torque_bound(params, dm: float | None = None) -> float:
    """The largest applied base torque [N m] a simulator accepts: ``TORQUE_RANGE *
    torque_scale(params, dm)`` (~1e7 N m for the paper's rod). A torque beyond it accelerates the
    rod's inertia a million times past gravity's scale: the integrator's steps collapse to
    rounding (a run that never ends) or MuJoCo discards it; either way it is no physics the
    models were validated for, so the run stops with a :class:`rsip.errors.SimulationError`."""
    return TORQUE_RANGE * torque_scale(params, dm)


PACE_FACTOR = 1000.0
"""A run stops early when, at the pace of its last steps, the rest of the horizon would take more
than ``PACE_FACTOR`` times the steps left to it (:func:`pace_exceeded`): the step size has
collapsed, and waiting for ``max_steps`` only costs time. A stiff but sound phase (a snap) slows
a run by far less than this factor."""
PACE_FACTOR_DIVERGING = 10.0
"""The factor of :data:`PACE_FACTOR` for a run whose largest velocity or torque has grown a
hundredfold (:func:`grown`): a diverging loop stops as soon as it cannot finish."""


def grown(qd_from: float, qd_to: float, tau_from: float = 0.0, tau_to: float = 0.0) -> bool:
    """Whether the largest velocity (``qd_from`` at the start, ``qd_to`` now [rad/s]) or the torque
    (``tau_from``, ``tau_to`` [N m]) grew by more than 100 times (from at least 1 rad/s, 1 N m)."""
    return qd_to > 100.0 * max(qd_from, 1.0) or tau_to > 100.0 * max(tau_from, 1.0)


def pace_exceeded(t: float, t_final: float, steps: float, elapsed: float, steps_left: float, *,
                  diverging: bool = False) -> float | None:
    """The steps the rest of the run ``[t, t_final]`` would take at the pace of the last ``steps``
    accepted steps over ``elapsed`` seconds, when that is more than :data:`PACE_FACTOR` times
    ``steps_left`` (:data:`PACE_FACTOR_DIVERGING` times when ``diverging``); else None (also when
    too few steps were taken to judge)."""
    if steps < 100 or t >= t_final:
        return None
    projected = (t_final - t) * steps / elapsed if elapsed > 0.0 else math.inf
    factor = PACE_FACTOR_DIVERGING if diverging else PACE_FACTOR
    return projected if projected > factor * max(steps_left, 1.0) else None


def stall_message(*, t: float, t_final: float, steps: float, elapsed: float, projected: float | None,
                  steps_left: float, qd_from: float, qd_to: float, tau_from: float = 0.0,
                  tau_to: float = 0.0) -> str:
    """Why a run cannot finish, for a :class:`rsip.errors.SimulationError`: the collapsed step
    (mean of the last ``steps`` steps over ``elapsed`` s) and, when the largest velocity or the
    torque grew a hundredfold (:func:`grown`), that the closed loop diverges (the tolerances are
    not the cause)."""
    h = elapsed / steps if steps > 0 else 0.0
    need = ("" if projected is None
            else f", the remaining {t_final - t:.4g} s would take ~{projected:.3g} steps")
    text = (f"the step size collapsed to {h:.3g} s (mean of the last {int(steps):,} steps){need}, "
            f"more than the {int(steps_left):,} left of max_steps")
    if grown(qd_from, qd_to, tau_from, tau_to):
        what = []
        if qd_to > 100.0 * max(qd_from, 1.0):
            what.append(f"max |qd| grew from {qd_from:.3g} to {qd_to:.3g}")
        if tau_to > 100.0 * max(tau_from, 1.0):
            what.append(f"|tau| from {tau_from:.3g} to {tau_to:.3g} N m")
        return (f"{text}: the closed loop diverges ({', '.join(what)}); tighter or looser tolerances do not "
                "help: check the controller against this plant (design model, gains, control period)")
    return (f"{text}; the state does not grow, so the dynamics are stiff or discontinuous here: raise "
            "max_steps, or look for a discontinuity of the input")
