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
frame, as one process renders it. By default it shows a progress bar on stderr when stderr is a
terminal and the render has run for more than two seconds. :func:`iter_frames` decodes a video
one frame at a time, so checking a long clip holds one frame in memory (12 s at 960 x 480 and 30
fps is 0.5 GB as one array); :func:`read_video` stacks them all.

Off-screen rendering needs ``MUJOCO_GL=egl``, read by MuJoCo when it is first imported:
importing this package before anything imports ``mujoco`` sets it; otherwise set it in the
environment (``MUJOCO_GL=egl rsip ...``). A missing EGL raises :class:`RenderError` naming the
Debian packages to install.

The package, one module per part of the work (each imports only the ones listed before it):

- :mod:`rsip.render.tracks`: :class:`Track`, :class:`PickPlace`, the ``track_from_*`` builders,
  :func:`model_from_trajectory`, :func:`trajectory_label`, :func:`load_trajectory`,
  :func:`frame_times` (numpy only, no MuJoCo);
- :mod:`rsip.render.scene`: :class:`Scene` (the MJCF, camera, grid, trace and labels),
  :func:`frames`, :func:`check_egl`, :class:`RenderError`;
- :mod:`rsip.render.pool`: the worker processes that render a scene's frames in parallel;
- :mod:`rsip.render.video`: :func:`render_tracks`, :func:`render_trajectories`,
  :func:`render_trajectory`, :func:`save_frames` (mp4 through ffmpeg, PNG), :func:`iter_frames`
  and :func:`read_video`.
"""

import os
import sys

# MuJoCo reads MUJOCO_GL once, when it is first imported; the submodules import it, so the
# default is set before them (a user's explicit value wins).
if "mujoco" not in sys.modules:
    os.environ.setdefault("MUJOCO_GL", "egl")

# (the ``X as X`` imports: documented data kept outside __all__, the trace's default length, the
# colours and the quality presets)
from rsip.render.scene import DEFAULT_TRACE_S as DEFAULT_TRACE_S
from rsip.render.scene import (
    EGL_PACKAGES,
    RenderError,
    Scene,
    check_egl,
    frames,
)
from rsip.render.scene import PALETTE as PALETTE
from rsip.render.scene import QUALITY as QUALITY
from rsip.render.tracks import OBJECT_RGB as OBJECT_RGB
from rsip.render.tracks import (
    PickPlace,
    Track,
    frame_times,
    load_trajectory,
    model_from_trajectory,
    track_from_chain,
    track_from_model,
    track_from_trajectory,
    trajectory_label,
)
from rsip.render.video import (
    RenderResult,
    iter_frames,
    read_video,
    render_tracks,
    render_trajectories,
    render_trajectory,
    save_frames,
)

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
