"""Reference trajectories ``theta_rd(t)`` for the collocated controller (paper Section V).

Every reference is a frozen object, callable as ``ref(t) -> (th, thd, thdd)`` (desired base angle
[rad], its first [rad/s] and second [rad/s^2] time derivatives, the feed-forward of eq. 45), with
``t`` a float or an array (the outputs then have its shape). ``breakpoints`` lists the times at
which the reference or one of the two derivatives is not smooth; :func:`rsip.simulate` restarts
its integrator there (through the controller's own ``breakpoints``).

* :func:`arctan_reference`: ``offset + amplitude * arctan(rate (t - t_shift))`` (Fig. 5a: defaults).
* :func:`step_reference`: ``initial + amplitude * step(t - t_step)`` (Fig. 5b: defaults). Sharp by
  default (derivatives zero, the jump is left to the PD loop, as in the paper); with
  ``smooth = T > 0`` the jump becomes the quintic (minimum-jerk) blend
  ``10 u^3 - 15 u^4 + 6 u^5``, ``u = (t - t_step) / T + 1/2``, over ``[t_step - T/2, t_step + T/2]``,
  which is C2 (continuous acceleration) and keeps the midpoint at ``t_step``.
* :func:`sine_reference`: ``offset + amplitude * sin(2 pi f (t - t_start) + phase)`` for ``t >= t_start``.
* :func:`ramp_reference`: hold ``start`` until ``t_start``, move at constant ``rate`` (magnitude)
  towards ``end``, hold ``end`` (the pick-and-place planner's three phases, Section V-A).
* :func:`constant_reference`: a constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rsip.errors import UnsupportedModel
from rsip.params import validate_range

__all__ = [
    "ArctanReference",
    "ConstantReference",
    "RampReference",
    "Reference",
    "SineReference",
    "StepReference",
    "arctan_reference",
    "constant_reference",
    "ramp_reference",
    "sine_reference",
    "step_reference",
]

_T_MAX = 1e7  # s; any time argument beyond this is a unit mistake


def _out(t, th, thd, thdd):
    """Scalars for a scalar ``t``, arrays of ``t``'s shape otherwise."""
    if np.ndim(t) == 0:
        return float(th), float(thd), float(thdd)
    shape = np.shape(t)
    return (np.broadcast_to(th, shape).astype(float), np.broadcast_to(thd, shape).astype(float),
            np.broadcast_to(thdd, shape).astype(float))


def _time(t) -> np.ndarray:
    ta = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(ta)):
        raise ValueError(f"reference time must be finite, got {t!r}")
    return ta


class Reference:
    """Base of the references: ``ref(t) -> (theta_rd, dtheta_rd/dt, d2theta_rd/dt2)``."""

    breakpoints: tuple[float, ...] = ()

    def __call__(self, t):  # pragma: no cover - abstract
        raise NotImplementedError

    def compiled_form(self) -> tuple[str, np.ndarray]:
        """``(law, parameters)`` of the compiled reference in :mod:`rsip.fast.closed_loop`
        (``"constant"``, ``"arctan"``, ``"step"``, ``"sine"``, ``"ramp"``), or
        :class:`~rsip.errors.UnsupportedModel`: the base and any subclass that changes
        ``__call__`` have none (the compiled code would not run the new law)."""
        raise UnsupportedModel(f"reference {type(self).__name__} has no compiled form (use rsip.references)")

    def _law(self, owner: type, law: str, values) -> tuple[str, np.ndarray]:
        if type(self).__call__ is not owner.__call__:
            raise UnsupportedModel(f"reference {type(self).__name__} overrides {owner.__name__}.__call__: "
                                   "it has no compiled form")
        return law, np.array([float(v) for v in values])

    def sample(self, t) -> np.ndarray:
        """``(len(t), 3)`` array of ``[th, thd, thdd]`` at the times ``t``."""
        th, thd, thdd = self(np.asarray(t, dtype=float).reshape(-1))
        return np.stack([th, thd, thdd], axis=-1)


