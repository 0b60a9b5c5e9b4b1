"""The :class:`Trajectory` result of a simulation: sampled states, inputs, energies; save, load, plot.

A low module (it imports only :mod:`rsip.io`): both routes of the driver build one, and
:mod:`rsip.sim` (and :mod:`rsip`) re-export it.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rsip.io import atomic_path

__all__ = ["Trajectory"]


@dataclass(frozen=True, eq=False, repr=False)
class Trajectory:
    """A sampled simulation result. ``nt`` samples, ``nq`` coordinates.

    Attributes:
      t: times ``(nt,)`` [s]; q, qd: ``(nt, nq)``; tau: inputs ``(nt, nu)`` [N m];
      tip: tip positions ``(nt, 2)`` [m]; dm: payload ``(nt,)`` [kg];
      kinetic, potential: energies ``(nt,)`` [J] of the integrated model;
      work_in: input work ``int (A tau) . qd dt`` ``(nt,)`` [J];
      dissipated: ``int qd^T D qd dt`` ``(nt,)`` [J];
      events: ``{name: times}`` of the located events; meta: free-form description.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    tip: np.ndarray
    dm: np.ndarray
    kinetic: np.ndarray
    potential: np.ndarray
    work_in: np.ndarray
    dissipated: np.ndarray
    events: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    _ARRAYS = ("t", "q", "qd", "tau", "tip", "dm", "kinetic", "potential", "work_in", "dissipated")

    @property
    def x(self) -> np.ndarray:
        """States ``[q, qd]``, ``(nt, 2 nq)``."""
        return np.concatenate([self.q, self.qd], axis=1)

    @property
    def energy(self) -> np.ndarray:
        """Total mechanical energy ``T + U`` ``(nt,)`` [J]."""
        return self.kinetic + self.potential

    def __len__(self) -> int:
        return len(self.t)

    def __repr__(self) -> str:
        """One line: the model, the number of samples, the time span and the backend (never the
        arrays; :meth:`summary` has the key numbers)."""
        nt = len(self.t)
        span = f"t = {self.t[0]:g} .. {self.t[-1]:g} s" if nt else "no samples"
        parts = [repr(str(self.meta.get("model", "?"))), f"{nt} samples", span, f"nq = {self.q.shape[-1]}"]
        if self.meta.get("basis") not in (None, "monomial"):
            parts.append(f"basis = {self.meta['basis']!r}")
        if "backend" in self.meta:
            parts.append(f"backend = {self.meta['backend']!r}")
        if self.events:
            parts.append("events: " + ", ".join(f"{k} ({len(v)})" for k, v in self.events.items()))
        return f"{type(self).__name__}({', '.join(parts)})"

    def summary(self) -> dict[str, Any]:
        """The key numbers as a JSON-ready dict: ``model``, ``basis``, ``backend``,
        ``n_samples``, ``t0``, ``t_final`` [s], ``q_final``, ``qd_final`` (the plant's
        coordinates), ``tip_final`` [m], ``tau_max_abs`` [N m], ``dm_range`` [kg],
        ``energy_balance_error`` [J] (``max |E - E_0 - (W_in - W_diss)|``, the integrator's and the
        model's accuracy), ``events`` (``{name: times}``) and ``wall_s`` where recorded. Empty
        arrays give None for what they would set."""
        nt = len(self.t)

        def last(a):
            return np.asarray(a[-1], dtype=float).tolist() if nt else None

        balance = None
        if nt:
            balance = float(np.max(np.abs(self.energy - self.energy[0] - (self.work_in - self.dissipated))))
        out = {
            "model": self.meta.get("model"),
            "basis": self.meta.get("basis", "monomial"),
            "backend": self.meta.get("backend"),
            "n_samples": nt,
            "t0": float(self.t[0]) if nt else None,
            "t_final": float(self.t[-1]) if nt else None,
            "q_final": last(self.q),
            "qd_final": last(self.qd),
            "tip_final": last(self.tip),
            "tau_max_abs": float(np.max(np.abs(self.tau))) if self.tau.size else None,
            "dm_range": [float(np.min(self.dm)), float(np.max(self.dm))] if nt else None,
            "energy_balance_error": balance,
            "events": {k: np.asarray(v, dtype=float).tolist() for k, v in self.events.items()},
        }
        if "wall_s" in self.meta:
            out["wall_s"] = float(self.meta["wall_s"])
        return out

    def save(self, path) -> None:
        """Write to ``.npz`` atomically."""
        arrays = {k: getattr(self, k) for k in self._ARRAYS}
        for name, times in self.events.items():
            arrays[f"event__{name}"] = np.asarray(times)
        arrays["meta_json"] = np.array(json.dumps(self.meta, default=str))
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez_compressed(tmp, **arrays)

    @classmethod
    def load(cls, path) -> Trajectory:
        """Read a file written by :meth:`save`.

        Raises ``FileNotFoundError`` if there is no such file and ``ValueError`` naming the file
        and the problem if it is not a readable ``.npz`` archive (truncated, empty, CRC error),
        lacks an array, or holds arrays of inconsistent shape or non-finite values.
        """
        try:
            with np.load(path, allow_pickle=False) as z:
                names = set(z.files)
                missing = [k for k in cls._ARRAYS if k not in names]
                if missing:
                    raise ValueError(f"trajectory file {path}: missing array(s) {', '.join(missing)} "
                                     f"(it holds {', '.join(sorted(names)) or 'nothing'})")
                kw = {k: z[k] for k in cls._ARRAYS}
                events = {k[len("event__"):]: z[k] for k in z.files if k.startswith("event__")}
                meta_text = str(z["meta_json"]) if "meta_json" in names else "{}"
        except FileNotFoundError:
            raise
        except ValueError as exc:
            if str(exc).startswith(f"trajectory file {path}:"):
                raise
            raise ValueError(f"trajectory file {path} is not a readable .npz archive: {exc}") from exc
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, KeyError) as exc:
            raise ValueError(f"trajectory file {path} is not a readable .npz archive "
                             f"(truncated, empty or corrupt): {type(exc).__name__}: {exc}") from exc
        try:
            meta = json.loads(meta_text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"trajectory file {path}: meta_json is not valid JSON ({exc})") from None
        if not isinstance(meta, dict):
            raise ValueError(  # noqa: TRY004 (a bad file is bad input: ValueError)
                f"trajectory file {path}: meta_json must hold a JSON object, got {type(meta).__name__}")
        kw = _checked_arrays(path, kw, cls._ARRAYS)
        for name, times in events.items():
            if times.ndim != 1 or not np.issubdtype(times.dtype, np.number) or not np.all(np.isfinite(times)):
                raise ValueError(f"trajectory file {path}: event__{name} must be a finite 1-D array of "
                                 f"times, got shape {times.shape}, dtype {times.dtype}")
        return cls(**kw, events=events, meta=meta)

    def plot(self, *, fig=None):
        """Coordinates, input, tip path and energy balance; returns the figure (no ``show``)."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        if fig is None:
            fig = plt.figure(figsize=(9, 6), constrained_layout=True)
        ax = fig.subplots(2, 2)
        names = ["$\\theta_r$"] + [f"$\\theta_{i}$" for i in range(self.q.shape[1] - 1)]
        for i, nm in enumerate(names):
            ax[0, 0].plot(self.t, self.q[:, i], label=nm)
        ax[0, 0].set(xlabel="t [s]", ylabel="q [rad]", title="coordinates")
        ax[0, 0].legend(fontsize=8)
        ax[0, 1].plot(self.t, self.tau)
        ax[0, 1].set(xlabel="t [s]", ylabel="$\\tau$ [N m]", title="base torque")
        ax[1, 0].plot(self.tip[:, 0], self.tip[:, 1])
        ax[1, 0].set(xlabel="x [m]", ylabel="y [m]", title="tip path", aspect="equal")
        e0 = self.energy[0]
        ax[1, 1].plot(self.t, self.energy - e0, label="$E - E_0$")
        ax[1, 1].plot(self.t, self.work_in - self.dissipated, "--", label="$W_{in} - W_{diss}$")
        ax[1, 1].set(xlabel="t [s]", ylabel="[J]", title="energy balance")
        ax[1, 1].legend(fontsize=8)
        return fig


def _checked_arrays(path, kw: dict, names: Sequence[str]) -> dict:
    """The arrays of a loaded trajectory as float, or ValueError naming the file, the array and
    the shapes when they do not fit together (``t (nt,)``, ``q, qd (nt, nq)``, ``tau (nt, nu)``,
    ``tip (nt, 2)``, the rest ``(nt, ...)``), or when a value is not finite."""
    out = {}
    for k in names:
        a = kw[k]
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"trajectory file {path}: array {k} must be real numbers, got dtype {a.dtype}")
        out[k] = a.astype(float, copy=False)
    t = out["t"]
    if t.ndim != 1:
        raise ValueError(f"trajectory file {path}: t must be 1-D (nt,), got shape {t.shape}")
    nt = t.shape[0]
    q = out["q"]
    if q.ndim != 2 or q.shape[0] != nt or q.shape[1] < 1:
        raise ValueError(f"trajectory file {path}: q must have shape (nt, nq) with nt = len(t) = {nt}, "
                         f"got {q.shape}")
    expect = {"qd": q.shape, "tip": (nt, 2)}
    for k in ("dm", "kinetic", "potential", "work_in", "dissipated"):
        expect[k] = (nt,)
    for k in names:
        a = out[k]
        if k in ("t", "q"):
            continue
        if k in expect:
            ok = a.shape == expect[k]
            want = str(expect[k])
        elif k == "tau":
            ok = a.ndim == 2 and a.shape[0] == nt and a.shape[1] >= 1
            want = f"({nt}, nu)"
        else:  # arrays a subclass adds: one row per sample
            ok = a.ndim >= 1 and a.shape[0] == nt
            want = f"({nt}, ...)"
        if not ok:
            raise ValueError(f"trajectory file {path}: array {k} has shape {a.shape}, expected {want} "
                             f"(t has {nt} samples, q is {q.shape})")
    for k in names:
        bad = ~np.isfinite(out[k])
        if np.any(bad):
            raise ValueError(f"trajectory file {path}: array {k} holds {int(bad.sum())} non-finite value(s)")
    if nt > 1 and np.any(np.diff(t) < 0):
        raise ValueError(f"trajectory file {path}: the times t are not in increasing order")
    return out
