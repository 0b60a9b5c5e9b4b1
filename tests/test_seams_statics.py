"""One statics vocabulary for CP, SP, the MuJoCo chain and the elastica (:mod:`rsip.statics`).

``rsip.equilibria`` and ``rsip.blue_sky_angle`` against independent routes: the plant's own forward
kinematics, the quadrature of the elastica's section angles, the moment of the tip weight about the
base, the number of equilibria on either side of the fold, the convergence of CP(n) and of the chain
to the exact rod; the plant-specific names agree with them; every plant refuses the same load range.

The rod is not the paper's: ``Params(L=0.6, m=0.2, k=0.5, dm=0.1)`` buckles only with its payload
(tip load ratio ``L sqrt(W / EJ)`` = 1.88 > pi / 2; 1.53 without it).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

import rsip
from rsip import CurvatureModel, Params, StrainModel
from rsip.elastica import Elastica
from rsip.errors import NoFoldError, NumericalError

P = Params(L=0.6, m=0.2, k=0.5, dm=0.1)
UNLOADED = P.replace(dm=0.0)
THETA = 0.1  # inside the three-equilibrium region |theta_rd| < theta_rd* ~ 0.195


@pytest.fixture(scope="module")
def chain():
    from rsip.mujoco import Chain

    return Chain(P, n_links=41)


@pytest.fixture(scope="module")
def plants(chain):
    return {"CP": CurvatureModel(P), "SP": StrainModel(P), "chain": chain, "elastica": Elastica(P)}


def test_one_result_type_with_the_same_fields_for_every_plant(plants):
    for name, plant in plants.items():
        eqs = rsip.equilibria(plant, THETA)
        assert isinstance(eqs, tuple) and len(eqs) == 3, name
        for e in eqs:
            assert type(e) is rsip.StaticEquilibrium
            assert e.tip.shape == (2,) and e.backbone.ndim == 2 and e.backbone.shape[1] == 2
            assert e.q.ndim == 1 and isinstance(e.stable, bool) and math.isfinite(e.base_torque)
            assert e.theta_rd == pytest.approx(THETA) and e.dm == P.dm
            np.testing.assert_allclose(e.backbone[0], 0.0, atol=1e-12)  # the base at the origin
            np.testing.assert_allclose(e.backbone[-1], e.tip, atol=1e-12)
        # sorted by tip angle: bent right (x > 0) first; the middle one, nearly upright, unstable
        assert [e.stable for e in eqs] == [True, False, True], name
        assert eqs[0].tip[0] > eqs[1].tip[0] > eqs[2].tip[0], name


def test_the_tip_is_the_plants_own_forward_kinematics(plants, chain):
    for name in ("CP", "SP"):
        m = plants[name]
        for e in rsip.equilibria(m, THETA):
            np.testing.assert_allclose(e.tip, m.tip_position(e.q), atol=1e-12)
            s = np.linspace(0.0, 1.0, len(e.backbone))
            np.testing.assert_allclose(e.backbone, m.backbone(e.q, s), atol=1e-12)
    for e in rsip.equilibria(chain, THETA):
        chain.reset(qpos=e.q)
        np.testing.assert_allclose(e.tip, chain.tip_position(), atol=1e-12)  # MuJoCo's tip site
    for e in rsip.equilibria(plants["elastica"], THETA):
        X = e.native.X  # quadrature of the section angles: x' = -sin(alpha), y' = cos(alpha)
        tip = [-integrate.simpson(np.sin(e.q), x=X), integrate.simpson(np.cos(e.q), x=X)]
        np.testing.assert_allclose(e.tip, tip, atol=1e-8)


def test_the_base_torque_is_the_moment_of_the_tip_weight(plants):
    """With no rod mass (``rho = 0``) and no base spring the holding torque is ``g (m + dm) x_tip``
    (a rigid rotation of the held shape changes only the tip's height), for CP, SP and the exact
    rod alike; the chain carries its own light rod and converges to the elastica of that rod."""
    W = P.g * (P.m + P.dm)
    for name in ("CP", "SP", "elastica"):
        for e in rsip.equilibria(plants[name], THETA):
            assert e.base_torque == pytest.approx(W * e.tip[0], rel=1e-9, abs=1e-12), name
    ch = plants["chain"]
    ref = rsip.equilibria(Elastica(P, rho=ch.rho), THETA)
    for e, r in zip(rsip.equilibria(ch, THETA), ref, strict=True):
        assert e.base_torque == pytest.approx(r.base_torque, rel=2e-3)


def test_cp_and_the_chain_converge_to_the_elastica():
    from rsip.mujoco import Chain

    ref = np.array([e.tip for e in rsip.equilibria(Elastica(P), THETA)])
    cp_err = [np.max(np.linalg.norm(np.array([e.tip for e in rsip.equilibria(CurvatureModel(P.replace(n=n)),
                                                                             THETA)]) - ref, axis=1))
              for n in (2, 3)]
    assert cp_err[1] < 0.3 * cp_err[0] and cp_err[1] < 2e-3
    chains = [Chain(P, n_links=N) for N in (21, 41)]
    ref_c = np.array([e.tip for e in rsip.equilibria(Elastica(P, rho=chains[0].rho), THETA)])
    ch_err = [np.max(np.linalg.norm(np.array([e.tip for e in rsip.equilibria(c, THETA)]) - ref_c, axis=1))
              for c in chains]
    order = math.log(ch_err[0] / ch_err[1]) / math.log(40 / 20)
    assert 1.7 < order < 2.3, (ch_err, order)  # second order in the link length


def test_blue_sky_angle_is_the_fold_of_the_equilibria(plants):
    """Just below ``theta_rd*`` three equilibria, just above one: the fold, found from the counts."""
    for name, plant in plants.items():
        th = rsip.blue_sky_angle(plant)
        assert 0.15 < th < 0.25, name
        assert len(rsip.equilibria(plant, th - 2e-3)) == 3, name
        assert len(rsip.equilibria(plant, th + 2e-3)) == 1, name


def test_blue_sky_angles_of_the_plants_converge_to_the_exact_rod(chain):
    from rsip.mujoco import Chain

    exact = rsip.blue_sky_angle(Elastica(P))
    cp = [abs(rsip.blue_sky_angle(CurvatureModel(P.replace(n=n))) - exact) for n in (2, 3)]
    assert cp[1] < 0.3 * cp[0]
    cp2 = rsip.blue_sky_angle(CurvatureModel(P))
    assert rsip.blue_sky_angle(StrainModel(P)) == pytest.approx(cp2, abs=1e-10)
    exact_c = rsip.blue_sky_angle(Elastica(P, rho=chain.rho))
    err = [abs(rsip.blue_sky_angle(Chain(P, n_links=N)) - exact_c) for N in (21, 41)]
    assert 1.7 < math.log(err[0] / err[1]) / math.log(2.0) < 2.3


def test_the_existing_names_agree_with_the_new_ones(plants, chain):
    from rsip import elastica as E
    from rsip.analysis import critical_angle, zero_dynamics_equilibria
    from rsip.mujoco import statics as MS

    cp = plants["CP"]
    assert critical_angle(cp) == rsip.blue_sky_angle(cp)
    assert chain.blue_sky_angle() == rsip.blue_sky_angle(chain) == MS.blue_sky_angle(chain)
    el = plants["elastica"]
    assert E.blue_sky_angle(P) == rsip.blue_sky_angle(el) == el.blue_sky_angle()
    old = sorted((e.q for e in zero_dynamics_equilibria(cp, THETA)), key=lambda q: q[1])
    new = sorted((e.q for e in rsip.equilibria(cp, THETA)), key=lambda q: q[1])
    np.testing.assert_allclose(np.array(old), np.array(new), atol=0)
    for e, c in zip(rsip.equilibria(chain, THETA), chain.static_equilibria(THETA), strict=True):
        np.testing.assert_allclose(e.q, c.qpos, atol=0)
        assert e.base_torque == c.base_torque and e.stable == c.stable
    for e, s in zip(rsip.equilibria(plants["elastica"], THETA), E.elastica_equilibria(P, THETA), strict=True):
        np.testing.assert_allclose(e.tip, s.tip, atol=0)
        assert e.stable == s.stable


def test_no_fold_has_one_behaviour_for_every_plant():
    from rsip import elastica as E
    from rsip.analysis import critical_angle
    from rsip.mujoco import Chain

    ch = Chain(UNLOADED, n_links=21)
    for plant in (CurvatureModel(UNLOADED), StrainModel(UNLOADED), ch, Elastica(UNLOADED)):
        with pytest.raises(NoFoldError, match="does not buckle under this load"):
            rsip.blue_sky_angle(plant)
        assert len(rsip.equilibria(plant, 0.0)) == 1  # the straight rod alone: no fold indeed
    assert issubclass(NoFoldError, NumericalError)  # what critical_angle raised before still catches it
    with pytest.raises(NoFoldError):
        critical_angle(CurvatureModel(UNLOADED))
    assert math.isnan(ch.blue_sky_angle()) and math.isnan(E.blue_sky_angle(UNLOADED))
    # the payload argument turns the fold on
    assert rsip.blue_sky_angle(Elastica(UNLOADED), dm=P.dm) == rsip.blue_sky_angle(Elastica(P))


def test_a_plant_without_statics_is_refused_by_name():
    with pytest.raises(ValueError, match="plant must be CP, SP"):
        rsip.equilibria(object(), 0.0)


# --- the load range: one validator for every plant -------------------------------------------------
def _dm_max(params, rho):
    from rsip._check import MAX_LOAD

    return MAX_LOAD * params.k / (params.g * params.L) - params.m - rho * params.L


@pytest.mark.parametrize("dm", [1000.0, 1e4, 1e6])
def test_every_plant_refuses_a_load_beyond_the_validated_range(dm):
    from rsip import elastica as E
    from rsip.analysis import critical_angle
    from rsip.mujoco import Chain
    from rsip.mujoco import statics as MS

    ch = Chain(rsip.PAPER, n_links=21)
    calls = {"CP": lambda: critical_angle(CurvatureModel(rsip.PAPER), dm=dm),
             "elastica": lambda: E.blue_sky_angle(rsip.PAPER, dm=dm),
             "elastica equilibria": lambda: E.elastica_equilibria(rsip.PAPER, 0.5, dm=dm),
             "chain": lambda: ch.blue_sky_angle(dm),
             "chain statics": lambda: MS.static_equilibria(ch, 0.5, dm),
             "rsip.blue_sky_angle": lambda: rsip.blue_sky_angle(Elastica(rsip.PAPER), dm=dm)}
    msgs = {}
    for name, call in calls.items():
        with pytest.raises(ValueError, match=r"load ratio .* > 110") as err:
            call()
        msgs[name] = str(err.value)
    assert msgs["CP"] == msgs["elastica"] == msgs["elastica equilibria"]  # the same check, word for word


def test_the_load_range_edge_is_the_same_for_the_chain_and_the_elastica():
    from rsip import elastica as E
    from rsip.mujoco import Chain

    ch = Chain(rsip.PAPER, n_links=21)
    edge = _dm_max(rsip.PAPER, ch.rho)
    assert math.isfinite(ch.blue_sky_angle(edge - 1e-6))
    assert math.isfinite(E.blue_sky_angle(rsip.PAPER, dm=edge - 1e-6, rho=ch.rho))
    for call in (lambda: ch.blue_sky_angle(edge + 1e-6), lambda: E.blue_sky_angle(rsip.PAPER, dm=edge + 1e-6,
                                                                                  rho=ch.rho)):
        with pytest.raises(ValueError, match=f"use dm <= {edge:.4g} kg"):
            call()


@pytest.mark.parametrize("bad", [-1.0, math.nan, "0.1"])
def test_a_bad_payload_is_refused_by_name_for_every_plant(plants, bad):
    for name, plant in plants.items():
        with pytest.raises(ValueError, match="dm"):
            rsip.blue_sky_angle(plant, dm=bad)
        with pytest.raises(ValueError, match="dm"):
            rsip.equilibria(plant, THETA, dm=bad)
