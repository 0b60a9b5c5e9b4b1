"""One meaning for every payload argument: ``dm=None`` is the plant's own ``params.dm``.

Two checks over rsip's public API:

* every public function or method with a payload argument (``dm``, ``dms``, ``payload``) that has a
  default defaults to ``None`` (found by ``inspect.signature`` over every public module);
* on a loaded rod, ``f(plant)`` equals ``f(unloaded_plant, dm=0.1)`` for each of them, and differs
  from ``f(unloaded_plant)`` (so that the payload reaches the answer). The table of checks must
  name every payload argument the enumeration finds.

Plus the payload range of ``simulate`` (the chain's check, on CP and SP), the scenario's
``[initial] kind = "equilibrium"`` and the convergence study on a loaded rod.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import math
import pkgutil

import numpy as np
import pytest

import rsip
from rsip import CurvatureModel, Params, StrainModel

PAYLOAD_NAMES = ("dm", "dms", "payload")
DM = 0.1
LOADED = Params(L=0.6, m=0.2, k=0.5, dm=DM)
UNLOADED = LOADED.replace(dm=0.0)

# payload arguments that are not a plant's payload (each with the reason)
EXEMPT = {
    "rsip.params.Params.__init__": "the field itself: the value every dm=None stands for",
    "rsip.errors.NoFoldError.__init__": "records the payload of a failed search, not an input",
    "rsip.render.Track.__init__": "a stored trajectory's payload samples (data, not an input)",
    "rsip.render.tracks.Track.__init__": "a stored trajectory's payload samples (data, not an input)",
    "rsip.sim.compiled.compiled_plan": "the compiled backend's plan of rsip.simulate (checked there)",
    "rsip.control.base.for_plant": "the pre-run check of rsip.simulate: passes simulate's payload on",
    "rsip.control.pfl.CollocatedPFL.check_plant": "a pre-run design warning, called by for_plant",
    "rsip.control.robust.RobustPFL.check_plant": "a pre-run design warning, called by for_plant",
    "rsip.control.hardware.Hardware.check_plant": "the wrapped controller's pre-run design warning, called by for_plant",
}


def _public_callables():
    """``{qualified name: function}`` of every public function and method defined in a public
    module of rsip (names without a leading underscore, ``__init__`` included)."""
    out = {}
    for info in pkgutil.walk_packages(rsip.__path__, "rsip."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if inspect.isfunction(obj):
                out[f"{mod.__name__}.{name}"] = obj
            elif inspect.isclass(obj):
                for mname, meth in vars(obj).items():
                    if mname.startswith("_") and mname != "__init__":
                        continue
                    fn = meth.__func__ if isinstance(meth, (staticmethod, classmethod)) else meth
                    if inspect.isfunction(fn):
                        out[f"{mod.__name__}.{name}.{mname}"] = fn
    return out


@functools.cache
def _payload_arguments() -> dict[str, list[inspect.Parameter]]:
    """``{qualified name: [optional payload parameters]}`` (those with a default)."""
    out = {}
    for qual, fn in _public_callables().items():
        try:
            sig = inspect.signature(fn)
        except (TypeError, ValueError):
            continue
        params = [p for p in sig.parameters.values()
                  if p.name in PAYLOAD_NAMES and p.default is not inspect.Parameter.empty]
        if params:
            out[qual] = params
    return out


def test_every_payload_argument_defaults_to_none():
    found = _payload_arguments()
    assert "rsip.analysis.equilibria.zero_dynamics_equilibria" in found  # the enumeration works
    bad = [f"{q}({p.name}={p.default!r})" for q, ps in found.items() if q not in EXEMPT
           for p in ps if p.default is not None]
    assert not bad, "payload arguments must default to None (the plant's params.dm): " + ", ".join(bad)


# --- the loaded-rod check -------------------------------------------------------------------------
@functools.cache
def _plant(kind: str, loaded: bool):
    p = LOADED if loaded else UNLOADED
    if kind == "params":
        return p
    if kind == "cp":
        return CurvatureModel(p)
    if kind == "cp_rho":  # a rod of its own weight: M is no longer proportional to m + dm
        return CurvatureModel(p.replace(rho=0.05))
    if kind == "sp":
        return StrainModel(p)
    if kind == "chain":
        from rsip.mujoco import Chain

        return Chain(p, n_links=11)
    if kind == "elastica":
        from rsip.elastica import Elastica

        return Elastica(p)
    raise KeyError(kind)


Q = np.array([0.1, -0.5, 0.2])
QD = np.array([0.2, 0.1, -0.3])


def _model_method(name: str, kind: str):
    """A DynamicsModel method at a fixed state, by its arguments."""

    def run(get, kw):
        m = get(kind)
        fn = getattr(m, name)
        args = {"q": Q, "qd": QD, "tau": np.array([0.05])}
        pos = [args[p] for p in inspect.signature(fn).parameters if p in args]
        out = fn(*pos, **kw)
        outs = out if isinstance(out, tuple) else (out,)
        return np.concatenate([np.ravel(np.asarray(o, dtype=float)) for o in outs])

    return run


def _eq_qs(eqs):
    return np.concatenate([np.ravel(np.asarray(getattr(e, "q", e), dtype=float)) for e in eqs] + [[len(eqs)]])


def _folds(emap):
    return np.array([f.value for f in emap.folds] + [len(emap.folds)])


def _tip_fold_guess(get):
    """A guess of the loaded CP's positive fold (the same for every call)."""
    from rsip.analysis import trace_zero_dynamics

    f = min((f for f in trace_zero_dynamics(_plant("cp", True)).folds if f.value > 0), key=lambda f: f.value)
    return np.asarray(f.q)


