"""Off-screen rendering of stored trajectories: MuJoCo scenes (EGL), mp4 videos, PNG snapshots.

Rendering reads stored data and never re-simulates (STYLE rule 8). What it draws is a list of
:class:`Track` objects, one per robot shown side by side: a label, sample times ``t (nt,)``,
backbone points ``(nt, ns, 2)`` in the paper's frame (x to the right, y up, gravity along -y,
base at the origin) and the tip ``(nt, 2)``. Every plant gives a track of what was simulated:

- the analytic models (CP, SP) through :func:`track_from_model` (``model.backbone(q, s)``, in the
  model's own basis);
- the MuJoCo chain through :func:`track_from_chain`: the forward kinematics of its own joint
  angles ``qpos`` (:meth:`rsip.mujoco.Chain.backbone`), never the reduced CP fit ``q``;
- any stored trajectory through :func:`track_from_trajectory`, which rebuilds the model that
  produced it from ``traj.meta`` (kind, ``n``, basis, parameters; :func:`model_from_trajectory`).

A model that does not match the trajectory (another kind, order, basis or rod length) is refused
with a ``ValueError`` naming both. Frames at other times are linear interpolations of the stored
samples. :func:`render_trajectories` draws several stored trajectories side by side (``rsip
render A.npz B.npz``); :func:`load_trajectory` reads a file of either kind.

The scene is a visual-only MJCF built with ``mujoco.MjSpec``: per robot one mocap body per
backbone segment (a capsule whose position, orientation and length are set from the backbone
each frame), a motor at the base, a tip-mass sphere, and optionally the object of the pick and
place task (:class:`PickPlace`); a floor, a back wall with a 0.25 m grid, lights, one fixed
camera looking at the x-y plane. The grid is a ruler in the robots' plane: the wall lies behind
it, so its texture is scaled by the perspective ratio, and the robots' bases sit on grid
points, so a line passes through every base (paper x = 0 and y = 0) and then every 0.25 m. The
tip trace is drawn as user geoms in ``renderer.scene``; labels, title and time stamp are burnt
into the pixels with PIL (shipped with matplotlib).

:func:`render_tracks` renders the frames in several processes (``workers``, default one per usable
CPU for long videos), each with its own scene and EGL context; the video is the same, frame for
frame, as one process renders it. By default it reports progress on stderr when stderr is a
terminal and the render has run for more than two seconds. :func:`iter_frames` decodes a video
one frame at a time, so checking a long clip holds one frame in memory (12 s at 960 x 480 and 30
fps is 0.5 GB as one array); :func:`read_video` stacks them all.

Off-screen rendering needs ``MUJOCO_GL=egl``, read by MuJoCo when it is first imported:
importing this module before anything imports ``mujoco`` sets it; otherwise set it in the
environment (``MUJOCO_GL=egl rsip ...``). A missing EGL raises :class:`RenderError` naming the
Debian packages to install.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import importlib
import math
import os
import pickle
import queue
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Self

if "mujoco" not in sys.modules:
    os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from rsip.errors import RsipError
from rsip.io import atomic_path

__all__ = [
    "EGL_PACKAGES",
    "PickPlace",
    "RenderError",
    "RenderResult",
    "Scene",
    "Track",
    "check_egl",
    "frame_times",
    "frames",
    "iter_frames",
    "load_trajectory",
    "model_from_trajectory",
    "read_video",
    "render_tracks",
    "render_trajectories",
    "render_trajectory",
    "save_frames",
    "track_from_chain",
    "track_from_model",
    "track_from_trajectory",
    "trajectory_label",
]

EGL_PACKAGES = ("libegl1", "libegl-mesa0", "libgl1-mesa-dri")
DEFAULT_TRACE_S = 3.0  # seconds of tip history drawn when ``trace=True``
# Track colours (RGB in [0, 1]): blue, purple, green, brown, pink, grey; the object is orange.
PALETTE = (
    (0.12, 0.42, 0.78),
    (0.55, 0.30, 0.72),
    (0.16, 0.60, 0.22),
    (0.55, 0.34, 0.18),
    (0.85, 0.35, 0.60),
    (0.45, 0.45, 0.45),
)
OBJECT_RGB = (0.98, 0.55, 0.05)
# Renderer settings: multisampling, shadows, capsule/sphere tessellation.
QUALITY = {
    "draft": {"offsamples": 0, "shadows": False, "slices": 12},
    "normal": {"offsamples": 4, "shadows": False, "slices": 16},
    "high": {"offsamples": 4, "shadows": True, "slices": 28},
}
_TRACE_GEOM = mujoco.mjtGeom.mjGEOM_LINE
_TRACE_WIDTH = 3.0  # px for lines, m for capsules
_GRID_CELL = 0.25  # m, back-wall grid cell as seen in the robots' plane (the module docstring)
_WALL_Y = 0.6  # m, depth of the back wall behind the robots' plane (the camera looks along +y)
_BLEND_S = 0.25  # s, object motion from its rest point to the tip (and back) at grasp/release


class RenderError(RsipError):
    """Off-screen rendering is not available (no EGL, wrong ``MUJOCO_GL``)."""


def _egl_hint() -> str:
    pk = " ".join(EGL_PACKAGES)
    return (f"Off-screen rendering needs EGL: install the Debian packages {pk} "
            f"(sudo apt-get install {pk}; scripts/setup_system.sh does it) and run with MUJOCO_GL=egl.")


def _gl_backend() -> str:
    """The ``MUJOCO_GL`` value MuJoCo read at import (it cannot change afterwards)."""
    for name in ("mujoco.rendering.classic.gl_context", "mujoco.gl_context"):
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        if hasattr(mod, "_MUJOCO_GL"):
            return str(mod._MUJOCO_GL)
    return os.environ.get("MUJOCO_GL", "").lower().strip()


def check_egl() -> None:
    """Raise :class:`RenderError` unless MuJoCo was imported with ``MUJOCO_GL=egl``."""
    backend = _gl_backend()
    if backend != "egl":
        raise RenderError(
            f"MuJoCo was imported with MUJOCO_GL={backend!r}; off-screen rendering needs "
            "MUJOCO_GL=egl, which MuJoCo reads once, when it is first imported. Set it in the "
            "environment (MUJOCO_GL=egl rsip ...) or import rsip.render before anything imports "
            f"mujoco. {_egl_hint()}")


def _open_renderer(model: mujoco.MjModel, height: int, width: int, max_geom: int) -> mujoco.Renderer:
    check_egl()
    try:
        return mujoco.Renderer(model, height=height, width=width, max_geom=max_geom)
    except ValueError:
        raise
    except Exception as exc:  # ImportError (no libEGL), RuntimeError/FatalError (no display)
        raise RenderError(f"cannot create an EGL rendering context ({type(exc).__name__}: {exc}). "
                          f"{_egl_hint()}") from exc


# --------------------------------------------------------------------------------------------
# Data: tracks and the pick-and-place object
# --------------------------------------------------------------------------------------------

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
      traj: a :class:`rsip.simulate.Trajectory` or :class:`rsip.mujoco.ChainTrajectory`.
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
      traj: a :class:`rsip.simulate.Trajectory` (``t``, ``q``, ``tip``, ``dm``).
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
      traj: a :class:`rsip.simulate.Trajectory` of CP or SP, or a :class:`rsip.mujoco.ChainTrajectory`.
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
    the chain's joint angles ``qpos``, else a :class:`rsip.simulate.Trajectory`.

    Raises ``FileNotFoundError`` or ``ValueError`` as :meth:`rsip.simulate.Trajectory.load` does.
    """
    from rsip.trajectory import Trajectory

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


