"""Small dense linear algebra for the compiled kernels: a symmetric eigen-solver.

:func:`sym_eig_jacobi` is the cyclic Jacobi method (Golub & Van Loan, *Matrix Computations*,
Sec. 8.5): rotate away each off-diagonal entry in turn until the off-diagonal mass is below
rounding. For the passive block ``M22`` of the collocated PFL (``m = nq - 1 <= 8``) it needs a
handful of sweeps of ``O(m^3)`` flops each and no allocation, where ``np.linalg.eigh`` in a numba
kernel pays a LAPACK call and two array allocations per evaluation. Jacobi is also accurate in the
small eigenvalues of a positive definite matrix relative to their size (Demmel & Veselic 1992),
which is what the Tikhonov-damped inverse ``w / (w^2 + lam^2)`` is sensitive to.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["sym_eig_jacobi", "JACOBI_MAX_SWEEPS", "JACOBI_REL_TOL"]

JACOBI_MAX_SWEEPS = 50  # far above need: quadratic convergence takes ~6-10 sweeps for m <= 8
JACOBI_REL_TOL = 1e-16  # an off-diagonal entry is zero once |a_pq| <= tol sqrt(|a_pp a_qq|)


@njit(cache=True)
def sym_eig_jacobi(A, w, V, S):
    """Eigen-decomposition of the symmetric ``A (m, m)`` (only read): eigenvalues ascending in
    ``w (m,)``, orthonormal eigenvectors in the columns of ``V (m, m)``; ``S (m, m)`` is scratch.

    Returns the number of sweeps used, or ``-1`` if the off-diagonal part did not fall below
    rounding within :data:`JACOBI_MAX_SWEEPS` sweeps (the decomposition is then the last
    iterate, still orthogonal).
    """
    m = A.shape[0]
    for i in range(m):
        for j in range(m):
            S[i, j] = A[i, j]
            V[i, j] = 1.0 if i == j else 0.0
    scale = 0.0
    for i in range(m):
        for j in range(m):
            scale = max(scale, abs(A[i, j]))
    floor = 1e-300 + 1e-32 * scale
    sweeps = -1
    for sweep in range(JACOBI_MAX_SWEEPS + 1):
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = S[p, q]
                app, aqq = S[p, p], S[q, q]
                # converged entry: below rounding relative to its own diagonal pair (what makes
                # the small eigenvalues relatively accurate), or negligible in absolute terms
                if abs(apq) <= JACOBI_REL_TOL * math.sqrt(abs(app * aqq)) or abs(apq) <= floor:
                    continue
                if sweep == JACOBI_MAX_SWEEPS:
                    rotated = True
                    break
                rotated = True
                tau = (aqq - app) / (2.0 * apq)
                t = (1.0 if tau >= 0.0 else -1.0) / (abs(tau) + math.sqrt(1.0 + tau * tau))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                # S <- J^T S J, with the symmetry: one pass over the other rows/columns
                for k in range(m):
                    if k != p and k != q:
                        skp, skq = S[k, p], S[k, q]
                        a = c * skp - s * skq
                        b = s * skp + c * skq
                        S[k, p] = a
                        S[p, k] = a
                        S[k, q] = b
                        S[q, k] = b
                S[p, p] = app - t * apq
                S[q, q] = aqq + t * apq
                S[p, q] = 0.0
                S[q, p] = 0.0
                for k in range(m):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
        if not rotated:
            sweeps = sweep
            break
    for i in range(m):
        w[i] = S[i, i]
    for i in range(1, m):  # insertion sort, ascending, carrying the columns of V
        j = i
        while j > 0 and w[j - 1] > w[j]:
            w[j - 1], w[j] = w[j], w[j - 1]
            for k in range(m):
                V[k, j - 1], V[k, j] = V[k, j], V[k, j - 1]
            j -= 1
    return sweeps
