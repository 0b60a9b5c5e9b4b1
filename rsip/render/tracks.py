"""What the renderer draws: :class:`Track` objects built from stored trajectories, and the object
of the pick-and-place task.

A track is one robot: a label, sample times ``t (nt,)``, backbone points ``(nt, ns, 2)`` in the
paper's frame and the tip ``(nt, 2)``. :func:`track_from_model` (CP, SP: ``model.backbone(q, s)``)
and :func:`track_from_chain` (the chain's own joint angles ``qpos``) draw what was simulated;
:func:`track_from_trajectory` rebuilds the model from ``traj.meta`` first
(:func:`model_from_trajectory`). :func:`frame_times` is the frame grid over the tracks' spans.
Nothing here needs MuJoCo's renderer or EGL.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

OBJECT_RGB = (0.98, 0.55, 0.05)
_BLEND_S = 0.25  # s, object motion from its rest point to the tip (and back) at grasp/release


def _interp_index(t_src: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left indices and weights for linear interpolation, clamped to the ends."""
    t = np.clip(np.asarray(t, dtype=float), t_src[0], t_src[-1])
    if len(t_src) == 1:
        return np.zeros(t.shape, dtype=int), np.zeros(t.shape)
    i = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 2)
    w = (t - t_src[i]) / (t_src[i + 1] - t_src[i])
    return i, w


def _interp(t_src: np.ndarray, values: np.ndarray, t) -> np.ndarray:
    """``values (nt, ...)`` at times ``t (...)``, linear, held constant outside ``t_src``."""
    i, w = _interp_index(t_src, np.asarray(t, dtype=float))
    if len(t_src) == 1:
        return np.broadcast_to(values[0], i.shape + values.shape[1:]).copy()
    w = w.reshape(w.shape + (1,) * (values.ndim - 1))
    return (1.0 - w) * values[i] + w * values[i + 1]


def _rgb(name: str, value) -> tuple[float, float, float]:
    c = tuple(float(v) for v in value)
    if len(c) != 3 or not all(0.0 <= v <= 1.0 for v in c):
        raise ValueError(f"{name} must be an RGB triple in [0, 1], got {value!r}")
    return c  # type: ignore[return-value]


@dataclass(frozen=True, eq=False)
class Track:
    """One robot to draw: backbone samples in the paper's frame.

    Attributes:
      label: text shown under the robot.
      t: sample times ``(nt,)`` [s], strictly increasing.
      points: backbone points ``(nt, ns, 2)`` [m], base first, tip last, ``ns >= 2``.
      tip: tip positions ``(nt, 2)`` [m]; default ``points[:, -1]``.
      dm: tip payload ``(nt,)`` [kg], used to find the grasp time of a :class:`PickPlace`.
      radius: rod radius [m] (``D / 2``).
      color: RGB in [0, 1]; default from :data:`PALETTE` by position in the scene.
    """

    label: str
    t: np.ndarray
    points: np.ndarray
    tip: np.ndarray | None = None
    dm: np.ndarray | None = None
    radius: float = 0.05
    color: tuple[float, float, float] | None = None

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float).reshape(-1)
        p = np.asarray(self.points, dtype=float)
        if t.size == 0:
            raise ValueError(f"track {self.label!r}: t is empty")
        if p.ndim != 3 or p.shape[0] != t.size or p.shape[2] != 2 or p.shape[1] < 2:
            raise ValueError(f"track {self.label!r}: points must have shape (nt={t.size}, ns>=2, 2), "
                             f"got {p.shape}")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"track {self.label!r}: t must be strictly increasing")
        tip = p[:, -1].copy() if self.tip is None else np.asarray(self.tip, dtype=float)
        if tip.shape != (t.size, 2):
            raise ValueError(f"track {self.label!r}: tip must have shape ({t.size}, 2), got {tip.shape}")
        dm = None if self.dm is None else np.asarray(self.dm, dtype=float).reshape(-1)
        if dm is not None and dm.shape != t.shape:
            raise ValueError(f"track {self.label!r}: dm must have shape ({t.size},), got {dm.shape}")
        for name, a in (("t", t), ("points", p), ("tip", tip)) + ((("dm", dm),) if dm is not None else ()):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"track {self.label!r}: {name} must be finite")
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise ValueError(f"track {self.label!r}: radius must be > 0, got {self.radius}")
        object.__setattr__(self, "label", str(self.label))
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "tip", tip)
        object.__setattr__(self, "dm", dm)
        object.__setattr__(self, "radius", float(self.radius))
        if self.color is not None:
            object.__setattr__(self, "color", _rgb(f"track {self.label!r}: color", self.color))

    @property
    def ns(self) -> int:
        return self.points.shape[1]

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Backbone ``(..., ns, 2)`` and tip ``(..., 2)`` at times ``t (...)``."""
        return _interp(self.t, self.points, t), _interp(self.t, self.tip, t)


def _as_track(obj, i: int) -> Track:
    if isinstance(obj, Track):
        return obj
    if isinstance(obj, (tuple, list)) and 3 <= len(obj) <= 5:
        return Track(*obj)
    raise ValueError(f"tracks[{i}] must be a rsip.render.Track or a tuple (label, t, points[, tip[, dm]]), "
                     f"got {type(obj).__name__}")


def _meta(traj) -> dict:
    meta = getattr(traj, "meta", None)
    return meta if isinstance(meta, dict) else {}


def _has_qpos(traj) -> bool:
    """Whether ``traj`` carries the chain's joint angles ``qpos (nt, n_links)``."""
    qpos = getattr(traj, "qpos", None)
    return (qpos is not None and np.ndim(qpos) == 2 and np.shape(qpos)[0] == len(traj.t)
            and np.shape(qpos)[1] >= 2)