# --------------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------------

def _quat_y(phi: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` of rotations by ``phi`` about the world y axis."""
    return np.stack([np.cos(phi / 2), np.zeros_like(phi), np.sin(phi / 2), np.zeros_like(phi)], axis=-1)


@functools.lru_cache(maxsize=16)
def _font(size: int, family: str = "DejaVu Sans"):
    """A TrueType font shipped with matplotlib (no system fonts needed)."""
    from matplotlib import font_manager
    from PIL import ImageFont

    path = font_manager.findfont(font_manager.FontProperties(family=family))
    return ImageFont.truetype(path, size)


def _check_size(width: int, height: int) -> tuple[int, int]:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or int(v) != v or not 16 <= v <= 4096 or int(v) % 2:
            raise ValueError(f"{name} must be an even integer in [16, 4096] (the video is yuv420p), got {v!r}")
    return int(width), int(height)


class Scene:
    """A visual-only MuJoCo scene of several tracks side by side, with its off-screen renderer.

    Use as a context manager (it holds an EGL context); :meth:`render` gives the frame at a time.

    Args:
      tracks: :class:`Track` objects (or tuples ``(label, t, points[, tip[, dm]])``), left to right.
      width, height: image size [px], even.
      object_: a :class:`PickPlace` for every track, or a sequence with one entry (or None) per track.
      trace: draw the tip's path over the last ``DEFAULT_TRACE_S`` seconds (True), over the
        given number of seconds (a float), or not at all (False).
      time_stamp: burn ``t = ... s`` into the top-right corner.
      title: text in the top-left corner, or None.
      trace_points: samples of each trace (its time resolution is ``trace / trace_points``).
      quality: a key of :data:`QUALITY`: ``"draft"`` (no anti-aliasing), ``"normal"``
        (4x multisampling) or ``"high"`` (also shadows; several times slower on a software
        renderer such as Mesa's llvmpipe).
    """

    def __init__(self, tracks: Sequence, *, width: int = 640, height: int = 480,
                 object_: PickPlace | Sequence[PickPlace | None] | None = None,
                 trace: bool | float = True, time_stamp: bool = True, title: str | None = None,
                 trace_points: int = 120, quality: str = "normal"):
        self.tracks = [_as_track(tr, i) for i, tr in enumerate(tracks)]
        if not self.tracks:
            raise ValueError("tracks is empty: give at least one track")
        # What a render worker process needs to build the same scene (see _render_ordered).
        self.options = dict(tracks=self.tracks, width=width, height=height, object_=object_, trace=trace,
                            time_stamp=time_stamp, title=title, trace_points=trace_points, quality=quality)
        self.width, self.height = _check_size(width, height)
        if trace is True:
            self.trace_s = DEFAULT_TRACE_S
        elif trace is False or trace is None:
            self.trace_s = 0.0
        else:
            self.trace_s = float(trace)
            if not (self.trace_s > 0 and math.isfinite(self.trace_s)):
                raise ValueError(f"trace must be a bool or a duration > 0 [s], got {trace!r}")
        if isinstance(trace_points, bool) or int(trace_points) != trace_points or trace_points < 2:
            raise ValueError(f"trace_points must be an integer >= 2, got {trace_points!r}")
        self.trace_points = int(trace_points)
        self.time_stamp = bool(time_stamp)
        self.title = title
        self.colors = [tr.color if tr.color is not None else PALETTE[i % len(PALETTE)]
                       for i, tr in enumerate(self.tracks)]
        self.tip_radius = [1.4 * tr.radius for tr in self.tracks]
        self.objects = self._objects(object_)
        self.t_start = min(float(tr.t[0]) for tr in self.tracks)
        self.t_end = max(float(tr.t[-1]) for tr in self.tracks)
        if quality not in QUALITY:
            raise ValueError(f"quality must be one of {tuple(QUALITY)}, got {quality!r}")
        self.quality = quality
        self._layout()
        self._build(**QUALITY[quality])
        self._renderer = None
        try:
            self._renderer = _open_renderer(self.model, self.height, self.width, self._max_geom)
        except BaseException:
            self.close()
            raise

    # ---- construction ---------------------------------------------------------------------

    def _objects(self, object_) -> list[_ObjectPath | None]:
        n = len(self.tracks)
        if object_ is None:
            specs = [None] * n
        elif isinstance(object_, PickPlace):
            specs = [object_] * n
        else:
            specs = list(object_)
            if len(specs) != n or not all(s is None or isinstance(s, PickPlace) for s in specs):
                raise ValueError(f"object_ must be a PickPlace or a sequence of {n} PickPlace/None, one per track")
        return [None if s is None else _ObjectPath(s, tr, self.tip_radius[i])
                for i, (s, tr) in enumerate(zip(specs, self.tracks))]

    def _layout(self) -> None:
        """Base offsets along x, floor height and camera pose that fit every frame."""
        lo, hi = [], []
        for i, tr in enumerate(self.tracks):
            pts = tr.points.reshape(-1, 2)
            r = self.tip_radius[i]
            a, b = pts.min(axis=0) - r, pts.max(axis=0) + r
            a = np.minimum(a, [-0.12, -0.12])  # the motor
            b = np.maximum(b, [0.12, 0.12])
            ob = self.objects[i]
            if ob is not None:
                ext = np.array([ob.pick, ob.place])
                rr = ob.spec.radius
                reach = ob.offset + rr  # carried: beyond the tip
                a = np.minimum(np.minimum(a, ext.min(axis=0) - rr), tr.tip.min(axis=0) - reach)
                b = np.maximum(np.maximum(b, ext.max(axis=0) + rr), tr.tip.max(axis=0) + reach)
            lo.append(a)
            hi.append(b)
        lo, hi = np.array(lo), np.array(hi)
        gap = 0.25
        panel = float(np.max(hi[:, 0] - lo[:, 0])) + gap
        n = len(self.tracks)
        centres = (np.arange(n) - (n - 1) / 2) * panel
        # Centre each robot's horizontal extent in its panel, the base on a grid point (the grid
        # then reads as a ruler from every base); the shift is at most half a cell.
        self.base_x = _GRID_CELL * np.round((centres - (lo[:, 0] + hi[:, 0]) / 2) / _GRID_CELL)
        self.panel_centres = self.base_x + (lo[:, 0] + hi[:, 0]) / 2  # the robots' centres
        self.floor_z = float(lo[:, 1].min()) - 0.1
        z0, z1 = self.floor_z - 0.05, float(hi[:, 1].max()) + 0.05
        x0 = float(np.min(self.base_x + lo[:, 0])) - gap / 2
        x1 = float(np.max(self.base_x + hi[:, 0])) + gap / 2
        W, H = self.width, self.height
        top = 0.09 * H if (self.time_stamp or self.title) else 0.03 * H
        bottom = 0.10 * H
        side = 0.02 * W
        scale = min((W - 2 * side) / (x1 - x0), (H - top - bottom) / (z1 - z0))  # px per m
        self.fovy = 30.0
        f = (H / 2) / math.tan(math.radians(self.fovy) / 2)
        self.cam_dist = f / scale
        # Spare height goes mostly above the robots: the floor stays a strip under them.
        spare = (H - top - bottom) - scale * (z1 - z0)
        target_v = top + 0.75 * spare + scale * (z1 - z0) / 2
        self.cam_pos = np.array([(x0 + x1) / 2, -self.cam_dist, (z0 + z1) / 2 - (H / 2 - target_v) / scale])
        self.label_v = H - bottom / 2
        self.px_per_m = scale

    def _build(self, *, offsamples: int, shadows: bool, slices: int) -> None:
        spec = mujoco.MjSpec()
        spec.modelname = "rsip_render"
        spec.compiler.degree = False
        vis = spec.visual
        vis.global_.offwidth = self.width
        vis.global_.offheight = self.height
        vis.quality.shadowsize = 2048 if shadows else 0
        vis.quality.offsamples = offsamples
        vis.quality.numslices = slices
        vis.quality.numstacks = max(4, slices // 2)
        vis.headlight.ambient = [0.35, 0.35, 0.35]
        vis.headlight.diffuse = [0.45, 0.45, 0.45]
        vis.headlight.specular = [0.1, 0.1, 0.1]
        vis.rgba.haze = [1.0, 1.0, 1.0, 1.0]
        vis.map.znear = 0.01
        vis.map.zfar = 50.0

        wall_tex = spec.add_texture(name="wall_grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                                    builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                                    mark=mujoco.mjtMark.mjMARK_EDGE, width=256, height=256,
                                    rgb1=[0.97, 0.97, 0.96], rgb2=[0.97, 0.97, 0.96],
                                    markrgb=[0.80, 0.82, 0.86])
        floor_tex = spec.add_texture(name="floor_checker", type=mujoco.mjtTexture.mjTEXTURE_2D,
                                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                                     width=256, height=256, rgb1=[0.84, 0.85, 0.87], rgb2=[0.77, 0.78, 0.81])
        # The wall at depth wall_y behind the robots' plane: a cell of c in that plane covers
        # c (cam_dist + wall_y) / cam_dist on the wall. MuJoCo's edge-marked checker on a plane with
        # texuniform draws a line every 2 / texrepeat metres, starting at the plane's edge.
        wall_y = _WALL_Y
        ratio = (self.cam_dist + wall_y) / self.cam_dist
        cell_w = _GRID_CELL * ratio
        wall_mat = spec.add_material(name="wall", texuniform=True, texrepeat=[2 / cell_w, 2 / cell_w])
        wall_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = wall_tex.name
        floor_mat = spec.add_material(name="floor", texuniform=True, texrepeat=[2.0, 2.0])
        floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = floor_tex.name

        wb = spec.worldbody
        # Floor and back wall just large enough to fill the view.
        tan_h = math.tan(math.radians(self.fovy) / 2)
        half_h = (self.cam_dist + wall_y) * tan_h + 0.5
        half_w = half_h * self.width / self.height + 0.5
        cx, cz = float(self.cam_pos[0]), float(self.cam_pos[2])
        wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                    size=[half_w, (self.cam_dist + wall_y) / 2, 0.1],
                    pos=[cx, (wall_y - self.cam_dist) / 2, self.floor_z], material="floor")
        # The back wall: a plane facing the camera (its normal, local z, along -y), centred behind
        # the robots' origin (x = z = 0 seen from the camera) with half sizes whole numbers of
        # cells, so that grid lines pass behind every base (the bases lie on grid points). Below
        # the floor it is hidden by the floor.
        s2 = math.sqrt(0.5)
        wall_x, wall_z = cx * (1 - ratio), cz * (1 - ratio)
        wall_hw = cell_w * math.ceil((abs(cx - wall_x) + half_w) / cell_w)
        wall_hh = cell_w * math.ceil((abs(cz - wall_z) + half_h) / cell_w)
        wb.add_geom(name="wall", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[wall_hw, wall_hh, 0.1],
                    pos=[wall_x, wall_y, wall_z], quat=[s2, s2, 0.0, 0.0], material="wall")
        light = wb.add_light(name="key", pos=[self.cam_pos[0] + 1.0, -3.0, self.cam_pos[2] + 4.0],
                             dir=[-0.2, 0.6, -1.0], diffuse=[0.55, 0.55, 0.55],
                             specular=[0.2, 0.2, 0.2], castshadow=shadows)
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        # Fixed camera looking along +y at the x-z plane (paper x-y): camera x = world x,
        # camera y = world z, i.e. a rotation by +90 deg about x.
        cam = wb.add_camera(name="front", pos=self.cam_pos.tolist(), quat=[s2, s2, 0.0, 0.0])
        cam.fovy = self.fovy
        cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_FIXED

        self._seg_bodies: list[list[str]] = []
        for i, tr in enumerate(self.tracks):
            rgb = self.colors[i]
            bx = float(self.base_x[i])
            # Motor: a cylinder along the view axis, on a slim post from the floor.
            wb.add_geom(name=f"r{i}_motor", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.085, 0.05, 0],
                        pos=[bx, 0.07, 0.0], quat=[s2, s2, 0.0, 0.0], rgba=[0.22, 0.23, 0.26, 1.0])
            wb.add_geom(name=f"r{i}_hub", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.03, 0.06, 0],
                        pos=[bx, 0.03, 0.0], quat=[s2, s2, 0.0, 0.0], rgba=[0.75, 0.76, 0.78, 1.0])
            post_h = max(0.0, 0.0 - self.floor_z)
            if post_h > 0.1:
                wb.add_geom(name=f"r{i}_post", type=mujoco.mjtGeom.mjGEOM_BOX,
                            size=[0.03, 0.03, post_h / 2], pos=[bx, 0.16, self.floor_z + post_h / 2],
                            rgba=[0.45, 0.46, 0.50, 1.0])
            names = []
            for k in range(tr.ns - 1):
                b = wb.add_body(name=f"r{i}_seg{k}", mocap=True)
                b.add_geom(name=f"r{i}_seg{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                           size=[tr.radius, 0.01, 0], rgba=[*rgb, 1.0], contype=0, conaffinity=0)
                names.append(b.name)
            self._seg_bodies.append(names)
            tb = wb.add_body(name=f"r{i}_tip", mocap=True)
            tb.add_geom(name=f"r{i}_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[self.tip_radius[i], 0, 0],
                        rgba=[0.18, 0.19, 0.22, 1.0], contype=0, conaffinity=0)
            ob = self.objects[i]
            if ob is not None:
                orgb = ob.spec.color
                ghost = [*orgb, 0.28]
                for nm, p in (("pick", ob.pick), ("place", ob.place)):
                    wb.add_geom(name=f"r{i}_{nm}_marker", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                                size=[ob.spec.radius, 0, 0], pos=[bx + p[0], 0.0, p[1]], rgba=ghost,
                                contype=0, conaffinity=0)
                obj = wb.add_body(name=f"r{i}_object", mocap=True)
                obj.add_geom(name=f"r{i}_object", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[ob.spec.radius, 0, 0],
                             rgba=[*orgb, 1.0], contype=0, conaffinity=0)
        self.spec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._seg_mocap = [np.array([m.body_mocapid[m.body(nm).id] for nm in names]) for names in self._seg_bodies]
        self._seg_geom = [np.array([m.geom(nm).id for nm in names]) for names in self._seg_bodies]
        self._tip_mocap = [m.body_mocapid[m.body(f"r{i}_tip").id] for i in range(len(self.tracks))]
        self._obj_mocap = [m.body_mocapid[m.body(f"r{i}_object").id] if ob is not None else -1
                           for i, ob in enumerate(self.objects)]
        self._cam_id = m.camera("front").id
        n_trace = (self.trace_points + 1) * len(self.tracks) if self.trace_s > 0 else 0
        self._max_geom = m.ngeom + n_trace + 16
        mujoco.mj_kinematics(m, self.data)
        mujoco.mj_camlight(m, self.data)
        self._trace_grid()

    def _trace_grid(self) -> None:
        """Tip positions (world frame) on the trace's time grid, for every frame at once.

        The trace samples the tips at ``t_start + k dt``, the same times in every frame; only the
        newest point (the tip at the frame time) differs. Each sample is the same interpolation
        the per-frame evaluation did, so the frames do not change.
        """
        self._trace_w = []
        if self.trace_s <= 0:
            return
        dt = self.trace_s / self.trace_points
        k_last = math.floor((self.t_end - self.t_start) / dt + 1e-9) + 1
        self._trace_t = self.t_start + dt * np.arange(k_last + 1)
        for i, tr in enumerate(self.tracks):
            w = self.to_world(i, _interp(tr.t, tr.tip, self._trace_t))
            w[:, 1] = -0.005  # just in front of the rod's mid-plane, behind the tip sphere's front
            self._trace_w.append(w)

    # ---- per frame --------------------------------------------------------------------------

    def to_world(self, i: int, xy) -> np.ndarray:
        """Paper-frame points ``(..., 2)`` of track ``i`` to world points ``(..., 3)``."""
        xy = np.asarray(xy, dtype=float)
        return np.stack([xy[..., 0] + self.base_x[i], np.zeros(xy.shape[:-1]), xy[..., 1]], axis=-1)

    def project(self, world) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` (column, row; row 0 at the top) of world points ``(..., 3)``."""
        c = self.data.cam_xpos[self._cam_id]
        R = self.data.cam_xmat[self._cam_id].reshape(3, 3)
        pc = (np.asarray(world, dtype=float) - c) @ R
        f = (self.height / 2) / math.tan(math.radians(self.model.cam_fovy[self._cam_id]) / 2)
        u = self.width / 2 + f * pc[..., 0] / -pc[..., 2]
        v = self.height / 2 - f * pc[..., 1] / -pc[..., 2]
        return np.stack([u, v], axis=-1)

    def pixel_of(self, i: int, xy) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` of paper-frame points of track ``i``."""
        return self.project(self.to_world(i, xy))

    def _pose(self, t: float) -> None:
        d, m = self.data, self.model
        for i, tr in enumerate(self.tracks):
            pts, tip = tr.at(t)
            w = self.to_world(i, pts)
            a, b = w[:-1], w[1:]
            seg = b - a
            length = np.linalg.norm(seg, axis=1)
            d.mocap_pos[self._seg_mocap[i]] = (a + b) / 2
            d.mocap_quat[self._seg_mocap[i]] = _quat_y(np.arctan2(seg[:, 0], seg[:, 2]))
            m.geom_size[self._seg_geom[i], 1] = np.maximum(length / 2, 1e-6)
            d.mocap_pos[self._tip_mocap[i]] = self.to_world(i, tip)
            ob = self.objects[i]
            if ob is not None:
                p, _ = ob.at(t)
                d.mocap_pos[self._obj_mocap[i]] = self.to_world(i, p)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    def _add_trace(self, scene: mujoco.MjvScene, t: float) -> None:
        if self.trace_s <= 0:
            return
        dt = self.trace_s / self.trace_points
        # A time grid anchored at t_start, so that the trace does not shimmer from frame to frame.
        k0 = math.ceil((max(self.t_start, t - self.trace_s) - self.t_start) / dt - 1e-9)
        k1 = math.floor((t - self.t_start) / dt + 1e-9)
        k0, k1 = max(k0, 0), min(k1, len(self._trace_t) - 1)  # frame times outside the tracks' span
        ts = self._trace_t[k0:k1 + 1]
        keep = ts < t - 1e-9
        ts = np.append(ts[keep], t)
        if len(ts) < 2:
            return
        age = (t - ts[1:]) / self.trace_s  # 0 newest, 1 oldest
        fade = 0.85 * age[:, None]
        eye = np.eye(3).reshape(-1)
        zero = np.zeros(3)
        cat = mujoco.mjtCatBit.mjCAT_DECOR
        for i, tr in enumerate(self.tracks):
            now = self.to_world(i, _interp(tr.t, tr.tip, t))
            now[1] = -0.005
            w = np.concatenate([self._trace_w[i][k0:k1 + 1][keep], now[None]])
            # Fade towards the wall's white instead of alpha: opaque geoms skip the renderer's
            # transparency passes.
            rgba = np.ones((len(age), 4), dtype=np.float32)
            rgba[:, :3] = (1.0 - fade) * np.array(self.colors[i]) + fade
            moved = np.flatnonzero(np.any(np.abs(w[1:] - w[:-1]) > 1e-9, axis=1))
            n = min(len(moved), scene.maxgeom - scene.ngeom)
            a, b, rgba = list(w[moved[:n]]), list(w[moved[:n] + 1]), list(rgba[moved[:n]])
            geoms = scene.geoms
            for k in range(n):
                g = geoms[scene.ngeom]
                mujoco.mjv_initGeom(g, _TRACE_GEOM, zero, zero, eye, rgba[k])
                mujoco.mjv_connector(g, _TRACE_GEOM, _TRACE_WIDTH, a[k], b[k])
                g.category = cat
                scene.ngeom += 1
            if n < len(moved):
                return

    def _overlay(self, img: np.ndarray, t: float) -> np.ndarray:
        from PIL import Image, ImageDraw

        H = self.height
        im = Image.fromarray(img)
        draw = ImageDraw.Draw(im, "RGBA")
        big = _font(max(10, round(H / 22)))
        small = _font(max(9, round(H / 26)))
        pad = max(2, round(H / 120))

        def boxed(xy, text, font, anchor):
            l, tp, r, b = draw.textbbox(xy, text, font=font, anchor=anchor)
            draw.rounded_rectangle((l - pad, tp - pad, r + pad, b + pad), radius=pad,
                                   fill=(255, 255, 255, 200))
            draw.text(xy, text, font=font, anchor=anchor, fill=(25, 25, 30, 255))

        margin = round(0.02 * H) + pad
        if self.time_stamp:
            mono = _font(max(10, round(H / 22)), "DejaVu Sans Mono")
            boxed((self.width - margin, margin), f"t = {t:.2f} s", mono, "ra")
        if self.title:
            boxed((margin, margin), self.title, big, "la")
        for i, tr in enumerate(self.tracks):
            u = float(self.project(np.array([self.panel_centres[i], 0.0, 0.0]))[0])
            rgb = tuple(int(255 * c) for c in self.colors[i])
            l, tp, r, b = draw.textbbox((u, self.label_v), tr.label, font=small, anchor="mm")
            draw.rounded_rectangle((l - pad, tp - pad, r + pad, b + pad), radius=pad,
                                   fill=(255, 255, 255, 215), outline=rgb + (255,), width=2)
            draw.text((u, self.label_v), tr.label, font=small, anchor="mm", fill=rgb + (255,))
        return np.asarray(im)

    def render(self, t: float, *, overlay: bool = True) -> np.ndarray:
        """The frame at time ``t`` [s]: ``(height, width, 3)`` uint8."""
        if self._renderer is None:
            raise RuntimeError("render() called after close()")
        t = float(t)
        self._pose(t)
        r = self._renderer
        r.update_scene(self.data, camera=self._cam_id)
        self._add_trace(r.scene, t)
        img = r.render()
        return self._overlay(img, t) if overlay else img.copy()

    def close(self) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Frames, videos and snapshots
# --------------------------------------------------------------------------------------------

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


def frames(tracks: Sequence, *, t=None, fps: float = 30.0, speed: float = 1.0, width: int = 640,
           height: int = 480, object_=None, trace: bool | float = True, time_stamp: bool = True,
           title: str | None = None, quality: str = "normal") -> Iterator[np.ndarray]:
    """Yield frames ``(height, width, 3)`` uint8 at times ``t`` (default :func:`frame_times`).

    Options as in :class:`Scene`. The EGL context is released when the generator finishes or is closed.
    """
    times = _times(tracks, t, fps, speed)
    with Scene(tracks, width=width, height=height, object_=object_, trace=trace, time_stamp=time_stamp,
               title=title, quality=quality) as scene:
        for ti in times:
            yield scene.render(ti)


@dataclass(frozen=True)
class RenderResult:
    """What :func:`render_tracks` wrote.

    Attributes:
      path: the mp4 file; n_frames, width, height, fps: its frame count, size [px] and rate;
      t: the trajectory times of the frames ``(n_frames,)`` [s]; wall_s: rendering and encoding time [s].
    """

    path: Path
    n_frames: int
    width: int
    height: int
    fps: float
    t: np.ndarray = dataclasses.field(repr=False)
    wall_s: float

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * self.wall_s / max(1, self.n_frames)


def _ffmpeg() -> None:
    import imageio_ffmpeg
    import mediapy

    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())


