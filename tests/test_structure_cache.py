"""SP's structure-only tables (:func:`rsip.models.sp.planar.magnus_tables`): the Magnus polynomials
depend on the grid, the strain basis and the Magnus order, not on the masses, stiffness or payload,
so they are computed once per structure and shared, read-only. Checked against a construction with
the cache emptied (the plain route) and the sparse bracket against the full contraction."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rsip import lie
from rsip.models.sp import StrainModel
from rsip.models.sp import planar as P
from rsip.params import PAPER

TABLES = ("_Zw1", "_W3", "_W2", "_A_nodes", "_A_steps", "_AZ")


def _outputs(model: StrainModel, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Every term the planar formulation computes from its tables, at a few states, and the
    compiled statics' data; the regularized clone's mass matrix too (it is rebuilt from the tables)."""
    q = 0.3 * rng.standard_normal((4, model.nq))
    qd = rng.standard_normal((4, model.nq))
    out = {"M": model.mass_matrix(q, dm=0.1), "C": model.coriolis_matrix(q, qd), "G": model.gravity(q),
           "U": model.gravity_potential(q), "Jtip": model.tip_jacobian(q), "pose": model.pose(q, [0.3, 1.0]),
           "M_reg": model.regularized.mass_matrix(q)}
    for i, a in enumerate(model.statics_form()[1]):
        out[f"statics_form[{i}]"] = a
    return out


def _uncached(build):
    """``build()`` with the structure cache emptied before and after (no table is reused)."""
    P._magnus_tables_cached.cache_clear()
    try:
        return build()
    finally:
        P._magnus_tables_cached.cache_clear()


def test_a_second_parameter_set_reuses_the_tables(monkeypatch):
    P._magnus_tables_cached.cache_clear()
    first = StrainModel(replace(PAPER, n=3))
    calls = []
    real = lie.magnus_combine
    monkeypatch.setattr(lie, "magnus_combine", lambda *a, **k: calls.append(1) or real(*a, **k))
    other = replace(PAPER, n=3, m=0.2, dm=0.1, k=0.7, beta=0.3, rho=0.05, J_r=0.01)
    second = StrainModel(other)
    assert calls == []  # no Magnus algebra for a structure already built
    for name in TABLES:
        assert getattr(second, name) is getattr(first, name), name
    assert second.regularized is second  # rho > 0: its own masses, the shared tables
    reg = StrainModel(replace(other, rho=0.0)).regularized  # the clone rebuilds from the cache too
    assert calls == [] and reg._W3 is first._W3


@pytest.mark.parametrize("kwargs", [
    {},
    {"modes": {"kz": 2, "sx": 1}},  # Omega_v depends on q: tensor degree 4 at Magnus order 6
    {"magnus": 4, "basis": "legendre"},
    {"actuators": (0.5,)},
], ids=["bending", "stretch", "magnus4-legendre", "actuator"])
def test_shared_tables_give_the_uncached_model_bit_for_bit(kwargs):
    p1, p2 = replace(PAPER, n=3), replace(PAPER, n=3, m=0.35, k=0.6, rho=0.02, phi=0.2)
    StrainModel(p1, **kwargs)  # fills the cache
    cached = StrainModel(p2, **kwargs)
    assert cached._W3 is P.magnus_tables(cached._hB, cached._hxi0, cached.magnus).W3  # served from the cache
    plain = _uncached(lambda: StrainModel(p2, **kwargs))
    assert plain._W3 is not cached._W3
    a, b = _outputs(cached, np.random.default_rng(7)), _outputs(plain, np.random.default_rng(7))
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("variant", [
    {"params": {"n": 4}, "intervals": 48},  # the order only (the same grid as n = 3's)
    {"magnus": 4},
    {"basis": "legendre"},  # the same shapes as the monomial basis
    {"params": {"L": 0.8}},  # the same shapes, other steps
    {"gauss": 3},
    {"intervals": 24},
    {"modes": {"kz": 2, "sy": 1}},
], ids=["order", "magnus", "basis", "length", "gauss", "intervals", "modes"])
def test_the_cache_key_tells_structures_apart(variant):
    """A structure built after another gets its own tables, those of an uncached construction:
    the key cannot ignore the order, the basis, the grid or the rod's length."""
    base_kw = {"intervals": 48}
    variant = dict(variant)
    p_var = replace(PAPER, **{"n": 3, **variant.pop("params", {})})
    kw = {**base_kw, **variant}
    P._magnus_tables_cached.cache_clear()
    base = StrainModel(replace(PAPER, n=3), **base_kw)
    var = StrainModel(p_var, **kw)
    plain = _uncached(lambda: StrainModel(p_var, **kw))
    assert var._r == plain._r
    differs = False
    for name in TABLES:
        np.testing.assert_array_equal(getattr(var, name), getattr(plain, name), err_msg=name)
        b = getattr(base, name)
        differs |= b.shape != getattr(var, name).shape or not np.array_equal(b, getattr(var, name))
    assert differs  # the variant is a structure of its own (else the test would prove nothing)


def test_shared_tables_are_read_only():
    m = StrainModel(replace(PAPER, n=2))
    for name in TABLES:
        arr = getattr(m, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            arr[(0,) * arr.ndim] = 1.0


def test_the_cache_is_bounded():
    assert P._magnus_tables_cached.cache_info().maxsize == P.MAGNUS_CACHE_SIZE


def test_sparse_bracket_matches_the_full_contraction():
    """:func:`rsip.models.sp.planar._bracket_term` (the non-zero products only) against
    ``einsum`` over every structure constant, exactly, with all-zero components among the inputs."""
    rng = np.random.default_rng(3)
    f = P._se2_structure()
    S, nq = 5, 3
    for r1, r2 in ((0, 1), (1, 1), (1, 2), (2, 0)):
        a = rng.standard_normal((S, 3) + (nq,) * r1)
        b = rng.standard_normal((S, 3) + (nq,) * r2)
        a[:, 1] = 0.0  # a pure rotation / translation component, as the Magnus samples have
        letters = "abcdefgh"
        ia, ib = letters[:r1], letters[r1:r1 + r2]
        full = np.einsum(f"kij,si{ia},sj{ib}->sk{ia}{ib}", f, a, b)
        np.testing.assert_array_equal(P._bracket_term(f, a, b), full)
    rot = np.zeros((S, 3, nq))
    rot[:, 0] = rng.standard_normal((S, nq))
    assert P._bracket_term(f, rot, rot) is None  # rotations commute in se(2)
