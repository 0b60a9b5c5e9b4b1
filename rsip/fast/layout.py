"""The named layouts that the compiled code shares: every slot of a kernel's data, of the closed
loop's context and of its arrays has a name here.

numba compiles a ``typing.NamedTuple`` to the same code as the plain tuple of its fields (the
field names cost nothing at run time), so the kernels read ``ctx.kinds.law`` and
``data.hub_inertia`` rather than positions. Arrays that the
compiled code writes into (``cf``, ``log_stats``, the law's ``state``) stay arrays; their slots
are the integer constants below.

This module imports numpy only: the kernels (:mod:`rsip.fast.cp`, :mod:`rsip.fast.sp`), the
closed loop (:mod:`rsip.fast.closed_loop`), the packing code of the models
(:mod:`rsip.models.cp_kernel`, :mod:`rsip.models.sp_kernel`) and the drivers
(:mod:`rsip.sim.compiled`, :mod:`rsip.fast.chain_loop`) all build on it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["KernelData", "KernelForm", "Kinds", "LawContext", "Work",
           "CF_KP", "CF_KD", "CF_RCOND_TOL", "CF_RCOND_WARN", "CF_TORQUE_LIMIT", "CF_PAYLOAD_KIND", "CF_DM",
           "CF_M_OBJ", "CF_RATE", "CF_T_ACT", "CF_TAU_MAX", "CF_HOLD", "CF_TAU_HELD", "CF_SIZE", "CF_GAINS",
           "CF_PAYLOAD",
           "LOG_CALLS", "LOG_NEAR", "LOG_DAMPED", "LOG_MIN_RCOND", "LOG_T_MIN_RCOND", "LOG_SATURATED", "LOG_SIZE",
           "MAT_K", "MAT_D", "MAT_K_CTRL", "MAT_D_CTRL", "MAT_INPUT", "MAT_SIZE", "LAW_NONE", "LAW_PFL",
           "LAW_ROBUST", "fresh_log"]


class KernelData(NamedTuple):
    """A model's constants for its compiled kernel (``model.compiled_form().data``).

    One type for every kernel group, so that one compiled closed loop serves them all: ``F``
    float64 1-D, ``I`` int64 1-D, ``A0 .. A5`` float64 2-D C-contiguous (what each holds is
    written where the kernel unpacks it: :mod:`rsip.fast.cp`, :mod:`rsip.fast.sp`; an unused one
    is ``np.zeros((1, 1))``), and ``hub_inertia`` the rotor inertia ``params.J_r`` [kg m^2],
    which the kernels' ``terms`` leave out and :func:`rsip.fast.closed_loop.model_terms` adds to
    ``M[0, 0]``."""

    F: np.ndarray
    I: np.ndarray  # noqa: E741 - the integer table, as the kernels name it
    A0: np.ndarray
    A1: np.ndarray
    A2: np.ndarray
    A3: np.ndarray
    A4: np.ndarray
    A5: np.ndarray
    hub_inertia: float

    def fresh(self) -> KernelData:
        """This data with every array a fresh writable C-contiguous float64 (``I``: int64) copy:
        numba types read-only or strided arrays apart, and one type serves every model."""
        arrays = [np.array(a, dtype=np.int64 if k == 1 else np.float64, order="C", copy=True)
                  for k, a in enumerate(self[:8])]
        return KernelData(*arrays, hub_inertia=float(self.hub_inertia))


class KernelForm(NamedTuple):
    """What ``model.compiled_form()`` returns: the kernel group ``kind`` (0 CP, 1 planar SP) and
    the model's :class:`KernelData`."""

    kind: int
    data: KernelData


class Kinds(NamedTuple):
    """The integer choices of a compiled closed loop (all int64)."""

    plant: int
    """Kernel group of the plant's model (0 CP, 1 planar SP)."""
    law: int
    """Control law (:data:`rsip.fast.closed_loop.LAW_KINDS`; 0 no input)."""
    ctrl_model: int
    """Kernel group of the controller's model."""
    ctrl_same: int
    """1 when the controller's model is the plant (its terms are then the plant's)."""
    reference: int
    """Reference law (:data:`rsip.fast.closed_loop.REFERENCE_KINDS`)."""
    nq: int
    """Generalised coordinates of the plant."""


class LawContext(NamedTuple):
    """The compiled closed loop's context (built by :mod:`rsip.sim.compiled` and
    :mod:`rsip.fast.chain_loop`)."""

    kinds: Kinds
    plant: KernelData
    """The plant's kernel data (for the chain's measured law: a copy of ``ctrl``, never read)."""
    ctrl: KernelData
    """The controller's model's kernel data."""
    cf: np.ndarray
    """float64 ``(CF_SIZE,)``: gains, limits, payload and hold, slots ``CF_*``."""
    ref_par: np.ndarray
    """float64: the reference's parameters (``reference.compiled_form()[1]``)."""
    mats: np.ndarray
    """float64 ``(MAT_SIZE, nq, nq)``: slices ``MAT_*``."""
    log_stats: np.ndarray
    """float64 ``(LOG_SIZE,)``: the controller log's counters, slots ``LOG_*``."""
    log_times: np.ndarray
    """float64 ``(3, capacity)``: near-singular, damped and saturated times."""
    log_counts: np.ndarray
    """int64 ``(3,)``: how many of each row of ``log_times`` are filled."""
    state: np.ndarray
    """float64 ``(STATE_SIZE,)``: a sampled law's discrete state (slots ``ST_*`` of
    :mod:`rsip.fast.closed_loop`)."""


