"""Videos and snapshots: rendering tracks and stored trajectories to mp4 / PNG, and reading videos back.

:func:`render_tracks` writes an mp4 atomically (frames from :mod:`rsip.render.pool`, encoded by
ffmpeg through mediapy); :func:`render_trajectories` and :func:`render_trajectory` draw stored
trajectories as what was simulated; :func:`save_frames` writes PNG snapshots. :func:`iter_frames`
decodes a video one frame at a time, :func:`read_video` all at once.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rsip.io import atomic_path
from rsip.progress import ProgressArg, check_progress, reporter
from rsip.render.pool import _render_ordered, _workers
from rsip.render.scene import Scene
from rsip.render.tracks import PickPlace, Track, _times, frame_times, track_from_trajectory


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


_PROGRESS_AFTER_S = 2.0  # s: the default bar shows once a render has run this long (short renders stay silent)


def render_tracks(tracks: Sequence, *, path, fps: float = 30.0, speed: float = 1.0, width: int = 640,
                  height: int = 480, t=None, object_=None, trace: bool | float = True,
                  time_stamp: bool = True, title: str | None = None, quality: str = "normal",
                  crf: float = 20.0,
                  progress: ProgressArg = True,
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
      progress: True (default): a bar of the frames on stderr when it is a terminal, shown once
        the render has run for 2 s (short renders stay silent); False / None: none; a callable
        ``progress(done, total, what)`` (:mod:`rsip.progress`) gets the frames written after
        each frame.
      workers: processes that render (each with its own EGL context); None: one per usable CPU,
        fewer for short videos. The video is the same whatever the number.
    """
    import mediapy

    path = Path(path)
    if path.suffix.lower() != ".mp4":
        raise ValueError(f"path must end in .mp4, got {path}")
    check_progress(progress)
    times = _times(tracks, t, fps, speed)
    n = len(times)
    workers = _workers(workers, n)
    _ffmpeg()
    wall0 = time.perf_counter()
    with (Scene(tracks, width=width, height=height, object_=object_, trace=trace, time_stamp=time_stamp,
                title=title, quality=quality) as scene,
          atomic_path(path, suffix=".mp4") as tmp,
          mediapy.VideoWriter(tmp, shape=(scene.height, scene.width), fps=fps, crf=crf,
                              ffmpeg_args=["-movflags", "+faststart"]) as writer,
          reporter(progress, n, desc=f"render {path.name}", unit="frame", delay=_PROGRESS_AFTER_S,
                   counts=True) as rep):
        for img in _render_ordered(scene, times, workers):
            writer.add_image(img)
            rep.advance()
    return RenderResult(path=path, n_frames=n, width=scene.width, height=scene.height, fps=float(fps),
                        t=times, wall_s=time.perf_counter() - wall0)


def render_trajectories(trajectories: Sequence, *, path, models: Sequence | None = None,
                        labels: Sequence[str | None] | None = None, n_points: int = 40, fps: float = 30.0,
                        speed: float = 1.0, width: int = 640, height: int = 480,
                        object_: PickPlace | Sequence[PickPlace | None] | None = None,
                        trace: bool | float = True, time_stamp: bool = True, title: str | None = None,
                        quality: str = "normal", progress: ProgressArg = True,
                        workers: int | None = None) -> RenderResult:
    """Stored trajectories side by side (left to right) to an mp4, each drawn as what was simulated.

    Args:
      trajectories: :class:`rsip.Trajectory` (CP, SP) or :class:`rsip.mujoco.ChainTrajectory`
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
                      progress: ProgressArg = True,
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