def iter_frames(path) -> Iterator[np.ndarray]:
    """The frames of an mp4 file, decoded one at a time: ``(height, width, 3)`` uint8 each
    (:func:`frames` renders tracks; this reads a video back).

    Memory stays at one frame whatever the video's length (:func:`read_video` stacks them all).
    The decoder (an ffmpeg process) stops when the iterator is exhausted or closed. Decodes
    through ``imageio_ffmpeg.read_frames``: mediapy 1.2.7's reader passes ``-vsync``, an option
    that the ffmpeg 9 shipped by imageio-ffmpeg no longer has, so ``mediapy.read_video`` fails.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no video file at {path}")
    return _decode(path)


def _decode(path: Path) -> Iterator[np.ndarray]:
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
    try:
        w, h = next(gen)["size"]
        for buf in gen:
            yield np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3)
    finally:
        gen.close()


def read_video(path) -> np.ndarray:
    """Decode an mp4 into frames ``(n_frames, height, width, 3)`` uint8 (all in memory: for a
    long video iterate with :func:`iter_frames` instead)."""
    import imageio_ffmpeg

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no video file at {path}")
    gen = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
    try:
        w, h = next(gen)["size"]
        images = [np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3) for buf in gen]
    finally:
        gen.close()
    return np.stack(images) if images else np.zeros((0, h, w, 3), dtype=np.uint8)


# --------------------------------------------------------------------------------------------
# Rendering in several processes
# --------------------------------------------------------------------------------------------
#
# A frame is a pure function of its time, so frames can be rendered anywhere. The calling process
# renders with its own Scene; ``workers - 1`` helper processes (``python -c`` running
# :func:`_worker_main`, so no ``if __name__ == "__main__"`` guard is needed in the caller's
# script) each build the same Scene, with their own EGL context, from ``Scene.options``. The
# frames are cut into contiguous chunks of ``_CHUNK_FRAMES``; the caller hands the next chunk to
# whichever process is free (a worker once it is ready: its start-up takes about a second), at
# most ``2 workers`` chunks ahead of the one being written, and yields the frames strictly in
# order. Worker protocol: the job (scene options, frame times, chunk size) is a pickle file named
# on the command line; stdin gets one chunk index per line (EOF: exit); stdout returns
# ``(index, count)`` as two little-endian int64 and ``count`` raw RGB frames per chunk, and
# ``(-1, 0)`` once, when the worker's scene is built and has rendered a first frame.

_CHUNK_FRAMES = 8
_MIN_FRAMES_PER_PROCESS = 40  # below this a process costs more to start than it saves
_HEADER = struct.Struct("<qq")


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def _workers(workers: int | None, n_frames: int) -> int:
    """Processes to render ``n_frames`` with: ``workers``, or one per usable CPU when None."""
    if workers is None:
        return max(1, min(_usable_cpus(), n_frames // _MIN_FRAMES_PER_PROCESS))
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (or None: one per CPU), got {workers!r}")
    return max(1, min(int(workers), -(-n_frames // _CHUNK_FRAMES)))


def _read_exact(f, n: int) -> bytes | None:
    buf = f.read(n)
    return buf if buf is not None and len(buf) == n else None


def _worker_command(job: Path) -> list[str]:
    # The worker imports this very file (the caller's rsip, wherever it lies) under a bare ``rsip``
    # package: the package's __init__ imports scipy and the models (seconds of start-up), none of
    # which rendering needs.
    pkg = str(Path(__file__).resolve().parent)
    code = ("import sys, types; p = types.ModuleType('rsip'); p.__path__ = [sys.argv[1]]; "
            "sys.modules['rsip'] = p; "
            "from rsip.render import _worker_main; sys.exit(_worker_main(sys.argv[2]))")
    return [sys.executable, "-c", code, pkg, str(job)]


def _worker_main(job_path: str) -> int:
    """Body of a render worker process (see the protocol above)."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed (MuJoCo warnings included) must not mix with the frames
    sys.stdout = sys.stderr
    inp = sys.stdin.buffer
    job = pickle.loads(Path(job_path).read_bytes())
    times, chunk = job["times"], job["chunk"]
    with Scene(**job["scene"]) as scene:
        scene.render(times[0])  # the first frame compiles the renderer's shaders
        out.write(_HEADER.pack(-1, 0))
        out.flush()
        for line in inp:
            j = int(line)
            ts = times[j * chunk:(j + 1) * chunk]
            out.write(_HEADER.pack(j, len(ts)))
            for ti in ts:
                out.write(scene.render(ti).tobytes())
            out.flush()
    out.close()
    return 0