class Work(NamedTuple):
    """Work arrays of one closed-loop evaluation (each call overwrites what it reads)."""

    Mp: np.ndarray
    """``(nq, nq)`` the plant's mass matrix."""
    cp: np.ndarray
    """``(nq,)`` the plant's ``C qd``."""
    Gp: np.ndarray
    """``(nq,)`` the plant's gravity."""
    Mc: np.ndarray
    """``(nq, nq)`` the controller model's mass matrix."""
    cc: np.ndarray
    """``(nq,)`` the controller model's ``C qd``."""
    Gc: np.ndarray
    """``(nq,)`` the controller model's gravity."""
    M22: np.ndarray
    """``(m, m)``, ``m = max(nq - 1, 1)``: the unactuated block (destroyed by the eigensolver)."""
    w: np.ndarray
    """``(m,)`` its eigenvalues."""
    V: np.ndarray
    """``(m, m)`` its eigenvectors."""
    hv: np.ndarray
    """``(nq,)`` the bias ``h = C qd + K q + D qd``."""

    @classmethod
    def zeros(cls, nq: int) -> Work:
        """Fresh work arrays for ``nq`` coordinates."""
        m = max(nq - 1, 1)
        return cls(np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq), np.zeros((nq, nq)), np.zeros(nq), np.zeros(nq),
                   np.zeros((m, m)), np.zeros(m), np.zeros((m, m)), np.zeros(nq))


# --- values of ``Kinds.law`` -------------------------------------------------------------------
LAW_NONE, LAW_PFL, LAW_ROBUST = range(3)
"""The control laws of the compiled code: no input, the collocated PFL, the sampled robust PFL
(by name: :data:`rsip.fast.closed_loop.LAW_KINDS`)."""

# --- slots of ``cf`` ---------------------------------------------------------------------------
(CF_KP, CF_KD, CF_RCOND_TOL, CF_RCOND_WARN, CF_TORQUE_LIMIT, CF_PAYLOAD_KIND, CF_DM, CF_M_OBJ, CF_RATE, CF_T_ACT,
 CF_TAU_MAX, CF_HOLD, CF_TAU_HELD) = range(13)
"""Slots of ``cf``: the PD gains ``kp, kd``; the Tikhonov threshold and the warning threshold of
``rcond(M22)``; the controller's torque limit (inf: none); the payload law (0 the constant
``dm``, 1 the sigmoid ``m_obj / (1 + exp(-rate (t - t_act)))``, :data:`~rsip.fast.closed_loop.PAYLOAD_KINDS`)
and its parameters; the plant's motor limit ``params.tau_max``; the hold flag (1 under a
zero-order hold) and the held torque."""
CF_SIZE = 13
CF_GAINS = slice(CF_KP, CF_TORQUE_LIMIT + 1)
"""The controller's five slots (gains and limits)."""
CF_PAYLOAD = slice(CF_PAYLOAD_KIND, CF_T_ACT + 1)
"""The payload's five slots (its kind and parameters)."""

# --- slots of ``log_stats`` --------------------------------------------------------------------
LOG_CALLS, LOG_NEAR, LOG_DAMPED, LOG_MIN_RCOND, LOG_T_MIN_RCOND, LOG_SATURATED = range(6)
"""Slots of ``log_stats``: calls, near-singular and damped calls, the smallest ``rcond(M22)`` and
when, saturated calls (the counters of :class:`rsip.control.pfl.ControllerLog`)."""
LOG_SIZE = 6

# --- slices of ``mats`` ------------------------------------------------------------------------
MAT_K, MAT_D, MAT_K_CTRL, MAT_D_CTRL, MAT_INPUT = range(5)
"""Slices of ``mats``: the plant's ``K`` and ``D``, the controller model's ``K`` and ``D``, and
(row 0 of the last) the plant's base-torque column ``A[:, 0]``."""
MAT_SIZE = 5


def fresh_log(capacity: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Empty ``(log_stats, log_times, log_counts)`` for a log of ``capacity`` times per row."""
    stats = np.zeros(LOG_SIZE)
    stats[LOG_MIN_RCOND] = np.inf
    stats[LOG_T_MIN_RCOND] = np.nan
    return stats, np.zeros((3, max(int(capacity), 1))), np.zeros(3, dtype=np.int64)