def _trajectory_kind(traj) -> str | None:
    """The registry name of the model that produced ``traj`` (from its joint angles or its
    ``meta``), or None when the trajectory does not say."""
    from rsip.registry import model_kind

    meta = _meta(traj)
    name = meta.get("model")
    if _has_qpos(traj) or "n_links" in meta or (isinstance(name, str) and name.startswith("MuJoCo chain")):
        return "chain"
    try:
        return model_kind(name)
    except ValueError:
        return None


def _model_kind(model) -> str | None:
    """The registry name of ``model``'s kind, or None for a model outside the registry."""
    from rsip.mujoco.chain import Chain
    from rsip.registry import model_kind

    if isinstance(model, Chain):
        return "chain"
    try:
        return model_kind(getattr(model, "name", None))
    except ValueError:
        return None


def _label(kind: str | None, n, basis: str | None, name=None) -> str:
    if kind == "chain":
        return f"MuJoCo chain ({n} links)"
    if kind is None:
        return str(name) if name else "unknown model"
    return f"{kind}({n})" + ("" if basis in (None, "monomial") else f" {basis.capitalize()}")


def trajectory_label(traj) -> str:
    """What ``traj`` is a run of, from its data and ``meta``: ``"CP(2)"``, ``"CP(4) Legendre"``,
    ``"SP(3)"``, ``"MuJoCo chain (21 links)"`` (the default label of :func:`track_from_trajectory`)."""
    kind = _trajectory_kind(traj)
    meta = _meta(traj)
    if kind == "chain":
        n = np.shape(traj.qpos)[1] if _has_qpos(traj) else meta.get("n_links", "?")
        return _label(kind, n, None)
    return _label(kind, np.shape(traj.q)[1] - 1, meta.get("basis", "monomial"), meta.get("model"))


def _model_label(model) -> str:
    kind = _model_kind(model)
    if kind == "chain":
        return _label(kind, model.n_links, None)
    nq = getattr(model, "nq", None)
    return _label(kind, "?" if nq is None else nq - 1, getattr(model, "basis", "monomial"),
                  getattr(model, "name", type(model).__name__))


