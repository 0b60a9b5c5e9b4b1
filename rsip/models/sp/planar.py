"""The planar formulation of :class:`~rsip.models.sp.StrainModel` (``formulation="se2"``).

It applies when every strain mode lies in the plane of motion (``kz, sx, sy``), gravity lies in
that plane and ``coriolis="christoffel"``. SO(2) commutes, so the section angle is linear in
``q`` and the bracket of two planar twists is a pure translation: every Magnus step is a
polynomial in ``q``, precomputed once per structure and shared (:func:`magnus_tables`), positions are
complex numbers ``x + i y``, and the terms follow from world-frame point Jacobians
``p_k = sum_{j<k} u_j dp_j`` with ``u_j = exp(i a_j)`` and ``dp_j = Omega_v phi(Omega_w)``
(:func:`rsip.lie.se2_phi`), with no sequential products of step exponentials.

Its tables live on the model, where the compiled packer :mod:`rsip.models.sp_kernel` (the kernel
:mod:`rsip.fast.sp` is a loop port of :meth:`PlanarFormulation.terms`) and the compiled static
terms read them: ``_Zw1 (S, nq)`` the step angles' Jacobian, ``_W3``/``_W2`` the Magnus
polynomials as real weights of the monomials of ``x = [1, q]``, ``_r`` their degree,
``_A_nodes (K, nq)`` / ``_A_steps (S, nq)`` the section angles' Jacobian, ``_AZ`` both side by
side, ``_Irot0`` / ``_Irot_tip`` the rotational inertia of the mass nodes. The formulation is
tested against the spatial one (:mod:`rsip.models.sp.spatial`) in ``tests/test_sp.py``.
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from rsip import lie
from rsip.models.sp.formulation import Formulation, base_pose

if TYPE_CHECKING:
    from rsip.models.sp.base import StrainModel

__all__ = ["MAGNUS_CACHE_SIZE", "PLANAR", "MagnusTables", "PlanarFormulation", "magnus_tables"]


def _phi_taylor(n: int = 16) -> np.ndarray:
    """Taylor coefficients of ``phi, phi', phi''`` (``phi(w) = sum (i w)^k / (k + 1)!``) as a real
    ``(n, 6)`` table: columns ``(re, im)`` of each, so that ``powers @ table`` views as complex."""
    c = np.array([1j**k / math.factorial(k + 1) for k in range(n + 2)])
    k = np.arange(n)
    cols = [c[:n], (k + 1) * c[1 : n + 1], (k + 1) * (k + 2) * c[2 : n + 2]]
    return np.stack([v for col in cols for v in (col.real, col.imag)], axis=-1)


_PHI_TAYLOR = _phi_taylor()


class _Poly:
    """Polynomial in ``q`` with Lie-algebra coefficients, one array per degree ``r``:
    ``terms[r]`` of shape ``(S, d, nq, ..., nq)`` (``r`` trailing q axes); used once per structure
    (:func:`magnus_tables`) to turn the Magnus formulas of every sub-step into polynomials in ``q``."""

    def __init__(self, terms: dict[int, np.ndarray], f: np.ndarray):
        self.terms = terms
        self.f = f  # structure constants [a, b]_k = f_kij a_i b_j

    def __add__(self, other: _Poly) -> _Poly:
        out = dict(self.terms)
        for r, a in other.terms.items():
            out[r] = out[r] + a if r in out else a
        return _Poly(out, self.f)

    def __sub__(self, other: _Poly) -> _Poly:
        return self + (-1.0) * other

    def __rmul__(self, c: float) -> _Poly:
        return _Poly({r: c * a for r, a in self.terms.items()}, self.f)

    def bracket(self, other: _Poly) -> _Poly:
        """``[self, other]`` term by term; a product that vanishes (a zero coefficient of ``f`` or
        an all-zero component, as the angular part of a bracket in se(2)) is skipped, and a term
        that is zero altogether is left out."""
        out: dict[int, np.ndarray] = {}
        for r1, a in self.terms.items():
            for r2, b in other.terms.items():
                c = _bracket_term(self.f, a, b)
                if c is None:
                    continue
                r = r1 + r2
                out[r] = out[r] + c if r in out else c
        return _Poly(out, self.f)


def _bracket_term(f: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """``c_k = sum_ij f_kij a_i (x) b_j`` for the coefficients ``a (S, d, ...)`` and ``b (S, d, ...)``
    (outer product over their q axes), ``(S, d, *a.shape[2:], *b.shape[2:])``; None when zero.
    Only the non-zero ``f_kij`` with non-zero components enter: for se(2), two per row, so each
    entry is the one rounding of the sum of two products, as the full contraction gives it."""
    S, d = a.shape[:2]
    A, B = a.reshape(S, d, -1), b.reshape(S, d, -1)
    live_a, live_b = np.any(A != 0.0, axis=(0, 2)), np.any(B != 0.0, axis=(0, 2))
    c = None
    for k in range(f.shape[0]):
        acc = None
        for i, j in zip(*np.nonzero(f[k])):
            if live_a[i] and live_b[j]:
                t = f[k, i, j] * (A[:, i, :, None] * B[:, j, None, :])
                acc = t if acc is None else acc + t
        if acc is not None:
            if c is None:
                c = np.zeros((S, d, A.shape[2], B.shape[2]))
            c[:, k] = acc
    return None if c is None else c.reshape((S, d) + a.shape[2:] + b.shape[2:])


def _se2_structure() -> np.ndarray:
    """Structure constants of se(2) in the coordinates ``(w, v_x, v_y)`` (se(3) rows 2, 3, 4)."""
    f = np.zeros((3, 3, 3))
    f[1, 0, 2], f[1, 2, 0] = -1.0, 1.0
    f[2, 0, 1], f[2, 1, 0] = 1.0, -1.0
    return f


def _symmetrize(a: np.ndarray, r: int) -> np.ndarray:
    """Symmetrize the last ``r`` axes."""
    if r < 2:
        return a
    lead = a.ndim - r
    perms = list(itertools.permutations(range(lead, a.ndim)))
    return sum(np.transpose(a, tuple(range(lead)) + p) for p in perms) / len(perms)


def _mm(X: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``X @ W`` for a constant 2-D ``W`` as one GEMM over all leading axes of ``X``."""
    return (X.reshape(-1, X.shape[-1]) @ W).reshape(X.shape[:-1] + (W.shape[-1],))


