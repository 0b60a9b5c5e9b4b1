"""Off-screen rendering: video files, frame content, the pick-and-place object, atomic writing, EGL errors."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rsip import render
from rsip.models.cp import CurvatureModel
from rsip.sim import Trajectory

W, H = 160, 120  # small frames keep the suite fast on a software renderer
REPO = Path(__file__).resolve().parents[1]


def _trajectory(model, t, q, dm=None):
    """A hand-made stored trajectory (no simulation): only t, q, tip, dm matter for rendering."""
    nt = len(t)
    z = np.zeros(nt)
    return Trajectory(t=t, q=q, qd=np.zeros_like(q), tau=np.zeros((nt, 1)), tip=model.tip_position(q),
                      dm=np.zeros(nt) if dm is None else dm, kinetic=z, potential=z, work_in=z,
                      dissipated=z, meta={"model": "CP"})


@pytest.fixture(scope="module")
def cp():
    return CurvatureModel()


@pytest.fixture(scope="module")
def swing(cp):
    """1 s: the rod swings from upright-bent to the right, picking up a payload at t = 0.3 s."""
    t = np.linspace(0.0, 1.0, 26)
    q = np.stack([-1.5 * t, 1.0 - 2.0 * t, 0.5 * np.sin(3 * t)], axis=1)
    dm = 0.3 / (1.0 + np.exp(-40.0 * (t - 0.3)))
    return _trajectory(cp, t, q, dm)


@pytest.fixture(scope="module")
def track(cp, swing):
    return render.track_from_model(cp, swing, label="CP", n_points=20)


def _static_track():
    pts = np.stack([np.zeros(10), np.linspace(0.0, 1.0, 10)], axis=1)
    return render.Track("still", np.array([0.0, 1.0]), np.stack([pts, pts]))


def test_track_from_model_matches_backbone(cp, swing):
    tr = render.track_from_model(cp, swing, n_points=11)
    assert tr.label == "CP" and tr.points.shape == (26, 11, 2)
    np.testing.assert_allclose(tr.points[:, -1], swing.tip, atol=1e-12)
    np.testing.assert_allclose(tr.points[:, 0], 0.0, atol=1e-15)
    assert tr.radius == pytest.approx(cp.params.D / 2)
    times = np.array([0.02, 0.5, 0.97])
    tr2 = render.track_from_model(cp, swing, n_points=11, times=times)
    q = np.stack([np.interp(times, swing.t, swing.q[:, j]) for j in range(3)], axis=1)
    np.testing.assert_allclose(tr2.points, cp.backbone(q, np.linspace(0, 1, 11)), atol=1e-12)
    # Interpolating a track between samples: exact at the samples.
    pts, tip = tr.at(swing.t[7])
    np.testing.assert_allclose(pts, tr.points[7], atol=1e-12)
    np.testing.assert_allclose(tip, swing.tip[7], atol=1e-12)


def test_frame_times():
    tr = _static_track()
    np.testing.assert_allclose(render.frame_times([tr], fps=10), np.linspace(0, 1, 11))
    assert len(render.frame_times([tr], fps=10, speed=2.0)) == 6
    with pytest.raises(ValueError, match="fps"):
        render.frame_times([tr], fps=0)


def test_frames_generator_and_render_trajectory(cp, swing, tmp_path):
    imgs = list(render.frames([_static_track()], fps=4, width=W, height=H))
    assert len(imgs) == 5 and all(im.shape == (H, W, 3) and im.dtype == np.uint8 for im in imgs)
    res = render.render_trajectory(cp, swing, path=tmp_path / "cp.mp4", fps=5, width=W, height=H)
    assert res.n_frames == 6
    np.testing.assert_allclose(res.t, np.linspace(0, 1, 6))
    assert render.read_video(res.path).shape == (6, H, W, 3)


def test_video_frame_count_size_and_content(track, tmp_path):
    path = tmp_path / "swing.mp4"
    res = render.render_tracks([track], path=path, fps=12, width=W, height=H, title="swing")
    assert res.path == path and res.n_frames == 13 and (res.width, res.height) == (W, H)
    assert res.ms_per_frame > 0
    video = render.read_video(path)
    assert video.shape == (13, H, W, 3)
    # Not blank: every frame has structure (robot, wall, labels).
    assert np.all(video.reshape(13, -1).std(axis=1) > 10.0)
    # Something moves between the first and the last frame.
    assert np.abs(video[0].astype(int) - video[-1].astype(int)).mean() > 1.0
    assert list(tmp_path.iterdir()) == [path]  # no temporary files left


def test_tip_sphere_moves_where_projected(track):
    with render.Scene([track], width=320, height=240, trace=False, time_stamp=False) as scene:
        img0 = scene.render(0.0, overlay=False).astype(int)
        img1 = scene.render(1.0, overlay=False).astype(int)
        u0, v0 = np.round(scene.pixel_of(0, track.tip[0])).astype(int)
        u1, v1 = np.round(scene.pixel_of(0, track.tip[-1])).astype(int)
    assert np.hypot(u1 - u0, v1 - v0) > 30  # it moved far in the image
    # The tip sphere is dark grey; the wall behind it is near white.
    assert img0[v0, u0].mean() < 90 and img1[v1, u1].mean() < 90
    assert img1[v0, u0].mean() > 150 and img0[v1, u1].mean() > 150


def test_time_stamp_changes_and_nothing_else(tmp_path):
    tr = _static_track()
    with render.Scene([tr], width=W, height=H, trace=False) as scene:
        a = scene.render(0.0).astype(int)
        b = scene.render(0.5).astype(int)
        bare = scene.render(0.5, overlay=False).astype(int)
    diff = np.abs(a - b).sum(axis=2) > 0
    rows, cols = np.nonzero(diff)
    assert diff.sum() > 10
    # Only the time stamp (top-right corner) changed.
    assert rows.max() < 0.15 * H and cols.min() > 0.4 * W
    # The overlay adds text: the label at the bottom differs from the bare render.
    assert np.abs(b - bare)[int(0.85 * H):].sum() > 0


def _is_orange(px):
    r, g, b = (int(c) for c in px)
    return r > 180 and 60 < g < 190 and b < 90


def test_object_picked_carried_released(cp, swing, track):
    obj = render.PickPlace(release_time=0.8, radius=0.08)
    with render.Scene([track], width=320, height=240, object_=obj, trace=False, time_stamp=False) as scene:
        path = scene.objects[0]
        assert path.t_grasp == pytest.approx(0.32, abs=0.05)  # dm crosses half its maximum at ~0.3 s
        checks = {}
        for t in (0.0, 0.2, 0.6, 1.0):
            img = scene.render(t, overlay=False)
            p, carried = path.at(t)
            u, v = np.round(scene.pixel_of(0, p)).astype(int)
            checks[t] = (_is_orange(img[v, u]), carried, p)
    assert all(ok for ok, _, _ in checks.values()), checks
    assert [c for _, c, _ in checks.values()] == [False, False, True, False]
    # At rest before the grasp, at the tip while carried, at the place point after the release.
    np.testing.assert_allclose(checks[0.0][2], checks[0.2][2])
    np.testing.assert_allclose(checks[0.0][2], path.pick)
    np.testing.assert_allclose(checks[1.0][2], path.place)
    assert np.linalg.norm(checks[0.6][2] - path.held(0.6)) < 1e-12
    assert np.linalg.norm(path.held(0.6) - swing.tip[15]) < 0.2  # next to the tip


def test_object_needs_payload_or_grasp_time():
    with pytest.raises(ValueError, match="grasp_time"):
        render.Scene([_static_track()], width=W, height=H, object_=render.PickPlace(release_time=0.5))
    with pytest.raises(ValueError, match="release_time"):
        render.PickPlace(release_time=0.5, grasp_time=0.7)


def test_several_tracks_side_by_side(track, tmp_path):
    tracks = [track, ("mirror", track.t, track.points * [-1, 1]), _static_track()]  # a tuple works too
    with render.Scene(tracks, width=320, height=240, trace=1.0) as scene:
        img = scene.render(0.5)
        bases = np.array([scene.project(np.array([bx, 0.0, 0.0])) for bx in scene.base_x])
    assert np.all(np.diff(bases[:, 0]) > 40)  # left to right, well apart
    assert np.all((bases >= 0).all(axis=1) & (bases[:, 0] < 320) & (bases[:, 1] < 240))
    assert img.std() > 10


def test_save_frames_png(track, tmp_path):
    paths = [tmp_path / "a.png", tmp_path / "b.png"]
    out = render.save_frames([track], [0.0, 1.0], paths, width=W, height=H)
    assert out == paths
    for p in paths:
        im = np.asarray(Image.open(p))
        assert im.shape == (H, W, 3) and im.std() > 10
    assert sorted(tmp_path.iterdir()) == sorted(paths)


def test_atomic_video_write(track, tmp_path, monkeypatch):
    path = tmp_path / "v.mp4"
    path.write_bytes(b"previous")
    calls = {"n": 0}
    orig = render.Scene.render

    def failing(self, t, **kw):
        calls["n"] += 1
        if calls["n"] > 3:
            raise RuntimeError("boom")
        return orig(self, t, **kw)

    monkeypatch.setattr(render.Scene, "render", failing)
    with pytest.raises(RuntimeError, match="boom"):
        render.render_tracks([track], path=path, fps=10, width=W, height=H)
    assert path.read_bytes() == b"previous"  # untouched
    assert list(tmp_path.iterdir()) == [path]  # no partial temporary file
    monkeypatch.setattr(render.Scene, "render", orig)
    path.unlink()
    with pytest.raises(RuntimeError, match="boom"):
        monkeypatch.setattr(render.Scene, "render", failing)
        render.render_tracks([track], path=path, fps=10, width=W, height=H)
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments(track, tmp_path):
    with pytest.raises(ValueError, match="even"):
        render.Scene([track], width=161, height=120)
    with pytest.raises(ValueError, match="empty"):
        render.Scene([], width=W, height=H)
    with pytest.raises(ValueError, match=".mp4"):
        render.render_tracks([track], path=tmp_path / "v.avi")
    with pytest.raises(ValueError, match="does not exist"):
        render.render_tracks([track], path=tmp_path / "missing" / "v.mp4", width=W, height=H)
    with pytest.raises(ValueError, match="shape"):
        render.Track("bad", [0.0, 1.0], np.zeros((2, 5)))
    with pytest.raises(ValueError, match="quality"):
        render.Scene([track], width=W, height=H, quality="ultra")


def test_missing_egl_gives_clear_error(track, monkeypatch):
    def no_egl(*args, **kwargs):  # what mujoco.Renderer raises when libEGL cannot be loaded
        raise ImportError("Failed to import OpenGL backend (MUJOCO_GL='egl'): libEGL.so.1: cannot open")

    monkeypatch.setattr(render.scene.mujoco, "Renderer", no_egl)
    with pytest.raises(render.RenderError, match="libegl1 libegl-mesa0 libgl1-mesa-dri"):
        render.Scene([track], width=W, height=H)


def test_wrong_backend_gives_clear_error(track, monkeypatch):
    monkeypatch.setattr(render.scene, "_gl_backend", lambda: "glfw")
    with pytest.raises(render.RenderError, match="MUJOCO_GL=egl"):
        render.Scene([track], width=W, height=H)


def _run(code, cwd, **env_changes):
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.update(env_changes)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=120, check=False)


_PROBE = """
    import numpy as np
    {pre}
    from rsip import render
    tk = render.Track("x", [0.0], np.array([[[0.0, 0.0], [0.0, 1.0]]]))
    try:
        with render.Scene([tk], width=32, height=32) as sc:
            print("RENDERED", sc.render(0.0).shape)
    except render.RenderError as exc:
        print("RENDER_ERROR", exc)
