"""rsip.transfer: plant specs, the error window, failed rows, files, the command line."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rsip.control.pfl import linear_error
from rsip.errors import NumericalError
from rsip.params import Params
from rsip.references import step_reference
from rsip.transfer import (
    ROW_KEYS,
    PlantSpec,
    TransferStudy,
    error_window_start,
    parse_plant,
    parse_plants,
    transfer_study,
)
from rsip.transfer.controllers import resolve_controllers

KP, KD = 10.0, math.sqrt(21.0)  # Fig. 5's LQR gains


# --- plant specs ----------------------------------------------------------------------------------
@pytest.mark.parametrize("text, kind, n, overrides, canonical", [
    ("CP", "CP", None, (), "CP"),
    ("sp", "SP", None, (), "SP"),
    (" chain:21 ", "chain", 21, (), "chain:21"),
    ("chain:41:J_r=0.01", "chain", 41, (("J_r", 0.01),), "chain:41:J_r=0.01"),
    ("chain:81:rho=0.1:J_r=1e-3", "chain", 81, (("J_r", 0.001), ("rho", 0.1)), "chain:81:J_r=0.001:rho=0.1"),
    ("CP:dm=0.3", "CP", None, (("dm", 0.3),), "CP:dm=0.3"),
    ("chain:J_r=0.1", "chain", None, (("J_r", 0.1),), "chain:J_r=0.1"),
])
def test_parse_plant(text, kind, n, overrides, canonical):
    s = parse_plant(text)
    assert (s.kind, s.n_links, s.overrides) == (kind, n, overrides)
    assert str(s) == canonical
    assert parse_plant(str(s)) == s  # the canonical text reads back to the same spec
    p = s.params(Params())
    for k, v in overrides:
        assert getattr(p, k) == v


@pytest.mark.parametrize("text, names", [
    ("chian:21", ["'chian'", "CP, SP, chain"]),
    ("chain:x", ["'chain:x'", "integer >= 2"]),
    ("chain:1", ["integer >= 2", "got 1"]),
    ("CP:21", ["'21'", "only 'chain:N'"]),
    ("chain:21:Jr=0.1", ["'Jr'", "J_r"]),
    ("chain:21:J_r=abc", ["J_r must be a number", "'abc'"]),
    ("chain:21:J_r=-1", ["chain:21:J_r=-1", "Params.J_r"]),
    ("chain:21:J_r=0.1:J_r=0.2", ["given twice"]),
    ("chain:J_r=0.1:21", ["right after 'chain'"]),
    ("chain::21", ["empty part"]),
    ("", ["empty plant spec"]),
    ("CP:rho=nan", ["rho must be finite"]),
])
def test_parse_plant_errors_name_the_problem(text, names):
    with pytest.raises(ValueError) as exc:
        parse_plant(text)
    for n in names:
        assert n in str(exc.value)


def test_parse_plants_list_and_string():
    assert [str(s) for s in parse_plants("CP, chain:21,chain:41:J_r=0.01")] == ["CP", "chain:21", "chain:41:J_r=0.01"]
    assert parse_plants([PlantSpec("CP"), "SP"])[1].kind == "SP"
    with pytest.raises(ValueError, match="'chain:21' given more than once"):
        parse_plants("chain:21,chain:21")
    with pytest.raises(ValueError, match="at least one"):
        parse_plants([])


def test_controller_names_and_labels():
    assert [lab for lab, _ in resolve_controllers(["exact", "paper"])] == ["exact", "paper"]

    def mine(plant):
        return None

    assert resolve_controllers(mine)[0][0] == "mine"
    assert resolve_controllers({"a": "paper", "b": mine})[1][0] == "b"
    with pytest.raises(ValueError, match="unknown controller 'exakt'; valid: exact, paper"):
        resolve_controllers("exakt")
    with pytest.raises(ValueError, match="more than once"):
        resolve_controllers(["paper", "paper"])
    with pytest.raises(ValueError, match="must be a name"):
        resolve_controllers([3])


# --- the error window -----------------------------------------------------------------------------
def test_error_window_start():
    assert error_window_start(step_reference(1.0, 15.0)) == 16.0
    assert error_window_start(step_reference(1.0, 15.0, smooth=2.0)) == 17.0  # after the blend ends
    from rsip.references import arctan_reference

    assert error_window_start(arctan_reference(), t0=0.0) == 1.0  # smooth: after the first second


def test_base_error_max_ignores_the_jump_exact_pfl_on_cp():
    """The exact PFL on CP makes e = theta_rd - theta_r obey e'' + kd e' + kp e = 0 from the jump
    (e = jump, e' = 0, at rest before it); base_error_max is that solution's largest |e| from 1 s
    after the jump, on the same samples, not the jump itself."""
    t_step, jump, t_final = 1.0, 0.5, 3.5
    study = transfer_study(["CP"], controllers="exact", reference=step_reference(jump, t_step), kp=KP, kd=KD,
                           t_final=t_final)
    row = study.rows[0]
    assert not row["failed"]
    t = study.trajectories[0]["t"]
    after = t[t >= t_step + 1.0 - 1e-9]
    e = linear_error(after - t_step, jump, 0.0, KP, KD)
    assert row["base_error_max"] == pytest.approx(np.max(np.abs(e)), rel=1e-4, abs=1e-7)
    assert row["base_error_final"] == pytest.approx(abs(e[-1]), rel=1e-4, abs=1e-7)
    assert row["base_error_max"] < 0.2 * jump  # the jump itself (0.5 rad) does not count


# --- failed rows ----------------------------------------------------------------------------------
def test_paper_controller_on_chain_6_is_a_failed_row():
    """CP's collocated PFL diverges on the 6-link chain (no base inertia of its own); the study reports it
    as a failed row (with its time) and runs the other pair."""
    study = transfer_study(["chain:6"], controllers=["paper", "exact"], t_final=2.0)
    paper, exact = study.row("chain:6", "paper"), study.row("chain:6", "exact")
    assert paper["failed"] is True
    assert 1.2 < paper["failure_time"] < 1.4
    assert "bad accelerations" in paper["failure_reason"]
    assert exact["failed"] is False and exact["failure_time"] is None and exact["failure_reason"] is None
    assert exact["base_error_final"] < 1e-9  # at rest on its equilibrium before the step (t = 15 s)
    assert paper["n_links"] == exact["n_links"] == 6


def test_a_controller_that_goes_non_finite_is_a_failed_row():
    def unstable(plant):
        def u(t, q, qd):
            if t > 0.4:
                raise NumericalError("gain blew up", where="test controller")
            return 0.0
        return u

    study = transfer_study(["CP"], controllers={"unstable": unstable, "exact": "exact"},
                           reference=step_reference(0.5, 1.0), kp=KP, kd=KD, t_final=0.8)
    bad = study.row("CP", "unstable")
    assert bad["failed"] and bad["failure_time"] == pytest.approx(0.4, abs=0.05)
    assert "gain blew up" in bad["failure_reason"]
    assert not study.row("CP", "exact")["failed"]


# --- rows, files, figures -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_study():
    return transfer_study(["CP", "chain:6"], controllers=["exact", "paper"], reference=step_reference(0.5, 1.0),
                          kp=KP, kd=KD, t_final=2.5)


def test_rows_have_all_keys(small_study):
    assert len(small_study.rows) == 4
    for r in small_study.rows:
        assert tuple(r) == ROW_KEYS
        assert r["place_error"] is None  # no plan
        assert isinstance(r["failed"], bool) and isinstance(r["snapped"], bool)
        assert r["final_branch"] in (-1, 0, 1)
    assert small_study.row("CP", "exact")["n_links"] is None
    assert small_study.row("chain:6", "exact")["n_links"] == 6


def test_save_load_round_trip(small_study, tmp_path):
    paths = small_study.save(tmp_path / "st")
    assert {p.name for p in paths} == {"transfer.json", "transfer.csv", "transfer_trajectories.npz"}
    back = TransferStudy.load(tmp_path / "st")
    assert back.rows == small_study.rows
    assert back.meta["kp"] == KP and back.meta["plants"] == ["CP", "chain:6"]
    for a, b in zip(small_study.trajectories, back.trajectories):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    lines = (tmp_path / "st" / "transfer.csv").read_text().splitlines()
    assert lines[0].split(",") == list(ROW_KEYS) and len(lines) == 1 + len(small_study.rows)
    with pytest.raises(ValueError, match="cannot read transfer study"):
        TransferStudy.load(tmp_path / "nowhere")


def test_plot(small_study, tmp_path):
    import matplotlib.pyplot as plt

    fig = small_study.plot(tmp_path / "fig")
    assert len(fig.axes) == 1  # one chain N and one J_r: the panels come from what varies (per plant here)
    assert (tmp_path / "fig.png").stat().st_size > 0 and (tmp_path / "fig.pdf").exists()
    # the figure holds the data: each row's base error is a point of one of its controller's lines
    lines = [ln for a in fig.axes for ln in a.get_lines()]
    valued = [r for r in small_study.rows if not r["failed"] and r["base_error_max"] is not None]
    assert valued
    for r in valued:
        assert any(str(ln.get_label()).startswith(r["controller"])
                   and r["base_error_max"] in np.asarray(ln.get_ydata(), dtype=float).tolist() for ln in lines), r
    fig2, ax = plt.subplots()
    assert small_study.plot(ax=ax, x="J_r") is fig2
    assert small_study.plot(ax) is fig2  # "path or ax"
    with pytest.raises(ValueError, match="x must be"):
        small_study.plot(x="rho")
    plt.close("all")


def test_bad_arguments_raise_before_running():
    with pytest.raises(ValueError, match="either reference or plan"):
        transfer_study(["CP"], reference=step_reference(), plan="model")
    with pytest.raises(ValueError, match="both kp and kd"):
        transfer_study(["CP"], kp=1.0)
    with pytest.raises(ValueError, match="known"):
        transfer_study(["CP"], known=("Jr",))
    with pytest.raises(ValueError, match="either controller"):
        transfer_study(["CP"], controller="paper", controllers=["exact"])
    with pytest.raises(ValueError, match="unknown controller 'best'"):
        transfer_study(["CP"], controller="best")


# --- command line ---------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, names", [
    (["--plants", "CP,chain:x"], ["'chain:x'"]),
    (["--plants", "pendulum"], ["'pendulum'", "CP, SP, chain"]),
    (["--controller", "exact,best"], ["'best'", "exact, paper"]),
    (["no_such_scenario"], ["'no_such_scenario' not found"]),
    (["--plan", "calibrated"], ["need a pick_place scenario"]),
])
def test_cli_errors_are_one_line_exit_2(argv, names, tmp_path, capsys):
    from rsip.cli import main

    out = tmp_path / "o"
    assert main(["transfer", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rsip transfer: error: ")
    for n in names:
        assert n in err[0]
    assert not out.exists()


def test_cli_transfer_runs(tmp_path, capsys):
    from rsip.cli import main

    out = tmp_path / "o"
    assert main(["transfer", "--plants", "CP", "--controller", "exact", "--t-final", "1.5", "--out", str(out),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert [(r["plant"], r["controller"], r["failed"]) for r in res["rows"]] == [("CP", "exact", False)]
    assert {p.name for p in out.iterdir()} >= {"transfer.json", "transfer.csv", "transfer.png"}
    with pytest.raises(SystemExit) as exc:
        main(["transfer", "--help"])
    assert exc.value.code == 0


# --- the report section and the reproduce stage ---------------------------------------------------
def _summary(rows, diagnosis=None):
    return {"transfer": {"rows": rows, "reference": {"kind": "step", "amplitude": math.pi / 2, "t_step": 1.0},
                         "t_final": 2.5, "kp": KP, "kd": KD, "control_period": None,
                         "diagnosis": diagnosis or {"available": []}}}


def test_report_section_lists_every_row_and_failures(small_study):
    from rsip.report import report_html, report_md, transfer_section_html, transfer_section_md

    rows = [dict(r) for r in small_study.rows]
    rows[3].update(failed=True, failure_time=1.31, failure_reason="SimulationError: MuJoCo <bad> accelerations")
    md = "\n".join(transfer_section_md(_summary(rows)))
    assert "## Transfer: every controller on every plant" in md
    assert sum(line.startswith("| chain:6 |") or line.startswith("| CP |") for line in md.splitlines()) == 4
    assert "diverged at 1.31 s: SimulationError: MuJoCo <bad> accelerations" in md
    assert "not in this version" in md  # no diagnosis computed: said so, not left out silently
    html_text = transfer_section_html(_summary(rows))
    assert "&lt;bad&gt;" in html_text and "<bad>" not in html_text
    assert transfer_section_md({}) == [] and transfer_section_html({}) == ""  # the stage did not run
    full = report_md(summary=_summary(rows), quick=True, failures={}, figures=[], videos=[])
    assert full.index("Transfer: every controller") < full.index("## Figures")
    assert "Transfer" in report_html(summary=_summary(rows), quick=True, failures={}, figures=[], videos=[],
                                     out=".")


def test_report_diagnosis_tables():
    from rsip.report import transfer_tables

    dg = {"available": ["effective_base_inertia", "discrete_stability_limit"], "q": [0.0, -6.19, 6.87],
          "period": 1e-3, "effective_base_inertia": {"0": {"CP": 1.4e-3, "SP": 1.4e-3, "chain:21": 6e-8}},
          "discrete_stability_limit": [{"plant": "chain:21", "J_r": 0.0, "kp": 10.0, "stable": False,
                                        "max_period": 2e-5}]}
    tables = {t[0]: t for t in transfer_tables(_summary([], dg))}
    eff = next(t for k, t in tables.items() if "effective base inertia" in k)
    assert eff[1] == ["J_r [kg m²]", "CP", "SP", "chain:21"] and eff[2] == [["0", "0.0014", "0.0014", "6.00e-8"]]
    lim = next(t for k, t in tables.items() if "stability" in k)
    assert lim[1] == ["plant", "J_r", "stable", "max_period"]  # kp: the same in every record, not shown
    assert lim[2] == [["chain:21", "0", "no", "2.00e-5"]]
    assert not any("static" in k for k in tables)  # not computed: no table


def test_reproduce_transfer_stage(tmp_path, monkeypatch):
    import rsip.reproduce as rep

    monkeypatch.setattr(rep, "_transfer_runs", lambda quick: {
        "t_step": 1.0, "t_final": 2.5, "plants_n": ["CP", "chain:6"], "plants_jr": ["chain:6:J_r=0.01"],
        "n_links": [6], "j_r": [0.0, 0.01], "jr_links": 6, "control_period": None, "diagnosis_period": 1e-3})
    summary = rep.reproduce(out=tmp_path, quick=True, only=["transfer"])
    tr = summary["transfer"]
    n_ctrl = len(tr["controllers"])
    assert len(tr["rows"]) == 3 * n_ctrl and summary["stages"] == {"transfer": "done"}
    for name in ("transfer.csv", "transfer.json", "transfer_error_vs_N.png", "transfer_error_vs_J_r.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert TransferStudy.load(tmp_path).rows == tr["rows"]
    assert "Transfer: every controller on every plant" in (tmp_path / "report.md").read_text()
    dg = tr["diagnosis"]
    assert set(dg["available"]) == {"effective_base_inertia", "static_torque_error", "discrete_stability_limit"}
    eff = dg["effective_base_inertia"]
    # the hub inertia adds to the base's Schur complement of every plant
    assert eff["0.01"]["CP"] == pytest.approx(eff["0"]["CP"] + 0.01, rel=1e-9)
    assert eff["0.01"]["chain:6"] == pytest.approx(eff["0"]["chain:6"] + 0.01, rel=1e-6)
    assert [(r["plant"], r["J_r"]) for r in dg["discrete_stability_limit"]] == [("chain:6", 0.0), ("chain:6", 0.01)]
    assert all(r["stable"] for r in dg["static_torque_error"])


def test_plan_rows_place_error_and_snaps_after_the_grasp():
    """A plan (anything with reference, payload, x0, t_final, place_point, t_act; here a stand-in,
    so that the test runs in a second) gives place_error = |tip(t_final) - place point|, checked
    against a direct run, and counts only the snaps after t_act; a plan factory is called once
    per plant with that plant."""
    from types import SimpleNamespace

    from rsip.control import CollocatedPFL
    from rsip.models.cp import CurvatureModel
    from rsip.planning.pick_place import equilibrium_state
    from rsip.sim import simulate

    cp = CurvatureModel(Params())
    ref = step_reference(math.pi / 2, 1.0)  # snaps at ~3.2 s (2.2 s after the step, as Fig. 5)
    x0 = equilibrium_state(cp, 0.0, branch=-1)
    place = np.array([0.1, -0.9])

    def plan_for(t_act):
        return SimpleNamespace(reference=ref, payload=0.0, x0=x0, t_final=4.0, place_point=place, t_act=t_act)

    seen = []

    def factory(plant):
        seen.append(plant)
        return plan_for(0.0)

    study = transfer_study(["CP"], controllers="exact", plan=factory, kp=KP, kd=KD)
    row = study.rows[0]
    assert len(seen) == 1 and seen[0].params == Params()
    assert row["plan"] == "factory" and study.row("CP", "exact", "factory") is row
    direct = simulate(cp, t_final=4.0, x0=x0, controller=CollocatedPFL(cp, reference=ref, kp=KP, kd=KD))
    assert row["place_error"] == pytest.approx(np.linalg.norm(direct.tip[-1] - place), abs=1e-6)
    assert row["snapped"] and 2.5 < row["snap_time"] < 4.0
    two = transfer_study(["CP"], controllers="exact", plan={"early": plan_for(0.0), "late": plan_for(3.9)},
                         kp=KP, kd=KD)
    late = two.row("CP", "exact", "late")
    assert not late["snapped"] and late["snap_time"] is None  # the snap came before the grasp
    assert two.row("CP", "exact", "early")["snap_time"] == row["snap_time"]
    with pytest.raises(KeyError, match="2 rows"):
        two.row("CP", "exact")  # which plan?


def test_plan_names_are_checked_before_running():
    with pytest.raises(ValueError, match="unknown plan 'calibrate'; valid: model, calibrated"):
        transfer_study(["CP"], scenario="pick_place", plan="calibrate")
    with pytest.raises(ValueError, match="need a pick_place scenario"):
        transfer_study(["CP"], scenario="fig5_step", plan="model")
    with pytest.raises(ValueError, match="must be a PickPlacePlan"):
        transfer_study(["CP"], plan=3)


def test_a_trajectory_that_goes_non_finite_is_failed_at_that_sample():
    """A plant driver that returns non-finite samples instead of raising: the row fails at the
    first non-finite sample and its numbers come from the finite part before it."""
    from rsip.sim import Trajectory
    from rsip.transfer.study import _run_one

    nt = 301
    t = np.linspace(0.0, 3.0, nt)
    q = np.zeros((nt, 3))
    q[:, 0] = 0.5 * (t >= 1.0) * np.exp(-(t - 1.0))  # theta_r follows the step with an error decaying
    q[:, 0] = 0.5 * (t >= 1.0) - q[:, 0]
    q[250:, :] = np.nan  # from t = 2.5 s

    class Driver:
        nq = 3

        def simulate_native(self, *, t_final, x0, controller, payload, dt_out, progress):
            z = np.zeros(nt)
            return Trajectory(t=t, q=q, qd=np.zeros_like(q), tau=np.ones((nt, 1)), tip=np.zeros((nt, 2)), dm=z,
                              kinetic=z, potential=z, work_in=z, dissipated=z)

    arrays, res = _run_one(Driver(), None, step_reference(0.5, 1.0), None, 3.0, None, 0.01, {}, None, None)
    assert res["failed"] and res["failure_time"] == pytest.approx(2.5) and res["failure_reason"] == "non-finite state"
    assert len(arrays["t"]) == 250 and np.all(np.isfinite(arrays["theta_r"]))
    assert res["base_error_max"] == pytest.approx(0.5 * math.exp(-1.0), rel=1e-12)  # at t = 2 s
    assert res["base_error_final"] == pytest.approx(0.5 * math.exp(-(t[249] - 1.0)), rel=1e-12)
