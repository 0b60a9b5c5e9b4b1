"""rsip.transfer.monte_carlo: the draws (the sweep engine's distributions), the rows (transfer rows
of the drawn plants), reproducibility, files and resumption, the statistics and figures, the same
samples on the sweep engine (processes and Dask), the command line and the report."""

from __future__ import annotations

import json
import logging
import math
import zlib

import numpy as np
import pytest
from short_scenarios import STEP_TOML

from rsip.params import Params
from rsip.sweep import parse_spec, run_sweep
from rsip.sweep.spec import DISTRIBUTIONS, draw_sample, parse_distribution, parse_uncertainty, sample_seeds
from rsip.transfer import ROW_KEYS, MonteCarloStudy, PlantSpec, monte_carlo, transfer_study

UNCERTAINTY = {"J_r": ("uniform", 0.005, 0.02), "k": "+-10%"}
SEED = 11


def _same(a: dict, b: dict, skip=("wall_s",)) -> bool:
    """The rows hold the same values (nan equal to nan), the ``skip`` keys aside."""
    def eq(x, y):
        return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))

    keys = (set(a) | set(b)) - set(skip)
    return all(eq(a.get(k), b.get(k)) for k in keys)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    p = tmp_path_factory.mktemp("scn") / "quick_step.toml"
    p.write_text(STEP_TOML)
    return str(p)


@pytest.fixture(scope="module")
def study3(scenario, tmp_path_factory):
    out = tmp_path_factory.mktemp("mc")
    st = monte_carlo(design="CP", plant="chain:6", uncertainty=UNCERTAINTY, samples=3, seed=SEED, controller="robust",
                     scenario=scenario, control_period=1e-3, out=out)
    return st, out


# --- the draws -------------------------------------------------------------------------------------
def test_distribution_forms():
    nominal = 2.0
    assert parse_distribution("x", "+-10%", nominal=nominal) == ("uniform", pytest.approx(1.8), pytest.approx(2.2))
    assert parse_distribution("x", "+-0.5", nominal=nominal) == ("uniform", 1.5, 2.5)
    assert parse_distribution("x", "~5%", nominal=-nominal) == ("normal", -2.0, pytest.approx(0.1))
    assert parse_distribution("x", "~0.3", nominal=nominal) == ("normal", 2.0, 0.3)
    assert parse_distribution("x", "0.005..0.02") == ("uniform", 0.005, 0.02)
    assert parse_distribution("x", "-1e-2..2e-2") == ("uniform", -0.01, 0.02)
    assert parse_distribution("x", "lognormal(-2.3, 0.2)") == ("lognormal", -2.3, 0.2)
    assert parse_distribution("x", ("normal", 1, 0.05)) == ("normal", 1.0, 0.05)
    assert parse_uncertainty("J_r=0.005..0.02,k=+-10%,beta=lognormal(-2.3,0.2)",
                             nominal={"k": 1.0}) == {"J_r": ("uniform", 0.005, 0.02), "beta": ("lognormal", -2.3, 0.2),
                                                     "k": ("uniform", pytest.approx(0.9), pytest.approx(1.1))}
    for bad, what in [("+-10%", "relative to the nominal value"), ("0.02..0.005", "empty range"),
                      ("~-1", "spread"), ("gamma(1, 2)", "must be one of"), ("1..x", "not a number"),
                      (("normal", 1.0, -0.1), "'std' must be >= 0"), ("wide", "a distribution is")]:
        with pytest.raises(ValueError, match=what):
            parse_distribution("J_r", bad, nominal=0.0)
    with pytest.raises(ValueError, match="'n' cannot be uncertain"):
        parse_uncertainty({"n": "2..3"}, nominal={})
    with pytest.raises(ValueError, match="'x' given twice"):
        parse_uncertainty("x=1..2,x=2..3", nominal={}, types={"x": "a number"})


def test_sample_seeds_are_seedsequence_children_and_draws_numpys():
    seeds = sample_seeds(7, 6)
    assert seeds[:4] == sample_seeds(7, 4)  # a larger study starts with the smaller one's samples
    assert len(set(seeds)) == 6 and all(0 <= s < 2**63 for s in seeds)
    assert sample_seeds(8, 6) != seeds
    children = np.random.SeedSequence(7).spawn(6)
    for s, c in zip(seeds, children):
        # the child's own stream: its first state word (shifted to 63 bits) is the sample's seed
        assert s == int(c.generate_state(1, np.uint64)[0]) // 2
    dists = {"k": ("normal", 1.0, 0.1), "J_r": ("uniform", 0.0, 0.02)}
    for s in seeds:
        rng = np.random.default_rng(s)  # the names in sorted order: J_r, then k
        assert draw_sample(dists, s) == {"J_r": rng.uniform(0.0, 0.02), "k": rng.normal(1.0, 0.1)}


