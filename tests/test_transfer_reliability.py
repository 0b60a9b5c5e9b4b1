"""rsip.transfer under hostile use: figures that always show the rows, rows that say whether the
reference was tracked, files written together, arguments checked before the first run, files
read back strictly."""

from __future__ import annotations

import json
import math
import os
import re

import numpy as np
import pytest

from rsip.control.pfl import linear_error
from rsip.params import Params
from rsip.references import sine_reference, step_reference
from rsip.transfer import ROW_KEYS, TransferStudy, transfer_study

KP, KD = 10.0, math.sqrt(21.0)  # Fig. 5's LQR gains
JR_PLANTS = "CP:J_r=0.01,chain:6:J_r=0.01,chain:11:J_r=0.01"


def _row(plant: str, controller: str = "exact", **values) -> dict:
    """A row with every key of ROW_KEYS (None, or the neutral value of a flag or list)."""
    from rsip.transfer import parse_plant

    spec = parse_plant(plant)
    p = spec.params(Params())
    base = {"plant": str(spec), "controller": controller, "n_links": spec.n_links if spec.is_chain else None,
            "J_r": p.J_r, "rho": p.rho, "dm": p.dm, "failed": False, "snapped": False, "tracked": False,
            "snap_times": [], "known": [], "wall_s": 0.1}
    base.update(values)
    return {k: base.get(k) for k in ROW_KEYS}


def _plotted_values(fig) -> list[float]:
    """The y values [rad] of the data drawn in data coordinates: the points of every line, and
    the level of every horizontal line (the failure and no-value markers are in axes
    coordinates and are not values)."""
    out = []
    for ax in fig.axes:
        for line in ax.get_lines():
            y = np.atleast_1d(np.asarray(line.get_ydata(), dtype=float))
            if line.get_transform() == ax.transData:
                out.extend(float(v) for v in y if np.isfinite(v))
            elif line.get_transform() == ax.get_yaxis_transform() and y.size:  # axhline
                out.append(float(y[0]))
    return out


def _artists_per_axes(fig) -> list[int]:
    """Per axes, the points drawn (lines with data; legend proxies have none)."""
    return [sum(len(np.atleast_1d(line.get_xdata())) for line in ax.get_lines()) for ax in fig.axes]


@pytest.fixture(scope="module")
def jr_study():
    """Every plant with a hub inertia (the README's example, shortened): the step at 1 s."""
    return transfer_study(JR_PLANTS, controllers="exact", reference=step_reference(0.5, 1.0), kp=KP, kd=KD,
                          t_final=2.5)


# --- the figure -----------------------------------------------------------------------------------
def test_figure_shows_the_rows_when_every_plant_has_a_hub_inertia(jr_study, tmp_path):
    import matplotlib.pyplot as plt

    fig = jr_study.plot(tmp_path / "transfer")
    assert (tmp_path / "transfer.png").stat().st_size > 0
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert not any("no rows" in t or "no error values" in t for t in texts)
    assert all(n > 0 for n in _artists_per_axes(fig))
    # every row's value is on the figure: the chains as points over N, CP as a horizontal line
    drawn = _plotted_values(fig)
    for r in jr_study.rows:
        assert r["base_error_max"] > 0
        assert any(math.isclose(v, r["base_error_max"], rel_tol=1e-12) for v in drawn), r["plant"]
    plt.close("all")


