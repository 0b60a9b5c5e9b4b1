"""An independent route to CP(n)'s blue-sky angle: the fold of the zero dynamics solved at 30 digits
with mpmath, from the paper's formulas alone (no rsip model code).

Tip-mass CP(n) (paper eqs. 2-3, 12-13, ``rho = 0``, ``phi = 0``): ``alpha(v) = theta_r + sum_i
theta_i v^(i+1) / (i+1)``; with the moments ``Ic_k, Is_k = int_0^1 v^k (cos, sin)(alpha(v)) dv`` and
``c_k = max(k, 1)`` (``d alpha / d q_k = v^k / c_k``), by 48-point Gauss-Legendre at the working
precision (the integrands are entire and slowly varying: 48 points carry more than 30 digits), the potential ``U = m_t g L Ic_0 + q^T K q / 2``
gives ``G_k = -m_t g L Is_k / c_k`` and ``dG_k/dq_j = -m_t g L Ic_(k+j) / (c_k c_j)``, and ``K =
k [1 / (i + j + 1)]`` on the curvature coordinates (eq. 13). The fold (Section IV) is where the
passive equilibrium ``G_sip + K_sip q_sip = 0`` at ``theta_r = theta_rd`` has a singular Hessian
``dG_sip/dq_sip + K_sip``: ``n + 1`` equations in ``(theta_rd, theta_0 .. theta_(n-1))``.
"""

from __future__ import annotations

import mpmath

from rsip.params import Params


def mp_fold(params: Params, n: int, dm: float, guess, *, dps: int = 30) -> list[float]:
    """``[theta_rd*, theta_0, .., theta_(n-1)]`` of the fold nearest ``guess`` (same layout), by
    mpmath's Newton (``findroot``) on the fold equations above at ``dps`` digits. ``params``: ``L, m, k, g`` are used (``rho = 0``, ``phi = 0`` assumed)."""
    if params.rho != 0.0 or params.phi != 0.0:
        raise ValueError("mp_fold covers the tip-mass model with phi = 0")
    with mpmath.workdps(dps):
        w = mpmath.mpf(params.m + dm) * mpmath.mpf(params.g) * mpmath.mpf(params.L)
        k = mpmath.mpf(params.k)
        c = [mpmath.mpf(max(i, 1)) for i in range(2 * n + 1)]
        gl = mpmath.calculus.quadrature.GaussLegendre(mpmath.mp).calc_nodes(5, mpmath.mp.prec)
        nodes = [((x + 1) / 2, wx / 2) for x, wx in gl]  # [-1, 1] -> [0, 1]

        def moments(x):
            th_r, th = x[0], x[1:]
            ic = [mpmath.mpf(0)] * (2 * n + 1)
            is_ = [mpmath.mpf(0)] * (n + 1)
            for v, wv in nodes:
                a = th_r + mpmath.fsum(th[i] * v ** (i + 1) / (i + 1) for i in range(n))
                ca, sa = wv * mpmath.cos(a), wv * mpmath.sin(a)
                p = mpmath.mpf(1)
                for j in range(2 * n + 1):
                    ic[j] += p * ca
                    if j <= n:
                        is_[j] += p * sa
                    p *= v
            return ic, is_

        def equations(*x):
            ic, is_ = moments(x)
            th = x[1:]
            eq = [-w * is_[a] / c[a] + k * mpmath.fsum(th[b - 1] / (a + b - 1) for b in range(1, n + 1))
                  for a in range(1, n + 1)]
            H = mpmath.matrix(n, n)
            for a in range(1, n + 1):
                for b in range(1, n + 1):
                    H[a - 1, b - 1] = -w * ic[a + b] / (c[a] * c[b]) + k / (a + b - 1)
            return [*eq, mpmath.det(H)]

        root = mpmath.findroot(equations, [mpmath.mpf(float(g)) for g in guess], tol=mpmath.mpf(10) ** (-dps + 4))
        return [float(r) for r in root]
