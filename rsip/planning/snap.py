"""Snap detection: fast jumps of the soft segment between equilibrium branches.

Under the collocated controller the passive coordinates ``q_sip`` live near the zero-dynamics
equilibria of eq. (46); for the R-SIP the two stable branches bend the rod to opposite sides, so
the sign of the base curvature ``theta_0 = q[:, 1]`` (the first passive coordinate, the same in
CP and SP, eq. 42) tells them apart. A *snap* is a change of that branch label that is fast.

Algorithm (thresholds are keyword options of :func:`detect_snaps`; defaults in brackets):

1. Branch label with hysteresis (a Schmitt trigger): ``+1`` once ``theta_0 > band``, ``-1``
   once ``theta_0 < -band`` [1 rad], unchanged in between (0 before the first decision). The
   band ignores the ringing through the straight rod that follows a snap.
2. Label changes closer than ``merge`` [3 s] form one group; a group whose first and last label
   differ is a branch change (a group that returns is an excursion, not a snap).
3. A branch change is a snap if the passive speed ``|qd_sip|`` exceeds ``speed_threshold``
   [3 rad/s] between the last sample on the old side of the band and the first on the new side;
   a slow, quasi-static sweep through the straight rod is not a snap.

Reported per event (:class:`SnapEvent`): ``time``, the first zero crossing of ``theta_0`` in the
group (linear interpolation; threshold-free); ``t_onset``, the last sample before it with
``|qd_sip| < speed_threshold``; the branches before and after; the peak tip speed (finite
differences of ``traj.tip``) and peak kinetic energy over ``[t_onset, t_last_crossing + post]``
[post = 2 s]; ``released_energy``, the largest potential energy in ``[t_onset, time]`` minus the
smallest in ``[time, t_last_crossing + post]`` -- the stored energy at the brink less the bottom of
the first swing, which is close to the new branch's equilibrium energy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from rsip.params import validate_range

__all__ = ["SnapEvent", "branch_labels", "detect_snaps"]


@dataclass(frozen=True)
class SnapEvent:
    """One snap (see the module documentation for the definitions).

    Attributes:
      time: zero crossing of ``theta_0`` [s]; t_onset: start of the fast motion [s];
      t_end: end of the event window [s];
      branch_before, branch_after: branch labels (``sign(theta_0)``: ``+1`` / ``-1``);
      theta_r: base angle at ``time`` [rad]; dm: payload at ``time`` [kg];
      q_onset: ``q`` at ``t_onset``, ``(nq,)``;
      peak_tip_speed [m/s], peak_kinetic [J], released_energy [J];
      peak_passive_speed: the largest ``|qd_sip|`` in the window [rad/s].
    """

    time: float
    t_onset: float
    t_end: float
    branch_before: int
    branch_after: int
    theta_r: float
    dm: float
    q_onset: tuple[float, ...]
    peak_tip_speed: float
    peak_kinetic: float
    released_energy: float
    peak_passive_speed: float

    def to_dict(self) -> dict:
        return asdict(self)


def branch_labels(theta0, band: float = 1.0) -> np.ndarray:
    """Hysteresis labels of ``theta0`` ``(nt,)``: ``+1`` above ``band``, ``-1`` below ``-band``,
    the previous label in between (0 before any decision), ``(nt,)`` int."""
    x = np.asarray(theta0, dtype=float)
    raw = np.where(x > band, 1, np.where(x < -band, -1, 0))
    idx = np.where(raw != 0, np.arange(len(x)), -1)
    idx = np.maximum.accumulate(idx) if len(x) else idx
    return np.where(idx >= 0, raw[np.maximum(idx, 0)], 0)


def detect_snaps(
    traj,
    *,
    band: float = 1.0,
    speed_threshold: float = 3.0,
    merge: float = 3.0,
    post: float = 2.0,
    coordinate: int = 1,
) -> list[SnapEvent]:
    """Snap events in a :class:`rsip.Trajectory`, in time order (see the module documentation).

    Args:
      traj: the trajectory (``t``, ``q``, ``qd``, ``tip``, ``kinetic``, ``potential``, ``dm``).
      band: hysteresis half-width on the branch coordinate [rad].
      speed_threshold: passive speed ``|qd[:, 1:]|`` that makes a branch change fast [rad/s].
      merge: label changes closer than this are one event [s].
      post: window after the last crossing for the peaks and the released energy [s].
      coordinate: index in ``q`` of the branch coordinate (1: ``theta_0``; for a trajectory whose
        ``meta["branch_weights"]`` holds ``w``, e.g. of a Legendre-basis model, ``q . w``, its base
        curvature).
    """
    band = validate_range("band", band, lo=0.0, lo_open=True, hi=100.0)
    speed_threshold = validate_range("speed_threshold", speed_threshold, lo=0.0, lo_open=True)
    merge = validate_range("merge", merge, lo=0.0)
    post = validate_range("post", post, lo=0.0)
    t = np.asarray(traj.t, dtype=float)
    q = np.asarray(traj.q, dtype=float)
    if q.ndim != 2 or q.shape[0] != t.shape[0]:
        raise ValueError(f"traj.q must have shape (nt, nq) with nt = {t.shape[0]}, got {q.shape}")
    if isinstance(coordinate, bool) or not isinstance(coordinate, int) or not 1 <= coordinate < q.shape[1]:
        raise ValueError(f"coordinate must be a passive coordinate index in [1, {q.shape[1] - 1}], "
                         f"got {coordinate!r}")
    if len(t) < 3:
        return []
    x = q[:, coordinate]
    weights = getattr(traj, "meta", {}).get("branch_weights")
    if coordinate == 1 and weights is not None:  # theta_0 = kappa(0) = q . w (a Legendre-basis model)
        x = q @ np.asarray(weights, dtype=float)
    lab = branch_labels(x, band)
    speed = np.linalg.norm(np.asarray(traj.qd)[:, 1:], axis=1)
    tip_speed = np.linalg.norm(np.gradient(np.asarray(traj.tip), t, axis=0), axis=1)
    changes = np.flatnonzero((lab[1:] != lab[:-1]) & (lab[:-1] != 0)) + 1  # first sample of new label
    groups: list[list[int]] = []
    for i in changes:
        if groups and t[i] - t[groups[-1][-1]] <= merge:
            groups[-1].append(i)
        else:
            groups.append([i])
    events = []
    for g in groups:
        before, after = int(lab[g[0] - 1]), int(lab[g[-1]])
        if before == after:
            continue
        # last sample on the old side of the band before the first change
        old = np.flatnonzero(before * x[: g[0]] > band)
        i_old = int(old[-1]) if len(old) else 0
        if speed[i_old: g[0] + 1].max() <= speed_threshold:
            continue
        i_cross = _first_crossing(x, i_old, g[0])
        tc = _interp_zero(t, x, i_cross)
        slow = np.flatnonzero(speed[: i_cross + 1] < speed_threshold)
        i_on = int(slow[-1]) if len(slow) else 0
        t_last = t[_last_crossing(x, i_cross, g[-1])]
        i_end = int(min(np.searchsorted(t, t_last + post, side="right"), len(t)) - 1)
        i_end = max(i_end, i_cross)
        win = slice(i_on, i_end + 1)
        k = int(np.clip(np.searchsorted(t, tc), 0, len(t) - 1))
        events.append(SnapEvent(
            time=float(tc),
            t_onset=float(t[i_on]),
            t_end=float(t[i_end]),
            branch_before=before,
            branch_after=after,
            theta_r=float(np.interp(tc, t, q[:, 0])),
            dm=float(np.asarray(traj.dm)[k]),
            q_onset=tuple(float(v) for v in q[i_on]),
            peak_tip_speed=float(tip_speed[win].max()),
            peak_kinetic=float(np.asarray(traj.kinetic)[win].max()),
            released_energy=float(np.asarray(traj.potential)[i_on: i_cross + 2].max()
                                  - np.asarray(traj.potential)[i_cross: i_end + 1].min()),
            peak_passive_speed=float(speed[win].max()),
        ))
    return events


def _first_crossing(x, i0: int, i1: int) -> int:
    """First index ``i`` in ``[i0, i1)`` with a sign change of ``x`` between ``i`` and ``i + 1``."""
    s = np.sign(x[i0: i1 + 1])
    k = np.flatnonzero(s[1:] * s[:-1] <= 0)
    return i0 + int(k[0]) if len(k) else max(i1 - 1, i0)


def _last_crossing(x, i0: int, i1: int) -> int:
    """Last index ``i`` in ``[i0, i1)`` with a sign change of ``x`` between ``i`` and ``i + 1``."""
    s = np.sign(x[i0: i1 + 1])
    k = np.flatnonzero(s[1:] * s[:-1] <= 0)
    return i0 + int(k[-1]) if len(k) else i0


def _interp_zero(t, x, i: int) -> float:
    if i + 1 >= len(t) or x[i] == x[i + 1]:
        return float(t[i])
    return float(t[i] + (t[i + 1] - t[i]) * x[i] / (x[i] - x[i + 1]))
