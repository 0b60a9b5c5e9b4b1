"""Compiled forward dynamics of one model, for :meth:`rsip.models.base.DynamicsModel.forward_dynamics`.

Below the models: it imports no model. The model hands over its compiled constants
(``model.compiled_kernel()`` and its ``A, K, D``) and a checked payload; this module picks the
kernel entry for the batch size (one state, a batch, the CP batch-major blocks; a large batch in
threads, :func:`rsip.fast.run_rows_in_threads`).
"""

from __future__ import annotations

import math

import numpy as np

from rsip.errors import NumericalError
from rsip.fast import closed_loop, cp, run_noticed, run_rows_in_threads

__all__ = ["forward_dynamics"]


def _singular(name: str, detail: str) -> NumericalError:
    return NumericalError("mass matrix is not positive definite or numerically singular (rcond < 1e-13), or the "
                          "accelerations are not finite; use the model's regularization or a rod density rho > 0 "
                          f"({detail})", where=f"{name}.forward_dynamics (compiled)")


def _fresh(a, shape: tuple) -> np.ndarray:
    """``a`` broadcast to ``shape`` as a new writable C-contiguous float64 array."""
    return np.array(np.broadcast_to(a, shape), dtype=float, order="C")


_PARALLEL_MIN = 256  # states per call above which the batch runs on all cores
_ROWS = 32  # rows of a thread's range are whole multiples of this
_PARALLEL_BLOCKS_MIN = 4096  # the blocked CP kernel: ~0.4 us a state on one core, threads pay off later


def forward_dynamics(consts: tuple, q: np.ndarray, qd: np.ndarray, tau, dm, *, name: str = "model") -> np.ndarray:
    """Compiled ``qdd`` for ``q, qd (..., nq)`` (float64, already checked finite), ``tau`` as in
    :meth:`~rsip.models.base.DynamicsModel.generalized_force`, ``dm`` a checked float or ``(...)``.

    ``consts = (kind, data, A, K, D)``: the model's compiled kernel (``model.compiled_kernel()``)
    and its constant input, stiffness and damping matrices (C-contiguous float64). ``name`` names
    the model in errors. Raises NumericalError like ``solve_spd``.
    """
    kind, data, A, K, D = consts
    nq = K.shape[0]
    nu = A.shape[1]
    if q.ndim == 1 and qd.ndim == 1:  # the hot path: one state, no broadcasting
        if nu == 1 and type(tau) is float:
            tv = np.full(1, tau)
        else:
            tv = np.array(tau, dtype=float).reshape(-1)  # a writable copy, as below
            if tv.shape[0] != nu:
                raise ValueError(f"tau must have {nu} entries for one state, got shape {np.shape(tau)}")
        out = np.empty(nq)
        # one specialisation: C-contiguous writable float64 (a column view or a read-only array
        # would make numba compile the kernel again for its own array type)
        if not (q.flags.c_contiguous and q.flags.writeable):
            q = np.array(q, dtype=float)
        if not (qd.flags.c_contiguous and qd.flags.writeable):
            qd = np.array(qd, dtype=float)
        if run_noticed(kind, "single", closed_loop.forward_single, kind, data, q, qd, tv, float(dm), A, K, D,
                       out) != 0:
            raise _singular(name, f"q = {q}")
        return out
    lead = np.broadcast_shapes(q.shape[:-1], qd.shape[:-1])
    n = math.prod(lead)
    # fresh writable copies whatever the caller's arrays are (a broadcast view is read-only, a
    # broadcast from fewer dimensions a writable copy): numba would compile every entry point
    # and the kernels they call once more for each read-only / writable combination
    Qb = _fresh(q, lead + (nq,)).reshape(n, nq)
    QDb = _fresh(qd, lead + (nq,)).reshape(n, nq)
    tau = np.asarray(tau, dtype=float)
    if nu == 1:
        if tau.ndim == len(lead) + 1 and tau.shape[-1] == 1:
            tau = tau[..., 0]
        T = _fresh(tau, lead).reshape(n, 1)
    else:
        if tau.shape[-1] != nu:
            raise ValueError(f"tau must have shape (..., {nu}), got {tau.shape}")
        T = _fresh(tau, lead + (nu,)).reshape(n, nu)
    DM = _fresh(np.asarray(dm, dtype=float), lead).reshape(n)
    out = np.empty((n, nq))
    # CP, lumped masses, no hub inertia (the blocked kernel assembles M itself): batch-major blocks
    if kind == 0 and data.F[5] == 0.0 and data.hub_inertia == 0.0 and n >= 64:
        par = n >= _PARALLEL_BLOCKS_MIN
        fn = cp.forward_batch_blocks if par else cp.forward_batch_blocks_serial
        bad = run_noticed(kind, "blocks_parallel" if par else "blocks", fn, data, Qb, QDb, T, DM, A, K, D, out)
    elif n >= _PARALLEL_MIN:
        def rows(s0, s1):
            return closed_loop.forward_batch(kind, data, Qb[s0:s1], QDb[s0:s1], T[s0:s1], DM[s0:s1], A, K, D,
                                             out[s0:s1])

        bad = run_noticed(kind, "batch", run_rows_in_threads, rows, n, _ROWS)
    else:
        bad = run_noticed(kind, "batch", closed_loop.forward_batch, kind, data, Qb, QDb, T, DM, A, K, D, out)
    if bad >= 0:
        raise _singular(name, f"state {bad} of the batch: q = {Qb[bad]}")
    return out.reshape(lead + (nq,))
