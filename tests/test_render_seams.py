"""Rendering draws what was simulated: the chain from its joint angles, every model in its own basis
and order (a model that does not match the trajectory is refused), several files side by side from
the command line, progress on a terminal, videos read one frame at a time, the documented grid."""

import io
import re

import mujoco
import numpy as np
import pytest

from rsip import render
from rsip.cli import main
from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel
from rsip.mujoco.chain import Chain
from rsip.params import Params
from rsip.sim import simulate

W, H = 96, 64  # tiny frames: rendering runs on a software renderer in the tests
X0 = [0.4, 0.3, 0.0, 0.0, 0.0, 0.0]  # tilted and bent, at rest: it falls and swings


@pytest.fixture(scope="module")
def chain():
    return Chain(Params(), 6)


@pytest.fixture(scope="module")
def chain_run(chain):
    return simulate(chain, t_final=0.5, x0=X0, dt_out=0.05)


@pytest.fixture(scope="module")
def cp_run():
    return simulate(CurvatureModel(Params()), t_final=0.5, x0=X0, dt_out=0.05)


@pytest.fixture(scope="module")
def legendre():
    """A short fall of CP(4) in the Legendre basis, its model, and the same run in the paper's
    monomial coordinates (the exact map ``monomial_coordinates``)."""
    model = CurvatureModel(Params(n=4), basis="legendre")
    run = simulate(model, t_final=0.4, x0=np.r_[0.5, 0.6, -0.3, 0.2, 0.1, np.zeros(5)], dt_out=0.05)
    mono = CurvatureModel(Params(n=4))
    meta = {k: v for k, v in run.meta.items() if k not in ("basis", "branch_weights")}
    arrays = {k: getattr(run, k) for k in run._ARRAYS}
    as_mono = type(run)(**{**arrays, "q": model.monomial_coordinates(run.q),
                           "qd": model.monomial_coordinates(run.qd), "meta": meta})
    return model, run, mono, as_mono


def _save(traj, path):
    traj.save(path)
    return str(path)


class _Spy:
    """Wraps render_tracks where render_trajectories calls it: records the tracks each call drew, then
    renders them."""

    def __init__(self, monkeypatch):
        self.calls = []
        orig = render.render_tracks

        def spy(tracks, **kw):
            self.calls.append((list(tracks), kw))
            return orig(tracks, **kw)

        monkeypatch.setattr(render.video, "render_tracks", spy)


