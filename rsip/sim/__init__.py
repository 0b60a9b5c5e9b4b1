"""The simulation driver, one package for every plant: :func:`simulate` and its two routes.

* :mod:`rsip.sim.api`: :func:`simulate` itself: the checks of its arguments, the choice of route
  (``backend=``), the plants with a driver of their own (:class:`rsip.mujoco.Chain`), and the
  scipy route (``backend="reference"``, or ``"auto"`` when a run has no compiled form).
* :mod:`rsip.sim.compiled`: the compiled route: the plan of a run (the compiled forms of plant,
  controller, reference and payload) and rsip's compiled Radau IIA around the kernels of
  :mod:`rsip.fast`.
* :mod:`rsip.sim.trajectory`: :class:`Trajectory`, what a run returns.
* :mod:`rsip.sim.warmup`: ``python -m rsip.sim.warmup`` compiles every kernel the public API runs
  (a command that drives every plant, the chain included: it sits in the outputs layer of
  ``docs/architecture.md``, and nothing imports it).

The driver sits above the models and the controllers and imports them; :mod:`rsip.fast` (the
compiled kernels) imports nothing from here.
"""

from rsip.sim.api import (
    ATOL_RANGE,
    BACKENDS,
    MAX_CHAIN_STEPS,
    MAX_OUTPUTS,
    MAX_SAMPLES,
    MAX_STEPS,
    MAX_VALUES,
    PACE_STEPS,
    RTOL_RANGE,
    TORQUE_RANGE,
    constant_payload,
    simulate,
)
from rsip.sim.trajectory import Trajectory

__all__ = ["Trajectory", "simulate", "constant_payload", "BACKENDS", "RTOL_RANGE", "ATOL_RANGE", "MAX_STEPS",
           "MAX_OUTPUTS", "MAX_VALUES", "MAX_SAMPLES", "MAX_CHAIN_STEPS", "TORQUE_RANGE", "PACE_STEPS"]