def _robust(get):
    from rsip.control.robust import robust_controller
    from rsip.references import step_reference

    return robust_controller(get("cp"), reference=step_reference(0.3, 0.1), kp=1.0, kd=1.0)


def _checks():
    from rsip import analysis as A
    from rsip import elastica as E
    from rsip import planning as PL
    from rsip.analysis import actuation
    from rsip.control import CollocatedPFL
    from rsip.mujoco import statics as MS
    from rsip.planning import calibrate as CAL
    from rsip.references import step_reference

    ref = step_reference(0.3, 0.1)
    c = {
        "rsip.analysis.actuation.effective_base_inertia": lambda g, kw: actuation.effective_base_inertia(
            g("cp"), Q, **kw),
        "rsip.analysis.actuation.static_torque_error": lambda g, kw: np.array(
            [[e.tau_chain, e.tau_model]
             for e in actuation.static_torque_error(g("cp"), g("chain"), 0.1, **kw)]),
        "rsip.analysis.conditioning.condition_grid": lambda g, kw: A.condition_grid(
            {"CP": g("cp_rho")}, theta0=[-0.5], theta1=[0.2], **kw).cond,
        "rsip.analysis.conditioning.mass_null_vector": lambda g, kw: A.mass_null_vector(
            g("cp_rho"), Q, **kw)[0],
        "rsip.analysis.controllability.controllability": lambda g, kw: A.controllability(
            g("cp"), Q, **kw).margin,
        "rsip.analysis.controllability.linearize": lambda g, kw: A.linearize(g("cp"), Q, **kw).A,
        "rsip.analysis.equilibria.critical_angle": lambda g, kw: A.critical_angle(g("cp"), **kw),
        "rsip.analysis.equilibria.multistart_equilibria": lambda g, kw: _eq_qs(sorted(
            A.multistart_equilibria(g("cp"), 0.1, n_per_axis=15, **kw), key=lambda e: e.q[1])),
        "rsip.analysis.equilibria.solve_fold": lambda g, kw: A.solve_fold(
            g("cp"), _tip_fold_guess(g), **kw).value,
        "rsip.analysis.equilibria.torque_equilibria": lambda g, kw: _eq_qs(
            A.torque_equilibria(g("cp"), 0.3, **kw)),
        "rsip.analysis.equilibria.trace_torque_equilibria": lambda g, kw: np.r_[_folds(
            A.trace_torque_equilibria(g("cp"), tau_range=(-3.0, 3.0), **kw)), _eq_qs(
            A.trace_torque_equilibria(g("cp"), tau_range=(-3.0, 3.0), **kw).equilibria(0.3))],
        "rsip.analysis.equilibria.trace_zero_dynamics": lambda g, kw: _folds(
            A.trace_zero_dynamics(g("cp"), **kw)),
        "rsip.analysis.equilibria.zero_dynamics_equilibria": lambda g, kw: _eq_qs(
            A.zero_dynamics_equilibria(g("cp"), 0.0, **kw)),
        "rsip.analysis.equilibria.zero_dynamics_sweep": lambda g, kw: np.r_[
            A.zero_dynamics_sweep(g("cp"), n_angles=5, **kw).q.ravel(), 0.0],
        "rsip.analysis.problems.potential_hessian": lambda g, kw: A.problems.potential_hessian(
            g("cp"), Q, **kw),
        "rsip.analysis.stability.stability": lambda g, kw: A.stability(g("cp"), Q, **kw).eigenvalues,
        "rsip.control.pfl.CollocatedPFL.rcond": lambda g, kw: CollocatedPFL(
            g("cp"), reference=ref, kp=1.0, kd=1.0).rcond(Q, **kw),
        "rsip.control.robust.RobustPFL.model_terms": lambda g, kw: _robust(g).model_terms(Q, QD, **kw),
        "rsip.control.robust.RobustPFL.nominal_inertia": lambda g, kw: _robust(g).nominal_inertia(
            Q, QD, **kw),
        "rsip.control.stability.base_inertia": lambda g, kw: __import__(
            "rsip.control.stability").control.stability.base_inertia(g("cp"), np.r_[Q, QD], **kw),
        "rsip.convergence.convergence_study": lambda g, kw: np.array([r["theta_star"] for r in __import__(
            "rsip.convergence").convergence.convergence_study(
            g("params"), orders=(2,), sp_orders=(), chain_links=(11,), static_angles=(0.1,),
            dynamics_orders=(), dynamics_links=(11,), scenarios=(), timestep_links=(), **kw).bluesky]),
        "rsip.elastica.blue_sky_angle": lambda g, kw: E.blue_sky_angle(g("params"), **kw),
        "rsip.elastica.critical_load_ratio": lambda g, kw: E.critical_load_ratio(g("params"), **kw),
        "rsip.elastica.elastica_equilibria": lambda g, kw: np.array(
            [e.tip for e in E.elastica_equilibria(g("params"), 0.1, **kw)]),
        "rsip.elastica.shooting_function": lambda g, kw: E.shooting_function(g("params"), [0.3, -1.0], **kw),
        "rsip.elastica.Elastica.blue_sky_angle": lambda g, kw: g("elastica").blue_sky_angle(**kw),
        "rsip.elastica.Elastica.critical_load_ratio": lambda g, kw: g("elastica").critical_load_ratio(**kw),
        "rsip.elastica.Elastica.static_equilibria": lambda g, kw: np.array(
            [e.tip for e in g("elastica").static_equilibria(0.1, **kw)]),
        "rsip.elastica.Elastica.shooting_function": lambda g, kw: g("elastica").shooting_function(
            [0.3, -1.0], **kw),
        "rsip.mujoco.chain.Chain.blue_sky_angle": lambda g, kw: g("chain").blue_sky_angle(**kw),
        "rsip.mujoco.chain.Chain.shooting_function": lambda g, kw: g("chain").shooting_function(
            np.array([0.3, -1.0]), **kw)[0],
        "rsip.mujoco.chain.Chain.static_equilibria": lambda g, kw: np.array(
            [e.tip for e in g("chain").static_equilibria(0.1, **kw)]),
        "rsip.mujoco.chain.Chain.simulate": lambda g, kw: g("chain").simulate(
            t_final=0.2, q0=Q, **{"payload": kw["dm"]} if kw else {}).tip[-1],
        "rsip.mujoco.chain.Chain.simulate_native": lambda g, kw: g("chain").simulate_native(
            t_final=0.2, x0=np.r_[Q, 0, 0, 0], **{"payload": kw["dm"]} if kw else {}).tip[-1],
        "rsip.mujoco.statics.blue_sky_angle": lambda g, kw: MS.blue_sky_angle(g("chain"), **kw),
        "rsip.mujoco.statics.shooting_function": lambda g, kw: MS.shooting_function(
            g("chain"), np.array([0.3, -1.0]), **kw)[0],
        "rsip.mujoco.statics.static_equilibria": lambda g, kw: np.array(
            [e.tip for e in MS.static_equilibria(g("chain"), 0.1, **kw)]),
        "rsip.planning.calibrate.calibrate_fold": lambda g, kw: CAL.calibrate_fold(
            g("chain"), theta_from=-0.5, theta_to=0.5, rate=1.0, t_settle=0.5, **kw).theta_fold,
        "rsip.planning.calibrate.plant_rest_state": lambda g, kw: CAL.plant_rest_state(
            g("chain"), 0.5, **kw)[1],
        "rsip.planning.pick_place.equilibrium_state": lambda g, kw: PL.equilibrium_state(g("cp"), 0.5, **kw),
        "rsip.planning.pick_place.stable_equilibria": lambda g, kw: _eq_qs(
            PL.stable_equilibria(g("cp"), 0.0, **kw)),
        "rsip.planning.pick_place.track_branch": lambda g, kw: PL.track_branch(
            g("cp"), PL.equilibrium_state(_plant("cp", True), -0.5)[:3], np.linspace(-0.5, 0.5, 11), **kw)[1],
        "rsip.sim.api.simulate": lambda g, kw: rsip.simulate(
            g("cp"), t_final=0.2, x0=np.r_[Q, QD], **{"payload": kw["dm"]} if kw else {}).q[-1],
        "rsip.statics.blue_sky_angle": lambda g, kw: np.array(
            [rsip.blue_sky_angle(g(k), **kw) for k in ("cp", "chain", "elastica")]),
        "rsip.statics.equilibria": lambda g, kw: np.concatenate(
            [np.ravel([e.tip for e in rsip.equilibria(g(k), 0.1, **kw)])
             for k in ("cp", "chain", "elastica")]),
    }
    for cls, kind in (("rsip.models.base.DynamicsModel", "cp"), ("rsip.models.cp.CurvatureModel", "cp"),
                      ("rsip.models.sp.base.StrainModel", "sp")):
        for name in ("cached_terms", "coriolis_matrix", "dynamics_terms", "forward_dynamics", "gravity",
                     "gravity_jacobian", "gravity_potential", "kinetic_energy", "mass_matrix",
                     "potential_energy", "potential_hessian"):
            c[f"{cls}.{name}"] = _model_method(name, kind)
    return c