def _check_match(model, traj) -> None:
    """``ValueError`` naming both when ``model`` cannot have produced ``traj``: another kind, order
    ``n`` (or number of links), curvature basis or rod length ``L`` than ``traj`` records."""
    meta = _meta(traj)
    tk, mk = _trajectory_kind(traj), _model_kind(model)
    why = []
    if tk is not None and mk is not None and tk != mk:
        why.append(f"it is a {tk} run, not a {mk} one")
    elif mk == "chain":
        if not _has_qpos(traj):
            why.append("it has no joint angles qpos (nt, n_links): a chain trajectory read with "
                       "Trajectory.load loses them; read it with rsip.render.load_trajectory")
        elif np.shape(traj.qpos)[1] != model.n_links:
            why.append(f"it has {np.shape(traj.qpos)[1]} joint angles, the chain {model.n_links} links")
    else:
        nq = np.shape(traj.q)[1]
        if getattr(model, "nq", nq) != nq:
            why.append(f"its q has {nq} coordinates, the model {model.nq}")
        tb, mb = meta.get("basis", "monomial"), getattr(model, "basis", "monomial")
        if tb != mb:
            why.append(f"its coordinates are in the {tb} basis, the model's in the {mb} basis")
    params, mparams = meta.get("params"), getattr(model, "params", None)
    if (isinstance(params, dict) and "L" in params and hasattr(mparams, "L")
            and not math.isclose(float(params["L"]), float(mparams.L), rel_tol=1e-12)):
        why.append(f"its rod length is L = {params['L']:g} m, the model's {mparams.L:g} m")
    if why:
        raise ValueError(f"the trajectory ({trajectory_label(traj)}) does not match the model "
                         f"({_model_label(model)}): {'; '.join(why)}. Draw it with the model that produced "
                         "it: rsip.render.track_from_trajectory(traj) rebuilds it from traj.meta")


def model_from_trajectory(traj, *, expect: str | None = None):
    """The model that produced ``traj``, rebuilt from its ``meta``: its kind (``meta["model"]``),
    parameters (``meta["params"]``; the paper's when absent), order ``n`` (the width of ``q``),
    basis (``meta["basis"]``, monomial when absent) and, for the chain, ``n_links`` (the width of
    ``qpos``) and timestep.

    Args:
      traj: a :class:`rsip.Trajectory` or :class:`rsip.mujoco.ChainTrajectory`.
      expect: a registry name (``"CP"``, ``"SP"``, ``"chain"`` or an alias): ``ValueError``
        naming both unless ``traj`` is a run of that kind (the command line's ``--model``).

    Raises:
      ValueError: the kind cannot be told from ``traj``, differs from ``expect``, or its
        ``meta`` does not describe a valid model.
    """
    from rsip.params import Params
    from rsip.registry import build_model, model_class, model_kind, model_names

    kind = _trajectory_kind(traj)
    meta = _meta(traj)
    if expect is not None:
        want = model_kind(expect, what="the expected model")
        if kind is not None and kind != want:
            raise ValueError(f"the trajectory is a run of {trajectory_label(traj)}, not of {want}")
        kind = kind or want
    if kind is None:
        raise ValueError(f"cannot tell which model produced the trajectory (meta['model'] = "
                         f"{meta.get('model')!r}, not one of {', '.join(model_names())}): give the model "
                         "(model= in Python, --model on the command line)")
    fields = meta.get("params")
    if fields is None:
        fields = {}
    if not isinstance(fields, dict):
        raise ValueError("the trajectory's meta['params'] must be a dict of Params fields, "  # noqa: TRY004
                         f"got {type(fields).__name__}")
    if kind == "chain":
        if not _has_qpos(traj):
            raise ValueError("the chain trajectory has no joint angles qpos (nt, n_links) to draw: a chain "
                             "trajectory read with Trajectory.load loses them; read it with "
                             "rsip.render.load_trajectory (or ChainTrajectory.load)")
        n_links = np.shape(traj.qpos)[1]
        if meta.get("n_links", n_links) != n_links:
            raise ValueError(f"the chain trajectory records n_links = {meta['n_links']} but its qpos has "
                             f"{n_links} joint angles")
    else:
        nq = np.shape(traj.q)[1]
        if "n" in fields and fields["n"] + 1 != nq:
            raise ValueError(f"the trajectory records n = {fields['n']} but its q has {nq} coordinates")
        fields = {**fields, "n": nq - 1}
    try:
        params = Params(**fields)
    except TypeError as exc:
        raise ValueError(f"the trajectory's meta['params'] are not Params fields: {exc}") from None
    if kind == "chain":
        timestep = meta.get("timestep")
        return build_model("chain", params, n_links=n_links,
                           timestep=None if timestep is None else float(timestep))
    basis = meta.get("basis", "monomial")
    cls = model_class(kind)
    return cls(params) if basis == "monomial" else cls(params, basis=basis)