@pytest.mark.parametrize("plants, panels", [
    (["CP:J_r=0.01", "chain:6:J_r=0.01", "chain:11:J_r=0.01"], ("n_links",)),
    (["chain:21", "chain:21:J_r=0.01", "chain:21:J_r=0.1"], ("J_r",)),
    (["CP", "chain:6", "chain:11", "chain:11:J_r=0.01"], ("n_links", "J_r")),
    (["CP", "chain:21"], ("plant",)),
    (["CP:J_r=0.01", "SP:rho=0.1"], ("plant",)),
])
def test_panels_come_from_what_varies(plants, panels):
    import matplotlib.pyplot as plt

    rows = [_row(p, base_error_max=0.01 * (i + 1)) for i, p in enumerate(plants)]
    study = TransferStudy(rows=rows)
    assert study.panels() == panels
    fig = study.plot()
    assert len(fig.axes) == len(panels) and all(n > 0 for n in _artists_per_axes(fig))
    drawn = {round(v, 12) for v in _plotted_values(fig)}  # every row is on the figure
    assert {round(r["base_error_max"], 12) for r in rows} <= drawn
    plt.close("all")


@pytest.mark.parametrize("rows", [
    [_row("chain:6", "paper", failed=True, failure_time=1.31, failure_reason="SimulationError: bad")],
    [_row("chain:6", base_error_final=1e-15)],  # ended before the error window: no base_error_max
    [_row("chain:6", base_error_max=0.0, base_error_final=0.0), _row("chain:11", base_error_max=0.0)],
    [_row("CP", "paper", failed=True, failure_time=0.4), _row("chain:6"), _row("chain:11", base_error_max=0.02)],
    [],
])
def test_figure_never_fails_and_marks_every_row(rows, tmp_path):
    """Rows without a positive value (failed, too short, exactly zero) used to make the log axis
    raise at savefig; each is drawn as a marker now."""
    import matplotlib.pyplot as plt

    study = TransferStudy(rows=rows)
    for x in (None, "n_links", "J_r", "plant"):
        fig = study.plot(tmp_path / f"f_{x}.png", x=x)
        assert (tmp_path / f"f_{x}.png").stat().st_size > 0
        if rows:
            assert all(n > 0 for n in _artists_per_axes(fig)) or any(ax.texts for ax in fig.axes)
        plt.close(fig)
    fig = study.plot(x="plant")  # a point, a cross or an open marker for every row
    assert _artists_per_axes(fig) == [len(rows)]
    plt.close("all")