@functools.cache
def _check_table():
    return _checks()


def test_the_loaded_rod_check_covers_every_payload_argument():
    found = set(_payload_arguments()) - set(EXEMPT)
    missing = sorted(found - set(_check_table()))
    assert not missing, f"add a loaded-rod check to tests/test_seams_payload.py for: {missing}"


def _outcome(fn, get, kw):
    """The answer, or the kind of error (an unloaded rod may have no fold at all)."""
    try:
        return np.atleast_1d(np.asarray(fn(get, kw), dtype=float))
    except (ValueError, rsip.RsipError) as exc:
        return type(exc).__name__


@pytest.mark.parametrize("qual", sorted(set(_payload_arguments()) - set(EXEMPT)))
def test_a_loaded_rod_is_the_unloaded_rod_with_its_payload(qual):
    """``f(loaded)`` == ``f(unloaded, dm=0.1)`` != ``f(unloaded)`` on ``Params(L=0.6, m=0.2, k=0.5,
    dm=0.1)``: the rod buckles only with the payload (load ratio 3.53 against Euler's
    ``pi^2 / 4 = 2.47``; 2.35 without), so the payload changes every answer."""
    table = _check_table()
    if qual not in table:
        pytest.fail(f"no loaded-rod check for {qual}")
    fn = table[qual]
    name = _payload_arguments()[qual][0].name
    kw = {"dms": (DM,)} if name == "dms" else {"dm": DM}  # the checks pass "dm" on as "payload"
    loaded = _outcome(fn, lambda k: _plant(k, True), {})
    unloaded_with = _outcome(fn, lambda k: _plant(k, False), kw)
    unloaded = _outcome(fn, lambda k: _plant(k, False), {})
    assert not isinstance(loaded, str), f"{qual} failed on the loaded rod: {loaded}"
    assert not isinstance(unloaded_with, str), f"{qual} failed on the unloaded rod with dm: {unloaded_with}"
    assert loaded.shape == unloaded_with.shape, (qual, loaded, unloaded_with)
    np.testing.assert_allclose(loaded, unloaded_with, rtol=1e-9, atol=1e-12, err_msg=qual)
    differs = isinstance(unloaded, str) or unloaded.shape != loaded.shape or not np.allclose(
        unloaded, loaded, rtol=1e-6, atol=1e-9)
    assert differs, f"{qual}: the payload does not change the answer, the check cannot fail"


