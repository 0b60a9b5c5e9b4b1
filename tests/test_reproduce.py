"""The main job end to end (``rsip reproduce --quick``): every promised file exists and is readable."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from rsip.cli import main

FIGURES = ["fig2_torque_equilibria", "fig3a_condition", "fig3b_cost", "fig4_zero_dynamics", "fig5_closed_loop",
           "fig6_pick_place", "fig7_phase_space", "convergence_chain_elastica", "convergence_bluesky",
           "convergence_statics", "convergence_dynamics", "convergence_pareto", "transfer_error_vs_N",
           "transfer_error_vs_J_r", "transfer_mc_success", "transfer_mc_errors"]
VIDEOS = ["video_step.mp4", "video_pick_place.mp4"]


@pytest.fixture(scope="module")
def quick_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    rc = main(["reproduce", "--quick", "--out", str(out)])
    assert rc == 0, (out / "summary.json").read_text() if (out / "summary.json").exists() else "no summary"
    return out


def test_figures_decode(quick_out):
    import matplotlib.image as mpimg

    for stem in FIGURES:
        png = quick_out / f"{stem}.png"
        img = mpimg.imread(png)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200, stem
        assert np.std(img) > 0.01, f"{stem} looks blank"
        pdf = quick_out / f"{stem}.pdf"
        assert pdf.read_bytes()[:5] == b"%PDF-", stem


def test_videos_have_frames(quick_out):
    from rsip.render import read_video

    summary = json.loads((quick_out / "summary.json").read_text())
    for name in VIDEOS:
        frames = read_video(quick_out / name)
        assert len(frames) == summary["videos"][name]["frames"] and len(frames) > 10
        assert frames.shape[1:] == (300, 640, 3)
        assert all(np.std(frames[i]) > 5 for i in (0, len(frames) // 2, -1))
        assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5  # something moved


def test_summary_and_report(quick_out):
    s = json.loads((quick_out / "summary.json").read_text())
    assert s["failures"] == {}
    th = s["fig4"]["theta_star"]
    # independent routes to the blue-sky angle agree: CP continuation, SP extended-system Newton
    assert th["CP"]["0"] == pytest.approx(th["SP"]["0"], abs=1e-8)
    assert th["chain"]["0"] == pytest.approx(th["elastica"]["0"], abs=5e-3)
    assert abs(th["CP"]["0"] - np.pi / 2) > 5e-3  # the paper's pi/2 is not the affine model's angle
    assert s["fig5"]["step/CP"]["snap_times"], "the step reference must snap"
    report = (quick_out / "report.md").read_text()
    assert "Blue-sky angle" in report and "fig5_closed_loop.png" in report
    html = (quick_out / "index.html").read_text()
    assert html.count("data:image/png;base64,") == len(FIGURES)
    assert html.count("data:video/mp4;base64,") == len(VIDEOS)
    for f in quick_out.iterdir():
        assert f.stat().st_size > 0, f
        assert not f.name.startswith("."), f"temporary file left behind: {f}"


def test_html_loads_in_chromium(quick_out, tmp_path):
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("Chromium is not installed (Debian package 'chromium'); the HTML check needs it")
    shot = tmp_path / "page.png"
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'u'}",
           f"--screenshot={shot}", "--window-size=1000,2000", (quick_out / "index.html").as_uri()]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert shot.stat().st_size > 10_000


def test_bad_stage_and_folder(tmp_path, capsys):
    assert main(["reproduce", "--quick", "--out", str(tmp_path), "--only", "fig9"]) == 2
    assert "unknown stage" in capsys.readouterr().err
    blocker = tmp_path / "f"
    blocker.write_text("")
    assert main(["reproduce", "--out", str(blocker / "x")]) == 2
