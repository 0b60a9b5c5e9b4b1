"""Progress reporting: the one protocol of every long call in rsip.

A ``progress`` argument (``simulate``, ``run_sweep``, ``transfer_study``, ``monte_carlo``, the
renders, ...) is one of:

* ``False`` or ``None``: silent;
* ``True``: a console bar on stderr (`tqdm <https://tqdm.github.io>`_), shown only when stderr is a
  terminal (a log file or a pipe gets nothing);
* a callable ``progress(done, total, what)`` (:data:`ProgressCallback`): ``done`` and ``total``
  are floats in the call's own unit (seconds simulated, frames, runs, samples; ``0 <= done <=
  total``), ``what`` a short line on what was just done, ``''`` when the count says it all. A call
  whose ``done`` did not change carries a message (for example how many runs a resumed study
  finds done).

:func:`reporter` turns any of these into a :class:`Reporter`, a context manager that the long
call updates and that closes its bar however the call ends. Anything else is refused with a
``ValueError`` naming the argument. :func:`as_lines` makes a callable that writes each report as
one line of text (the command line's line per run of a study). This module imports nothing from
rsip.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Self, TypeAlias

__all__ = ["ProgressArg", "ProgressCallback", "Reporter", "as_lines", "check_progress", "reporter"]

ProgressCallback: TypeAlias = Callable[[float, float, str], None]
"""``progress(done, total, what)``: see the module notes."""

ProgressArg: TypeAlias = bool | None | ProgressCallback
"""What a ``progress`` argument may be: False / None (silent), True (the console bar) or a
:data:`ProgressCallback`."""


def check_progress(progress, name: str = "progress") -> ProgressArg:
    """``progress`` if it is False, None, True or a callable; else ``ValueError`` naming ``name``."""
    if progress is None or isinstance(progress, bool) or callable(progress):
        return progress
    raise ValueError(f"{name} must be False or None (silent), True (a console bar) or a callable "
                     f"(done, total, what), got {progress!r}")


def _stderr_is_terminal() -> bool:
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):  # replaced by an object without isatty, or closed
        return False


class Reporter:
    """Where a long call reports its progress (made by :func:`reporter`).

    ``update(done, what)`` sets the count (absolute), ``advance(n, what)`` adds to it,
    ``note(msg)`` passes a message without moving the count (above the bar; to a callable with
    the same ``done``). ``active`` says whether anything is reported (build costly ``what`` lines
    only then). Used as a context manager it closes the bar on the way out, errors included.
    """

    def __init__(self, progress: ProgressArg, total: float, *, desc: str = "", unit: str = "it",
                 delay: float = 0.0, counts: bool | None = None, name: str = "progress"):
        progress = check_progress(progress, name)
        self.total = float(total)
        self.done = 0.0
        self._call = progress if callable(progress) else None
        self._bar = None
        if progress is True and _stderr_is_terminal():
            from tqdm import tqdm

            self._integral = integral = float(total).is_integer() if counts is None else counts
            fmt = None if integral else ("{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} " + unit
                                         + " [{elapsed}<{remaining}{postfix}]")
            self._bar = tqdm(total=int(total) if integral else self.total, desc=desc or None, unit=unit,
                             delay=delay, file=sys.stderr, dynamic_ncols=True, leave=True, bar_format=fmt)

    @property
    def active(self) -> bool:
        """Whether anything is reported (a bar on a terminal, or a callable)."""
        return self._bar is not None or self._call is not None

    def update(self, done: float, what: str = "") -> None:
        """The count is now ``done`` (of ``total``); ``what``: what was just done."""
        done = float(done)
        if self._bar is not None:
            if what:
                self._bar.set_postfix_str(what, refresh=False)
            step = done - self._bar.n
            self._bar.update(int(step) if self._integral and step.is_integer() else step)
        elif self._call is not None:
            self._call(done, self.total, what)
        self.done = done

    def advance(self, n: float = 1.0, what: str = "") -> None:
        """Add ``n`` to the count; ``what``: what was just done."""
        self.update(self.done + n, what)

    def note(self, msg: str) -> None:
        """A message that does not move the count."""
        if self._bar is not None:
            self._bar.write(msg, file=sys.stderr)
        elif self._call is not None:
            self._call(self.done, self.total, msg)

    def close(self) -> None:
        """Close the bar (the callable is told nothing more); idempotent."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self._call = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def reporter(progress: ProgressArg, total: float, *, desc: str = "", unit: str = "it", delay: float = 0.0,
             counts: bool | None = None, name: str = "progress") -> Reporter:
    """A :class:`Reporter` for ``progress`` (see the module notes) over ``total`` units.

    ``desc``: the bar's label; ``unit``: its unit (``"s"`` for simulated time, ``"run"``, ...);
    ``delay``: seconds before the bar first shows (short calls stay silent); ``counts``: whether
    the unit is counted (runs, frames) rather than measured (seconds simulated; default: whether
    ``total`` is a whole number), which only changes how the bar prints numbers; ``name``: the
    argument named by the ``ValueError`` on anything but False, None, True or a callable.
    """
    return Reporter(progress, total, desc=desc, unit=unit, delay=delay, counts=counts, name=name)


def as_lines(say: Callable[[str], None], label: str = "") -> ProgressCallback:
    """A :data:`ProgressCallback` that passes each report to ``say`` as one line of text.

    An update that moves the count becomes ``"{label} [{done}/{total}] {what}"`` (``what`` left out
    when empty); a message (a call whose ``done`` did not move) is passed on as it is. For example
    ``transfer_study(..., progress=as_lines(print, "transfer"))`` prints ``transfer [2/6] CP /
    paper: ...`` after the second run.
    """
    last = [0.0]
    head = f"{label} " if label else ""

    def line(done: float, total: float, what: str) -> None:
        if done == last[0]:
            if what:
                say(what)
            return
        last[0] = done
        say(f"{head}[{done:g}/{total:g}]" + (f" {what}" if what else ""))

    return line