@pytest.mark.parametrize("dist, p1, p2, mean, std", [
    ("uniform", 0.005, 0.02, 0.0125, 0.015 / math.sqrt(12.0)),
    ("normal", 1.0, 0.05, 1.0, 0.05),
    ("lognormal", -2.3, 0.2, math.exp(-2.3 + 0.02), math.exp(-2.3 + 0.02) * math.sqrt(math.exp(0.04) - 1.0)),
])
def test_draws_follow_their_distribution(dist, p1, p2, mean, std):
    n = 4000
    v = np.array([draw_sample({"x": (dist, p1, p2)}, s)["x"] for s in sample_seeds(3, n)])
    assert abs(v.mean() - mean) < 4.0 * std / math.sqrt(n)
    assert abs(v.std() / std - 1.0) < 0.1
    if dist == "uniform":
        assert p1 <= v.min() and v.max() < p2


def test_random_axes_draw_as_before():
    """The random axes use the same distribution code: each axis its own Generator,
    default_rng([seed, crc32(name)]), num draws at once."""
    spec = parse_spec({"name": "r", "seed": 5, "record": ["theta_star"], "axes": [
        {"name": "k", "random": "lognormal", "mean": 0.0, "sigma": 0.1, "num": 5},
        {"name": "m", "random": "uniform", "low": 0.9, "high": 1.1, "num": 3}]})
    k, m = spec.axes
    assert k.values == tuple(np.random.default_rng([5, zlib.crc32(b"k")]).lognormal(0.0, 0.1, 5))
    assert m.values == tuple(np.random.default_rng([5, zlib.crc32(b"m")]).uniform(0.9, 1.1, 3))
    assert set(DISTRIBUTIONS) == {"uniform", "normal", "lognormal", "integers"}


# --- the rows ----------------------------------------------------------------------------------
def test_rows_are_transfer_rows_of_the_drawn_plants(study3, scenario):
    st, _ = study3
    assert [r["sample"] for r in st.rows] == [0, 1, 2]
    assert [r["sample_seed"] for r in st.rows] == sample_seeds(SEED, 3)
    for r in st.rows[:2]:
        drawn = draw_sample(parse_uncertainty(UNCERTAINTY, nominal={"k": 1.0}), r["sample_seed"])
        assert {k: r[k] for k in drawn} == drawn
        assert 0.005 <= r["J_r"] < 0.02 and 0.9 <= r["k"] < 1.1
        # the same plant through transfer_study, the designer knowing none of the drawn values
        ref = transfer_study([PlantSpec("chain", 6, tuple(drawn.items()))], controller="robust", scenario=scenario,
                             control_period=1e-3, known=(), keep_trajectories=False).rows[0]
        assert _same({k: r[k] for k in ROW_KEYS}, ref, skip=("wall_s", "plant"))
        assert r["plant"] == "chain:6"
    assert set(st.columns) == {"sample", "sample_seed", "k", *ROW_KEYS}
    # the drawn plants differ, and so do their runs
    assert len({r["peak_torque"] for r in st.rows}) == 3


def test_worst_samples_rerun_from_their_seed(study3):
    st, _ = study3
    worst = st.worst(2, by="base_error_final")
    finals = sorted((r["base_error_final"] for r in st.rows if not r["tracked"]), reverse=True)
    if all(not r["tracked"] for r in st.rows):
        assert [w["base_error_final"] for w in worst] == finals[:2]
    again = st.rerun(worst[0])
    assert _same(again, worst[0])
    with pytest.raises(ValueError, match="sample 9 is not in the study"):
        st.rerun(9)


