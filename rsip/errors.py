"""Project exceptions: numerical failures are reported with where they happened."""

from __future__ import annotations

__all__ = ["RsipError", "NoFoldError", "NumericalError", "SimulationError", "UnsupportedModel"]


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


class NoFoldError(NumericalError):
    """The plant has no blue-sky fold at this payload: the equilibria with the base held do not fold
    (the rod is too stiff to buckle, e.g. a tip load ratio ``L sqrt(W / EJ) <= pi / 2``), so there
    is no blue-sky angle ``theta_rd*``. Raised by :func:`rsip.blue_sky_angle` and
    :func:`rsip.analysis.critical_angle`; a :class:`NumericalError`, so a handler of that catches it.

    Attributes:
      dm: the payload [kg] of the search (None if not known).
    """

    def __init__(self, message: str, *, where: str = "", dm: float | None = None):
        super().__init__(message, where=where)
        self.dm = dm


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
