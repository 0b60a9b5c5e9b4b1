"""The compiled planar SP kernel (:mod:`rsip.fast.sp`) against the numpy reference
(``StrainModel.dynamics_terms`` / ``gravity_potential`` of the planar formulation)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

import numba

from rsip import PAPER, lie
from rsip.fast import UnsupportedModel
from rsip.fast import sp as fsp
from rsip.models.sp import StrainModel
from rsip.params import Params

KERNEL = 1e-11  # kernel vs numpy, relative to the natural scale of each term
PHI = 1e-15  # phi, phi', phi'' and e^{iw}, absolute (all are O(1))

# (params, StrainModel keywords, scale of the stretch/shear coordinates)
CASES = {
    "default": (PAPER, {}, 1.0),
    "magnus2": (PAPER, {"magnus": 2}, 1.0),
    "magnus4": (PAPER, {"magnus": 4, "intervals": 16, "gauss": 3}, 1.0),
    "rho": (PAPER.replace(rho=0.3), {}, 1.0),
    "L": (PAPER.replace(L=0.7, phi=0.3), {"intervals": 8, "gauss": 3}, 1.0),
    "n3": (PAPER.replace(n=3), {"intervals": 12, "gauss": 2}, 1.0),
    # coarse steps: step angles beyond the series threshold (closed-form branch of phi)
    "coarse": (PAPER, {"intervals": 4, "gauss": 1}, 1.0),
    "stretch_shear_legendre": (
        Params(rho=0.3, phi=0.4),
        {"modes": {"kz": 2, "sx": 1, "sy": 0}, "basis": "legendre", "intervals": 4, "gauss": 3},
        0.1,
    ),
    "shear_m6_disc": (
        Params(rho=0.3, phi=0.4, m=0.2),
        {"modes": {"kz": 1, "sy": 1}, "magnus": 6, "intervals": 4, "gauss": 2, "section": "disc"},
        0.1,
    ),
    "stretch_m4": (PAPER, {"modes": {"kz": 1, "sx": 1}, "magnus": 4, "intervals": 8, "gauss": 2}, 0.1),
}


def _model(name):
    p, kw, _ = CASES[name]
    m = StrainModel(p, **kw).regularized
    assert m.formulation == "se2"
    return m


def _states(model, rng, n, strain_scale):
    """Random states: q = 0, |q| ~ 1e-9, and |q| up to 1, 3, 10 (stretch/shear coordinates scaled)."""
    scales = [0.0, 1e-9, 1.0, 3.0, 10.0]
    bend = 1 + model.modes["kz"] + 1
    for k in range(n):
        s = scales[k % len(scales)]
        q = rng.uniform(-s, s, model.nq)
        q[bend:] *= strain_scale
        qd = rng.uniform(-3.0, 3.0, model.nq)
        yield q, qd, (0.0, 0.3)[k % 2]


def _errors(model, data, q, qd, dm):
    nq = model.nq
    M, c, G = np.full((nq, nq), np.nan), np.full(nq, np.nan), np.full(nq, np.nan)
    fsp.terms(q, qd, dm, data, M, c, G)
    M0, c0, G0 = model.dynamics_terms(q, qd, dm=dm)
    U = fsp.gravity_potential(q, dm, data)
    U0 = model.gravity_potential(q, dm=dm)
    # natural scales: c ~ |M| |qd|^2, G and U ~ (total mass) g L (both vanish at q = 0)
    nM = np.linalg.norm(M0)
    wg = (model.params.m + dm + model._mu0.sum()) * model.params.g * model.params.L
    return (
        np.linalg.norm(M - M0) / nM,
        np.linalg.norm(c - c0) / (np.linalg.norm(c0) + nM * (qd @ qd)),
        np.linalg.norm(G - G0) / (np.linalg.norm(G0) + wg),
        abs(U - U0) / (abs(U0) + wg),
        np.abs(M - M.T).max(),
    )


@pytest.mark.parametrize("name", list(CASES))
def test_kernel_matches_numpy(name):
    model = _model(name)
    data = fsp.pack(model)
    rng = np.random.default_rng(20240611)
    worst = np.zeros(5)
    for q, qd, dm in _states(model, rng, 20, CASES[name][2]):
        worst = np.maximum(worst, _errors(model, data, q, qd, dm))
    assert np.all(np.isfinite(worst))
    assert worst[:4].max() < KERNEL, dict(zip(("M", "c", "G", "U"), worst[:4]))
    assert worst[4] == 0.0  # M filled symmetric


def test_kernel_beyond_sincos_range():
    """theta_r beyond SINCOS_MAX (libm branch of the section angle), with step angles both inside
    and beyond the series threshold; 1e-9: the angle itself carries ~1e-11 of rounding there."""
    from rsip.fast.mathx import SINCOS_MAX

    for name in ("default", "coarse"):
        model = _model(name)
        data = fsp.pack(model)
        rng = np.random.default_rng(7)
        for k in range(3):
            q = rng.uniform(-3.0, 3.0, model.nq)
            q[0] += (1.0 + 0.5 * k) * SINCOS_MAX
            qd = rng.uniform(-3.0, 3.0, model.nq)
            err = _errors(model, data, q, qd, 0.2)
            assert np.all(np.isfinite(err))
            assert max(err[:4]) < 1e-9, (name, err)


def test_pack_rows_are_real_and_nonzero():
    """The complex Magnus entries are split into real rows without all-zero rows, grouped by
    output row (real / imaginary part of value, qd^T H qd, gradient)."""
    model = _model("default")
    F, I, Zw, As, C, *_ = fsp.pack(model)
    nq, S, Km, Nm, Ne, nval, nt = I[0], I[1], I[3], I[5], I[6], I[7], I[8]
    assert C.shape == (Ne, S) and np.all(np.any(C != 0.0, axis=1))
    start = I[fsp.HEADER + Km + 2 * Nm: fsp.HEADER + Km + 2 * Nm + 2 * nt + 1]
    assert start[0] == 0 and start[-1] == Ne and np.all(np.diff(start) >= 0) and start[2] == nval
    assert start[5] == start[4]  # theta_r never enters the strain: no gradient rows for q_0
    np.testing.assert_allclose(F[3 + Km:], [model._mu0[model._mk > j].sum() for j in range(S)], rtol=1e-15)


def test_payload_enters_tip_mass_and_rotary_inertia():
    """dm = 0.3 in the kernel equals a model whose tip mass is m + 0.3 (and differs from dm = 0)."""
    model = _model("rho")
    heavy = StrainModel(PAPER.replace(rho=0.3, m=PAPER.m + 0.3))
    data, data_h = fsp.pack(model), fsp.pack(heavy)
    q, qd = np.array([0.4, 2.0, -3.0]), np.array([1.0, -2.0, 0.5])
    out = [np.empty((3, 3)), np.empty(3), np.empty(3)]
    ref = [np.empty((3, 3)), np.empty(3), np.empty(3)]
    fsp.terms(q, qd, 0.3, data, *out)
    fsp.terms(q, qd, 0.0, data_h, *ref)
    for a, b in zip(out, ref):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
    assert abs(fsp.gravity_potential(q, 0.3, data) - fsp.gravity_potential(q, 0.0, data_h)) < 1e-13
    light = np.empty((3, 3))
    fsp.terms(q, qd, 0.0, data, light, np.empty(3), np.empty(3))
    assert np.linalg.norm(out[0] - light) > 1e-3 * np.linalg.norm(light)


def test_phi_rows_series_and_closed_form():
    """phi, phi', phi'' and e^{iw} on both sides of the series threshold, at 0 and tiny w."""
    mpmath = pytest.importorskip("mpmath")
    w = np.array([0.0, 1e-12, -1e-9, 1e-5, 0.1, -0.5, 0.999, 1.0, -1.0 - 1e-12, 1.001, 2.5, -7.0, 40.0])
    P = np.empty((8, w.size))
    fsp._phi_rows(w, P)
    for j, x in enumerate(w):
        with mpmath.workdps(80):  # the closed forms lose ~3 log10(1/w) digits
            ref = _phi_mp(mpmath, float(x))
        for k, r in enumerate(ref):
            assert abs(P[2 * k, j] - r.real) < PHI and abs(P[2 * k + 1, j] - r.imag) < PHI, (float(x), k)
    # and the numpy engine's own phi (8-point Gauss rule / closed form)
    ref = lie.se2_phi(w)
    for k in range(3):
        np.testing.assert_allclose(P[2 * k] + 1j * P[2 * k + 1], ref[k], rtol=0, atol=1e-15)


