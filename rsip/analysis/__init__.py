"""Structural analysis of the R-SIP (paper Sections III-C and III-D, Figs. 2, 3, 4).

* :mod:`~rsip.analysis.equilibria`: equilibria under constant torque (eq. 31, Fig. 2) and of the
  zero dynamics (eq. 46, Fig. 4) by pseudo-arclength continuation; folds (the blue-sky angle
  ``theta_rd*``) by the extended system. Built on :mod:`~rsip.analysis.continuation` (the generic
  continuation core, also used by :mod:`rsip.planning`), :mod:`~rsip.analysis.problems` (the two
  problems and the Hessian of eq. 32) and :mod:`~rsip.analysis.results` (maps, folds, tables).
* :mod:`~rsip.analysis.stability`: classification of equilibria by eq. (32), Morse index.
* :mod:`~rsip.analysis.controllability`: linearisation (eq. 35) and PBH controllability margins.
* :mod:`~rsip.analysis.conditioning`: ``cond(M)`` maps (Fig. 3a) and evaluation cost (Fig. 3b).

Every function works on any model with the dynamics contract (``theta_r`` first). Every payload
argument is ``dm=None``: the model's own ``params.dm``; a number is the whole payload at the tip [kg]
and replaces it (as in the models' ``mass_matrix(q, dm=...)``).
"""

from rsip.analysis.conditioning import (
    ConditionGrid,
    CostTable,
    condition_grid,
    evaluation_cost,
    fig3a_study,
    mass_null_vector,
)
from rsip.analysis.controllability import (
    Controllability,
    ControllabilityScan,
    Linearization,
    controllability,
    controllability_scan,
    linearize,
)
from rsip.analysis.equilibria import (
    Branch,
    CriticalAngleMap,
    Equilibrium,
    EquilibriumMap,
    EquilibriumTable,
    Fold,
    critical_angle,
    critical_angle_map,
    multistart_equilibria,
    solve_fold,
    torque_equilibria,
    trace_torque_equilibria,
    trace_zero_dynamics,
    zero_dynamics_equilibria,
    zero_dynamics_sweep,
)
from rsip.analysis.stability import Stability, classify, potential_hessian, stability

__all__ = [
    "Branch",
    "ConditionGrid",
    "Controllability",
    "ControllabilityScan",
    "CostTable",
    "CriticalAngleMap",
    "Equilibrium",
    "EquilibriumMap",
    "EquilibriumTable",
    "Fold",
    "Linearization",
    "Stability",
    "classify",
    "condition_grid",
    "controllability",
    "controllability_scan",
    "critical_angle",
    "critical_angle_map",
    "evaluation_cost",
    "fig3a_study",
    "linearize",
    "mass_null_vector",
    "multistart_equilibria",
    "potential_hessian",
    "solve_fold",
    "stability",
    "torque_equilibria",
    "trace_torque_equilibria",
    "trace_zero_dynamics",
    "zero_dynamics_equilibria",
    "zero_dynamics_sweep",
]