class MagnusTables(NamedTuple):
    """The planar Magnus polynomials of one structure (grid, strain basis, Magnus order), as
    :meth:`PlanarFormulation.build` stores them on a model; every array is read-only.

    Attributes:
      Zw1: the step angles' Jacobian ``(S, nq)``: ``Omega_w = Zw1 q``.
      r: the degree of the symmetric tensor ``T`` of ``Omega_v`` in ``x = [1, q]``.
      W3: ``T`` as real weights ``(n1^r, 2 S)`` of the monomials of ``x`` (``(re, im)`` pairs).
      W2: the gradient's weights ``(n1^(r-1), 2 S n1)``.
      A_nodes: the section angles' Jacobian at the nodes ``(K, nq)``; A_steps: at the steps'
        starts ``(S, nq)``; AZ: ``[A_steps^T, Zw1^T]`` ``(nq, 2 S)``.
    """

    Zw1: np.ndarray
    r: int
    W3: np.ndarray
    W2: np.ndarray
    A_nodes: np.ndarray
    A_steps: np.ndarray
    AZ: np.ndarray


MAGNUS_CACHE_SIZE = 16
"""Structures whose Magnus tables :func:`magnus_tables` keeps (a few MB each at n = 8)."""


def magnus_tables(hB: np.ndarray, hxi0: np.ndarray, magnus: int) -> MagnusTables:
    """The planar Magnus polynomials of the scaled strain samples ``hB (S, m, nq, 6)`` (``h B``
    at the Magnus points of every step), ``hxi0 (S, 6)`` (``h xi*``) and the Magnus order.

    Computed once per structure: the cache is keyed on the inputs' contents (shape and bytes),
    so two models share the tables exactly when their grids, bases and orders give the same
    samples, and no option that changes the samples can be left out of the key. The arrays are
    read-only and shared; their values are those of an uncached construction, bit for bit."""
    hB = np.ascontiguousarray(hB, dtype=float)
    hxi0 = np.ascontiguousarray(hxi0, dtype=float)
    return _magnus_tables_cached((hB.shape, hB.tobytes(), hxi0.shape, hxi0.tobytes(), int(magnus)))


