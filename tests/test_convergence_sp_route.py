"""SP(n)'s blue-sky angles in the convergence study: its own search at the first payload, then its
own fold continued in the payload (Newton on SP's extended system), each row priced as the route
it took. Run on the fake clock of ``tests/test_convergence_cost.py`` (traces and fold solves have
fixed prices), and checked against SP's full search at every payload (the slow route)."""

from __future__ import annotations

import types

import numpy as np
import pytest

SP_TRACE = 10.0  # fake seconds per SP trace
CP_TRACE = 1.0
SOLVE = 1e-3  # fake seconds per solve_fold
DMS = (0.0, 0.3, 1.0)


def _priced_study(**patches):
    from rsip import analysis, convergence
    from rsip.analysis import equilibria

    clock = types.SimpleNamespace(now=0.0)
    traced: list[str] = []
    real_trace, real_solve = equilibria.trace_zero_dynamics, analysis.solve_fold

    def trace(model, **kwargs):
        if kwargs.get("cache", True) is False:
            traced.append(type(model).__name__)
            clock.now += SP_TRACE if type(model).__name__ == "StrainModel" else CP_TRACE
        return real_trace(model, **kwargs)

    def solve(*args, **kwargs):
        clock.now += SOLVE
        return real_solve(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(convergence, "time", types.SimpleNamespace(perf_counter=lambda: clock.now))
        mp.setattr(equilibria, "trace_zero_dynamics", trace)
        mp.setattr(analysis, "trace_zero_dynamics", trace)
        mp.setattr(analysis, "solve_fold", solve)
        for name, fn in patches.items():
            mp.setattr(convergence, name, fn)
        study = convergence.convergence_study(orders=(2,), sp_orders=(2,), chain_links=(11,), dms=DMS,
                                              static_angles=(0.5,), static_orders=(), static_links=(11,),
                                              scenarios=())
    return study, traced


def _sp_rows(study):
    return {r["dm"]: r for r in study.bluesky if r["model"] == "SP"}


@pytest.fixture(scope="module")
def continued():
    return _priced_study()


@pytest.fixture(scope="module")
def searched():
    """SP(2)'s full search at every payload, each on a model of its own (the slow route)."""
    from rsip.analysis import critical_angle
    from rsip.models.sp import StrainModel
    from rsip.params import PAPER

    return {dm: critical_angle(StrainModel(PAPER), dm=dm) for dm in DMS}


def test_continued_folds_are_the_folds_the_full_search_finds(continued, searched):
    rows = _sp_rows(continued[0])
    for dm in DMS:
        assert rows[dm]["theta_star"] == pytest.approx(searched[dm], abs=1e-10), dm
        cp = [r for r in continued[0].bluesky if r["model"] == "CP" and r["dm"] == dm][0]
        assert abs(rows[dm]["theta_star"] - cp["theta_star"]) < 1e-9


def test_one_search_per_order_and_the_route_is_the_cost(continued):
    study, traced = continued
    assert traced.count("StrainModel") == 1  # the search at the first payload only
    rows = _sp_rows(study)
    assert rows[0.0]["wall_s"] == pytest.approx(SP_TRACE, abs=1e-12)
    assert "own search" in rows[0.0]["note"]
    for k, dm in enumerate(DMS[1:], 1):  # the search plus one Newton solve per payload step
        assert rows[dm]["wall_s"] == pytest.approx(SP_TRACE + k * SOLVE, abs=1e-12), rows[dm]
        assert f"own fold of dm = {DMS[k - 1]:g} continued in dm" in rows[dm]["note"]


def test_a_fold_that_does_not_continue_to_the_check_is_searched_for_again(searched):
    """A continuation that ends on another fold (here: shifted by 0.1 rad) or fails is not kept:
    SP searches at that payload, and the row is that search, priced as one."""
    from rsip import convergence

    real = convergence._sp_continue

    def astray(sp, dm, q_prev):
        got = real(sp, dm, q_prev)
        return None if dm == 1.0 else (got[0] + 0.1, got[1], got[2])

    study, traced = _priced_study(_sp_continue=astray)
    assert traced.count("StrainModel") == 3
    rows = _sp_rows(study)
    for dm in DMS[1:]:
        assert rows[dm]["theta_star"] == pytest.approx(searched[dm], abs=1e-10)
        assert rows[dm]["wall_s"] == pytest.approx(SP_TRACE, abs=1e-12)
        assert "own search (its fold of dm" in rows[dm]["note"]
    assert np.isfinite([r["theta_star"] for r in rows.values()]).all()