class _Worker:
    """One helper process and the thread that reads its frames into the shared ``results`` queue."""

    def __init__(self, index: int, job: Path, shape: tuple[int, int, int], results: queue.Queue):
        self.index = index
        self.shape = shape
        self.pending: collections.deque[int] = collections.deque()
        self.ready = False
        self.stderr = tempfile.TemporaryFile()
        env = dict(os.environ, MUJOCO_GL="egl")
        self.proc = subprocess.Popen(_worker_command(job), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.stderr, env=env)
        self.thread = threading.Thread(target=self._read, args=(results,), daemon=True)
        self.thread.start()

    def _read(self, results: queue.Queue) -> None:
        size = math.prod(self.shape)
        f = self.proc.stdout
        while True:
            head = _read_exact(f, _HEADER.size)
            if head is None:
                results.put((self, None, None))
                return
            j, n = _HEADER.unpack(head)
            if j < 0:
                results.put((self, j, None))
                continue
            buf = _read_exact(f, n * size)
            if buf is None:
                results.put((self, None, None))
                return
            results.put((self, j, np.frombuffer(buf, dtype=np.uint8).reshape((n,) + self.shape)))

    def request(self, j: int) -> None:
        self.pending.append(j)
        self.proc.stdin.write(f"{j}\n".encode())
        self.proc.stdin.flush()

    def failure(self) -> RenderError:
        try:
            rc = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            rc = None
        self.stderr.seek(0)
        tail = self.stderr.read().decode(errors="replace").strip()[-2000:]
        if self.pending:
            j = self.pending[0]
            what = f"before returning frames {j * _CHUNK_FRAMES} to {(j + 1) * _CHUNK_FRAMES - 1}"
        else:
            what = "before it was ready" if not self.ready else "between chunks"
        return RenderError(f"render worker {self.index} (pid {self.proc.pid}) stopped with exit code {rc} "
                           f"{what}; its error output: {tail or '(none)'}")

    def close(self, *, kill: bool) -> None:
        if kill and self.proc.poll() is None:
            self.proc.kill()
        try:
            self.proc.stdin.close()
        except OSError:  # the worker is gone already
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.thread.join(timeout=10)
        self.proc.stdout.close()
        self.stderr.close()