# --- simulate's payload range: the chain's check on every plant ------------------------------------
@pytest.mark.parametrize("bad", [-1.0, 2e6, math.nan, math.inf])
@pytest.mark.parametrize("kind", ["cp", "sp", "chain"])
def test_simulate_refuses_a_payload_outside_the_one_range(kind, bad):
    plant = _plant(kind, True)
    with pytest.raises(ValueError, match=r"payload") as err:
        rsip.simulate(plant, t_final=0.1, x0=np.r_[Q, 0.0, 0.0, 0.0], payload=bad)
    assert "1000000" in str(err.value) or "finite" in str(err.value)


def test_simulate_accepts_the_whole_range_the_payload_check_accepts():
    from rsip.params import DM_MAX, validate_payload

    assert validate_payload(0.0) == 0.0 and validate_payload(DM_MAX) == DM_MAX
    tr = rsip.simulate(_plant("cp", False), t_final=0.05, x0=np.r_[Q, 0.0, 0.0, 0.0], payload=DM)
    assert np.all(tr.dm == DM)


# --- the scenario's [initial] kind = "equilibrium" uses the robot's own payload ----------------------
def test_scenario_equilibrium_start_uses_params_dm(tmp_path):
    from rsip.planning import equilibrium_state
    from rsip.scenario import load_scenario

    text = f"""
name = "loaded"
[params]
L = 0.6
m = 0.2
k = 0.5
dm = {DM}
[reference]
kind = "constant"
value = 0.0
[initial]
kind = "equilibrium"
branch = -1
"""
    path = tmp_path / "loaded.toml"
    path.write_text(text)
    scn = load_scenario(path)
    model = scn.build_model()
    x0 = scn.initial_state(model)
    # the independent route: the loaded rod's own zero dynamics, the bent (theta_0 < 0) minimum
    from rsip.analysis import zero_dynamics_equilibria

    mins = [e.q for e in zero_dynamics_equilibria(model, 0.0, dm=DM) if e.stable and e.q[1] < 0.0]
    assert len(mins) == 1 and mins[0][1] < -0.1  # a bent rod: it buckles only with the payload
    np.testing.assert_allclose(x0[:3], mins[0], atol=1e-9)
    np.testing.assert_allclose(x0, equilibrium_state(model, 0.0, dm=DM, branch=-1), atol=0)


