"""Three uses a researcher has for rsip, run as the short scripts they would write, on a rod that is
not the paper's (L = 0.6 m, m = 0.2 kg, k = 0.5 N m/rad, a 0.1 kg payload in ``Params``).

Each answer is compared with a route that does not share the code path: the exact elastica and the
moment balance of the tip weight for the statics, a finer chain for the fall, the frames of the
video for what it draws, and the sampled-loop stability analysis for the transfer.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.linalg import expm

import rsip
from rsip import CurvatureModel, Params, simulate
from rsip.cli import main
from rsip.control import robust_controller
from rsip.elastica import Elastica
from rsip.mujoco import Chain
from rsip.references import step_reference

ROD = {"L": 0.6, "m": 0.2, "k": 0.5, "dm": 0.1}


@pytest.fixture(scope="module")
def rod():
    return Params(**ROD)


# --- 1. model validation: statics, blue-sky angle and an open-loop fall -----------------------------

def test_statics_of_every_plant_agree_with_the_exact_rod(rod):
    cp3 = CurvatureModel(Params(**ROD, n=3))
    chain = Chain(rod, 41)
    theta = 0.1
    # CP's rod is massless; the chain carries a small regularizing density: each against its own rod
    for plant, exact, tol in ((cp3, Elastica(rod), 2e-3), (chain, Elastica(rod, rho=chain.rho), 1e-3)):
        ref = rsip.equilibria(exact, theta)
        assert len(ref) == 3  # two stable branches and the saddle between them, with the payload
        eqs = rsip.equilibria(plant, theta)
        assert [e.stable for e in eqs] == [e.stable for e in ref] == [True, False, True]
        for e, r in zip(eqs, ref, strict=True):
            assert np.linalg.norm(e.tip - r.tip) < tol * rod.L
            np.testing.assert_allclose(e.backbone[-1], e.tip, atol=1e-12)
    # the holding torque of the massless rod is the moment of the tip weight about the base
    for e in rsip.equilibria(cp3, theta):
        assert e.base_torque == pytest.approx(rod.g * (rod.m + rod.dm) * e.tip[0], rel=1e-8, abs=1e-10)


def test_blue_sky_angle_converges_to_the_exact_rod(rod):
    exact = rsip.blue_sky_angle(Elastica(rod))
    cp2, cp3 = (rsip.blue_sky_angle(CurvatureModel(Params(**ROD, n=n))) for n in (2, 3))
    assert abs(cp3 - exact) < abs(cp2 - exact) < 0.05 * exact
    chain = Chain(rod, 41)
    on_chain = rsip.blue_sky_angle(chain)
    assert on_chain == pytest.approx(rsip.blue_sky_angle(Elastica(rod, rho=chain.rho)), rel=2e-3)
    # the payload of Params is the payload of every answer
    assert rsip.blue_sky_angle(CurvatureModel(Params(**{**ROD, "dm": 0.0})), dm=rod.dm) == cp2


def test_open_loop_fall_cp_against_the_chain(rod):
    x0 = [0.3, 0, 0, 0, 0, 0]
    cp2 = simulate(CurvatureModel(rod), t_final=1.5, x0=x0, dt_out=0.01)
    cp3 = simulate(CurvatureModel(Params(**ROD, n=3)), t_final=1.5, x0=[0.3] + [0] * 7, dt_out=0.01)
    c21, c41 = (simulate(Chain(rod, n), t_final=1.5, x0=x0, dt_out=0.01) for n in (21, 41))
    err = {name: np.abs(tr.tip - c41.tip).max() for name, tr in (("cp2", cp2), ("cp3", cp3), ("c21", c21))}
    # CP(n) converges to the chain as n grows; the chain itself is converged in N to a fraction of a mm
    assert err["cp3"] < err["cp2"] < 0.02 * rod.L
    assert err["c21"] < 1e-3 * rod.L * 1.5
    assert c41.tip[-1, 1] < -0.9 * rod.L  # it has fallen: the tip hangs below the base


# --- 2. a CP and a chain video of one closed-loop step, side by side, from the command line ----------

def test_cli_renders_cp_and_chain_of_one_closed_loop_step(tmp_path, capsys):
    # a hub inertia known to the design: the sampled CP law then transfers to the chain
    rod = Params(**ROD, J_r=0.02)
    ref = step_reference(0.6, 0.5)
    cp = CurvatureModel(rod)
    runs = {}
    for name, plant in (("cp", cp), ("chain", Chain(rod, 11))):
        ctrl = robust_controller(cp, reference=ref, kp=10.0, kd=4.58)
        runs[name] = simulate(plant, t_final=2.5, x0=[0, 0, 0, 0, 0, 0], controller=ctrl, dt_out=0.02,
                              control_period=ctrl.control_period)
        runs[name].save(tmp_path / f"{name}.npz")
    # both track the step as the error equation e'' + kd e' + kp e = 0 says, solved by expm
    A = np.array([[0.0, 1.0], [-10.0, -4.58]])
    t = runs["cp"].t
    e = np.array([(expm(A * (ti - 0.5)) @ [-0.6, 0.0])[0] if ti >= 0.5 else 0.0 for ti in t])
    for tr in runs.values():
        np.testing.assert_allclose(tr.q[:, 0], np.where(t >= 0.5, 0.6, 0.0) + e, atol=5e-3)
    np.testing.assert_allclose(runs["chain"].q[:, 0], runs["cp"].q[:, 0], atol=5e-3)
    video = tmp_path / "step.mp4"
    assert main(["render", str(tmp_path / "cp.npz"), str(tmp_path / "chain.npz"), "--video", str(video),
                 "--fps", "10", "--width", "128", "--height", "64", "--json"]) == 0
    msg = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert msg["labels"][0].startswith("CP") and "chain" in msg["labels"][1].lower()
    frames = list(rsip.render.iter_frames(video))
    assert len(frames) == msg["frames"] == math.floor(2.5 * 10) + 1
    assert frames[0].shape == (64, 128, 3)


# --- 3. a CP-designed controller on chain N = 31 with J_r = 0.02 at a 2 ms hold -----------------------

def test_cli_transfer_of_a_cp_design_to_the_chain(tmp_path, capsys):
    out = tmp_path / "transfer"
    assert main(["transfer", "fig5_step", "--plants", "CP:J_r=0.02,chain:31:J_r=0.02", "--controller",
                 "exact,robust", "--control-period", "0.002", "--t-final", "25", "--out", str(out),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = {(r["plant"], r["controller"]): r for r in res["rows"]}
    assert set(res["known"]) >= {"J_r"}
    for key, row in rows.items():
        assert not row["failed"] and row["snapped"] and row["final_branch"] == 1, key
        assert row["tracked"] == (row["base_error_final"] <= res["tracking_tol"]), key
    assert rows[("chain:31:J_r=0.02", "robust")]["tracked"]
    # the chain's snap and peak error match the design model's: the design transfers
    cp, chain = rows[("CP:J_r=0.02", "robust")], rows[("chain:31:J_r=0.02", "robust")]
    assert abs(chain["snap_time"] - cp["snap_time"]) < 0.2
    assert chain["base_error_max"] == pytest.approx(cp["base_error_max"], rel=0.1)
    # the sampled-loop analysis predicts the held exact PFL stable: the ratio lies inside its two bounds
    from rsip.analysis.actuation import discrete_stability_limit, effective_base_inertia
    design = CurvatureModel(Params(J_r=0.02))
    j_model = effective_base_inertia(design)
    j_plant = effective_base_inertia(Chain(Params(J_r=0.02), 31), discrete_time=True)
    lim = discrete_stability_limit(j_model, j_plant, 10.0, math.sqrt(21.0), 0.002)
    assert lim.min_stable_ratio < j_model / j_plant < lim.max_stable_ratio
    # every file of the study is there, and its rows read back
    assert {p.split("/")[-1] for p in res["files"]} >= {"transfer.json", "transfer.csv", "transfer.png"}
    saved = json.loads((out / "transfer.json").read_text())
    assert len(saved["rows"]) == len(rows)