def test_cli_figure_of_a_run_shorter_than_the_window_keeps_the_data(tmp_path, capsys):
    from rsip.cli import main

    out = tmp_path / "o"
    assert main(["transfer", "--plants", "chain:6", "--controller", "exact", "--t-final", "1", "--out", str(out),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["rows"][0]["base_error_max"] is None  # fig5_step's window starts at 16 s
    assert {p.name for p in out.iterdir()} == {"transfer.json", "transfer.csv", "transfer_trajectories.npz",
                                               "transfer.png", "transfer.pdf"}


def test_cli_failing_figure_does_not_cost_the_data(tmp_path, capsys, monkeypatch):
    from rsip.cli import main

    def broken(self, *a, **k):
        raise RuntimeError("no display")

    out = tmp_path / "o"
    out.mkdir()
    (out / "transfer.png").write_bytes(b"an older figure")
    monkeypatch.setattr(TransferStudy, "plot", broken)
    assert main(["transfer", "--plants", "CP", "--controller", "exact", "--t-final", "1", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "the figure failed (RuntimeError: no display)" in err and "transfer.json" in err
    assert {p.name for p in out.iterdir()} == {"transfer.json", "transfer.csv", "transfer_trajectories.npz"}
    assert TransferStudy.load(out).rows[0]["plant"] == "CP"


# --- a failed run leaves the folder as it was ----------------------------------------------------
def _snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir()}


@pytest.mark.parametrize("where, error, rc", [
    ("to_csv", OSError("disk full"), 2),
    ("plot", KeyboardInterrupt(), 130),
])
def test_cli_failed_run_leaves_the_folder_as_it_was(where, error, rc, tmp_path, monkeypatch):
    from rsip.cli import main

    out = tmp_path / "o"
    out.mkdir()
    for name in ("transfer.json", "transfer.csv", "transfer_trajectories.npz", "transfer.png", "transfer.pdf",
                 "notes.txt"):
        (out / name).write_bytes(f"previous {name}".encode())
    before = _snapshot(out)

    def fail(self, *a, **k):
        raise error

    monkeypatch.setattr(TransferStudy, where, fail)
    assert main(["transfer", "--plants", "CP", "--controller", "exact", "--t-final", "1", "--out", str(out)]) == rc
    assert _snapshot(out) == before  # nothing replaced, nothing removed, no staging folder left


def test_save_replaces_the_set_together(tmp_path):
    """A study without trajectories saved over one with them: the old trajectory file goes (it
    would no longer match the rows); other files stay."""
    folder = tmp_path / "s"
    with_traj = TransferStudy(rows=[_row("CP", base_error_max=0.1)],
                              trajectories=[{k: np.arange(3.0) for k in ("t", "theta_r", "theta_rd", "theta_0",
                                                                         "tau")}])
    with_traj.save(folder)
    (folder / "mine.txt").write_text("keep")
    assert (folder / "transfer_trajectories.npz").exists()
    paths = TransferStudy(rows=[_row("SP", base_error_max=0.2)], trajectories=[None]).save(folder)
    assert sorted(p.name for p in paths) == ["transfer.csv", "transfer.json"]
    assert sorted(p.name for p in folder.iterdir()) == ["mine.txt", "transfer.csv", "transfer.json"]
    assert TransferStudy.load(folder).rows[0]["plant"] == "SP"


def test_staged_outputs_puts_the_old_files_back_on_failure(tmp_path):
    from rsip.transfer import staged_outputs

    (tmp_path / "a.txt").write_text("old a")
    with pytest.raises(RuntimeError), staged_outputs(tmp_path, ("a.txt", "b.txt")) as stage:
        (stage / "a.txt").write_text("new a")
        (stage / "b.txt").write_text("new b")
        raise RuntimeError("stop")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"] and (tmp_path / "a.txt").read_text() == "old a"
    with staged_outputs(tmp_path, ("a.txt", "b.txt")) as stage:
        (stage / "b.txt").write_text("new b")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.txt"]
    # the staging folder of a writer killed outright is removed by the next one
    dead = tmp_path / f".transfer-staging.{2**22 + 12345}.abcd1234"
    dead.mkdir()
    (dead / "x").write_text("left behind")
    if not os.path.exists(f"/proc/{2**22 + 12345}"):
        with staged_outputs(tmp_path, ("b.txt",)):
            pass
        assert not dead.exists()


# --- everything is checked before the first run ---------------------------------------------------
@pytest.mark.parametrize("plants, kw, names", [
    ("CP,CP:n=3", {}, ["'CP:n=3'", "n = 3", "design model's n = 2"]),
    ("CP,chain:21:n=3", {}, ["'chain:21:n=3'", "n = 3"]),
    ("CP,chain:21", {"control_period": 0.0005}, ["'chain:21'", "control_period = 0.0005", "timestep 0.001"]),
    ("CP,chain:2", {}, ["'chain:2'"]),
    ("CP,chain:3000", {}, ["'chain:3000'", "n_links = 3000"]),
    ("CP,CP:J_r=0", {}, ["'CP'", "'CP:J_r=0'", "same plant"]),
    ("CP,chain,chain:21", {}, ["'chain'", "'chain:21'", "same plant"]),
])
def test_every_plant_is_checked_before_the_first_run(plants, kw, names):
    lines = []
    with pytest.raises(ValueError) as exc:
        transfer_study(plants, controllers=["exact", "paper"], reference=step_reference(0.5, 1.0), kp=KP, kd=KD,
                       t_final=1.0, progress=lambda done, total, what: lines.append(what), **kw)
    assert lines == []  # no row ran
    for n in names:
        assert n in str(exc.value)


def test_a_controller_sampled_at_another_period_is_refused_before_running():
    from rsip.control import robust_controller

    def at_1ms(plant):
        return robust_controller(plant, reference=step_reference(0.5, 1.0), kp=KP, kd=KD, control_period=1e-3)

    lines = []
    with pytest.raises(ValueError, match=r"plant 'CP', controller 'at_1ms': the controller is sampled every 0.001 s, "
                                         r"the study's control_period is 0.002 s"):
        transfer_study("CP", controllers={"exact": "exact", "at_1ms": at_1ms}, reference=step_reference(0.5, 1.0),
                       kp=KP, kd=KD, t_final=1.0, control_period=2e-3,
                       progress=lambda done, total, what: lines.append(what))
    assert lines == []


def test_robust_is_built_for_the_study_control_period():
    from rsip.models.cp import CurvatureModel
    from rsip.transfer import CONTROLLERS, Design

    cp = CurvatureModel(Params())
    design = Design(model=cp, reference=step_reference(0.5, 1.0), kp=KP, kd=KD, control_period=0.02)
    ctrl = CONTROLLERS["robust"].build(cp, design)
    assert ctrl.control_period == 0.02
    assert ctrl.bandwidth <= 0.5 / 0.02  # its design bound at that period
    assert CONTROLLERS["robust"].build(cp, Design(model=cp, reference=step_reference(), kp=KP, kd=KD)
                                       ).control_period == 1e-3  # its own default without a study period


@pytest.mark.parametrize("plant, period", [("CP", 0.005), ("chain:21", 0.01)])
def test_robust_at_a_longer_hold_tracks(plant, period):
    """Built for 1 ms (bandwidth 100 rad/s) and held longer, the robust controller broke its own
    bound ``bandwidth <= 0.5 / control_period``: 1.7 rad of error on CP at 5 ms, divergence at
    0.95 s on the chain at 10 ms. Built for the study's period it tracks the step."""
    study = transfer_study(plant, controllers="robust", reference=step_reference(0.5, 1.0), kp=KP, kd=KD,
                           t_final=4.0, control_period=period)
    r = study.rows[0]
    assert not r["failed"] and r["tracked"], (r["base_error_final"], r["failure_reason"])
    assert r["base_error_max"] < 0.05


@pytest.mark.parametrize("argv, names", [
    (["--plants", "CP,chain:21", "--controller", "exact", "--control-period", "0.0005"],
     ["'chain:21'", "control_period"]),
    (["--plants", "CP,chain:3000", "--controller", "exact"], ["'chain:3000'"]),
    (["--plants", "chain,chain:21", "--controller", "exact"], ["'chain'", "'chain:21'", "same plant"]),
    (["--plants", "CP", "--controller", ""], ["--controller: empty name"]),
    (["--plants", "CP", "--controller", "exact,"], ["--controller: empty name"]),
])
def test_cli_refuses_before_running(argv, names, tmp_path, capsys):
    from rsip.cli import main

    out = tmp_path / "o"
    assert main(["transfer", *argv, "--t-final", "0.5", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rsip transfer: error: "), err  # no progress line: nothing ran
    for n in names:
        assert n in err[0]
    assert not out.exists()


@pytest.mark.parametrize("call, names", [
    (lambda: transfer_study(None), ["plants", "got None"]),
    (lambda: transfer_study(3), ["plants", "got 3"]),
    (lambda: transfer_study("CP", known=None), ["known", "got None", "give ()"]),
    (lambda: transfer_study("CP", known="J_r"), ["known", "the string 'J_r'"]),
    (lambda: transfer_study("CP", known=("J_r", 3)), ["known", "3"]),
    (lambda: transfer_study("CP", tracking_tol=-1.0), ["tracking_tol"]),
])
def test_bad_arguments_name_the_argument(call, names):
    with pytest.raises(ValueError) as exc:
        call()
    for n in names:
        assert n in str(exc.value)


@pytest.mark.parametrize("value", ["abc", None, True, [1.0]])
def test_robust_controller_torque_limit_is_named(value):
    from rsip.control import robust_controller
    from rsip.models.cp import CurvatureModel

    cp = CurvatureModel(Params())
    if value is None:  # None is the documented default (the model's tau_max)
        assert robust_controller(cp, reference=step_reference(), kp=KP, kd=KD, torque_limit=None).torque_limit \
            == math.inf
        return
    with pytest.raises(ValueError, match="torque_limit must be a number > 0"):
        robust_controller(cp, reference=step_reference(), kp=KP, kd=KD, torque_limit=value)


# --- the rows -------------------------------------------------------------------------------------
def test_rows_say_whether_the_reference_was_tracked():
    """A run that ends far from the reference without diverging is not tracked: a PFL that holds
    the base at 0 while the reference steps to 0.5 rad ends 0.5 rad off; the exact PFL tracks it."""
    from rsip.control import CollocatedPFL
    from rsip.references import constant_reference

    def hold_zero(plant):
        return CollocatedPFL(plant, reference=constant_reference(0.0), kp=KP, kd=KD)

    ref = step_reference(0.5, 1.0)
    study = transfer_study("CP", controllers={"exact": "exact", "hold_zero": hold_zero}, reference=ref, kp=KP,
                           kd=KD, t_final=3.0)
    exact, idle = study.row("CP", "exact"), study.row("CP", "hold_zero")
    assert not idle["failed"] and not idle["tracked"]
    assert idle["base_error_final"] == pytest.approx(0.5, abs=1e-6)
    assert exact["tracked"] and exact["base_error_final"] < 1e-2
    loose = transfer_study("CP", controllers={"hold_zero": hold_zero}, reference=ref, kp=KP, kd=KD, t_final=3.0,
                           tracking_tol=0.6)
    assert loose.rows[0]["tracked"] and loose.meta["tracking_tol"] == 0.6


def test_base_error_rms_against_the_closed_form():
    """The exact PFL on CP makes e = theta_rd - theta_r obey e'' + kd e' + kp e = 0 from the jump:
    the RMS over the window's samples is that solution's."""
    t_step, jump = 1.0, 0.5
    study = transfer_study("CP", controllers="exact", reference=step_reference(jump, t_step), kp=KP, kd=KD,
                           t_final=3.5)
    row, t = study.rows[0], study.trajectories[0]["t"]
    after = t[t >= t_step + 1.0 - 1e-9]
    e = linear_error(after - t_step, jump, 0.0, KP, KD)
    assert row["error_window_start"] == 2.0
    assert row["base_error_rms"] == pytest.approx(math.sqrt(np.mean(e**2)), rel=1e-4)
    assert row["base_error_rms"] < row["base_error_max"]


def test_rows_hold_every_snap_time():
    """A sine of 2 rad at 0.1 Hz snaps CP twice in 10 s: the row holds both, in order, and each lies
    between samples where theta_0 has opposite signs."""
    study = transfer_study("CP", controllers="exact", reference=sine_reference(amplitude=2.0, frequency=0.1),
                           kp=KP, kd=KD, t_final=10.0)
    row, tr = study.rows[0], study.trajectories[0]
    times = row["snap_times"]
    assert len(times) == 2 and times == sorted(times) and row["snap_time"] == times[0] and row["snapped"]
    for ts in times:
        i = int(np.searchsorted(tr["t"], ts))
        assert np.sign(tr["theta_0"][i - 1]) != np.sign(tr["theta_0"][i])


def test_table_has_units_the_window_and_what_the_designer_knew(jr_study):
    text = jr_study.table()
    head = next(line for line in text.splitlines() if line.startswith("plant"))
    for col in ("known", "err max [rad]", "err rms [rad]", "err final [rad]", "tracked", "snap [s]",
                "peak |tau| [N m]"):
        assert col in head
    assert "base error window: t >= 2 s to the end of each run" in text
    assert "known: the plant fields the designer knew (J_r, tau_max)" in text
    assert "tracked: did not fail and the final error is <= 0.01 rad" in text
    for r in jr_study.rows:
        assert r["known"] == ["J_r"]  # each plant sets J_r, which the designer knew
        line = next(x for x in text.splitlines() if x.startswith(r["plant"] + " "))
        assert re.search(r"\sJ_r\s", line) and (" yes " in line) == r["tracked"]


# --- files ----------------------------------------------------------------------------------------
def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_json_is_strict_and_reads_infinity_back(jr_study, tmp_path):
    jr_study.save(tmp_path)
    data = _strict((tmp_path / "transfer.json").read_text())
    assert data["meta"]["design_params"]["tau_max"] == "inf"
    back = TransferStudy.load(tmp_path)
    assert back.meta["design_params"]["tau_max"] == math.inf
    assert Params(**back.meta["design_params"]) == Params()
    assert back.rows == jr_study.rows


def _valid_folder(folder):
    rows = [_row("CP", base_error_max=0.1), _row("chain:6", base_error_max=0.2)]
    tr = [{k: np.linspace(0.0, 1.0, 5) for k in ("t", "theta_r", "theta_rd", "theta_0", "tau")}, None]
    TransferStudy(rows=rows, meta={"kp": KP}, trajectories=tr).save(folder)
    return folder


def _edit_json(folder, change):
    data = json.loads((folder / "transfer.json").read_text())
    change(data)
    (folder / "transfer.json").write_text(json.dumps(data))


def _write_npz(folder, arrays, meta=None):
    import io as _io

    buf = _io.BytesIO()
    np.savez(buf, **arrays, meta_json=np.array(json.dumps(meta or {"n_rows": 2})))
    (folder / "transfer_trajectories.npz").write_bytes(buf.getvalue())


@pytest.mark.parametrize("corrupt, file", [
    (lambda f: (f / "transfer.json").write_text("[1, 2]"), "transfer.json"),
    (lambda f: _edit_json(f, lambda d: d.update(rows=[1])), "transfer.json"),
    (lambda f: _edit_json(f, lambda d: d.update(meta=[])), "transfer.json"),
    (lambda f: _edit_json(f, lambda d: d["rows"][0].update(failed="yes")), "transfer.json"),
    (lambda f: _edit_json(f, lambda d: d["rows"][1].update(plant="chian:6")), "transfer.json"),
    (lambda f: _edit_json(f, lambda d: d["rows"][0].update(base_error_max=[0.1])), "transfer.json"),
    (lambda f: (f / "transfer_trajectories.npz").write_bytes(b"not a zip file"), "transfer_trajectories.npz"),
    (lambda f: (f / "transfer_trajectories.npz").write_bytes((f / "transfer_trajectories.npz").read_bytes()[:200]),
     "transfer_trajectories.npz"),
    (lambda f: _write_npz(f, {"-1/t": np.zeros(3)}), "transfer_trajectories.npz"),
    (lambda f: _write_npz(f, {"5/t": np.zeros(3)}), "transfer_trajectories.npz"),
    (lambda f: _write_npz(f, {"t": np.zeros(3)}), "transfer_trajectories.npz"),
    (lambda f: _write_npz(f, {"x/t": np.zeros(3)}), "transfer_trajectories.npz"),
    (lambda f: _write_npz(f, {"0/t": np.zeros(3), "0/tau": np.zeros(4)}), "transfer_trajectories.npz"),
    (lambda f: _write_npz(f, {"0/t": np.zeros((3, 2))}), "transfer_trajectories.npz"),
    (lambda f: _write_npz(f, {"0/t": np.zeros(3)}, meta={"n_rows": 7}), "transfer_trajectories.npz"),
])
def test_load_refuses_a_corrupt_or_foreign_folder_naming_the_file(corrupt, file, tmp_path):
    folder = _valid_folder(tmp_path / "s")
    assert len(TransferStudy.load(folder).trajectories[0]["t"]) == 5  # the valid folder reads
    corrupt(folder)
    with pytest.raises(ValueError) as exc:
        TransferStudy.load(folder)
    assert file in str(exc.value)