def test_equilibrium_state_names_the_missing_branch_instead_of_asking_for_it():
    from rsip.planning import equilibrium_state

    with pytest.raises(ValueError, match="no stable equilibrium on branch -1"):
        equilibrium_state(_plant("cp", False), 0.0, branch=-1)  # the unloaded rod stays straight


# --- the convergence study of a loaded rod -------------------------------------------------------
def test_convergence_study_of_a_loaded_rod_is_at_its_payload():
    from rsip.convergence import convergence_study

    st = convergence_study(LOADED, orders=(2,), sp_orders=(), chain_links=(11,), static_angles=(0.5,),
                           dynamics_orders=(2,), dynamics_links=(11,), scenarios=("fall",), t_fall=0.5,
                           timestep_links=())
    assert st.meta["failures"] == {}
    assert [r["dm"] for r in st.bluesky] == [DM] * len(st.bluesky)  # default dms: the robot's own
    # statics: a dm column, and the tip error of CP(2) against the elastica at the robot's payload,
    # recomputed here from the two plants' own equilibria
    from rsip.elastica import Elastica

    (row,) = [r for r in st.statics if r["model"] == "CP"]
    assert row["dm"] == DM
    tips = np.array([e.tip for e in rsip.equilibria(CurvatureModel(LOADED), 0.5)])
    ref = np.array([e.tip for e in rsip.equilibria(Elastica(LOADED), 0.5)])
    assert len(tips) == len(ref) == row["n_eq"] == row["n_ref"]
    err = np.max(np.min(np.linalg.norm(ref[:, None] - tips[None], axis=-1), axis=1))
    assert row["tip_error"] == pytest.approx(err, rel=1e-9)
    assert "dm" in __import__("rsip.convergence").convergence._COLUMNS["statics"]
    # the fall runs start from the loaded rod's bent equilibrium and run
    fall = [r for r in st.dynamics if r["scenario"] == "fall"]
    assert len(fall) == 2 and all(math.isfinite(r["error_max"]) for r in fall)


@pytest.mark.parametrize("dm", [1000.0, 1e6])
def test_convergence_study_refuses_loads_beyond_the_validated_range_before_any_work(dm):
    from rsip.convergence import convergence_study

    with pytest.raises(ValueError, match="load ratio"):
        convergence_study(rsip.PAPER, orders=(2,), sp_orders=(), chain_links=(11,), dms=(dm,),
                          static_angles=(0.5,), dynamics_orders=(2,), dynamics_links=(11,), scenarios=(),
                          timestep_links=())