def _frame_times_arg(times) -> np.ndarray | None:
    if times is None:
        return None
    times = np.asarray(times, dtype=float).reshape(-1)
    if times.size == 0 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("times must be a non-empty, finite, strictly increasing array")
    return times


def track_from_chain(traj, *, chain=None, label: str | None = None, times=None, radius: float | None = None,
                     color=None) -> Track:
    """A :class:`Track` of a stored MuJoCo chain trajectory, drawn from its own joint angles.

    The backbone is the chain's forward kinematics (:meth:`rsip.mujoco.Chain.backbone`) of
    ``traj.qpos``: the base, the ``N - 1`` hinges and the tip, ``ns = N + 1`` points; the reduced
    CP coordinates ``traj.q`` (a least-squares fit) are not used.

    Args:
      traj: a :class:`rsip.mujoco.ChainTrajectory` (``t``, ``qpos (nt, N)``, ``dm``).
      chain: the :class:`rsip.mujoco.Chain` that produced it; default rebuilt from ``traj.meta``
        (:func:`model_from_trajectory`). A chain of another number of links or rod length is refused.
      label: default :func:`trajectory_label` (``"MuJoCo chain (N links)"``).
      times: if given, ``qpos`` (and the payload) are interpolated at these times ``(nf,)`` before
        the forward kinematics, so the links keep their lengths in every frame.
      radius: rod radius [m]; default ``chain.params.D / 2``.
    """
    if not _has_qpos(traj):
        raise ValueError("track_from_chain needs a ChainTrajectory with the joint angles qpos (nt, n_links), "
                         f"got a {type(traj).__name__} without them (a chain trajectory read with "
                         "Trajectory.load loses them; read it with rsip.render.load_trajectory)")
    if chain is None:
        chain = model_from_trajectory(traj, expect="chain")
    elif _model_kind(chain) != "chain":
        raise ValueError(f"chain must be a rsip.mujoco.Chain, got {type(chain).__name__}")
    _check_match(chain, traj)
    t = np.asarray(traj.t, dtype=float)
    if len(t) == 0:
        raise ValueError("the trajectory is empty")
    qpos = np.asarray(traj.qpos, dtype=float)
    dm = np.asarray(traj.dm, dtype=float)
    times = _frame_times_arg(times)
    if times is not None:
        qpos, dm, t = _interp(t, qpos, times), _interp(t, dm, times), times
    points = np.asarray(chain.backbone(qpos), dtype=float)
    return Track(label=trajectory_label(traj) if label is None else label, t=t, points=points,
                 tip=points[:, -1], dm=dm, radius=chain.params.D / 2 if radius is None else radius,
                 color=color)


def track_from_model(model, traj, *, label: str | None = None, n_points: int = 40, times=None,
                     radius: float | None = None, color=None) -> Track:
    """A :class:`Track` of a stored trajectory of the model that produced it.

    Args:
      model: an analytic model with ``backbone(q, s) -> (..., ns, 2)`` (CP, SP), or a
        :class:`rsip.mujoco.Chain` (then :func:`track_from_chain`). It must match ``traj``: the
        same kind, order ``n`` (number of links), basis and rod length as ``traj`` records, else
        ``ValueError`` naming both.
      traj: a :class:`rsip.Trajectory` (``t``, ``q``, ``tip``, ``dm``).
      label: shown under the robot; default the trajectory's ``meta["model"]`` or the model's name.
      n_points: backbone samples ``ns`` (uniform in ``s``), >= 2 (the chain draws its own links).
      times: if given, ``q`` (and tip, payload) are interpolated at these times ``(nf,)`` before
        the backbone is evaluated: exact shapes at the frame times, and less work for long runs.
      radius: rod radius [m]; default ``model.params.D / 2``.
    """
    if isinstance(n_points, bool) or int(n_points) != n_points or n_points < 2:
        raise ValueError(f"n_points must be an integer >= 2, got {n_points!r}")
    _check_match(model, traj)
    if _model_kind(model) == "chain":
        if label is None:
            label = _meta(traj).get("model") or trajectory_label(traj)
        return track_from_chain(traj, chain=model, label=label, times=times, radius=radius, color=color)
    t = np.asarray(traj.t, dtype=float)
    q = np.asarray(traj.q, dtype=float)
    tip = np.asarray(traj.tip, dtype=float)
    dm = np.asarray(traj.dm, dtype=float)
    if len(t) == 0:
        raise ValueError("the trajectory is empty")
    times = _frame_times_arg(times)
    if times is not None:
        q, tip, dm, t = _interp(t, q, times), _interp(t, tip, times), _interp(t, dm, times), times
    s = np.linspace(0.0, 1.0, int(n_points))
    chunk = 256
    points = np.concatenate([np.asarray(model.backbone(q[i:i + chunk], s), dtype=float)
                             for i in range(0, len(q), chunk)], axis=0)
    if label is None:
        label = _meta(traj).get("model") or getattr(model, "name", type(model).__name__)
    if radius is None:
        params = getattr(model, "params", None)
        radius = params.D / 2 if params is not None and hasattr(params, "D") else 0.05
    return Track(label=label, t=t, points=points, tip=tip, dm=dm, radius=radius, color=color)


