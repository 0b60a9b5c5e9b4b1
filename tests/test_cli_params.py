"""The command line poses any rod: ``--param NAME=VALUE`` (any :class:`rsip.Params` field) on
``simulate``, ``equilibria``, ``pick-place``, ``render`` and ``transfer``, scenario files where they
make sense, and the scenario schema in ``--help``. Numbers are checked against the library called
directly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rsip import CurvatureModel, Params, simulate
from rsip.cli import main

ROD = ["--param", "L=0.6", "--param", "m=0.2", "--param", "k=0.5", "--param", "dm=0.1"]
ROD_PARAMS = Params(L=0.6, m=0.2, k=0.5, dm=0.1)


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_simulate_runs_the_given_rod(tmp_path, capsys):
    assert main(["simulate", *ROD, "--t-final", "0.3", "--out", str(tmp_path), "--json"]) == 0
    s = _json(capsys)
    assert s["params"] == ROD_PARAMS.to_dict() and s["model"] == "CP"
    x0 = np.zeros(6)
    x0[0] = 0.3
    direct = simulate(CurvatureModel(ROD_PARAMS), t_final=0.3, x0=x0)
    np.testing.assert_allclose(s["q_final"], direct.q[-1], atol=1e-9)
    np.testing.assert_allclose(s["tip_final"], direct.tip[-1], atol=1e-9)
    assert (tmp_path / "open_loop_cp.npz").exists()


def test_simulate_runs_a_scenario_with_overrides(tmp_path, capsys):
    from rsip.scenario import load_scenario, run_scenario

    args = ["simulate", "--scenario", "fig5_step", "--param", "J_r=0.01", "--t-final", "0.3",
            "--out", str(tmp_path), "--json"]
    assert main(args) == 0
    s = _json(capsys)
    scn = load_scenario("fig5_step")
    assert s["scenario"] == "fig5_step" and s["params"]["J_r"] == 0.01
    import dataclasses

    direct = run_scenario(dataclasses.replace(scn, params=scn.params.replace(J_r=0.01)), t_final=0.3).trajectory
    np.testing.assert_allclose(s["q_final"], direct.q[-1], atol=1e-9)
    assert (tmp_path / "fig5_step_cp.npz").exists()


@pytest.mark.parametrize("bad,message", [
    ("X=1", "'X' is not a Params field; valid: L, D"),
    ("L", "'L' is not NAME=VALUE"),
    ("L=abc", "L must be a number, got 'abc'"),
    ("n=2.5", "n must be an integer"),
    ("k=nan", "k must be finite"),
])
def test_a_bad_param_is_a_usage_error_naming_it(bad, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--param", bad])
    assert info.value.code == 2
    assert message in capsys.readouterr().err


def test_a_param_out_of_range_or_twice_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate", "--param", "L=-1", "--out", str(out)]) == 2
    assert "Params.L" in capsys.readouterr().err and not out.exists()
    assert main(["simulate", "--param", "L=1", "--param", "L=2", "--out", str(out)]) == 2
    assert "--param L given twice" in capsys.readouterr().err
    assert main(["simulate", "--param", "tau_max=inf", "--t-final", "0.05", "--out", str(out), "--json"]) == 0


def test_equilibria_of_a_loaded_rod_use_its_payload(tmp_path, capsys):
    from rsip.analysis import critical_angle

    assert main(["equilibria", *ROD, "--out", str(tmp_path), "--json"]) == 0
    s = _json(capsys)
    assert s["dm"] == 0.1 and s["params"] == ROD_PARAMS.to_dict()
    assert s["theta_star"] == pytest.approx(critical_angle(CurvatureModel(ROD_PARAMS), dm=0.1), abs=1e-12)
    assert (tmp_path / "equilibria_CP_dm0.1.csv").exists()


def test_pick_place_and_transfer_apply_the_params_to_the_scenario(tmp_path, monkeypatch, capsys):
    import rsip.scenario

    seen = {}

    def fake_run(scn, **kw):
        seen["params"] = scn.params
        raise ValueError("stop here")

    monkeypatch.setattr(rsip.scenario, "run_scenario", fake_run)
    assert main(["pick-place", "--param", "m=0.8", "--out", str(tmp_path / "pp")]) == 2
    assert seen["params"] == rsip.scenario.load_scenario("pick_place").params.replace(m=0.8)

    out = tmp_path / "tr"
    assert main(["transfer", "--plants", "CP", "--controller", "exact", "--param", "J_r=0.01", "--param", "k=2",
                 "--t-final", "0.2", "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    meta = json.loads((out / "transfer.json").read_text())["meta"]
    assert meta["design_params"]["J_r"] == 0.01 and meta["design_params"]["k"] == 2.0


def test_render_refuses_a_rod_other_than_the_simulated_one(tmp_path, capsys):
    tr = simulate(CurvatureModel(Params(L=0.6)), t_final=0.05, x0=[0.3, 0, 0, 0, 0, 0])
    tr.save(tmp_path / "t.npz")
    video = tmp_path / "v.mp4"
    assert main(["render", str(tmp_path / "t.npz"), "--param", "L=1.0", "--video", str(video)]) == 2
    err = capsys.readouterr().err
    assert "simulated with L = 0.6, not --param L=1" in err and not video.exists()


@pytest.mark.parametrize("cmd", ["simulate", "equilibria", "pick-place", "render", "transfer"])
def test_help_names_param_and_the_scenario_schema(cmd, capsys):
    with pytest.raises(SystemExit):
        main([cmd, "--help"])
    text = capsys.readouterr().out
    assert "--param NAME=VALUE" in text and "tau_max" in text
    if cmd != "render":
        assert "[params]" in text and "rsip.scenario" in text
