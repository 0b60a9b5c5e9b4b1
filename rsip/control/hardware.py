"""Hardware-like effects around a controller: :class:`Hardware`.

A real R-SIP measures its base angle with an encoder, reads the sensors one or more samples
late, and drives a motor whose torque arrives late and cannot change arbitrarily fast.
:class:`Hardware` wraps any controller of the protocol of :mod:`rsip.control.base` and adds these
effects as a *sampled* controller of its own: it declares ``control_period``, so every driver
(:func:`rsip.simulate` on CP and SP, on both backends, and :meth:`rsip.mujoco.Chain.simulate`)
calls it once per sample under a zero-order hold and holds what it returns. The effects are
therefore the same, sample for sample, on every plant.

Per sample ``k`` (time ``t_k = t0 + k T``, ``T = control_period``), with the plant's measured
``q_k, qd_k`` (on the chain: its reduced view, :class:`rsip.mujoco.Measurement`):

1. **sensor delay** ``d_s`` samples: the law sees ``q_{k - d_s}, qd_{k - d_s}`` (a ring buffer);
   before ``d_s`` samples exist it sees the first measurement (the plant rested at its initial
   state before the run);
2. **quantization** (``counts_per_rev``): each quantized coordinate is rounded to the nearest
   multiple of ``2 pi / counts`` [rad] (an incremental encoder of ``counts`` counts per
   revolution; on the chain the fitted curvature coordinates may be quantized too). Velocities
   are passed as measured (a tachometer or gyroscope, not a difference of counts);
3. **the law**: ``tau = controller(t_k, q, qd)`` (``dm=dm(t_k)`` for a controller that wants the
   payload: the payload schedule is known, not measured);
4. **slew-rate limit** ``s`` [N m/s]: ``|tau_k - tau_{k-1}| <= s T``, the command clipped into
   that band; ``tau_{-1} = 0`` (the motor starts at rest, so a first large command ramps up);
5. **actuator delay** ``d_a`` samples: the torque computed at ``t_k`` is applied at
   ``t_{k + d_a}``; before the first computed torque arrives the motor applies **zero**.

The plant then saturates what it is given at ``params.tau_max`` as for any controller. The law
is not told about the effects (an observer such as :func:`rsip.control.robust_controller`'s
believes its command ``tau_{k-1}`` was applied): that is what a transfer study measures.

Delays are given as a number of control periods (an ``int``) or in seconds (a ``float``, which
must be a whole number of periods, else ``ValueError``); ``0`` (or ``0.0``) is none.

Cost. The wrapper has no compiled form: the wrapped law runs in Python once per sample, also for
a controller whose own compiled form would run the sampled loop in compiled code (on the chain
at 1 kHz that is a Python call per MuJoCo step; see the control guide for measured numbers).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rsip.control.base import Controller

__all__ = ["MAX_DELAY_SAMPLES", "Hardware"]

MAX_DELAY_SAMPLES = 100_000
"""Longest delay [control periods] a :class:`Hardware` accepts (its ring buffers)."""

_TWO_PI = 2.0 * math.pi
_EPS = float(np.finfo(float).eps)


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _delay_samples(name: str, value, period: float) -> int:
    """A delay as a whole number of periods: an integer is a count of periods, a float seconds
    (a multiple of ``period``, else ValueError naming ``name``)."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        d = int(value)
        if not 0 <= d <= MAX_DELAY_SAMPLES:
            raise ValueError(f"{name} = {d} control periods is out of range; valid range [0, {MAX_DELAY_SAMPLES}] "
                             "(an int counts periods, a float is seconds)")
        return d
    if not _is_real(value):
        raise ValueError(f"{name} must be an int (control periods) or a float (seconds), got {value!r}")
    s = float(value)
    if not (math.isfinite(s) and s >= 0.0):
        raise ValueError(f"{name} must be a finite delay >= 0 s, got {value!r}")
    d = round(s / period)
    if abs(d * period - s) > 1e-9 * max(s, period):
        raise ValueError(f"{name} = {s:g} s is not a whole number of control periods (control_period = "
                         f"{period:g} s): give a multiple of it, or an int number of periods")
    if d > MAX_DELAY_SAMPLES:
        raise ValueError(f"{name} = {s:g} s is {d} control periods, more than {MAX_DELAY_SAMPLES}")
    return int(d)