def track_from_trajectory(traj, *, model=None, label: str | None = None, n_points: int = 40, times=None,
                          radius: float | None = None, color=None) -> Track:
    """A :class:`Track` of any stored trajectory, drawn as what was simulated.

    Args:
      traj: a :class:`rsip.Trajectory` of CP or SP, or a :class:`rsip.mujoco.ChainTrajectory`.
      model: None (default): rebuilt from ``traj.meta`` (:func:`model_from_trajectory`); a registry
        name (``"CP"``, ``"SP"``, ``"chain"``): the same, refused unless ``traj`` is a run of that
        kind; or a model object, refused unless it matches ``traj`` (:func:`track_from_model`).
      label: default :func:`trajectory_label`, e.g. ``"CP(4) Legendre"`` or ``"MuJoCo chain (21 links)"``.
      n_points, times, radius, color: as in :func:`track_from_model` and :func:`track_from_chain`.
    """
    if model is None or isinstance(model, str):
        model = model_from_trajectory(traj, expect=model)
    return track_from_model(model, traj, label=trajectory_label(traj) if label is None else label,
                            n_points=n_points, times=times, radius=radius, color=color)


def load_trajectory(path):
    """Read a trajectory file written by rsip: a :class:`rsip.mujoco.ChainTrajectory` when it holds
    the chain's joint angles ``qpos``, else a :class:`rsip.Trajectory`.

    Raises ``FileNotFoundError`` or ``ValueError`` as :meth:`rsip.Trajectory.load` does.
    """
    from rsip.sim.trajectory import Trajectory

    try:
        with np.load(path, allow_pickle=False) as z:
            chain = "qpos" in z.files
    except FileNotFoundError:
        raise
    except Exception:  # noqa: BLE001 - not an archive: Trajectory.load names the problem
        chain = False
    if chain:
        from rsip.mujoco.chain import ChainTrajectory

        return ChainTrajectory.load(path)
    return Trajectory.load(path)


@dataclass(frozen=True)
class PickPlace:
    """The object of the pick-and-place task, in the paper's frame of the robot that carries it.

    The object rests at ``pick`` until the grasp time, is carried at the tip (stuck to its end,
    as by a suction cup) until ``release_time``, then rests at ``place``. The moves between a
    rest point and the tip take ``0.25 s`` so a small mismatch does not show as a jump.

    Attributes:
      release_time: time at which the object is released [s].
      grasp_time: time of the grasp [s]; default: the first time the track's payload ``dm(t)``
        exceeds half its largest value.
      pick, place: rest points ``(x, y)`` [m]; default: where the tip holds it at the grasp
        (resp. release) time.
      radius: object radius [m].
      color: RGB in [0, 1].
    """

    release_time: float
    grasp_time: float | None = None
    pick: tuple[float, float] | None = None
    place: tuple[float, float] | None = None
    radius: float = 0.07
    color: tuple[float, float, float] = OBJECT_RGB

    def __post_init__(self):
        if not math.isfinite(float(self.release_time)):
            raise ValueError(f"release_time must be finite, got {self.release_time}")
        if self.grasp_time is not None:
            if not math.isfinite(float(self.grasp_time)):
                raise ValueError(f"grasp_time must be finite, got {self.grasp_time}")
            if float(self.grasp_time) >= float(self.release_time):
                raise ValueError(f"grasp_time = {self.grasp_time} must be < release_time = {self.release_time}")
        for name in ("pick", "place"):
            v = getattr(self, name)
            if v is not None:
                a = np.asarray(v, dtype=float)
                if a.shape != (2,) or not np.all(np.isfinite(a)):
                    raise ValueError(f"{name} must be a finite point (x, y) [m], got {v!r}")
                object.__setattr__(self, name, (float(a[0]), float(a[1])))
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise ValueError(f"radius must be > 0, got {self.radius}")
        object.__setattr__(self, "color", _rgb("color", self.color))