"""


def test_fresh_process_sets_egl_itself(tmp_path):
    out = _run(_PROBE.format(pre=""), tmp_path)
    assert "RENDERED (32, 32, 3)" in out.stdout, out.stdout + out.stderr


def test_fresh_process_errors(tmp_path):
    # MuJoCo imported first without MUJOCO_GL: the backend is fixed to GLFW, which cannot render here.
    out = _run(_PROBE.format(pre="import mujoco"), tmp_path)
    assert "RENDER_ERROR" in out.stdout and "MUJOCO_GL=egl" in out.stdout, out.stdout + out.stderr
    # EGL cannot be loaded (PyOpenGL pinned to another platform): the error names the packages.
    out = _run(_PROBE.format(pre=""), tmp_path, MUJOCO_GL="egl", PYOPENGL_PLATFORM="osmesa")
    assert "RENDER_ERROR" in out.stdout and "libegl1 libegl-mesa0 libgl1-mesa-dri" in out.stdout, \
        out.stdout + out.stderr


# ---- rendering in several processes ---------------------------------------------------------

def _oracle_trace(scene, t):
    """The tip trace's sample points as the per-frame evaluation computed them: the plain route."""
    dt = scene.trace_s / scene.trace_points
    k0 = int(np.ceil((max(scene.t_start, t - scene.trace_s) - scene.t_start) / dt - 1e-9))
    k1 = int(np.floor((t - scene.t_start) / dt + 1e-9))
    ts = scene.t_start + dt * np.arange(k0, k1 + 1)
    ts = np.append(ts[ts < t - 1e-9], t)
    return [scene.to_world(i, np.stack([np.interp(ts, tr.t, tr.tip[:, j]) for j in range(2)], axis=-1))
            for i, tr in enumerate(scene.tracks)]