def _counts(value) -> tuple[int | None, ...] | int | None:
    """``counts_per_rev``: None, a positive int (the base angle) or a sequence of None / positive
    ints (one per measured coordinate)."""
    if value is None:
        return None

    def one(v, where):
        if v is None:
            return None
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{where} must be a positive integer (encoder counts per revolution) or None, "
                             f"got {v!r}")
        return int(v)

    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        return one(value, "counts_per_rev")
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ValueError(f"counts_per_rev must be None, a positive integer (the base angle) or a sequence of "  # noqa: TRY004
                         f"them (None: that coordinate exact), one per measured coordinate, got {value!r}")
    out = tuple(one(v, f"counts_per_rev[{i}]") for i, v in enumerate(value))
    if not out:
        raise ValueError("counts_per_rev must not be an empty sequence (None: no quantization)")
    return out


class Hardware(Controller):
    """``controller`` run as a sampled controller through sensor delay, encoder quantization, a
    torque slew-rate limit and actuator delay (the module documentation gives the order).

    Args:
      controller: any controller of the protocol of :mod:`rsip.control.base` (``u(t, q, qd)``,
        optionally ``wants_payload``, ``reset()``, ``control_period``, ``check_plant``). Not one
        that reads the chain's full state (:class:`rsip.mujoco.ExactPFL`: it has no measured
        state to delay or quantize).
      control_period: the sample period ``T`` [s] (> 0). None: the controller's own
        ``control_period`` (a sampled controller); a sampled controller given another period is
        a ValueError naming both (it was designed for its own).
      actuator_delay, sensor_delay: an ``int`` number of control periods, or a ``float`` in
        seconds that is a whole number of them; ``0`` none; at most :data:`MAX_DELAY_SAMPLES`.
      counts_per_rev: encoder resolution: None (exact), a positive int (the base angle
        ``q[0]``), or a sequence with one entry per measured coordinate (None: that coordinate
        exact; its length must be the plant's ``nq``, checked at the first sample).
      slew_rate: largest torque rate [N m/s] (> 0), None: unlimited.

    Attributes (after a run; :meth:`reset` clears them):
      n_calls: samples taken; commanded: the last torque the law returned (before the slew limit)
        [N m]; output: the last torque returned to the driver [N m].

    The protocol attributes are the wrapped controller's (``model``, ``wants_payload``,
    ``breakpoints``) except ``control_period`` (this wrapper's) and ``batched`` (False: one state
    per call). ``check_plant`` asks the wrapped controller about its design at this period: it
    knows nothing of the delays. Wrapping resets nothing (what the controller's last run left stays
    readable); the drivers call :meth:`reset` at the start of each run.
    """

    batched = False

    def __init__(self, controller, *, control_period: float | None = None, actuator_delay: float = 0,
                 sensor_delay: float = 0, counts_per_rev=None, slew_rate: float | None = None) -> None:
        if controller is None or not callable(controller):
            raise ValueError(f"controller must be a callable u(t, q, qd) -> tau, got {controller!r}")
        if hasattr(controller, "chain_form"):
            raise ValueError(f"controller {controller!r} computes its torque from the chain's full MuJoCo state: "
                             "Hardware delays and quantizes a measured state, wrap a reduced-view controller "
                             "(rsip.control.CollocatedPFL or robust_controller of a model)")
        own = getattr(controller, "control_period", None)
        if own is not None and not (_is_real(own) and math.isfinite(float(own)) and float(own) > 0.0):
            raise ValueError(f"controller.control_period must be None or a number > 0 [s], got {own!r}")
        if control_period is None:
            if own is None:
                raise ValueError(f"control_period is required: controller {controller!r} is not sampled (it has no "
                                 "control_period of its own); give the sample period [s]")
            control_period = float(own)
        if not _is_real(control_period) or not (math.isfinite(float(control_period)) and float(control_period) > 0):
            raise ValueError(f"control_period must be a finite number > 0 [s], got {control_period!r}")
        control_period = float(control_period)
        if own is not None and abs(control_period - float(own)) > 1e-9 * max(control_period, float(own)):
            raise ValueError(f"control_period = {control_period:g} s differs from the controller's own period "
                             f"{float(own):g} s (it was designed for that): give control_period=None or "
                             f"{float(own):g}")
        self.controller = controller
        self.control_period = control_period
        self.actuator_delay = _delay_samples("actuator_delay", actuator_delay, control_period)
        self.sensor_delay = _delay_samples("sensor_delay", sensor_delay, control_period)
        self.counts_per_rev = _counts(counts_per_rev)
        if slew_rate is not None:
            if not _is_real(slew_rate) or not (float(slew_rate) > 0.0 and math.isfinite(float(slew_rate))):
                raise ValueError(f"slew_rate must be None (unlimited) or a finite number > 0 [N m/s], got "
                                 f"{slew_rate!r}")
            slew_rate = float(slew_rate)
        self.slew_rate = slew_rate
        self.wants_payload = bool(getattr(controller, "wants_payload", False))
        self._steps = None  # (nq,) quantization steps [rad] (0: exact), fixed at the first sample
        self._clear()  # not the wrapped controller's reset(): wrapping keeps what its last run left

    # --- the protocol -------------------------------------------------------------------------
    @property
    def model(self):
        """The wrapped controller's model (None: it has none): the drivers read the plant's
        coordinates for it, as for the controller itself."""
        return getattr(self.controller, "model", None)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return tuple(getattr(self.controller, "breakpoints", ()))

    def __repr__(self) -> str:
        parts = [f"control_period={self.control_period:g}"]
        if self.sensor_delay:
            parts.append(f"sensor_delay={self.sensor_delay}")
        if self.actuator_delay:
            parts.append(f"actuator_delay={self.actuator_delay}")
        if self.counts_per_rev is not None:
            parts.append(f"counts_per_rev={self.counts_per_rev}")
        if self.slew_rate is not None:
            parts.append(f"slew_rate={self.slew_rate:g}")
        return f"Hardware({self.controller!r}, {', '.join(parts)})"

    @property
    def delay(self) -> int:
        """The loop's whole delay [control periods], ``sensor_delay + actuator_delay``."""
        return self.sensor_delay + self.actuator_delay

    def reset(self) -> None:
        """Empty the buffers and reset the wrapped controller (the drivers call this at the start
        of each run, so a run never sees the previous run's samples)."""
        self._clear()
        inner = getattr(self.controller, "reset", None)
        if callable(inner):
            inner()

    def _clear(self) -> None:
        """This wrapper's own state: no sample taken, empty buffers."""
        self.n_calls = 0
        self.commanded = 0.0
        self.output = 0.0
        self._t_prev = -math.inf
        self._sensed: list | None = None  # ring of (q, qd), sensor_delay + 1 entries
        self._applied: list | None = None  # ring of slew-limited torques, actuator_delay entries
        self._last = None  # the torque after the slew limit at the last sample

    def check_plant(self, plant, *, x0=None, dm: float | None = None, control_period: float | None = None) -> None:
        """The wrapped controller's design check (:func:`rsip.control.base.for_plant`) at this
        wrapper's period; the delays, quantization and slew limit are not part of it."""
        check = getattr(self.controller, "check_plant", None)
        if callable(check):
            check(plant, x0=x0, dm=dm, control_period=self.control_period)

    # --- one sample -----------------------------------------------------------------------------
    def _quantization_steps(self, nq: int) -> np.ndarray | None:
        c = self.counts_per_rev
        if c is None:
            return None
        steps = np.zeros(nq)
        if isinstance(c, int):
            steps[0] = _TWO_PI / c
        else:
            if len(c) != nq:
                raise ValueError(f"counts_per_rev has {len(c)} entries but the controller measures nq = {nq} "
                                 "coordinates: give one per coordinate (None: exact) or an int (the base angle)")
            for i, ci in enumerate(c):
                if ci is not None:
                    steps[i] = _TWO_PI / ci
        return steps

    def quantize(self, q) -> np.ndarray:
        """``q (nq,)`` as the encoders read it: each quantized coordinate rounded to the nearest
        multiple of ``2 pi / counts`` (ties to even, numpy's ``round``)."""
        q = np.array(q, dtype=float)
        steps = self._quantization_steps(q.shape[-1])
        if steps is None:
            return q
        on = steps > 0.0
        q[..., on] = np.round(q[..., on] / steps[on]) * steps[on]
        return q

    def __call__(self, t, q, qd, **kw):
        t = float(t)
        if t == self._t_prev:
            return self.output  # the same sample asked again: the held output
        T = self.control_period
        if t < self._t_prev:
            raise ValueError(f"Hardware is a sampled controller: time went back from {self._t_prev} to {t} "
                             "(call reset() before a new run)")
        # the drivers' sample times t0 + k T carry rounding of order eps |t| (large t0)
        if self.n_calls and abs((t - self._t_prev) - T) > 1e-6 * T + 8.0 * _EPS * abs(t):
            raise ValueError(f"Hardware samples every control_period = {T:g} s, but it was called at t = {t:.9g} s, "
                             f"{t - self._t_prev:.6g} s after the last sample: run it under the hold of its "
                             "control_period (rsip.simulate and Chain.simulate do)")
        q = np.array(q, dtype=float)
        qd = np.array(qd, dtype=float)
        if q.ndim != 1 or q.shape != qd.shape:
            raise ValueError(f"Hardware: q and qd must be one state each, of the same shape (nq,) (Hardware is not "
                             f"batched), got {q.shape} and {qd.shape}")
        if self._sensed is None:
            self._steps = self._quantization_steps(q.size)
            # the plant rested at its first measured state before the run
            self._sensed = [(q, qd)] * (self.sensor_delay + 1)
            self._i_sensed = 0
        ring = self._sensed
        ring[self._i_sensed] = (q, qd)
        self._i_sensed = (self._i_sensed + 1) % len(ring)
        q_seen, qd_seen = ring[self._i_sensed]  # the oldest: taken sensor_delay samples ago
        if self._steps is not None:
            q_seen = q_seen.copy()
            on = self._steps > 0.0
            q_seen[on] = np.round(q_seen[on] / self._steps[on]) * self._steps[on]
        tau = self.controller(t, q_seen, qd_seen, **kw) if kw else self.controller(t, q_seen, qd_seen)
        tau_a = np.array(tau, dtype=float)  # a copy: the law may reuse its output array
        if not np.all(np.isfinite(tau_a)):
            raise FloatingPointError(f"Hardware: controller {self.controller!r} returned a non-finite torque {tau!r} "
                                     f"at t = {t}")
        self.commanded = float(tau_a) if tau_a.ndim == 0 else tau_a.copy()
        if self.slew_rate is not None:
            band = self.slew_rate * T
            last = np.zeros_like(tau_a) if self._last is None else self._last
            tau_a = np.clip(tau_a, last - band, last + band)
        self._last = tau_a
        d = self.actuator_delay
        if d:
            if self._applied is None:
                self._applied = [np.zeros_like(tau_a)] * d
                self._i_applied = 0
            out = self._applied[self._i_applied]
            self._applied[self._i_applied] = tau_a
            self._i_applied = (self._i_applied + 1) % d
        else:
            out = tau_a
        self.output = float(out) if out.ndim == 0 else out.copy()
        self._t_prev = t
        self.n_calls += 1
        return self.output

    def compiled_form(self, plant):
        """None here (:class:`~rsip.errors.UnsupportedModel`): the wrapped law runs in Python once
        per sample, on every plant."""
        from rsip.errors import UnsupportedModel

        raise UnsupportedModel(f"{self!r} runs its controller in Python (no compiled form of the hardware "
                               "effects)")
