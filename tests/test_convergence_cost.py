"""The cost axis of the convergence study: each row's ``wall_s`` is its own model's full computation.

The study is run on a fake clock that moves only when a zero-dynamics trace (the fold search
behind :func:`rsip.analysis.critical_angle` and :func:`rsip.analysis.zero_dynamics_equilibria`)
is really computed, by a price per model family, or when SP's extended system is polished by
:func:`rsip.analysis.solve_fold`. A row timed on another model's answer (SP's Newton polish from
CP's fold) or on branches an earlier row traced (CP's statics on the blue-sky part's cache) then
shows up as the wrong price, whatever the machine's speed.
"""

from __future__ import annotations

import types

import pytest

CP_TRACE = 1.0  # fake seconds per CP trace
SP_TRACE = 10.0  # fake seconds per SP trace
POLISH = 1e-3  # fake seconds per solve_fold


@pytest.fixture(scope="module")
def priced_study():
    from rsip import analysis, convergence
    from rsip.analysis import equilibria

    clock = types.SimpleNamespace(now=0.0)
    traced: list[str] = []
    real_trace = equilibria.trace_zero_dynamics
    real_polish = analysis.solve_fold

    def trace(model, **kwargs):
        if kwargs.get("cache", True) is False:  # a trace computed, not one served from the cache
            traced.append(type(model).__name__)
            clock.now += SP_TRACE if type(model).__name__ == "StrainModel" else CP_TRACE
        return real_trace(model, **kwargs)

    def polish(*args, **kwargs):
        clock.now += POLISH
        return real_polish(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(convergence, "time", types.SimpleNamespace(perf_counter=lambda: clock.now))
        mp.setattr(equilibria, "trace_zero_dynamics", trace)
        mp.setattr(analysis, "trace_zero_dynamics", trace)
        mp.setattr(analysis, "solve_fold", polish)
        study = convergence.convergence_study(orders=(2,), sp_orders=(2,), chain_links=(11,), dms=(0.0,),
                                              static_angles=(0.5,), static_orders=(2,), static_links=(11,),
                                              scenarios=())
    return study, traced


def test_sp_blue_sky_cost_is_its_own_fold_search_not_the_polish_from_cp(priced_study):
    study, traced = priced_study
    (sp,) = [r for r in study.bluesky if r["model"] == "SP"]
    assert sp["wall_s"] == pytest.approx(SP_TRACE, abs=1e-12), sp  # one SP search, no polish in it
    assert "polish" in sp["note"] and "own search" in sp["note"]
    assert traced.count("StrainModel") == 1  # the timed row (the warm-up loads the kernels without a search)


def test_cp_rows_are_timed_on_their_own_trace(priced_study):
    study, _ = priced_study
    (cp,) = [r for r in study.bluesky if r["model"] == "CP"]
    assert cp["wall_s"] == pytest.approx(CP_TRACE, abs=1e-12), cp
    (st,) = [r for r in study.statics if r["model"] == "CP"]
    assert st["wall_s"] == pytest.approx(CP_TRACE, abs=1e-12), st  # not the blue-sky part's cached branches


def test_the_sp_answer_is_checked_against_cp(priced_study):
    study, _ = priced_study
    (cp,) = [r for r in study.bluesky if r["model"] == "CP"]
    (sp,) = [r for r in study.bluesky if r["model"] == "SP"]
    assert abs(cp["theta_star"] - sp["theta_star"]) < 1e-9
    theta_diff = float(sp["note"].split("|theta diff| = ")[1].split(",")[0])
    assert theta_diff < 1e-9