def _render_ordered(scene: Scene, times: np.ndarray, workers: int) -> Iterator[np.ndarray]:
    """Frames of ``scene`` at ``times (nf,)``, in order, rendered by ``workers`` processes.

    ``workers = 1`` renders here only. The frames are the same, pixel for pixel, whatever
    ``workers`` is (each is ``Scene.render`` at its time, in a scene built from the same options).
    """
    times = np.asarray(times, dtype=float)
    if workers <= 1:
        for ti in times:
            yield scene.render(ti)
        return
    check_egl()
    n_chunks = -(-len(times) // _CHUNK_FRAMES)
    window = 2 * workers
    results: queue.Queue = queue.Queue()
    pool: list[_Worker] = []
    clean = False
    tmp = tempfile.TemporaryDirectory(prefix="rsip-render-")
    try:
        job = Path(tmp.name) / "job.pkl"
        job.write_bytes(pickle.dumps({"scene": scene.options, "times": times, "chunk": _CHUNK_FRAMES}))
        for k in range(workers - 1):
            pool.append(_Worker(k + 1, job, (scene.height, scene.width, 3), results))
        done: dict[int, np.ndarray] = {}
        claimed = cursor = 0

        def take(w: _Worker, j, frames) -> None:
            if j is None:
                raise w.failure()
            if j < 0:
                w.ready = True
                return
            if not w.pending or w.pending.popleft() != j:
                raise RenderError(f"render worker {w.index} returned chunk {j} out of order")
            done[j] = frames

        while cursor < n_chunks:
            limit = min(n_chunks, cursor + window)
            while not results.empty():
                take(*results.get())
            for w in pool:
                while w.ready and len(w.pending) < 2 and claimed < limit:
                    w.request(claimed)
                    claimed += 1
            if cursor in done:
                yield from done.pop(cursor)
                cursor += 1
            elif claimed < limit:  # render the next unclaimed chunk here
                j, claimed = claimed, claimed + 1
                done[j] = [scene.render(ti) for ti in times[j * _CHUNK_FRAMES:(j + 1) * _CHUNK_FRAMES]]
            else:
                take(*results.get())
        clean = True
    finally:
        for w in pool:
            w.close(kill=not clean)
        tmp.cleanup()


_PROGRESS_AFTER_S = 2.0  # s: the automatic progress lines start once a render has run this long


def _stderr_is_terminal() -> bool:
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):  # replaced by an object without isatty, or closed
        return False