class _ObjectPath:
    """Position of a :class:`PickPlace` object over time for one track (paper frame)."""

    def __init__(self, spec: PickPlace, track: Track, tip_radius: float):
        self.spec = spec
        self.track = track
        self.offset = tip_radius + 0.9 * spec.radius
        if spec.grasp_time is not None:
            tg = float(spec.grasp_time)
        else:
            if track.dm is None or not np.any(track.dm > 0):
                raise ValueError(f"track {track.label!r} has no payload dm(t) > 0 to find the grasp time; "
                                 "give PickPlace(grasp_time=...)")
            half = 0.5 * float(np.max(track.dm))
            tg = float(track.t[np.argmax(track.dm >= half)])
        tr = float(spec.release_time)
        if tg >= tr:
            raise ValueError(f"track {track.label!r}: grasp time {tg:g} s is not before release_time {tr:g} s")
        self.t_grasp, self.t_release = tg, tr
        self.pick = np.array(spec.pick) if spec.pick is not None else self.held(tg)
        self.place = np.array(spec.place) if spec.place is not None else self.held(tr)

    def held(self, t: float) -> np.ndarray:
        """Centre of the object stuck to the tip at time ``t``: beyond the tip along the rod."""
        pts, tip = self.track.at(t)
        d = tip - pts[-2]
        n = np.hypot(*d)
        d = d / n if n > 0 else np.array([0.0, 1.0])
        return tip + self.offset * d

    def at(self, t: float) -> tuple[np.ndarray, bool]:
        """Centre ``(2,)`` at time ``t`` and whether it is carried."""
        tg, tr = self.t_grasp, self.t_release
        if t < tg:
            return self.pick, False
        if t < tr:
            a = min(1.0, (t - tg) / _BLEND_S)
            return (1 - a) * self.pick + a * self.held(t), True
        a = min(1.0, (t - tr) / _BLEND_S)
        return (1 - a) * self.held(tr) + a * self.place, False



def frame_times(tracks: Sequence, *, fps: float = 30.0, speed: float = 1.0,
                t_start: float | None = None, t_end: float | None = None) -> np.ndarray:
    """Frame times ``(nf,)`` [s] for playback at ``speed`` x real time, ``fps`` frames per second.

    The span defaults to the union of the tracks' time ranges; the first frame is at its start,
    the last at or just before its end.
    """
    tracks = [_as_track(tr, i) for i, tr in enumerate(tracks)]
    if not tracks:
        raise ValueError("tracks is empty: give at least one track")
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be > 0, got {fps}")
    if not (speed > 0 and math.isfinite(speed)):
        raise ValueError(f"speed must be > 0, got {speed}")
    a = min(float(tr.t[0]) for tr in tracks) if t_start is None else float(t_start)
    b = max(float(tr.t[-1]) for tr in tracks) if t_end is None else float(t_end)
    if not (math.isfinite(a) and math.isfinite(b) and b >= a):
        raise ValueError(f"need t_start <= t_end, got {a} and {b}")
    dt = speed / fps
    n = math.floor((b - a) / dt + 1e-9) + 1
    return a + dt * np.arange(n)


def _times(tracks, t, fps, speed) -> np.ndarray:
    if t is None:
        return frame_times(tracks, fps=fps, speed=speed)
    times = np.asarray(t, dtype=float).reshape(-1)
    if times.size == 0 or not np.all(np.isfinite(times)):
        raise ValueError("t must be a non-empty array of finite frame times [s]")
    return times

