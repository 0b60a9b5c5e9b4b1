"""Project exceptions: numerical failures are reported with where they happened."""

from __future__ import annotations

__all__ = ["RsipError", "NumericalError", "SimulationError", "UnsupportedModel"]


class RsipError(RuntimeError):
    """Base class of rsip's own run-time errors (bad input raises ``ValueError``)."""


class NumericalError(RsipError):
    """A singular matrix or a non-finite value met inside a model or algorithm.

    Attributes:
      where: a short name of the computation that failed (e.g. ``"forward_dynamics"``).
      state: the state at which it failed, if known.
    """

    def __init__(self, message: str, *, where: str = "", state=None):
        super().__init__(f"{where}: {message}" if where else message)
        self.where = where
        self.state = state


class SimulationError(RsipError):
    """The integrator failed or met a non-finite state.

    Attributes:
      t: time of failure [s].
      x: state at failure, ``(2 nq,)``.
      trajectory: the part of the trajectory computed before the failure.
    """

    def __init__(self, message: str, *, t: float, x=None, trajectory=None):
        super().__init__(f"simulation failed at t = {t:.6g} s: {message}")
        self.t = t
        self.x = x
        self.trajectory = trajectory


class UnsupportedModel(ValueError):
    """An object has no compiled form, or the compiled backend does not cover a run (the message
    says which object and why). Also importable as ``rsip.fast.UnsupportedModel``."""
