"""The visual-only MuJoCo scene of the tracks side by side, its camera, grid and off-screen renderer.

:class:`Scene` builds an MJCF with ``mujoco.MjSpec`` (per robot one mocap capsule per backbone
segment, a motor, a tip sphere and optionally the pick-and-place object; a floor, a back wall with
a grid, lights, one fixed camera), poses it from the tracks at a time and renders the frame with
the tip trace and the burnt-in labels. :func:`frames` yields the frames of one scene;
:func:`check_egl` says whether off-screen rendering can work in this process.
"""

from __future__ import annotations

import functools
import importlib
import math
import os
from collections.abc import Iterator, Sequence
from typing import Self

import mujoco
import numpy as np

from rsip.errors import RsipError
from rsip.render.tracks import PickPlace, Track, _as_track, _interp, _ObjectPath, _times

EGL_PACKAGES = ("libegl1", "libegl-mesa0", "libgl1-mesa-dri")
DEFAULT_TRACE_S = 3.0  # seconds of tip history drawn when ``trace=True``
# Track colours (RGB in [0, 1]): blue, purple, green, brown, pink, grey (the object: tracks.OBJECT_RGB).
PALETTE = (
    (0.12, 0.42, 0.78),
    (0.55, 0.30, 0.72),
    (0.16, 0.60, 0.22),
    (0.55, 0.34, 0.18),
    (0.85, 0.35, 0.60),
    (0.45, 0.45, 0.45),
)
# Renderer settings: multisampling, shadows, capsule/sphere tessellation.
QUALITY = {
    "draft": {"offsamples": 0, "shadows": False, "slices": 12},
    "normal": {"offsamples": 4, "shadows": False, "slices": 16},
    "high": {"offsamples": 4, "shadows": True, "slices": 28},
}
_TRACE_GEOM = mujoco.mjtGeom.mjGEOM_LINE
_TRACE_WIDTH = 3.0  # px for lines, m for capsules
_GRID_CELL = 0.25  # m, back-wall grid cell as seen in the robots' plane (the package docstring)
_WALL_Y = 0.6  # m, depth of the back wall behind the robots' plane (the camera looks along +y)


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
        self.options = {"tracks": self.tracks, "width": width, "height": height, "object_": object_,
                        "trace": trace, "time_stamp": time_stamp, "title": title, "trace_points": trace_points,
                        "quality": quality}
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
        """The MJCF (``self.spec``), its compiled model and data, and the ids :meth:`_pose` sets.

        The elements are added in a fixed order (textures, materials, room, robots), so the same
        tracks and options give the same model, element for element."""
        spec = self._new_spec(offsamples=offsamples, shadows=shadows, slices=slices)
        self._add_room(spec, shadows=shadows)
        self._seg_bodies: list[list[str]] = []
        for i, tr in enumerate(self.tracks):
            self._seg_bodies.append(self._add_robot(spec.worldbody, i, tr))
        self._bind(spec)

    def _new_spec(self, *, offsamples: int, shadows: bool, slices: int) -> mujoco.MjSpec:
        """An empty spec with the visual settings, the floor's and the wall's textures and materials."""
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
        # MuJoCo's edge-marked checker on a plane with texuniform draws a line every 2 / texrepeat
        # metres, starting at the plane's edge: one line per grid cell as seen on the wall.
        _, cell_w = self._wall_grid()
        wall_mat = spec.add_material(name="wall", texuniform=True, texrepeat=[2 / cell_w, 2 / cell_w])
        wall_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = wall_tex.name
        floor_mat = spec.add_material(name="floor", texuniform=True, texrepeat=[2.0, 2.0])
        floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = floor_tex.name
        return spec

    def _wall_grid(self) -> tuple[float, float]:
        """``(ratio, cell_w)``: the wall at depth ``_WALL_Y`` behind the robots' plane shows a cell of
        ``c`` in that plane as ``c ratio``, ``ratio = (cam_dist + _WALL_Y) / cam_dist``; ``cell_w``
        is the grid cell on the wall [m]."""
        ratio = (self.cam_dist + _WALL_Y) / self.cam_dist
        return ratio, _GRID_CELL * ratio

    def _add_room(self, spec: mujoco.MjSpec, *, shadows: bool) -> None:
        """Floor, back wall (the grid), the key light and the fixed camera."""
        wall_y = _WALL_Y
        ratio, cell_w = self._wall_grid()
        s2 = math.sqrt(0.5)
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

    def _add_robot(self, wb: mujoco.MjsBody, i: int, tr: Track) -> list[str]:
        """Motor, hub, post, the mocap segments, tip and object of track ``i``; the segments' body names."""
        s2 = math.sqrt(0.5)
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
        return names

    def _bind(self, spec: mujoco.MjSpec) -> None:
        """Compile ``spec``; the mocap and geom ids of every robot; the trace's time grid."""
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
