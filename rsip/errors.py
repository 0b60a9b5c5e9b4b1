"""Project exceptions: numerical failures are reported with where they happened."""

from __future__ import annotations

import copy

__all__ = ["DesignWarning", "NoFoldError", "NumericalError", "RsipError", "SimulationError", "UnsupportedModel"]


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
        self.message = message

    def with_hint(self, hint: str) -> NumericalError:
        """A copy of this error (same class and attributes) with ``hint``, how to avoid it,
        appended to its message."""
        new = copy.copy(self)
        new.message = f"{self.message}{hint}"
        new.args = (f"{self.where}: {new.message}" if self.where else new.message,)
        return new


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


class DesignWarning(UserWarning):
    """A design that the analysis predicts to fail on the plant it is run on, found before the
    run: e.g. a sampled controller whose base loop is unstable at the ratio of the model's base
    inertia to the plant's (:func:`rsip.control.stability.discrete_stability_limit`). The message
    names the quantity, its value and the bounds it should lie within. Turn it into an error
    with ``warnings.simplefilter("error", DesignWarning)``."""