@dataclass(frozen=True)
class ArctanReference(Reference):
    """``offset + amplitude * arctan(rate (t - t_shift))`` [rad]."""

    amplitude: float = 1.0
    t_shift: float = 15.0
    rate: float = 1.0
    offset: float = 0.0

    def __post_init__(self):
        validate_range("arctan_reference.amplitude", self.amplitude, lo=-10.0, hi=10.0)
        validate_range("arctan_reference.t_shift", self.t_shift, lo=-_T_MAX, hi=_T_MAX)
        validate_range("arctan_reference.rate", self.rate, lo=0.0, lo_open=True, hi=1e6)
        validate_range("arctan_reference.offset", self.offset, lo=-10.0, hi=10.0)

    def compiled_form(self) -> tuple[str, np.ndarray]:
        return self._law(ArctanReference, "arctan", (self.amplitude, self.t_shift, self.rate, self.offset))

    def __call__(self, t):
        z = self.rate * (_time(t) - self.t_shift)
        d = 1.0 / (1.0 + z * z)
        return _out(t, self.offset + self.amplitude * np.arctan(z),
                    self.amplitude * self.rate * d,
                    -2.0 * self.amplitude * self.rate**2 * z * d * d)


@dataclass(frozen=True)
class StepReference(Reference):
    """``initial + amplitude * step(t - t_step)`` [rad]; ``smooth = T`` seconds of quintic blend
    centred on ``t_step`` (0: a sharp step, the paper's Fig. 5b)."""

    amplitude: float = math.pi / 2
    t_step: float = 15.0
    initial: float = 0.0
    smooth: float = 0.0

    def __post_init__(self):
        validate_range("step_reference.amplitude", self.amplitude, lo=-10.0, hi=10.0)
        validate_range("step_reference.t_step", self.t_step, lo=-_T_MAX, hi=_T_MAX)
        validate_range("step_reference.initial", self.initial, lo=-10.0, hi=10.0)
        validate_range("step_reference.smooth", self.smooth, lo=0.0, hi=1e4)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        if self.smooth == 0.0:
            return (self.t_step,)
        return (self.t_step - self.smooth / 2, self.t_step + self.smooth / 2)

    def compiled_form(self) -> tuple[str, np.ndarray]:
        return self._law(StepReference, "step", (self.amplitude, self.t_step, self.initial, self.smooth))

    def __call__(self, t):
        ta = _time(t)
        if self.smooth == 0.0:
            # at t == t_step exactly the new value: the integrator restarts there
            return _out(t, self.initial + self.amplitude * (ta >= self.t_step), 0.0, 0.0)
        T = self.smooth
        u = np.clip((ta - self.t_step) / T + 0.5, 0.0, 1.0)
        inside = (u > 0.0) & (u < 1.0)
        s = u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
        ds = np.where(inside, 30.0 * u * u * (1.0 - u) ** 2 / T, 0.0)
        dds = np.where(inside, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / T**2, 0.0)
        a = self.amplitude
        return _out(t, self.initial + a * s, a * ds, a * dds)


@dataclass(frozen=True)
class SineReference(Reference):
    """``offset + amplitude * sin(2 pi frequency (t - t_start) + phase)`` for ``t >= t_start``,
    ``offset + amplitude * sin(phase)`` before (held)."""

    amplitude: float = 2.0
    frequency: float = 0.025
    offset: float = 0.0
    phase: float = 0.0
    t_start: float = 0.0

    def __post_init__(self):
        validate_range("sine_reference.amplitude", self.amplitude, lo=-10.0, hi=10.0)
        validate_range("sine_reference.frequency", self.frequency, lo=0.0, lo_open=True, hi=1e3)
        validate_range("sine_reference.offset", self.offset, lo=-10.0, hi=10.0)
        validate_range("sine_reference.phase", self.phase, lo=-2 * math.pi, hi=2 * math.pi)
        validate_range("sine_reference.t_start", self.t_start, lo=-_T_MAX, hi=_T_MAX)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return (self.t_start,)

    def compiled_form(self) -> tuple[str, np.ndarray]:
        return self._law(SineReference, "sine", (self.amplitude, self.frequency, self.offset, self.phase, self.t_start))

    def __call__(self, t):
        ta = _time(t)
        w = 2.0 * math.pi * self.frequency
        on = ta >= self.t_start
        ph = w * np.where(on, ta - self.t_start, 0.0) + self.phase
        a = self.amplitude
        return _out(t, self.offset + a * np.sin(ph), np.where(on, a * w * np.cos(ph), 0.0),
                    np.where(on, -a * w * w * np.sin(ph), 0.0))


