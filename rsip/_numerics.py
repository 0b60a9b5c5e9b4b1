"""Numerical constants shared by the numpy models and their compiled kernels.

A low module (it imports nothing from rsip) so that the kernels in :mod:`rsip.fast` and the
models in :mod:`rsip.models` read the same thresholds without importing each other.
"""

from __future__ import annotations

__all__ = ["SINGULAR_RCOND"]

SINGULAR_RCOND = 1e-13
"""A mass matrix whose Cholesky reciprocal-condition estimate ``(min d / max d)^2`` is at or
below this is treated as singular (cond(M) above ~1e13), by the numpy and the compiled solves."""