def _progress_mode(progress) -> bool | Callable[[int, int], None]:
    """``progress`` as the render loop uses it: a callable, or whether to print lines."""
    if callable(progress):
        return progress
    if progress is None:
        return _stderr_is_terminal()
    if not isinstance(progress, bool):
        raise ValueError("progress must be None (automatic), a bool or a callable (done, total), "  # noqa: TRY004
                         f"got {progress!r}")
    return progress


def render_tracks(tracks: Sequence, *, path, fps: float = 30.0, speed: float = 1.0, width: int = 640,
                  height: int = 480, t=None, object_=None, trace: bool | float = True,
                  time_stamp: bool = True, title: str | None = None, quality: str = "normal",
                  crf: float = 20.0,
                  progress: bool | None | Callable[[int, int], None] = None,
                  workers: int | None = None) -> RenderResult:
    """Render tracks side by side into an mp4 at ``path``, written atomically.

    Args:
      tracks: :class:`Track` objects (see :func:`track_from_model`), left to right.
      path: output ``.mp4``; its folder must exist. On any error no file (and no partial file)
        is left there, and a previous file at ``path`` is untouched.
      fps: video frame rate; speed: playback speed (2 plays the run twice as fast).
      t: explicit frame times [s] instead of the uniform resampling by ``fps`` and ``speed``.
      object_, trace, time_stamp, title, quality: see :class:`Scene`.
      crf: h264 constant rate factor (lower is better quality, larger files).
      progress: None (default): a line on stderr every ~10 % of the frames when stderr is a
        terminal, once the render has run for 2 s (short renders stay silent); True: those lines
        always, from the first frame; False: none; a callable gets ``(done, total)`` per frame.
      workers: processes that render (each with its own EGL context); None: one per usable CPU,
        fewer for short videos. The video is the same whatever the number.
    """
    import mediapy

    path = Path(path)
    if path.suffix.lower() != ".mp4":
        raise ValueError(f"path must end in .mp4, got {path}")
    report = _progress_mode(progress)
    times = _times(tracks, t, fps, speed)
    n = len(times)
    workers = _workers(workers, n)
    _ffmpeg()
    wall0 = time.perf_counter()
    with (Scene(tracks, width=width, height=height, object_=object_, trace=trace, time_stamp=time_stamp,
                title=title, quality=quality) as scene,
          atomic_path(path, suffix=".mp4") as tmp,
          mediapy.VideoWriter(tmp, shape=(scene.height, scene.width), fps=fps, crf=crf,
                              ffmpeg_args=["-movflags", "+faststart"]) as writer):
        for k, img in enumerate(_render_ordered(scene, times, workers)):
            writer.add_image(img)
            if callable(report):
                report(k + 1, n)
            elif report and (k + 1 == n or (k + 1) % max(1, n // 10) == 0):
                wall = time.perf_counter() - wall0
                if progress is True or wall >= _PROGRESS_AFTER_S:
                    print(f"  render {path.name}: frame {k + 1} / {n}   wall {wall:6.1f} s",
                          file=sys.stderr, flush=True)
    return RenderResult(path=path, n_frames=n, width=scene.width, height=scene.height, fps=float(fps),
                        t=times, wall_s=time.perf_counter() - wall0)


def render_trajectories(trajectories: Sequence, *, path, models: Sequence | None = None,
                        labels: Sequence[str | None] | None = None, n_points: int = 40, fps: float = 30.0,
                        speed: float = 1.0, width: int = 640, height: int = 480,
                        object_: PickPlace | Sequence[PickPlace | None] | None = None,
                        trace: bool | float = True, time_stamp: bool = True, title: str | None = None,
                        quality: str = "normal", progress: bool | None | Callable[[int, int], None] = None,
                        workers: int | None = None) -> RenderResult:
    """Stored trajectories side by side (left to right) to an mp4, each drawn as what was simulated.

    Args:
      trajectories: :class:`rsip.simulate.Trajectory` (CP, SP) or :class:`rsip.mujoco.ChainTrajectory`
        objects (e.g. from :func:`load_trajectory`).
      models: one entry per trajectory, each None (rebuilt from the trajectory's ``meta``), a
        registry name that the trajectory must be a run of, or a model object that must match it
        (see :func:`track_from_trajectory`); default all None.
      labels: one per trajectory (None: :func:`trajectory_label`).
      n_points: backbone samples of the analytic models.
      Others as in :func:`render_tracks`. The frames cover the union of the trajectories' spans
      at ``fps`` and ``speed``; a shorter run holds its last state. Each backbone is evaluated at
      the frame times (exact shapes, not interpolated points).
    """
    trajs = list(trajectories)
    if not trajs:
        raise ValueError("trajectories is empty: give at least one trajectory")
    n = len(trajs)
    models = [None] * n if models is None else list(models)
    labels = [None] * n if labels is None else list(labels)
    for name, v in (("models", models), ("labels", labels)):
        if len(v) != n:
            raise ValueError(f"{name} must have one entry per trajectory ({n}), got {len(v)}")
    probes = []
    for i, tr in enumerate(trajs):
        t = np.asarray(tr.t, dtype=float).reshape(-1)
        if t.size == 0:
            raise ValueError(f"trajectories[{i}] is empty")
        probes.append(Track(f"probe {i}", t, np.zeros((t.size, 2, 2))))
    times = frame_times(probes, fps=fps, speed=speed)
    tracks = [track_from_trajectory(tr, model=m, label=lb, n_points=n_points, times=times)
              for tr, m, lb in zip(trajs, models, labels, strict=True)]
    return render_tracks(tracks, path=path, fps=fps, width=width, height=height, t=times, object_=object_,
                         trace=trace, time_stamp=time_stamp, title=title, quality=quality, progress=progress,
                         workers=workers)


def render_trajectory(model, traj, *, path, label: str | None = None, n_points: int = 40,
                      fps: float = 30.0, speed: float = 1.0, width: int = 640, height: int = 480,
                      object_: PickPlace | None = None, trace: bool | float = True,
                      time_stamp: bool = True, title: str | None = None, quality: str = "normal",
                      progress: bool | None | Callable[[int, int], None] = None,
                      workers: int | None = None) -> RenderResult:
    """One stored trajectory to an mp4, its backbone evaluated at the frame times.

    ``model``: the model that produced ``traj`` (CP, SP or a :class:`rsip.mujoco.Chain`; refused
    unless it matches ``traj``), a registry name it must be a run of, or None (rebuilt from
    ``traj.meta``). Others as in :func:`render_trajectories`.
    """
    return render_trajectories([traj], path=path, models=[model], labels=[label], n_points=n_points, fps=fps,
                               speed=speed, width=width, height=height, object_=object_, trace=trace,
                               time_stamp=time_stamp, title=title, quality=quality, progress=progress,
                               workers=workers)


def save_frames(tracks: Sequence, times: Sequence[float], paths: Sequence, *, width: int = 640,
                height: int = 480, object_=None, trace: bool | float = True, time_stamp: bool = True,
                title: str | None = None, quality: str = "normal") -> list[Path]:
    """Save the frames at ``times`` as PNG files ``paths`` (one per time), each written atomically."""
    from PIL import Image

    times = [float(x) for x in times]
    paths = [Path(p) for p in paths]
    if len(times) != len(paths) or not times:
        raise ValueError(f"times and paths must be non-empty and of equal length, got {len(times)} and {len(paths)}")
    for p in paths:
        if p.suffix.lower() != ".png":
            raise ValueError(f"snapshot paths must end in .png, got {p}")
    with Scene(tracks, width=width, height=height, object_=object_, trace=trace, time_stamp=time_stamp,
               title=title, quality=quality) as scene:
        for ti, p in zip(times, paths, strict=True):
            img = scene.render(ti)
            with atomic_path(p, suffix=".png") as tmp:
                Image.fromarray(img).save(tmp, format="PNG")
    return paths
