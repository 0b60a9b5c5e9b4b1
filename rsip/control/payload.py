"""Time-varying tip payloads ``dm(t)`` [kg] for :func:`rsip.simulate` (paper Section V-A).

A payload is a callable ``dm(t)`` taking a float or an array of times (the result has its shape)
and may offer ``compiled_form() -> (law, parameters)`` for the compiled backend
(:mod:`rsip.sim.compiled`); without one a run with it goes to scipy's integrators.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import special

from rsip.errors import UnsupportedModel
from rsip.params import validate_payload, validate_range

__all__ = ["SigmoidPayload"]


@dataclass(frozen=True)
class SigmoidPayload:
    """``dm(t) = m_obj / (1 + exp(-a (t - t_act)))`` [kg] (Section V-A, typo corrected)."""

    m_obj: float
    a: float
    t_act: float

    def __post_init__(self):
        validate_payload(self.m_obj, name="m_obj")
        validate_range("a", self.a, lo=0.0, lo_open=True, hi=1e6)
        validate_range("t_act", self.t_act, lo=0.0, hi=1e7)

    def __call__(self, t):
        v = self.m_obj * special.expit(self.a * (np.asarray(t, dtype=float) - self.t_act))
        return float(v) if np.ndim(v) == 0 else v

    def compiled_form(self) -> tuple[str, np.ndarray]:
        """``("sigmoid", [m_obj, a, t_act])``; a subclass that changes ``__call__`` has none."""
        if type(self).__call__ is not SigmoidPayload.__call__:
            raise UnsupportedModel(f"payload {type(self).__name__} overrides SigmoidPayload.__call__: "
                                   "it has no compiled form")
        return "sigmoid", np.array([self.m_obj, self.a, self.t_act], dtype=float)