def _mujoco_points(chain, qpos):
    """The link origins and the tip site, ``(N + 1, 2)``, from MuJoCo's own kinematics of ``qpos``."""
    m = chain.model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    body = mujoco.mjtObj.mjOBJ_BODY
    links = [d.xpos[mujoco.mj_name2id(m, body, f"link_{j}"), :2] for j in range(chain.n_links)]
    return np.array(links + [d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip"), :2]])


# ---- the chain is drawn from its joint angles ---------------------------------------------------

def test_chain_track_is_the_forward_kinematics_of_its_joint_angles(chain, chain_run):
    tr = render.track_from_chain(chain_run)  # the chain rebuilt from the trajectory's meta
    assert tr.label == "MuJoCo chain (6 links)"
    assert tr.points.shape == (len(chain_run.t), chain.n_links + 1, 2)
    # The drawn tip is MuJoCo's tip site that the run recorded, sample for sample...
    np.testing.assert_allclose(tr.tip, chain_run.tip, atol=1e-12)
    np.testing.assert_allclose(tr.points[:, -1], chain_run.tip, atol=1e-12)
    # ...and every drawn hinge is where MuJoCo puts the link frames for those joint angles.
    for k in (0, 4, len(chain_run.t) - 1):
        np.testing.assert_allclose(tr.points[k], _mujoco_points(chain, chain_run.qpos[k]), atol=1e-12)
    # The reduced CP(2) fit (what was drawn before) is another rod: its tip is millimetres away.
    fit = CurvatureModel(Params()).tip_position(chain_run.q)
    assert np.max(np.linalg.norm(fit - chain_run.tip, axis=1)) > 2e-3
    # The same track from the chain object, from track_from_model and from track_from_trajectory.
    for other in (render.track_from_chain(chain_run, chain=chain), render.track_from_model(chain, chain_run),
                  render.track_from_trajectory(chain_run),
                  render.track_from_trajectory(chain_run, model="chain")):
        np.testing.assert_allclose(other.points, tr.points, atol=1e-14)
    # At frame times between samples the joint angles are interpolated, so the links keep their length.
    times = np.linspace(0.01, 0.49, 7)
    mid = render.track_from_chain(chain_run, times=times)
    for k, tk in enumerate(times):
        qpos = np.array([np.interp(tk, chain_run.t, chain_run.qpos[:, j]) for j in range(chain.n_links)])
        np.testing.assert_allclose(mid.points[k], _mujoco_points(chain, qpos), atol=1e-12)


def test_chain_trajectory_file_round_trip(chain_run, tmp_path):
    path = _save(chain_run, tmp_path / "chain.npz")
    back = render.load_trajectory(path)
    assert type(back) is type(chain_run)
    np.testing.assert_array_equal(back.qpos, chain_run.qpos)
    # Read as a plain Trajectory it has lost its joint angles: refused with the way out, not drawn as CP.
    from rsip.sim import Trajectory

    with pytest.raises(ValueError, match="load_trajectory"):
        render.track_from_trajectory(Trajectory.load(path))


def test_cli_renders_a_chain_run_as_the_chain(chain_run, tmp_path, monkeypatch, capsys):
    path = _save(chain_run, tmp_path / "chain.npz")
    spy = _Spy(monkeypatch)
    for extra in ([], ["--model", "chain"]):
        video = tmp_path / f"chain{len(extra)}.mp4"
        assert main(["render", path, "--video", str(video), "--fps", "20", "--width", str(W),
                     "--height", str(H), *extra]) == 0, capsys.readouterr().err
        tracks, kw = spy.calls[-1]
        assert [t.label for t in tracks] == ["MuJoCo chain (6 links)"]
        # 20 fps on samples every 0.05 s: the frames fall on the samples, where the drawn tip must
        # be MuJoCo's recorded tip site.
        np.testing.assert_allclose(kw["t"], chain_run.t, atol=1e-12)
        np.testing.assert_allclose(tracks[0].points[:, -1], chain_run.tip, atol=1e-9)
        assert len(render.read_video(video)) == len(chain_run.t)


# ---- the model, its order and basis come from the trajectory ------------------------------------

def test_a_model_that_does_not_match_is_refused(chain, chain_run, cp_run, legendre):
    _, leg_run, mono, _ = legendre
    cases = [
        (CurvatureModel(Params()), chain_run, r"MuJoCo chain \(6 links\).*CP\(2\)"),
        (chain, cp_run, r"CP\(2\).*MuJoCo chain \(6 links\)"),
        (StrainModel(Params()), cp_run, r"CP\(2\).*SP\(2\)"),
        (CurvatureModel(Params(n=3)), cp_run, r"CP\(2\).*CP\(3\).*3 coordinates.*4"),
        (mono, leg_run, r"CP\(4\) Legendre.*CP\(4\).*legendre basis.*monomial basis"),
        (CurvatureModel(Params(L=0.6)), cp_run, r"L = 1 m.*0\.6 m"),
        (Chain(Params(), 7), chain_run, r"6 joint angles.*7 links"),
    ]
    for mdl, traj, msg in cases:
        with pytest.raises(ValueError, match=msg):
            render.track_from_model(mdl, traj)
    with pytest.raises(ValueError, match=r"run of CP\(2\), not of SP"):
        render.track_from_trajectory(cp_run, model="SP")
    with pytest.raises(ValueError, match=r"run of MuJoCo chain \(6 links\), not of CP"):
        render.render_trajectory("CP", chain_run, path="unused.mp4")


def test_legendre_run_is_drawn_in_its_basis(legendre):
    _, run, mono, as_mono = legendre
    times = np.linspace(0.0, 0.4, 5)
    tr = render.track_from_trajectory(run, times=times, n_points=15)
    assert tr.label == "CP(4) Legendre"
    ref = render.track_from_model(mono, as_mono, times=times, n_points=15)  # the paper's coordinates
    np.testing.assert_allclose(tr.points, ref.points, atol=1e-9)
    # The drawn tip is the recorded one; the same coordinates read as monomial put it elsewhere.
    drawn_tip = render.track_from_trajectory(run, n_points=15).points[:, -1]
    np.testing.assert_allclose(drawn_tip, run.tip, atol=1e-9)
    wrong = mono.backbone(run.q, np.linspace(0, 1, 15))
    assert np.max(np.linalg.norm(wrong[:, -1] - run.tip, axis=1)) > 0.05


def test_cli_reads_model_order_and_basis_from_the_file(legendre, tmp_path):
    _, run, _, as_mono = legendre
    leg = _save(run, tmp_path / "leg.npz")
    ref = _save(as_mono, tmp_path / "mono.npz")
    wrong_meta = {k: v for k, v in run.meta.items() if k not in ("basis", "branch_weights")}
    wrong = _save(type(run)(**{**{k: getattr(run, k) for k in run._ARRAYS}, "meta": wrong_meta}),
                  tmp_path / "wrong.npz")  # Legendre coordinates that claim to be monomial
    videos = {}
    for name, path in (("leg", leg), ("mono", ref), ("wrong", wrong)):
        out = tmp_path / f"{name}.mp4"
        assert main(["render", path, "--video", str(out), "--fps", "10", "--width", "128",
                     "--height", "96"]) == 0
        videos[name] = render.read_video(out).astype(int)
    assert videos["leg"].shape == videos["mono"].shape == videos["wrong"].shape
    scene = slice(0, int(0.85 * 96))  # above the labels, which differ ("CP(4) Legendre", "CP(4)")
    same = np.abs(videos["leg"] - videos["mono"])[:, scene].mean()
    other = np.abs(videos["leg"] - videos["wrong"])[:, scene].mean()
    assert same < 0.2 and other > 1.0, (same, other)


def test_cli_refuses_a_model_that_does_not_match(cp_run, chain_run, tmp_path, capsys):
    cp = _save(cp_run, tmp_path / "cp.npz")
    ch = _save(chain_run, tmp_path / "chain.npz")
    video = tmp_path / "v" / "out.mp4"
    for args, names in (([cp, "--model", "SP"], ("cp.npz", "CP(2)", "SP")),
                        ([cp, "--model", "chain"], ("cp.npz", "CP(2)", "chain")),
                        ([ch, "--model", "CP"], ("chain.npz", "MuJoCo chain (6 links)", "CP")),
                        ([cp, ch, "--model", "CP,SP"], ("chain.npz", "MuJoCo chain", "SP")),
                        ([cp, ch, "--model", "CP,chain,SP"], ("one per trajectory (2)",))):
        capsys.readouterr()
        assert main(["render", *args, "--video", str(video)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("rsip render: error:") and len(err.strip().splitlines()) == 1, err
        for name in names:
            assert name in err, (name, err)
        assert not video.parent.exists()


# ---- several trajectories side by side ----------------------------------------------------------

def _rod_pixels(img, rgb):
    """Pixels within 40 of the rod colour ``rgb`` (in [0, 1]) per channel."""
    return np.all(np.abs(img.astype(int) - (255 * np.asarray(rgb)).astype(int)) < 40, axis=2)


def test_cli_draws_several_files_side_by_side(cp_run, chain_run, tmp_path, monkeypatch, capsys):
    cp = _save(cp_run, tmp_path / "cp.npz")
    ch = _save(chain_run, tmp_path / "chain.npz")
    video = tmp_path / "both.mp4"
    spy = _Spy(monkeypatch)
    assert main(["render", cp, ch, "--video", str(video), "--fps", "10", "--width", "192", "--height", "96",
                 "--json"]) == 0
    tracks, _ = spy.calls[-1]
    assert [t.label for t in tracks] == ["CP(2)", "MuJoCo chain (6 links)"]
    # 10 fps on samples every 0.05 s: the frames fall on every second sample
    np.testing.assert_allclose(tracks[0].points[:, -1], cp_run.tip[::2], atol=1e-9)
    np.testing.assert_allclose(tracks[1].points[:, -1], chain_run.tip[::2], atol=1e-9)
    frame = next(render.iter_frames(video))
    blue, purple = _rod_pixels(frame, render.PALETTE[0]), _rod_pixels(frame, render.PALETTE[1])
    cols = np.arange(frame.shape[1])
    assert blue.sum() > 20 and purple.sum() > 20
    assert cols[blue.any(axis=0)].max() < cols[purple.any(axis=0)].min()  # CP on the left, the chain right
    # Two runs of the same kind are told apart by their file names.
    cp2 = _save(cp_run, tmp_path / "again.npz")
    capsys.readouterr()
    assert main(["render", cp, cp2, "--video", str(video), "--fps", "5", "--width", "64",
                 "--height", "32"]) == 0
    assert [t.label for t in spy.calls[-1][0]] == ["CP(2): cp", "CP(2): again"]


def test_render_trajectories_python_api(cp_run, chain_run, tmp_path):
    res = render.render_trajectories([cp_run, chain_run], path=tmp_path / "v.mp4", fps=10, width=W, height=H,
                                     labels=["cp", None])
    assert res.n_frames == 6
    with pytest.raises(ValueError, match="one entry per trajectory"):
        render.render_trajectories([cp_run, chain_run], path=tmp_path / "w.mp4", models=[None])
    with pytest.raises(ValueError, match="empty"):
        render.render_trajectories([], path=tmp_path / "w.mp4")


# ---- progress on a terminal, videos one frame at a time ----------------------------------------

class _Stderr(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self.tty = tty

    def isatty(self):
        return self.tty


@pytest.mark.parametrize("tty, after_s, shown", [(True, 0.0, True), (False, 0.0, False), (True, 1e9, False)])
def test_progress_by_default_on_a_terminal_for_long_renders(cp_run, tmp_path, monkeypatch, tty, after_s,
                                                            shown):
    # how long a render must have run before the default bar shows
    monkeypatch.setattr(render.video, "_PROGRESS_AFTER_S", after_s)
    err = _Stderr(tty)
    monkeypatch.setattr("sys.stderr", err)
    tr = render.track_from_trajectory(cp_run)
    render.render_tracks([tr], path=tmp_path / "p.mp4", fps=10, width=W, height=H)
    shown_bar = "render p.mp4" in err.getvalue()
    assert shown_bar == shown, err.getvalue()
    if shown:
        assert "6/6" in err.getvalue().split("\r")[-1]  # the bar's last state: every frame
    err = _Stderr(tty)
    monkeypatch.setattr("sys.stderr", err)
    render.render_tracks([tr], path=tmp_path / "p.mp4", fps=10, width=W, height=H, progress=False)
    assert err.getvalue() == ""
    seen = []
    render.render_tracks([tr], path=tmp_path / "p.mp4", fps=10, width=W, height=H,
                         progress=lambda done, total, what: seen.append((done, total)))
    assert seen == [(k, 6.0) for k in range(1, 7)] and err.getvalue() == ""
    with pytest.raises(ValueError, match="progress"):
        render.render_tracks([tr], path=tmp_path / "p.mp4", progress="yes")


def test_iter_frames_decodes_one_frame_at_a_time(cp_run, tmp_path):
    res = render.render_trajectory(None, cp_run, path=tmp_path / "v.mp4", fps=10, width=W, height=H)
    frames = render.iter_frames(res.path)
    assert not isinstance(frames, np.ndarray) and iter(frames) is frames
    whole = render.read_video(res.path)
    first = next(frames)
    assert first.shape == (H, W, 3) and first.dtype == np.uint8
    np.testing.assert_array_equal(first, whole[0])
    rest = list(frames)
    assert len(rest) == res.n_frames - 1
    np.testing.assert_array_equal(np.stack(rest), whole[1:])
    again = render.iter_frames(res.path)
    next(again)
    again.close()  # stops the decoder early
    with pytest.raises(ValueError, match="no video file"):
        render.iter_frames(tmp_path / "missing.mp4")


# ---- the back-wall grid is the one the package documents -----------------------------------------

def _line_positions(profile, min_depth=12.0):
    """Centres of the runs of ``profile`` darker than its median by ``min_depth`` (grid lines)."""
    dark = profile < np.median(profile) - min_depth
    idx = np.flatnonzero(dark)
    if idx.size == 0:
        return np.zeros(0)
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    return np.array([r.mean() for r in runs])


def test_grid_is_the_documented_ruler_in_the_robots_plane():
    cell = float(re.search(r"back wall with a ([0-9.]+) m grid", render.__doc__).group(1))
    pts = np.stack([np.zeros(8), np.linspace(0.0, 1.0, 8)], axis=1)
    tr = render.Track("still", np.array([0.0, 1.0]), np.stack([pts, pts]))
    with render.Scene([tr], width=640, height=480, trace=False, time_stamp=False, quality="draft") as sc:
        img = sc.render(0.0, overlay=False).astype(float).sum(axis=2)
        base_u, base_v = sc.pixel_of(0, [0.0, 0.0])
        top_v = sc.pixel_of(0, [0.0, 1.0])[1]
        # Vertical lines, seen on the wall above the rod's top, away from the rod; expected where the
        # robots' plane has x = k cell (the base at k = 0).
        band = img[5:int(top_v) - 25]
        u_lines = _line_positions(band.mean(axis=0))
        k = np.arange(-20, 21)
        u_expect = np.array([sc.pixel_of(0, [kk * cell, 0.5])[0] for kk in k])
        u_expect = u_expect[(u_expect > 3) & (u_expect < sc.width - 3)]
        # Horizontal lines, in a column strip left of the robot, from the top down to just under the
        # base (the floor meets the wall lower): y = k cell, k >= 0.
        strip = img[:int(base_v) + 8, 5:int(base_u) - 60]
        v_lines = _line_positions(strip.mean(axis=1))
        v_expect = np.array([sc.pixel_of(0, [0.5, kk * cell])[1] for kk in k])
        v_expect = np.sort(v_expect[(v_expect > 3) & (v_expect < base_v + 5)])
    assert len(u_expect) >= 5 and len(v_expect) >= 4
    assert len(u_lines) == len(u_expect), (u_lines, u_expect)
    assert len(v_lines) == len(v_expect), (v_lines, v_expect)
    np.testing.assert_allclose(u_lines, u_expect, atol=1.5)
    np.testing.assert_allclose(v_lines, v_expect, atol=1.5)
    assert np.min(np.abs(u_lines - base_u)) < 1.5 and np.min(np.abs(v_lines - base_v)) < 1.5
