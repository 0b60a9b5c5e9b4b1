"""The planar SP model's compiled form: its constants packed for the kernel :mod:`rsip.fast.sp`.

Beside the model because it reads the model (the Magnus polynomials of the planar formulation,
the node masses); the kernel itself never imports a model.
:meth:`rsip.models.sp.StrainModel.compiled_form` calls :func:`pack`; the layout of the tuple is
documented in :mod:`rsip.fast.sp`.
"""

from __future__ import annotations

import numpy as np

from rsip.errors import UnsupportedModel
from rsip.fast.layout import KernelData

__all__ = ["KIND", "pack"]

KIND = 1
"""Kernel group of the SP model (``Kinds.plant`` of :mod:`rsip.fast.layout`)."""


def _expand_tensor(T3: np.ndarray, nq: int, r: int):
    """Symmetric tensor rows ``T3 (n1^r, S)`` (flattened C order over ``x = [1, q]``) ->
    exponent vectors ``E (nu, nq)`` and polynomial coefficients ``C (nu, S)`` (non-zero rows)."""
    n1 = nq + 1
    idx = np.indices((n1,) * r).reshape(r, -1)
    E = np.stack([(idx == v + 1).sum(axis=0) for v in range(nq)], axis=1)
    Eu, inv = np.unique(E, axis=0, return_inverse=True)
    inv = np.asarray(inv).reshape(-1)
    C = np.zeros((Eu.shape[0], T3.shape[1]), complex)
    np.add.at(C, inv, T3)
    keep = np.any(C != 0.0, axis=1)
    return Eu[keep], C[keep]


def pack(model) -> KernelData:
    """The constants of the planar StrainModel ``model`` as the kernel tuple (see the module notes).

    Raises :class:`~rsip.fast.UnsupportedModel` for anything but the planar (``se2``) formulation."""
    from rsip.fast.sp import LANES

    if model.formulation != "se2":
        raise UnsupportedModel(
            f"rsip.fast.sp covers the planar formulation only (formulation='se2'); this "
            f"model uses formulation={model.formulation!r} (modes {tuple(model.modes)}, gravity {tuple(model.gravity_direction)})"
        )
    if model.coriolis != "christoffel":
        raise UnsupportedModel(f"rsip.fast.sp covers coriolis='christoffel' only, got {model.coriolis!r}")
    nq, S, r = int(model.nq), int(model._h.size), int(model._r)
    if r < 1 or r > 6:
        raise UnsupportedModel(f"rsip.fast.sp: Magnus tensor degree r = {r} outside 1..6")
    mk = np.asarray(model._mk, dtype=np.int64)
    if mk.size == 0 or mk.min() < 1:
        raise UnsupportedModel("rsip.fast.sp: a mass at the base node (index 0) is not covered")
    W3 = np.asarray(model._W3)
    T3 = W3[:, 0::2] + 1j * W3[:, 1::2]  # (n1^r, S)
    E, C = _expand_tensor(T3, nq, r)

    monos: dict[tuple, None] = {}

    def need(e):
        e = e0 = tuple(int(v) for v in e)
        while e not in monos:
            monos[e] = None
            nz = [i for i, v in enumerate(e) if v > 0]
            if not nz:
                break
            e = tuple(v - (i == nz[-1]) for i, v in enumerate(e))
        return e0

    need((0,) * nq)
    entries = []  # (target, exponent, i, l, coefficient row)
    for e, c in zip(E, C):
        entries.append((0, need(e), -1, -1, c))
    for e, c in zip(E, C):
        for i in range(nq):
            for l in range(i, nq):
                d = e.copy()
                d[i] -= 1
                d[l] -= 1
                if d[i] < 0 or d[l] < 0:
                    continue
                f = e[i] * (e[i] - 1) if i == l else 2 * e[i] * e[l]
                entries.append((1, need(d), i, l, f * c))
    for e, c in zip(E, C):
        for i in range(nq):
            if e[i] > 0:
                d = e.copy()
                d[i] -= 1
                entries.append((2 + i, need(d), -1, -1, e[i] * c))
    order = sorted(monos, key=lambda e: (sum(e), e))
    mid = {e: k for k, e in enumerate(order)}
    Nm = len(order)
    parent = np.zeros(Nm, np.int64)
    var = np.zeros(Nm, np.int64)
    for k, e in enumerate(order[1:], start=1):
        v = max(i for i, x in enumerate(e) if x > 0)
        p = tuple(x - (i == v) for i, x in enumerate(e))
        parent[k], var[k] = mid[p], v
    # split into real rows: the real part feeds row 2 t, the imaginary part row 2 t + 1 of target t;
    # all-zero rows dropped (bending-only models: every coefficient is real or imaginary)
    rows = []
    for t, e, i, l, c in entries:
        for part, row in ((0, c.real), (1, c.imag)):
            if np.any(row != 0.0):
                rows.append((2 * t + part, mid[e], i, l, row))
    rows.sort(key=lambda t: t[:4])
    Ne = len(rows)
    nt = 2 + nq
    et = np.array([t[0] for t in rows], np.int64)
    em = np.array([t[1] for t in rows], np.int64)
    ei = np.array([t[2] for t in rows], np.int64)
    el = np.array([t[3] for t in rows], np.int64)
    coef = np.array([t[4] for t in rows], dtype=float).reshape(Ne, S)
    tstart = np.searchsorted(et, np.arange(2 * nt + 1)).astype(np.int64)
    nval = int(tstart[2])
    Km = mk.size
    tip = int(model._tip_pos)
    header = [nq, S, r, Km, tip, Nm, Ne, nval, nt, LANES]
    I = np.concatenate([np.array(header, np.int64), mk, parent, var, tstart, em, ei, el])
    g = np.asarray(model._gvec, dtype=float)
    mu0 = np.asarray(model._mu0, dtype=float)
    # Mu_j: the mass (tip mass m + dm excepted) at the nodes beyond step j, i.e. mk > j
    Mu = np.array([mu0[mk > j].sum() for j in range(S)], dtype=float)
    F = np.concatenate([[g[0], g[1], float(model.params.m)], mu0, Mu])

    def c2(a):
        return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(np.shape(a)[0], -1))

    return KernelData(
        np.ascontiguousarray(F, dtype=np.float64),
        np.ascontiguousarray(I, dtype=np.int64),
        c2(np.asarray(model._Zw1).T),
        c2(np.asarray(model._A_steps).T),
        c2(coef),
        np.zeros((1, 1)),  # unused
        c2(model._Irot0),
        c2(model._Irot_tip),
        hub_inertia=float(model.params.J_r),
    )