def _phi_mp(mpmath, x):
    """``phi, phi', phi'', e^{ix}`` in multiprecision, as Python complex numbers."""
    x = mpmath.mpf(x)
    e = mpmath.expj(x)
    if x == 0:
        return [1.0 + 0j, 0.5j, -1.0 / 3.0 + 0j, 1.0 + 0j]
    p0 = (e - 1) / (1j * x)
    p1 = (e - p0) / x
    p2 = (1j * e - 2 * p1) / x
    return [complex(r) for r in (p0, p1, p2, e)]


def test_callable_from_compiled_code():
    """The kernel runs inside another njit function (how the compiled closed loop calls it)."""
    model = _model("default")
    data = fsp.pack(model)

    @numba.njit
    def batch(Q, Qd, dm, data, out):
        nq = Q.shape[1]
        M = np.empty((nq, nq))
        c = np.empty(nq)
        G = np.empty(nq)
        for k in range(Q.shape[0]):
            fsp.terms(Q[k], Qd[k], dm, data, M, c, G)
            out[k] = M[0, 0] + c[1] + G[2] + fsp.gravity_potential(Q[k], dm, data)

    rng = np.random.default_rng(3)
    Q, Qd = rng.uniform(-3, 3, (2, 4, 3))
    out = np.empty(4)
    batch(Q, Qd, 0.1, data, out)
    M0, c0, G0 = model.dynamics_terms(Q, Qd, dm=0.1)
    ref = M0[:, 0, 0] + c0[:, 1] + G0[:, 2] + model.gravity_potential(Q, dm=0.1)
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-14)


