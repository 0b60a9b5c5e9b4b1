"""Transfer studies: what is designed on a cheap model (CP, SP), run on other plants (the chain).

* :mod:`~rsip.transfer.plants`: the plant specs (``"CP"``, ``"chain:41:J_r=0.01"``) and their parsing.
* :mod:`~rsip.transfer.controllers`: the controller designs by name (:data:`CONTROLLERS`:
  ``"exact"``, ``"paper"``, ``"robust"``).
* :mod:`~rsip.transfer.study`: :func:`transfer_study` and its result :class:`TransferStudy`.
* :mod:`~rsip.transfer.monte_carlo`: :func:`monte_carlo` (one fixed design on plants drawn from a
  tolerance) and its result :class:`MonteCarloStudy`.
"""

from rsip.transfer.controllers import CONTROLLERS, ControllerDesign, Design, controller_names
from rsip.transfer.monte_carlo import MonteCarloStudy, monte_carlo
from rsip.transfer.orders import PLAN_ORDER_KEYS, plan_orders_on_chain
from rsip.transfer.plants import PlantSpec, parse_plant, parse_plants
from rsip.transfer.study import (
    DEFAULT_TRACKING_TOL,
    PLAN_NAMES,
    ROW_KEYS,
    TransferStudy,
    error_window_start,
    run_metrics,
    staged_outputs,
    transfer_study,
)

__all__ = [
    "CONTROLLERS",
    "DEFAULT_TRACKING_TOL",
    "PLAN_NAMES",
    "PLAN_ORDER_KEYS",
    "ROW_KEYS",
    "ControllerDesign",
    "Design",
    "MonteCarloStudy",
    "PlantSpec",
    "TransferStudy",
    "controller_names",
    "error_window_start",
    "monte_carlo",
    "parse_plant",
    "parse_plants",
    "plan_orders_on_chain",
    "run_metrics",
    "staged_outputs",
    "transfer_study",
]
