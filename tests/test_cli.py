"""The command line: --help on every subcommand, and a real run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rsip.cli import build_parser, main


def subcommands():
    ap = build_parser()
    return sorted(ap._subparsers._group_actions[0].choices)


@pytest.mark.parametrize("cmd", subcommands())
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as info:
        main([cmd, "--help"])
    assert info.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_simulate_writes_files(tmp_path, capsys):
    rc = main(["simulate", "--t-final", "0.5", "--out", str(tmp_path), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["energy_balance_error_J"] < 1e-5
    from rsip import Trajectory

    tr = Trajectory.load(tmp_path / "open_loop_cp.npz")
    assert np.isclose(tr.t[-1], 0.5)
    assert (tmp_path / "open_loop_cp.png").stat().st_size > 1000


def test_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--t-final", "abc"])
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["simulate", "--out", str(blocker / "sub")]) == 2
    assert "error" in capsys.readouterr().err


def test_equilibria_command(tmp_path, capsys):
    rc = main(["equilibria", "--theta-rd", "1.0", "--out", str(tmp_path), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    from rsip import CurvatureModel, Params
    from rsip.analysis import critical_angle

    assert s["theta_star"] == pytest.approx(critical_angle(CurvatureModel(Params())), abs=1e-12)
    kinds = sorted(e["kind"] for e in s["equilibria"])
    assert kinds == ["minimum", "minimum", "saddle"]  # theta_rd = 1 < theta*: three equilibria
    assert (tmp_path / "equilibria_CP_dm0.csv").stat().st_size > 100
    assert main(["equilibria", "--model", "XX", "--out", str(tmp_path)]) == 2


def test_models_command_matches_committed(tmp_path, capsys):
    from pathlib import Path

    assert main(["models", "--out", str(tmp_path)]) == 0
    repo_models = Path(__file__).resolve().parents[1] / "models"
    for name in ("rsip_chain.xml", "scene.xml"):
        assert (tmp_path / name).read_text() == (repo_models / name).read_text()


def test_render_command(tmp_path, capsys):
    from rsip import CurvatureModel, Params, simulate
    from rsip.render import read_video

    tr = simulate(CurvatureModel(Params(rho=0.05)), t_final=0.6, x0=[0.5, 0.0, 0.0, 0.0, 0.0, 0.0], dt_out=0.05)
    tr.save(tmp_path / "t.npz")
    video = tmp_path / "v.mp4"
    assert main(["render", str(tmp_path / "t.npz"), "--video", str(video), "--fps", "10", "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    frames = read_video(video)
    assert len(frames) == info["frames"] >= 6
    assert main(["render", str(tmp_path / "missing.npz"), "--video", str(video)]) == 2


def test_defaults_are_the_library_defaults():
    # the command line restates no library default: it reads it, or leaves the argument out
    import inspect

    from rsip import simulate

    sub = build_parser()._subparsers._group_actions[0].choices
    assert sub["simulate"].get_default("dt") == inspect.signature(simulate).parameters["dt_out"].default
    assert sub["models"].get_default("n_links") is None  # write_models' DEFAULT_N_LINKS
    assert sub["render"].get_default("fps") is None and sub["render"].get_default("speed") is None