def test_pack_layout():
    model = _model("default")
    F, I, *A, hub = fsp.pack(model)
    assert F.dtype == np.float64 and F.ndim == 1 and I.dtype == np.int64 and I.ndim == 1
    assert all(a.dtype == np.float64 and a.ndim == 2 and a.flags.c_contiguous for a in A)
    nq, S, r = I[:3]
    assert (nq, S, r) == (model.nq, model._h.size, model._r)
    assert F[2] == model.params.m


@pytest.mark.parametrize(
    "kw, why",
    [
        ({"modes": {"kx": 0, "kz": 1}}, "se3"),  # torsion: out of plane
        ({"modes": {"kz": 1, "sz": 0}}, "se3"),  # out-of-plane shear
        ({"gravity_direction": [0.0, -0.8, 0.6]}, "se3"),  # gravity out of the plane
        ({"formulation": "se3"}, "se3"),  # planar robot on the general formulation
    ],
)
def test_pack_rejects_se3_models(kw, why):
    model = StrainModel(PAPER, **kw).regularized
    assert model.formulation == "se3"
    with pytest.raises(UnsupportedModel, match=why):
        fsp.pack(model)


def test_pack_rejects_other_models():
    from rsip.models.cp import CurvatureModel

    with pytest.raises(UnsupportedModel, match="StrainModel"):
        fsp.pack(CurvatureModel(PAPER))


def test_formulation_names_the_se2_se3_choice_and_engine_is_refused():
    a = StrainModel(PAPER, formulation="se3")
    assert a.formulation == "se3" and not hasattr(a, "engine")
    assert StrainModel(PAPER).formulation == "se2"
    with pytest.raises(TypeError, match="engine"):
        StrainModel(PAPER, engine="se3")
    with pytest.raises(ValueError, match="formulation"):
        StrainModel(PAPER, formulation="se4")
    with pytest.raises(UnsupportedModel, match="formulation='se2'"):
        a.regularized.compiled_form()
    kind, data = StrainModel(PAPER).regularized.compiled_form()
    assert kind == 1 and len(data) == 9 and data.hub_inertia == PAPER.J_r