def test_trace_grid_matches_per_frame_samples(track):
    # The trace's tip samples are computed once per scene; the segments drawn must join the
    # same points as an evaluation at each frame time (also before and after the track's span).
    with render.Scene([track], width=W, height=H, trace=0.4, trace_points=10) as sc:
        for t in (-0.1, 0.0, 0.03, 0.37, 0.5, 0.999, 1.0, 1.3):
            sc._renderer.update_scene(sc.data, camera=sc._cam_id)
            n0 = sc._renderer.scene.ngeom
            sc._add_trace(sc._renderer.scene, t)
            geoms = [sc._renderer.scene.geoms[k] for k in range(n0, sc._renderer.scene.ngeom)]
            w = _oracle_trace(sc, t)[0]
            seg = [(a, b) for a, b in zip(w[:-1], w[1:]) if np.any(np.abs(b - a) > 1e-9)]
            assert len(geoms) == len(seg), t
            for g, (a, b) in zip(geoms, seg):
                # a line connector: from ``a``, along the geom's z axis for ``size[2]`` metres
                end = g.pos + g.mat.reshape(3, 3)[:, 2] * g.size[2]
                np.testing.assert_allclose(g.pos, [a[0], -0.005, a[2]], atol=1e-9)
                np.testing.assert_allclose(end, [b[0], -0.005, b[2]], atol=1e-6)