@dataclass(frozen=True)
class RampReference(Reference):
    """Hold ``start`` until ``t_start``, then move at ``rate`` [rad/s] (a magnitude; the sign is
    that of ``end - start``) until ``end`` is reached at :attr:`t_end`, then hold ``end``."""

    start: float
    end: float
    t_start: float
    rate: float = 0.1

    def __post_init__(self):
        validate_range("ramp_reference.start", self.start, lo=-10.0, hi=10.0)
        validate_range("ramp_reference.end", self.end, lo=-10.0, hi=10.0)
        validate_range("ramp_reference.t_start", self.t_start, lo=-_T_MAX, hi=_T_MAX)
        validate_range("ramp_reference.rate", self.rate, lo=0.0, lo_open=True, hi=1e3)

    @property
    def direction(self) -> float:
        """``sign(end - start)`` (0 for a constant)."""
        return float(np.sign(self.end - self.start))

    @property
    def t_end(self) -> float:
        """Time at which the ramp reaches ``end`` [s]."""
        return self.t_start + abs(self.end - self.start) / self.rate

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return (self.t_start, self.t_end) if self.end != self.start else ()

    def time_at(self, theta: float) -> float:
        """When the ramp passes ``theta`` (which must lie between ``start`` and ``end``) [s]."""
        lo, hi = sorted((self.start, self.end))
        if not lo <= theta <= hi:
            raise ValueError(f"theta = {theta} is not on the ramp [{lo}, {hi}]")
        return self.t_start + abs(theta - self.start) / self.rate

    def compiled_form(self) -> tuple[str, np.ndarray]:
        return self._law(RampReference, "ramp", (self.start, self.end, self.t_start, self.rate, self.t_end, self.direction))

    def __call__(self, t):
        ta = _time(t)
        on = (ta > self.t_start) & (ta < self.t_end)
        th = self.start + self.direction * self.rate * np.clip(ta - self.t_start, 0.0, self.t_end - self.t_start)
        return _out(t, th, np.where(on, self.direction * self.rate, 0.0), 0.0)


@dataclass(frozen=True)
class ConstantReference(Reference):
    """A constant ``value`` [rad]."""

    value: float = 0.0

    def __post_init__(self):
        validate_range("constant_reference.value", self.value, lo=-10.0, hi=10.0)

    def compiled_form(self) -> tuple[str, np.ndarray]:
        return self._law(ConstantReference, "constant", (self.value,))

    def __call__(self, t):
        _time(t)
        return _out(t, self.value, 0.0, 0.0)


def arctan_reference(*, amplitude: float = 1.0, t_shift: float = 15.0, rate: float = 1.0,
                     offset: float = 0.0) -> ArctanReference:
    """``theta_rd = offset + amplitude * arctan(rate (t - t_shift))``; defaults: Fig. 5(a)."""
    return ArctanReference(amplitude=amplitude, t_shift=t_shift, rate=rate, offset=offset)


def step_reference(amplitude: float = math.pi / 2, t_step: float = 15.0, *, initial: float = 0.0,
                   smooth: float = 0.0) -> StepReference:
    """``theta_rd = initial + amplitude * step(t - t_step)``; defaults: Fig. 5(b), sharp.

    ``smooth = T > 0`` [s] replaces the jump by a C2 quintic blend over ``[t_step - T/2, t_step + T/2]``.
    """
    return StepReference(amplitude=amplitude, t_step=t_step, initial=initial, smooth=smooth)


def sine_reference(*, amplitude: float = 2.0, frequency: float = 0.025, offset: float = 0.0,
                   phase: float = 0.0, t_start: float = 0.0) -> SineReference:
    """``theta_rd = offset + amplitude * sin(2 pi frequency (t - t_start) + phase)`` [rad].

    The paper's video shows a sinusoid without its numbers; the defaults (2 rad, 40 s period)
    swing past both blue-sky angles ``+-theta_rd*(0) ~ +-1.58 rad`` so that the rod snaps.
    """
    return SineReference(amplitude=amplitude, frequency=frequency, offset=offset, phase=phase,
                         t_start=t_start)


def ramp_reference(start: float, end: float, *, t_start: float, rate: float = 0.1) -> RampReference:
    """Hold ``start``, ramp at ``rate`` [rad/s] from ``t_start`` to ``end``, hold (Section V-A)."""
    return RampReference(start=start, end=end, t_start=t_start, rate=rate)


def constant_reference(value: float = 0.0) -> ConstantReference:
    """A constant ``theta_rd = value`` [rad]."""
    return ConstantReference(value=value)