def test_save_load_resume(study3, scenario, tmp_path, caplog):
    st, out = study3
    loaded = MonteCarloStudy.load(out)
    assert loaded.rows == st.rows and loaded.meta["config"] == json.loads(json.dumps(st.meta["config"]))
    assert loaded.success_rate == st.success_rate
    csv_head = (out / "monte_carlo.csv").read_text().splitlines()[0].split(",")
    assert tuple(csv_head) == st.columns
    # four samples into the same folder: the three done are read back, one runs
    kw = {"design": "CP", "plant": "chain:6", "uncertainty": UNCERTAINTY, "seed": SEED, "controller": "robust",
          "scenario": scenario, "control_period": 1e-3}
    st4 = monte_carlo(samples=4, out=out, **kw)
    assert st4.meta["samples_run"] == 1 and st4.rows[:3] == st.rows
    # a damaged sample file is run again; another configuration does not read these samples
    files = sorted((out / "monte_carlo_samples").glob("*-1.json"))
    assert len(files) == 1
    files[0].write_text("{not json")
    with caplog.at_level(logging.WARNING, logger="rsip"):
        st4b = monte_carlo(samples=4, out=out, **kw)
    assert st4b.meta["samples_run"] == 1 and any("not valid rows" in r.getMessage() for r in caplog.records)
    assert _same(st4b.rows[1], st.rows[1])
    (tmp_path / "monte_carlo.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(ValueError, match="is not a Monte Carlo study"):
        MonteCarloStudy.load(tmp_path)


def test_bad_input_is_refused_before_any_run(scenario):
    kw = {"plant": "chain:6", "samples": 2, "seed": 0, "scenario": scenario}
    with pytest.raises(ValueError, match="relative to the nominal value"):
        monte_carlo(uncertainty="J_r=+-10%", **kw)  # the paper's rod has J_r = 0
    with pytest.raises(ValueError, match="'n' cannot be uncertain"):
        monte_carlo(uncertainty={"n": "2..3"}, **kw)
    with pytest.raises(ValueError, match=r"sample \d+ \(sample_seed \d+\) draws m = -.*narrow the distribution"):
        monte_carlo(uncertainty={"m": ("normal", 1.0, 5.0)}, **{**kw, "samples": 20})
    with pytest.raises(ValueError, match="samples must be an integer >= 1"):
        monte_carlo(uncertainty=UNCERTAINTY, **{**kw, "samples": 0})
    with pytest.raises(ValueError, match="unknown controller"):
        monte_carlo(uncertainty=UNCERTAINTY, controller="pid", **kw)
    with pytest.raises(ValueError, match="design must be 'CP', 'SP'"):
        monte_carlo(uncertainty=UNCERTAINTY, design=42, **kw)


# --- statistics and figures (rows made by hand) --------------------------------------------------
def _row(i: int, *, x: float, y: float, tracked: bool, err: float | None, failed: bool = False) -> dict:
    r = dict.fromkeys(ROW_KEYS)
    r.update(sample=i, sample_seed=1000 + i, J_r=x, k=y, plant="chain:6", controller="robust", known=[],
             tracked=tracked, snapped=False, snap_times=[], failed=failed, base_error_max=err,
             base_error_final=None if err is None else err / 2, failure_time=1.0 if failed else None, wall_s=0.0)
    return r


def _hand_study() -> MonteCarloStudy:
    # a 2 x 2 grid of cells over J_r in [0, 1], k in [0, 1]: 5 samples in each, the tracked ones
    # 5, 4, 1, 0 (cells (0, 0), (1, 0), (0, 1), (1, 1)); sample 7 failed
    rows, i = [], 0
    for (cx, cy), n_ok in {(0, 0): 5, (1, 0): 4, (0, 1): 1, (1, 1): 0}.items():
        for j in range(5):
            x = 0.5 * cx + 0.05 + 0.1 * j
            y = 0.5 * cy + 0.45 - 0.1 * j
            rows.append(_row(i, x=x, y=y, tracked=j < n_ok, err=0.01 * (i + 1) if i != 7 else None, failed=i == 7))
            i += 1
    cfg = {"controller": "robust", "design": {"model": "CP"}, "plant": {"spec": "chain:6"}, "tracking_tol": 0.01,
           "uncertainty": {"J_r": ["uniform", 0.0, 1.0], "k": ["uniform", 0.0, 1.0]}, "seed": 0}
    return MonteCarloStudy(rows=rows, meta={"config": cfg, "uncertain": ["J_r", "k"]})


def test_statistics():
    st = _hand_study()
    assert st.success_rate == pytest.approx(10 / 20) and st.n_failed == 1
    q = st.quantiles((0.0, 0.5, 1.0))
    errs = [0.01 * (i + 1) for i in range(20) if i != 7]  # 19 values, the failed sample has none
    assert q["base_error_max"]["n"] == 19 and q["base_error_max"]["q50"] == pytest.approx(errs[9])
    assert q["base_error_max"]["q0"] == pytest.approx(0.01) and q["base_error_max"]["max"] == pytest.approx(0.2)
    assert q["snap_time"] == {"n": 0, "q0": None, "q50": None, "q100": None, "max": None}
    worst = st.worst(3)
    assert worst[0]["sample"] == 7  # the failed one first, then the untracked by error, largest first
    assert [w["sample"] for w in worst[1:]] == [19, 18]
    assert "sample 7" in st.table()
    json.dumps(st.summary(), allow_nan=False)


def test_success_map_holds_the_cell_fractions():
    st = _hand_study()
    fig = st.plot_success("J_r", "k", bins=2)
    (mesh,) = [c for c in fig.axes[0].collections if hasattr(c, "get_array") and c.get_array() is not None
               and np.size(c.get_array()) == 4]
    rate = np.asarray(mesh.get_array()).reshape(2, 2)  # rows: k cells, columns: J_r cells
    assert rate == pytest.approx(np.array([[1.0, 0.8], [0.2, 0.0]]))
    texts = sorted(t.get_text() for t in fig.axes[0].texts)
    assert texts == sorted(["5/5", "4/5", "1/5", "0/5"])
    with pytest.raises(ValueError, match="uncertain quantities"):
        st.plot_success("beta")
    one = MonteCarloStudy(rows=st.rows, meta={**st.meta, "uncertain": ["J_r"]})
    bars = [p.get_height() for p in one.plot_success(bins=2).axes[0].patches]
    assert bars == pytest.approx([(5 + 1) / 10, (4 + 0) / 10])  # J_r cells, k pooled
    fig = st.plot_errors()
    assert len(fig.axes) == 2  # no sample defines snap_time or place_error


# --- the sweep engine ---------------------------------------------------------------------------
def _mc_sweep(scenario: str) -> dict:
    return {"name": "mc_small", "record": ["tracked", "base_error_max", "base_error_final", "snap_time",
                                           "peak_torque"],
            "base": {"model": "chain", "options": {"n_links": 6, "controller": "robust", "design_model": "CP",
                                                   "scenario": scenario, "control_period": 1e-3}},
            "monte_carlo": {"samples": 4, "seed": SEED, "uncertainty": {"J_r": ["uniform", 0.005, 0.02],
                                                                         "k": "+-10%"}}}


def test_sweep_runs_the_same_samples_on_processes_and_dask(study3, scenario, tmp_path):
    from distributed import LocalCluster

    spec = parse_spec(_mc_sweep(scenario))
    a = run_sweep(spec, out=tmp_path / "proc", workers=1, progress=False)
    # an in-process cluster (inproc:// transport: nothing listens on the network)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster:
        b = run_sweep(spec, out=tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert a.n_error == b.n_error == 0
    _, out = study3
    mc = monte_carlo(design="CP", plant="chain:6", uncertainty=UNCERTAINTY, samples=4, seed=SEED,
                     controller="robust", scenario=scenario, control_period=1e-3, out=out)
    for ra, rb, m in zip(a.rows, b.rows, mc.rows):
        assert _same(ra, rb, skip=("wall_s",))
        assert (ra["seed"], ra["J_r"], ra["k"]) == (m["sample_seed"], m["J_r"], m["k"])
        for key in ("base_error_max", "base_error_final", "peak_torque"):
            assert ra[key] == m[key], key
        assert ra["tracked"] == int(m["tracked"]) and math.isnan(ra["snap_time"]) and m["snap_time"] is None


def test_transfer_recorders_need_a_transfer_run(scenario):
    plain = {"name": "p", "record": ["base_error_max"], "base": {"model": "chain"},
             "axes": [{"name": "J_r", "values": [0.0, 0.01]}]}
    with pytest.raises(ValueError, match="'base_error_max' is a transfer recorder"):
        parse_spec(plain)
    with pytest.raises(ValueError, match=r"option\(s\) \['design_model'\] belong to a transfer run"):
        parse_spec({**plain, "record": ["chain_theta_star"], "base": {"model": "chain",
                                                                     "options": {"design_model": "SP"}}})
    with pytest.raises(ValueError, match="must be one of exact, paper, robust"):
        parse_spec({**plain, "base": {"model": "chain", "options": {"controller": "pid"}}})
    with pytest.raises(ValueError, match="design_n = 3 but the CP plant has n = 2"):
        parse_spec({**plain, "base": {"model": "CP", "options": {"controller": "paper", "design_n": 3}}})
    with pytest.raises(ValueError, match="multiple of the chain's timestep"):
        parse_spec({**plain, "base": {"model": "chain", "options": {"controller": "robust",
                                                                    "control_period": 1.5e-3}}})
    # snap_time and place_error keep the planner's meaning outside a transfer run
    spec = parse_spec({"name": "q", "record": ["snap_time", "place_error"], "base": {"model": "cp"},
                       "axes": [{"name": "m_obj", "values": [0.2]}]})
    assert "controller" not in spec.runs[0].scenario["options"]
    # a transfer run of a CP plant may draw the payload (the planner's dm = 0 rule does not apply)
    spec = parse_spec({"name": "t", "record": ["snap_time"], "base": {"model": "cp", "options": {
        "controller": "paper", "scenario": scenario}}, "axes": [{"name": "dm", "values": [0.0, 0.1]}]})
    assert spec.runs[1].scenario["params"]["dm"] == 0.1


def test_shipped_sweep_file_is_the_monte_carlo_study():
    from pathlib import Path

    from rsip.sweep import load_spec

    spec = load_spec(Path(__file__).parent.parent / "scripts" / "sweep_transfer_mc.toml")
    assert len(spec.runs) == 200 and spec.model == "chain"
    opts = spec.runs[0].scenario["options"]
    assert (opts["controller"], opts["design_model"], opts["n_links"], opts["t_final"], opts["control_period"]) == (
        "robust", "CP", 21, 20.0, 1e-3)
    assert {"J_r", "m", "k", "beta", "seed"} <= set(spec.axis_names)
    seeds = sample_seeds(spec.monte_carlo["seed"], 200)
    assert [r.values["seed"] for r in spec.runs] == seeds
    dists = {k: tuple(v) for k, v in spec.monte_carlo["uncertainty"].items()}
    assert dists["m"] == ("uniform", pytest.approx(0.9), pytest.approx(1.1))
    for r in spec.runs[:5]:
        assert {k: r.values[k] for k in dists} == draw_sample(dists, r.values["seed"])


# --- the command line and the report -----------------------------------------------------------------
def test_cli_monte_carlo(study3, scenario, tmp_path, capsys):
    from rsip.cli import main

    rc = main(["transfer", scenario, "--samples", "2", "--uncertainty", "J_r=0.005..0.02,k=+-10%", "--seed", str(SEED),
               "--plants", "chain:6", "--control-period", "0.001", "--out", str(tmp_path), "--json"])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    st, _ = study3
    for r, ref in zip(data["rows"], st.rows[:2]):
        assert _same(r, ref)
    for name in ("monte_carlo.json", "monte_carlo.csv", "monte_carlo_success.png", "monte_carlo_errors.png"):
        assert (tmp_path / name).is_file(), name
    assert data["summary"]["samples"] == 2
    assert main(["transfer", scenario, "--samples", "2", "--out", str(tmp_path / "x")]) == 2
    assert "--samples needs --uncertainty" in capsys.readouterr().err


def test_report_transfer_tables_show_tracked_rms_and_the_monte_carlo_study():
    from rsip.report import transfer_section_md, transfer_tables

    row = dict.fromkeys(ROW_KEYS)
    row.update(plant="chain:21", controller="robust", base_error_max=0.05, base_error_rms=0.02, base_error_final=0.004,
               tracked=True, failed=False, snapped=False, final_branch=-1, peak_torque=3.0)
    bad = {**row, "plant": "chain:41", "tracked": False, "failed": True, "failure_time": 2.5,
           "failure_reason": "SimulationError: diverged"}
    mc = {"samples": 20, "success_rate": 0.85, "n_failed": 1, "controller": "robust", "design": "CP",
          "plant": "chain:11", "seed": 1, "tracking_tol": 0.01, "uncertainty": {"J_r": ["uniform", 0.0, 0.02]},
          "quantiles": {"base_error_max": {"n": 20, "q5": 0.05, "q50": 0.06, "q95": 0.09, "max": 0.1}},
          "worst": [{"sample": 3, "sample_seed": 99, "J_r": 0.001, "tracked": False, "failed": True,
                     "failure_time": 4.0, "failure_reason": "x", "base_error_max": 0.1, "base_error_final": 0.2}]}
    tables = transfer_tables({"transfer": {"rows": [row, bad], "tracking_tol": 0.01, "monte_carlo": mc}})
    _, head, rows, note = tables[0]
    assert "tracked" in head and "rms base error [rad]" in head and "run" not in head
    assert rows[0][head.index("tracked")] == "yes" and rows[0][head.index("rms base error [rad]")] == "0.02"
    assert rows[1][head.index("tracked")].startswith("no: diverged at 2.5 s")
    assert "0.01 rad" in note
    titles = [t[0] for t in tables]
    assert "Monte Carlo transfer" in titles
    mct = tables[titles.index("Monte Carlo transfer")]
    assert mct[2][0] == ["max base error [rad]", "20", "0.05", "0.06", "0.09", "0.1"] and "85.0 %" in mct[3]
    assert any("sample_seed" in t[1] for t in tables)
    assert "Monte Carlo transfer" in "\n".join(transfer_section_md({"transfer": {"rows": [row], "monte_carlo": mc}}))


def test_reproduce_stage_scenario_moves_the_step():
    from rsip.reproduce import _step_scenario
    from rsip.scenario import scenario_from_dict

    scn = scenario_from_dict(_step_scenario(3.0, 8.0))
    ref = scn.build_reference()
    assert list(ref.breakpoints) == [3.0] and scn.simulation["t_final"] == 8.0
    assert ref(2.9)[0] == 0.0 and ref(3.1)[0] == pytest.approx(math.pi / 2)
    assert scn.params == Params()


# --- hardware-like effects as uncertain quantities -------------------------------------------
def test_hardware_axes_wrap_the_controller_as_a_direct_run_does(scenario):
    """A drawn actuator delay is the study's controller wrapped in rsip.control.Hardware: the row's
    final base error is that of a direct chain run of that wrapper, and the delay changes it."""
    from rsip.control import Hardware, robust_controller
    from rsip.models.cp import CurvatureModel
    from rsip.mujoco import Chain
    from rsip.scenario import load_scenario

    st = monte_carlo(design="CP", plant="chain:6", uncertainty={"actuator_delay": ("integers", 0, 3)}, samples=6,
                     seed=5, controller="robust", scenario=scenario, control_period=1e-3)
    delays = [r["actuator_delay"] for r in st.rows]
    assert set(delays) <= {0, 1, 2, 3} and len(set(delays)) >= 2
    scn = load_scenario(scenario)
    design = CurvatureModel(scn.params)
    ref = scn.build_reference()
    x0 = scn.initial_state(design, ref)
    errs = {}
    for r in st.rows:
        d = r["actuator_delay"]
        if d in errs:
            continue
        pfl = scn.build_controller(design, ref)
        ctrl = Hardware(robust_controller(design, reference=ref, kp=pfl.kp, kd=pfl.kd, control_period=1e-3),
                        actuator_delay=d)
        tr = Chain(design.params, 6).simulate(t_final=2.0, controller=ctrl, q0=x0[:design.nq], qd0=x0[design.nq:])
        errs[d] = abs(float(tr.q[-1, 0]) - float(ref(float(tr.t[-1]))[0]))
        assert r["base_error_final"] == pytest.approx(errs[d], rel=1e-9, abs=1e-12)
    assert len(set(errs.values())) == len(errs)  # each delay its own response


def test_hardware_axes_are_checked_before_any_run(scenario):
    kw = {"plant": "chain:6", "samples": 2, "seed": 0, "scenario": scenario}
    with pytest.raises(ValueError, match="actuator_delay"):
        monte_carlo(uncertainty={"actuator_delay": "+-10%"}, control_period=1e-3, **kw)  # no nominal delay
    with pytest.raises(ValueError, match="'paper' controller is continuous: give control_period"):
        monte_carlo(uncertainty={"sensor_delay": ("integers", 0, 2)}, controller="paper", **kw)
    with pytest.raises(ValueError, match=r"draws slew_rate = -.*narrow the distribution"):
        monte_carlo(uncertainty={"slew_rate": ("normal", 1.0, 10.0)}, control_period=1e-3, **{**kw, "samples": 20})