ALLOCATOR_BLOCK = 1 << 23
"""[bytes] the block :func:`_settle_allocator` allocates and frees once per process."""


@functools.cache
def _settle_allocator() -> None:
    """Allocate and free one large block, once per process. glibc's malloc raises its mmap
    threshold to the size of the largest mmapped block freed (up to 32 MiB); until then every
    temporary above 128 KiB is a fresh mapping of zero-filled pages, and the numpy terms of a
    batch of 100 SP states (temporaries of about 1 MB) took 2.3x as long (53 instead of 23 us
    per state, with the tables shared). The uncached Magnus algebra used to do this by the way,
    with its large einsum temporaries; elsewhere than glibc it is one allocation."""
    np.empty(ALLOCATOR_BLOCK // 8)


@functools.lru_cache(maxsize=MAGNUS_CACHE_SIZE)
def _magnus_tables_cached(key) -> MagnusTables:
    shape, hb, shape0, hx, magnus = key
    hB = np.frombuffer(hb, dtype=float).reshape(shape)
    hxi0 = np.frombuffer(hx, dtype=float).reshape(shape0)
    tab = _magnus_tables(hB, hxi0, magnus)
    for a in (tab.Zw1, tab.W3, tab.W2, tab.A_nodes, tab.A_steps, tab.AZ):
        a.setflags(write=False)
    return tab


def _magnus_tables(hB: np.ndarray, hxi0: np.ndarray, magnus: int) -> MagnusTables:
    """:func:`magnus_tables` without the cache (the reference the cache is tested against)."""
    f = _se2_structure()
    rows = [2, 3, 4]
    hB = hB[..., rows]  # (S, m, nq, 3)
    pts = [
        _Poly({0: hxi0[:, rows], 1: np.swapaxes(hB[:, i], -1, -2)}, f)
        for i in range(hB.shape[1])
    ]
    Z = lie.magnus_combine(pts, magnus, br=lambda a, b: a.bracket(b))
    terms = {r: a for r, a in Z.terms.items() if np.any(a != 0.0)}
    for r, a in terms.items():
        if r != 1 and np.any(a[:, 0] != 0.0):
            raise AssertionError("se(2) Magnus step with a nonlinear angle")  # brackets translate
    S, nq = hB.shape[0], hB.shape[2]
    n1 = nq + 1
    zw = np.array(terms[1][:, 0]) if 1 in terms else np.zeros((S, nq))
    cv = {r: a[:, 1] + 1j * a[:, 2] for r, a in terms.items()}
    r = max(max(cv), 1)  # <= 4 (order 6 with stretch or shear modes)
    T = np.zeros((S,) + (n1,) * r, complex)
    for d, c in cv.items():
        blk = (slice(None),) + (0,) * (r - d) + (slice(1, None),) * d
        B = np.zeros_like(T)
        B[blk] = c
        T += _symmetrize(B, r)
    N3 = n1**r
    T3 = T.reshape(S, N3).T  # (N3, S); real weights with (re, im) pairs -> complex views
    W3 = np.stack([T3.real, T3.imag], axis=-1).reshape(N3, 2 * S)
    T2 = np.moveaxis(T.reshape(S, n1, n1 ** (r - 1)), -1, 0)  # (N2, S, n1)
    W2 = np.stack([T2.real, T2.imag], axis=-1).reshape(T2.shape[0], -1)
    A = np.zeros((S + 1, nq))
    A[:, 0] = 1.0
    A[1:] += np.cumsum(zw, axis=0)
    AZ = np.concatenate([A[:-1].T, zw.T], axis=1)  # (nq, 2 S)
    return MagnusTables(Zw1=zw, r=int(r), W3=W3, W2=W2, A_nodes=A, A_steps=A[:-1], AZ=AZ)


class PlanarFormulation(Formulation):
    """Planar modes in the plane of gravity: Magnus steps as precomputed polynomials in ``q``."""

    name = "se2"

    @staticmethod
    def tensor_size(model: StrainModel) -> int:
        """Entries of the planar Magnus tensor: ``S (nq + 1)^r`` with ``r`` = bracket depth of the
        Magnus formula (0, 1, 3 for orders 2, 4, 6) plus one if ``v`` depends on ``q``."""
        depth = {2: 0, 4: 1, 6: 3}[model.magnus]
        r = max(1, depth + (1 if ("sx" in model.modes or "sy" in model.modes) else 0))
        return model._h.size * (model.nq + 1) ** r

    def build(self, model: StrainModel) -> None:
        """Precompute every Magnus step of ``model`` as a polynomial in ``q``.

        In se(2) the bracket of two twists is a pure translation, so ``Omega_w = Zw1 q`` is
        linear (the Gauss rule of ``k_z``) and ``Omega_v`` (complex ``v_x + i v_y``) a polynomial
        of degree ``r <= 4``, stored as a symmetric homogeneous tensor ``T`` in ``x = [1, q]``:
        ``Omega_v = T(x, .., x)``, gradient ``r T(., x, ..)``, ``D^2 Omega_v [qd] = r (r-1) T(., xd, x, ..)``.

        The polynomials depend on the grid and the strain basis only (``model._hB``,
        ``model._hxi0``, the Magnus order), not on the masses, stiffness or payload: they come
        from :func:`magnus_tables`, computed once per structure and shared, read-only, by every
        model of that structure (the :attr:`~rsip.models.sp.StrainModel.regularized` clone
        included). The rotational inertia of the mass nodes is the model's own.
        """
        tab = magnus_tables(model._hB, model._hxi0, model.magnus)
        _settle_allocator()
        model._Zw1, model._r, model._W3, model._W2 = tab.Zw1, tab.r, tab.W3, tab.W2
        model._A_nodes, model._A_steps, model._AZ = tab.A_nodes, tab.A_steps, tab.AZ
        A = tab.A_nodes
        iz = model.section_inertia[2]
        Am = A[model._mk]
        model._Irot0 = iz * np.einsum("k,ki,kj->ij", model._mu0, Am, Am)
        model._Irot_tip = iz * np.outer(A[model._tip_node], A[model._tip_node])

    @staticmethod
    def _features(model: StrainModel, q, qd):
        """Monomial features of ``x = [1, q]`` and ``xd = [0, qd]`` for the Magnus polynomials
        (derivative factors included): rows of ``F3 (..., c3, n1^r)`` give the value,
        ``r T(xd, x, ..)`` and ``r (r-1) T(xd, xd, x, ..)``; rows of ``F2 (..., c2, n1^(r-1))``
        the gradient ``r T(., x, ..)`` and ``r (r-1) T(., xd, x, ..)``."""
        r = model._r
        lead = q.shape[:-1]
        x = np.concatenate([np.ones(lead + (1,)), q], axis=-1)

        def outer(a, b):
            return (a[..., :, None] * b[..., None, :]).reshape(lead + (-1,))

        xk = [np.ones(lead + (1,))]
        for _ in range(r):
            xk.append(outer(xk[-1], x))
        if qd is None:
            return xk[r][..., None, :], r * xk[r - 1][..., None, :]
        xd = np.concatenate([np.zeros(lead + (1,)), qd], axis=-1)
        if r == 1:
            F3 = np.stack([xk[1], xd], axis=-2)
            return F3, xk[0][..., None, :]
        d1 = outer(xk[r - 2], xd)
        F3 = np.stack([xk[r], r * outer(xk[r - 1], xd), r * (r - 1) * outer(d1, xd)], axis=-2)
        F2 = np.stack([r * xk[r - 1], r * (r - 1) * d1], axis=-2)
        return F3, F2

    def zv_eval(self, model: StrainModel, q, qd):
        """``Omega_v`` per step ``(..., S)``, its gradient ``(..., S, nq)`` and, with ``qd``,
        ``d Omega_v / dt``, ``qd^T H qd`` ``(..., S)`` and ``H qd`` ``(..., S, nq)``."""
        S, n1 = model._h.size, model.nq + 1
        F3, F2 = self._features(model, q, qd)
        V = _mm(F3, model._W3).view(complex)  # (..., c3, S)
        G = _mm(F2, model._W2).view(complex).reshape(F2.shape[:-1] + (S, n1))
        zv, dzv = V[..., 0, :], G[..., 0, :, 1:]
        if qd is None:
            return zv, dzv, None, None, None
        if model._r == 1:
            return zv, dzv, V[..., 1, :], np.zeros_like(zv), np.zeros(dzv.shape, complex)
        return zv, dzv, V[..., 1, :], V[..., 2, :], G[..., 1, :, 1:]

    @staticmethod
    def _phi(w):
        """``phi, phi', phi''`` of the step angles (:func:`rsip.lie.se2_phi`); Taylor polynomials
        through one matmul when every ``|w| <= 0.5`` (error < 1e-17), ``(..., S)`` each."""
        if w.size and np.max(np.abs(w)) > 0.5:
            return lie.se2_phi(w)
        n = _PHI_TAYLOR.shape[0]
        if w.size <= 4096:  # few calls for small batches
            out = np.vander(w.reshape(-1), n, increasing=True) @ _PHI_TAYLOR
        else:  # row-wise powers are faster than vander's accumulate on large arrays
            P = np.empty((n,) + w.shape)
            P[0] = 1.0
            P[1] = w
            for k in range(2, n):
                np.multiply(P[k - 1], w, out=P[k])
            out = P.reshape(n, -1).T @ _PHI_TAYLOR
        out = out.view(complex).reshape(w.shape + (3,))
        return out[..., 0], out[..., 1], out[..., 2]

    def terms(self, model: StrainModel, q, qd, dm, need):
        """Planar ``M``, ``C``, ``c = C qd``, ``G``, ``U`` from world-frame point Jacobians:
        ``p_k = sum_{j<k} u_j dp_j``, ``u_j = exp(i a_j)``, ``dp_j = Omega_v phi(Omega_w)``."""
        S = model._h.size
        A, Zw1, mk = model._A_steps, model._Zw1, model._mk - 1
        want_d = "C" in need or "c" in need
        if want_d:
            az = _mm(np.stack([q, qd], axis=-2), model._AZ)
            ad_, zwd = az[..., 1, :S], az[..., 1, S:]
        else:
            az = _mm(q, model._AZ)[..., None, :]
        a, zw = az[..., 0, :S] + math.pi / 2.0, az[..., 0, S:]
        u = np.empty(a.shape, complex)
        uv = u.view(float).reshape(a.shape + (2,))
        np.cos(a, out=uv[..., 0])
        np.sin(a, out=uv[..., 1])
        phi, phi1, phi2 = self._phi(zw)
        zv, dzv, zvd, zvhh, hzv = self.zv_eval(model, q, qd if want_d else None)
        dp = zv * phi
        uphi = u * phi
        g1 = u * zv * phi1
        F = (1j * u * dp)[..., None] * A + uphi[..., None] * dzv + g1[..., None] * Zw1
        J = np.cumsum(F, axis=-2)[..., mk, :]  # (..., Km, nq) = d p_k / dq
        mu = model._mu(dm)
        out = {}
        if "M" in need:
            Jw = J * np.sqrt(mu)[..., None]
            mt = np.asarray(model.params.m + model._dm(dm), dtype=float)[..., None, None]
            out["M"] = (np.swapaxes(Jw.conj(), -1, -2) @ Jw).real + model._Irot0 + mt * model._Irot_tip
        if want_d:
            dpd = phi * zvd + zv * phi1 * zwd
            if "C" in need:
                e = zvd * phi1 + zv * phi2 * zwd
                Fd = (
                    1j * ad_[..., None] * F
                    + (1j * u * dpd)[..., None] * A
                    + (u * phi1 * zwd)[..., None] * dzv + uphi[..., None] * hzv
                    + (u * e)[..., None] * Zw1
                )
                Jd = np.cumsum(Fd, axis=-2)[..., mk, :]
                out["C"] = (np.swapaxes(J.conj(), -1, -2) @ (mu[..., None] * Jd)).real
            if "c" in need:
                ddq = phi * zvhh + (2.0 * phi1 * zvd + zv * phi2 * zwd) * zwd
                Fdq = u * (2j * ad_ * dpd - dp * ad_**2 + ddq)
                Jdq = np.cumsum(Fdq, axis=-1)[..., mk]
                out["c"] = ((mu * Jdq)[..., None, :] @ J.conj())[..., 0, :].real
        if "Jtip" in need:
            Jt = J[..., model._tip_pos, :]
            out["Jtip"] = np.stack([Jt.real, Jt.imag], axis=-2)
        gc = model._gvec[0] + 1j * model._gvec[1]
        if "G" in need:
            out["G"] = -(np.conj(gc) * (mu[..., None, :] @ J)[..., 0, :]).real
        if "U" in need:
            pos = np.cumsum(u * dp, axis=-1)[..., mk]
            out["U"] = -(np.conj(gc) * np.sum(mu * pos, axis=-1)).real
        return tuple(out[k] for k in need)

    def node_poses(self, model: StrainModel, q, j) -> np.ndarray:
        """Poses at the nodes ``j``: the section angle is linear in ``q`` and the node positions
        are the partial sums of ``u dp`` (complex), ``(..., ns, 4, 4)``."""
        a = q @ model._A_nodes.T + math.pi / 2.0
        u = np.exp(1j * a[..., :-1])
        phi = lie.se2_phi(q @ model._Zw1.T)[0]
        zv = self.zv_eval(model, q, None)[0]
        pos = np.concatenate([np.zeros(q.shape[:-1] + (1,), complex), np.cumsum(u * zv * phi, -1)], -1)
        gj = base_pose(a[..., j] - math.pi / 2.0)
        gj[..., 0, 3], gj[..., 1, 3] = pos[..., j].real, pos[..., j].imag
        return gj

    @staticmethod
    def angle_jacobian(model: StrainModel, s) -> np.ndarray:
        """``d alpha(s) / dq`` at the normalised abscissae ``s`` (constant), ``(len(s), nq)``."""
        s = model._check_s(s)
        eye = np.eye(model.nq)
        j, Zp = model._partial(eye, s * model.params.L)
        _, Z0 = model._partial(np.zeros(model.nq), s * model.params.L)
        return model._A_nodes[j] + (Zp[..., 2] - Z0[..., 2]).T

    @staticmethod
    def statics_form(model: StrainModel) -> tuple[int, tuple]:
        """``(1, (F, Zw, As, Cre, Cim, E, Mu))`` for :mod:`rsip.fast.statics` (see
        :meth:`rsip.models.sp.StrainModel.statics_form`)."""
        from rsip.models.sp_kernel import _expand_tensor

        nq, S, r = int(model.nq), int(model._h.size), int(model._r)
        W3 = np.asarray(model._W3)
        E, C = _expand_tensor(W3[:, 0::2] + 1j * W3[:, 1::2], nq, r)
        mk = np.asarray(model._mk)
        Mu = np.array([model._mu0[mk > j].sum() for j in range(S)], dtype=float)
        g = np.asarray(model._gvec, dtype=float)
        F = np.array([g[0], g[1], model.params.m], dtype=float)

        def c(a, dtype=float):
            return np.array(a, dtype=dtype, order="C", copy=True)

        return 1, (c(F), c(model._Zw1.T), c(model._A_steps.T), c(C.real), c(C.imag), c(E, np.int64), c(Mu))


PLANAR = PlanarFormulation()
"""The planar formulation (one instance serves every model: it keeps no state)."""
