"""Composite Gauss-Legendre nodes on [0, 1] with a cumulative (spectral) integration matrix."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre

__all__ = ["NodeSet", "node_set"]


@dataclass(frozen=True, eq=False)
class NodeSet:
    """Quadrature on [0, 1].

    Attributes:
      s: nodes, ``(K,)``.
      w: weights, ``(K,)``; ``sum(w f(s)) ~ int_0^1 f``.
      Q: cumulative integration matrix, ``(K, K)``; ``Q @ f(s) ~ int_0^{s_k} f``.
    """

    s: np.ndarray
    w: np.ndarray
    Q: np.ndarray
    panels: int
    per_panel: int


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
    s = np.concatenate([(p + (x + 1.0) / 2.0) * h for p in range(panels)])
    w = np.tile(wx * h / 2.0, panels)
    K = panels * per_panel
    Q = np.zeros((K, K))
    for p in range(panels):
        rows = slice(p * per_panel, (p + 1) * per_panel)
        Q[rows, : p * per_panel] = w[: p * per_panel]
        Q[rows, rows] = Qloc * h / 2.0
    for a in (s, w, Q):
        a.setflags(write=False)
    return NodeSet(s=s, w=w, Q=Q, panels=panels, per_panel=per_panel)
