"""Composite Gauss-Legendre nodes on [0, 1] with a cumulative (spectral) integration matrix."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre

__all__ = ["NodeSet", "node_set", "panel_phase_limit"]


@dataclass(frozen=True, eq=False)
class NodeSet:
    """Quadrature on [0, 1].

    Attributes:
      s: nodes, ``(K,)``.
      w: weights, ``(K,)``; ``sum(w f(s)) ~ int_0^1 f``.
      Q: cumulative integration matrix, ``(K, K)``; ``Q @ f(s) ~ int_0^{s_k} f`` (built on first
        use: fine node sets for strongly curved states need only ``s`` and ``w``).
    """

    s: np.ndarray
    w: np.ndarray
    panels: int
    per_panel: int
    Qloc: np.ndarray  # the one-panel integration matrix on [-1, 1], (per_panel, per_panel)

    @property
    def Q(self) -> np.ndarray:
        Q = self.__dict__.get("_Q")
        if Q is None:
            N, h = self.per_panel, 1.0 / self.panels
            K = self.panels * N
            Q = np.zeros((K, K))
            for p in range(self.panels):
                rows = slice(p * N, (p + 1) * N)
                Q[rows, : p * N] = self.w[: p * N]
                Q[rows, rows] = self.Qloc * h / 2.0
            Q.setflags(write=False)
            object.__setattr__(self, "_Q", Q)
        return Q


@lru_cache(maxsize=32)
def node_set(panels: int, per_panel: int) -> NodeSet:
    """``panels`` equal panels with ``per_panel`` Gauss-Legendre points each."""
    if panels < 1 or per_panel < 1:
        raise ValueError(f"panels and per_panel must be >= 1, got {panels}, {per_panel}")
    x, wx = legendre.leggauss(per_panel)
    # Local integration matrix on [-1, 1]: int_{-1}^{x_k} l_j(x) dx for the Lagrange basis l_j,
    # built from Legendre polynomials (exact for degree < per_panel).
    V = legendre.legvander(x, per_panel - 1)
    Vint = np.empty_like(V)
    for j in range(per_panel):
        c = np.zeros(per_panel)
        c[j] = 1.0
        ci = legendre.legint(c, lbnd=-1.0)
        Vint[:, j] = legendre.legval(x, ci)
    Qloc = np.linalg.solve(V.T, Vint.T).T
    h = 1.0 / panels
    s = (np.arange(panels)[:, None] + (x + 1.0) / 2.0).reshape(-1) * h
    w = np.tile(wx * h / 2.0, panels)
    for a in (s, w, Qloc):
        a.setflags(write=False)
    return NodeSet(s=s, w=w, panels=panels, per_panel=per_panel, Qloc=Qloc)


@lru_cache(maxsize=64)
def panel_phase_limit(per_panel: int, tol: float = 1e-13) -> float:
    """Largest phase change ``Delta`` [rad] of ``cos``/``sin`` over one panel that a
    ``per_panel``-point Gauss-Legendre rule integrates to ``tol`` (relative to the integrand's
    size times the panel width).

    From the rule's error term ``f^(2N) h^(2N+1) (N!)^4 / ((2N + 1) ((2N)!)^3)`` with
    ``|f^(2N)| <= (Delta / h)^(2N)``: ``Delta^(2N) (N!)^4 / ((2N + 1) ((2N)!)^3) = tol``. For 16
    points and ``tol = 1e-13`` it is 19.8 rad; measured errors of CP's gravity against a 100x finer
    rule stay below 4e-14 up to 18 rad and reach 1e-12 at 20-22 rad.
    """
    N = int(per_panel)
    lg = math.log(tol) + math.log(2 * N + 1) + 3.0 * math.lgamma(2 * N + 1) - 4.0 * math.lgamma(N + 1)
    return math.exp(lg / (2 * N))