@pytest.mark.parametrize("workers", [2, 3])
def test_frames_from_several_processes_equal_serial_frames(track, workers, monkeypatch):
    monkeypatch.setattr(render.pool, "_CHUNK_FRAMES", 3)  # several chunks per process
    times = np.linspace(-0.05, 1.05, 23)
    with render.Scene([track, _static_track()], width=W, height=H, title="order") as sc:
        serial = [sc.render(t) for t in times]
        parallel = list(render.pool._render_ordered(sc, times, workers))
    assert len(parallel) == len(serial)
    for k, (a, b) in enumerate(zip(serial, parallel)):
        assert np.array_equal(a, b), f"frame {k} differs"


def test_video_from_several_processes_equals_serial_video(track, tmp_path, monkeypatch):
    monkeypatch.setattr(render.pool, "_CHUNK_FRAMES", 4)
    one = render.render_tracks([track], path=tmp_path / "one.mp4", fps=25, width=W, height=H, workers=1)
    two = render.render_tracks([track], path=tmp_path / "two.mp4", fps=25, width=W, height=H, workers=2)
    assert one.n_frames == two.n_frames == 26
    a, b = render.read_video(one.path), render.read_video(two.path)
    assert a.shape == b.shape and np.array_equal(a, b)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.mp4", "two.mp4"]


def test_worker_failure_is_reported_and_leaves_no_file(track, tmp_path, monkeypatch):
    path = tmp_path / "v.mp4"
    monkeypatch.setattr(render.pool, "_worker_command", lambda job: [
        sys.executable, "-c", "import sys; sys.stderr.write('no GPU for you'); sys.exit(3)"])
    with pytest.raises(render.RenderError, match=r"render worker 1 .*exit code 3 before it was ready.*no GPU for you"):
        render.render_tracks([track], path=path, fps=25, width=W, height=H, workers=2)
    assert list(tmp_path.iterdir()) == []


def test_workers_argument():
    assert render.pool._workers(None, 10) == 1  # short videos stay in one process
    assert render.pool._workers(None, 10_000) == render.pool._usable_cpus()
    assert render.pool._workers(4, 10) == 2  # no more processes than chunks of frames
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="workers"):
            render.pool._workers(bad, 100)
