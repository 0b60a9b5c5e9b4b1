"""Strain Parametrization (SP) of the R-SIP: a Geometric Variable Strain model on SE(3),
paper Section III-B (eqs. 15-30), with the conventions of SoRoSim.

Coordinates and kinematics
--------------------------
``q = [theta_r, q_xi]``. The strain twist (eq. 16) is ``xi(X) = B_xi(X) q_xi + xi*`` with
``xi = [k_x, k_y, k_z, s_x, s_y, s_z]`` (angular part first: torsion, two bendings, elongation, two
shears), ``xi* = [0, 0, 0, 1, 0, 0]`` (the rod's axis is the local x axis) and the material abscissa
``X = s L in [0, L]``. Each active mode ``m`` has a polynomial of order ``N_m``:
``xi_m(X) = sum_k q_{m,k} b_k(X)`` with ``b_k = X^k`` (monomial, X in metres, the default) or
``b_k = P_k(2 X / L - 1)`` (shifted Legendre). ``q_xi`` lists the modes in the order
``kx, ky, kz, sx, sy, sz`` and, within a mode, by degree. The default is the paper's eq. (17):
bending about z only, of order ``params.n - 1`` (affine for the paper's ``n = 2``):
``k_z(X) = q_0 + q_1 X``.

Forward kinematics is the product of exponentials (eq. 18)
``g(X) = exp(xi_R theta_r) g_off prod_j exp(Omega_j)``: the revolute base twist
``xi_R = [0, 0, 1, 0, 0, 0]`` (eq. 19) and a fixed rotation ``g_off = R_z(pi/2)`` so that the
rod's axis (local x) points along inertial +y at ``theta_r = 0``: upright, as in CP, gravity along
-y. ``Omega_j`` is the Magnus expansion of the strain over sub-step ``j`` (2nd and 4th order: Zanna's
Gauss-point formulas, as SoRoSim; 6th order: Blanes-Casas-Ros; see :func:`rsip.lie.magnus`).

Grid: ``intervals`` equal intervals of ``[0, L]``, each with ``gauss`` Gauss-Legendre points; the
nodes are the interval ends and the Gauss points, and one Magnus step joins consecutive nodes
(SoRoSim's layout). Gauss points carry the distributed rod (quadrature weights); interval ends carry
the lumped masses (tip at ``X = L``; regularization masses at ``s = j / P``).

Differential kinematics (eqs. 20-24) is computed recursively along the rod in the spatial frame,
``J^s_{k+1} = J^s_k + Ad_{g_k} T(Omega_k) dOmega_k/dq`` (a cumulative sum; ``T`` = :func:`rsip.lie.dexp`),
the body Jacobian is ``J_k = Ad_{g_k}^{-1} J^s_k``, and its time derivative follows the same sum,
``dJ^s/dt += Ad_{g_k} (ad_{eta_k} S_k + dS_k/dt)``, ``dJ_k/dt = -ad_{eta_k} J_k + Ad_{g_k}^{-1} dJ^s_k/dt``.

Dynamics (eqs. 25-30), summed over the mass elements (Gauss points and lumped masses):

    M = sum J^T M_cal J  (+ J_r e_0 e_0^T, the hub inertia params.J_r)  (26)
    G = -sum J^T M_cal Ad_g^{-1} [0; g_vec]  (= dU_g/dq, U_g = -sum m g_vec . p)   (27)
    C = sum J^T (M_cal dJ/dt + C_b(eta) J)                          (28)
    K = blkdiag(k_r, int B^T Sigma B dX),  D = blkdiag(beta_r, int B^T Upsilon B dX)   (29, 30)

with ``M_cal = mu diag(i_x, i_y, i_z, 1, 1, 1)``, ``Sigma = diag(G J_x, E J_y, E J_z, E A, G A, G A)``,
``Upsilon = beta_SP diag(J_x, 3 J_y, 3 J_z, 3 A, A, A)`` (the paper writes them translation first),
``A = pi D^2 / 4``, ``J_y = J_z = pi D^4 / 64``, ``J_x = 2 J_z``, ``G = E / (2 (1 + nu))``.

Coriolis matrix. Eq. (28) literally uses ``C_b = ad*_eta M_cal = -ad_eta^T M_cal`` (SoRoSim). That
gives the right ``C qd`` but ``Mdot - 2 C`` is not skew-symmetric in general. The default
(``coriolis="christoffel"``) adds terms that vanish on ``qd``:
``C_b = (M_cal ad_eta - ad_eta^T M_cal - B(M_cal eta)) / 2`` with ``ad_x^T p = B(p) x``
(:func:`rsip.lie.ad_transpose_operand`); this is exactly the Christoffel-symbol matrix of ``M(q)``
(derivation: the structure equation ``d_i J_j - d_j J_i = -ad_{J_i} J_j`` of body Jacobians), the
same ``C`` as CP, with ``Mdot - 2 C`` skew. ``coriolis="eq28"`` gives the literal form.

Mass models (the same as CP, :mod:`rsip.models.cp`)
----------------------------------------------------
* tip mass ``m + dm`` at ``X = L`` spread over the section: in-plane rotational inertia
  ``(m + dm) D^2 / 12`` (CP eq. 6). In 3D ``section="strip"`` (default, CP-compatible: a uniform
  square ``D x D`` section: ``i_y = i_z = D^2 / 12``, ``i_x = D^2 / 6`` per unit mass) or
  ``section="disc"`` (uniform disc: ``i_y = i_z = D^2 / 16``, ``i_x = D^2 / 8``, i.e. ``J / A``);
* a distributed line density ``params.rho`` [kg/m] with the same section inertia per length;
* :attr:`regularized` (tip-mass-only rods have a singular ``M``): exactly CP's regularization,
  point masses ``regularization * L / P`` at ``s = j / P``, ``j = 1..P``, ``P = 2 params.n``
  (CP's panel ends), each with the section inertia.

CP <-> SP
---------
Same parameters: ``E J_z = k L`` and ``3 beta_SP J_z = beta L`` (paper: ``E = 0.2037 MPa`` and
``beta_SP = 0.0067906 MPa s`` for ``k = 1 N m / rad``, ``beta = 0.1 N m s / rad``, ``L = 1 m``,
``D = 0.1 m``); helpers :func:`youngs_modulus_from_cp`, :func:`bending_stiffness_from_sp`,
:func:`material_damping_from_cp`, :func:`damping_from_sp`, :func:`params_from_sp`.

Coordinates (planar, monomial bending basis): CP's curvature is per unit normalised length ``s``,
SP's per metre, so ``kappa_CP(s) = L k_z(s L)`` and ``theta_i = L^{i+1} q_i`` (``theta_r``
unchanged): ``q_CP = T q_SP`` with ``T = diag(1, L, L^2, ..., L^n)`` (:func:`cp_sp_scaling`), and
``M_SP = T^T M_CP T``, ``C_SP = T^T C_CP T``, ``G_SP = T^T G_CP``, ``K_SP = T^T K_CP T``,
``D_SP = T^T D_CP T``. The paper's eq. (42), ``theta_i = L^i q_i``, equates the two curvatures
without the factor ``L`` that converts per-metre to per-unit-``s``; it agrees only for ``L = 1``.

Accuracy and cost
-----------------
The defaults (``intervals = 8 P`` = 32 for ``n = 2``, ``gauss = 4``, ``magnus = 6``: 160 Magnus steps)
agree with CP to ~1e-10 relative in ``M, C, G`` over ``|theta| <= 10`` (the acceptance bound is 1e-9;
``scripts/sp_convergence.py`` prints the table). The error falls as ``h^magnus`` (and as
``h^(2 gauss)`` for the rod's quadrature), so much coarser grids are enough for moderate states:
``intervals=4, gauss=2`` (12 steps) gives ~1e-6 at ``|theta| <= 3`` and ~1e-3 at ``|theta| <= 10``,
at about a tenth of the cost. Magnus order 4 needs ~500 steps for 1e-9 at ``|theta| = 10``.

Resolution limit: a Magnus step is meaningful only while it rotates the section by less than
``pi`` (the convergence bound of the Magnus series). The rotation of step ``j`` is at most
``|q| . phase_weights[j]``; beyond :data:`STEP_ANGLE_LIMIT` every method raises
:class:`~rsip.errors.NumericalError` naming the state (use more ``intervals``), and
:meth:`state_range_mask` says where the model (and its compiled kernel, the same grid) is valid.

With only planar modes (``kz, sx, sy``) and gravity in the plane the model runs a planar
specialisation (``engine="se2"``: complex positions, every Magnus step precomputed as a polynomial
in ``q``, no sequential products since SO(2) commutes); it is tested against the general SE(3)
engine (``engine="se3"``: jets through the Magnus formulas, closed-form ``exp`` / ``dexp`` /
``d dexp / dt``, a log-depth prefix product of the step exponentials). Large batches are
processed in cache-sized chunks.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.polynomial import legendre

from rsip import lie
from rsip.errors import NumericalError
from rsip.models.base import (
    ANGLE_LIMIT,
    DynamicsModel,
    _scaled_range_ok,
    check_pair,
    check_state,
    empty_batch,
)
from rsip.models.cp import legendre_to_monomial
from rsip.params import PAPER, Params, validate_range

__all__ = [
    "DEFAULT_REGULARIZATION",
    "MODES",
    "MODE_ALIASES",
    "StrainModel",
    "bending_stiffness_from_sp",
    "cp_from_sp",
    "cp_sp_scaling",
    "damping_from_sp",
    "material_damping_from_cp",
    "params_from_sp",
    "sp_from_cp",
    "youngs_modulus_from_cp",
]

MODES = ("kx", "ky", "kz", "sx", "sy", "sz")
"""Strain modes in twist order: torsion, bending about y, bending about z, elongation, shears."""

MODE_ALIASES = {
    "torsion": "kx",
    "bending_y": "ky",
    "bending_z": "kz",
    "elongation": "sx",
    "shear_y": "sy",
    "shear_z": "sz",
}
PLANAR_MODES = ("kz", "sx", "sy")
XI_REF = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
DEFAULT_REGULARIZATION = 1e-3  # kg/m, as CP
BASES = ("monomial", "legendre")
SECTIONS = ("strip", "disc")
CORIOLIS = ("christoffel", "eq28")
ENGINES = ("auto", "se2", "se3")
MAX_ORDER = 20
CHUNK_STEPS = 8192  # batch chunk size in states x Magnus steps (cache-sized)
SE2_MAX_TENSOR = 1 << 22  # planar engine only when its Magnus tensors stay below this size
# Resolution limit of one Magnus step: its rotation angle int |omega| dX must stay below pi, the
# convergence bound of the Magnus series; beyond it the step's twist is meaningless (the error
# of G against a 100x finer CP rule, default grid, order 6: 4e-9 m g L at 1 rad, 1.5e-6 at 2.8 rad,
# 1e-5 to 3e-4 beyond).
STEP_ANGLE_LIMIT = math.pi

# Defaults chosen to meet 1e-9 relative agreement with CP over |theta| <= 10 (tests/test_sp.py,
# scripts/sp_convergence.py).
DEFAULT_MAGNUS = 6
DEFAULT_GAUSS = 4
DEFAULT_INTERVALS_PER_POINT = 8  # intervals = this * P


# --- CP <-> SP mapping --------------------------------------------------------------------------
def _second_moment(D: float) -> float:
    D = validate_range("D", D, lo=0.0, lo_open=True)
    return math.pi * D**4 / 64.0


def youngs_modulus_from_cp(k: float, L: float, D: float) -> float:
    """``E = k L / J_z`` [Pa] (``k`` [N m / rad] is CP's bending stiffness coefficient, eq. 13)."""
    return validate_range("k", k, lo=0.0) * validate_range("L", L, lo=0.0, lo_open=True) / _second_moment(D)


def bending_stiffness_from_sp(E: float, L: float, D: float) -> float:
    """``k = E J_z / L`` [N m / rad], the inverse of :func:`youngs_modulus_from_cp`."""
    return validate_range("E", E, lo=0.0) * _second_moment(D) / validate_range("L", L, lo=0.0, lo_open=True)


def material_damping_from_cp(beta: float, L: float, D: float) -> float:
    """``beta_SP = beta L / (3 J_z)`` [Pa s] (the 3 from ``Upsilon``'s bending entries)."""
    return validate_range("beta", beta, lo=0.0) * validate_range("L", L, lo=0.0, lo_open=True) / (
        3.0 * _second_moment(D)
    )


def damping_from_sp(beta_sp: float, L: float, D: float) -> float:
    """``beta = 3 beta_SP J_z / L`` [N m s / rad], the inverse of :func:`material_damping_from_cp`."""
    return 3.0 * validate_range("beta_sp", beta_sp, lo=0.0) * _second_moment(D) / validate_range(
        "L", L, lo=0.0, lo_open=True
    )


def params_from_sp(E: float, beta_sp: float, **fields) -> Params:
    """A :class:`~rsip.params.Params` whose ``k`` and ``beta`` reproduce SP's ``E`` and
    ``beta_SP`` (other fields as given, defaults otherwise); ``Params.youngs_modulus`` and
    ``Params.material_damping`` then return ``E`` and ``beta_SP``."""
    if "k" in fields or "beta" in fields:
        raise ValueError("params_from_sp sets k and beta from E and beta_sp; do not pass them")
    base = Params(**fields)
    return base.replace(
        k=bending_stiffness_from_sp(E, base.L, base.D), beta=damping_from_sp(beta_sp, base.L, base.D)
    )


def cp_sp_scaling(L: float, n: int) -> np.ndarray:
    """``T = diag(1, L, L^2, ..., L^n)`` with ``q_CP = T q_SP`` (planar bending, monomial basis),
    ``(n + 1, n + 1)``. ``M_SP = T^T M_CP T`` and likewise ``C, K, D``; ``G_SP = T^T G_CP``."""
    L = validate_range("L", L, lo=0.0, lo_open=True)
    return np.diag(np.concatenate([[1.0], L ** np.arange(1, n + 1)]))


def sp_from_cp(theta, L: float) -> np.ndarray:
    """SP coordinates from CP's ``[theta_r, theta_0, ..]``: ``q_i = theta_i / L^{i+1}``, ``(..., nq)``.
    (Velocities map the same way.)"""
    theta = np.asarray(theta, dtype=float)
    return theta / np.diag(cp_sp_scaling(L, theta.shape[-1] - 1))


def cp_from_sp(q, L: float) -> np.ndarray:
    """CP coordinates from SP's ``[theta_r, q_0, ..]``: ``theta_i = L^{i+1} q_i``, ``(..., nq)``."""
    q = np.asarray(q, dtype=float)
    return q * np.diag(cp_sp_scaling(L, q.shape[-1] - 1))


def _phi_taylor(n: int = 16) -> np.ndarray:
    """Taylor coefficients of ``phi, phi', phi''`` (``phi(w) = sum (i w)^k / (k + 1)!``) as a real
    ``(n, 6)`` table: columns ``(re, im)`` of each, so that ``powers @ table`` views as complex."""
    c = np.array([1j**k / math.factorial(k + 1) for k in range(n + 2)])
    k = np.arange(n)
    cols = [c[:n], (k + 1) * c[1 : n + 1], (k + 1) * (k + 2) * c[2 : n + 2]]
    return np.stack([v for col in cols for v in (col.real, col.imag)], axis=-1)


_PHI_TAYLOR = _phi_taylor()


# --- algebra-valued helpers for the Magnus formulas ----------------------------------------------
class _Poly:
    """Polynomial in ``q`` with Lie-algebra coefficients, one array per degree ``r``:
    ``terms[r]`` of shape ``(S, d, nq, ..., nq)`` (``r`` trailing q axes); used once per model to
    turn the Magnus formulas of every sub-step into polynomials in ``q``."""

    def __init__(self, terms: dict[int, np.ndarray], f: np.ndarray):
        self.terms = terms
        self.f = f  # structure constants [a, b]_k = f_kij a_i b_j

    def __add__(self, other: _Poly) -> _Poly:
        out = dict(self.terms)
        for r, a in other.terms.items():
            out[r] = out[r] + a if r in out else a
        return _Poly(out, self.f)

    def __sub__(self, other: _Poly) -> _Poly:
        return self + (-1.0) * other

    def __rmul__(self, c: float) -> _Poly:
        return _Poly({r: c * a for r, a in self.terms.items()}, self.f)

    def bracket(self, other: _Poly) -> _Poly:
        out: dict[int, np.ndarray] = {}
        letters = "abcdefghmnop"
        for r1, a in self.terms.items():
            for r2, b in other.terms.items():
                ia, ib = letters[:r1], letters[r1 : r1 + r2]
                c = np.einsum(f"kij,si{ia},sj{ib}->sk{ia}{ib}", self.f, a, b)
                r = r1 + r2
                out[r] = out[r] + c if r in out else c
        return _Poly(out, self.f)


class _Jet:
    """A twist field with its derivatives: ``v (..., S, 6)``, ``dq = dv/dq (..., S, nq, 6)``,
    ``dt = dv/dt (..., S, 6)`` and ``dqt = d^2 v / dq dt (..., S, nq, 6)`` (``None`` = zero)."""

    __slots__ = ("dq", "dqt", "dt", "v")

    def __init__(self, v, dq, dt=None, dqt=None):
        self.v, self.dq, self.dt, self.dqt = v, dq, dt, dqt

    @staticmethod
    def _add(a, b):
        if a is None:
            return b
        if b is None:
            return a
        return a + b

    def __add__(self, o: _Jet) -> _Jet:
        return _Jet(self.v + o.v, self.dq + o.dq, self._add(self.dt, o.dt), self._add(self.dqt, o.dqt))

    def __sub__(self, o: _Jet) -> _Jet:
        return self + (-1.0) * o

    def __rmul__(self, c: float) -> _Jet:
        return _Jet(
            c * self.v, c * self.dq,
            None if self.dt is None else c * self.dt, None if self.dqt is None else c * self.dqt,
        )


def _jet_bracket(a: _Jet, b: _Jet) -> _Jet:
    br = lie.bracket
    av, bv = a.v[..., None, :], b.v[..., None, :]
    v = br(a.v, b.v)
    dq = br(a.dq, bv) + br(av, b.dq)
    dt = dqt = None
    if a.dt is not None:
        dt = br(a.dt, b.v) + br(a.v, b.dt)
        dqt = br(a.dq, b.dt[..., None, :]) + br(a.dt[..., None, :], b.dq)
        if a.dqt is not None:
            dqt = dqt + br(a.dqt, bv)
        if b.dqt is not None:
            dqt = dqt + br(av, b.dqt)
    return _Jet(v, dq, dt, dqt)


def _se2_structure() -> np.ndarray:
    """Structure constants of se(2) in the coordinates ``(w, v_x, v_y)`` (se(3) rows 2, 3, 4)."""
    f = np.zeros((3, 3, 3))
    f[1, 0, 2], f[1, 2, 0] = -1.0, 1.0
    f[2, 0, 1], f[2, 1, 0] = 1.0, -1.0
    return f


def _symmetrize(a: np.ndarray, r: int) -> np.ndarray:
    """Symmetrize the last ``r`` axes."""
    if r < 2:
        return a
    lead = a.ndim - r
    perms = list(itertools.permutations(range(lead, a.ndim)))
    return sum(np.transpose(a, tuple(range(lead)) + p) for p in perms) / len(perms)


def _mm(X: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``X @ W`` for a constant 2-D ``W`` as one GEMM over all leading axes of ``X``."""
    return (X.reshape(-1, X.shape[-1]) @ W).reshape(X.shape[:-1] + (W.shape[-1],))


def _apply(A: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Apply ``A (..., S, 6, 6)`` to every row of ``X (..., S, nq, 6)``: ``X @ A^T``."""
    return X @ np.swapaxes(A, -1, -2)


def _flat(X: np.ndarray) -> np.ndarray:
    """``(..., K, nq, 6) -> (..., nq, K * 6)`` so that sums over nodes become one matmul."""
    X = np.swapaxes(X, -3, -2)
    return X.reshape(X.shape[:-2] + (-1,))


# --- the model --------------------------------------------------------------------------------
class StrainModel(DynamicsModel):
    """SP model of the R-SIP (paper Section III-B); same contract as :class:`CurvatureModel`.

    Args:
      params: physical parameters (``E = params.youngs_modulus``, ``beta_SP = params.material_damping``).
      modes: active strain modes and their polynomial orders: a mapping ``{mode: order}`` or a
        sequence of modes (each of order ``params.n - 1``). Modes: ``kx ky kz sx sy sz`` or the
        aliases in :data:`MODE_ALIASES`. Default ``{"kz": params.n - 1}`` (eq. 17).
      basis: ``"monomial"`` (``X^k``, default) or ``"legendre"`` (``P_k(2 X / L - 1)``).
      intervals: number of equal intervals (a multiple of ``regularization_points``); default
        ``8 P``.
      gauss: Gauss-Legendre points per interval (default 4).
      magnus: Magnus order, 2, 4 (Zanna, SoRoSim) or 6 (default).
      section: section inertia of every mass element, ``"strip"`` (default, CP's) or ``"disc"``.
      poisson: Poisson ratio ``nu`` in ``(-1, 0.5]`` for ``G = E / (2 (1 + nu))``; default 0.5.
      youngs_modulus, material_damping: override ``params.youngs_modulus`` [Pa] and
        ``params.material_damping`` [Pa s].
      regularization: rod line density [kg/m] of :attr:`regularized` when ``params.rho == 0``.
      regularization_points: ``P``, the number of regularization masses (default ``2 params.n``).
      gravity_direction: unit vector of gravity in the inertial frame (default
        ``-[sin phi, cos phi, 0]`` from ``params.phi``); a z component makes the model 3D.
      coriolis: ``"christoffel"`` (default) or ``"eq28"`` (see the module notes).
      formulation: ``"auto"`` (planar specialisation when possible: planar modes, gravity in the
        plane, Magnus tensors below ``SE2_MAX_TENSOR`` entries), ``"se2"`` or ``"se3"``; the
        chosen one is :attr:`formulation` (only ``"se2"`` has a compiled form).
      engine: the former name of ``formulation`` (an alias; give one of the two).
      actuators: normalised abscissae of embedded torque actuators about the local z axis (as CP's
        ``A_R(s_a)``, eq. 14); planar engine only.
    """

    name = "SP"

    def __init__(
        self,
        params: Params = PAPER,
        *,
        modes: Mapping[str, int] | Sequence[str] | None = None,
        basis: str = "monomial",
        intervals: int | None = None,
        gauss: int = DEFAULT_GAUSS,
        magnus: int = DEFAULT_MAGNUS,
        section: str = "strip",
        poisson: float = 0.5,
        youngs_modulus: float | None = None,
        material_damping: float | None = None,
        regularization: float = DEFAULT_REGULARIZATION,
        regularization_points: int | None = None,
        gravity_direction: Sequence[float] | None = None,
        coriolis: str = "christoffel",
        engine: str = "auto",
        actuators: Sequence[float] = (),
        formulation: str | None = None,
    ) -> None:
        if formulation is not None:
            if engine != "auto" and engine != formulation:
                raise ValueError(f"formulation={formulation!r} and its alias engine={engine!r} disagree; give one")
            engine = formulation
        if not isinstance(params, Params):
            raise ValueError(f"params must be a rsip.Params, got {type(params).__name__}")
        self.params = params
        self.modes = self._parse_modes(modes, params)
        if basis not in BASES:
            raise ValueError(f"basis must be one of {BASES}, got {basis!r}")
        self.basis = basis
        if section not in SECTIONS:
            raise ValueError(f"section must be one of {SECTIONS}, got {section!r}")
        self.section = section
        if coriolis not in CORIOLIS:
            raise ValueError(f"coriolis must be one of {CORIOLIS}, got {coriolis!r}")
        self.coriolis = coriolis
        if magnus not in lie.MAGNUS_ORDERS:
            raise ValueError(f"magnus (the Magnus order) must be one of {lie.MAGNUS_ORDERS}, got {magnus!r}")
        self.magnus = int(magnus)
        self.gauss = self._positive_int("gauss", gauss)
        P = 2 * params.n if regularization_points is None else regularization_points
        self.regularization_points = self._positive_int("regularization_points", P)
        if intervals is None:
            intervals = DEFAULT_INTERVALS_PER_POINT * self.regularization_points
        self.intervals = self._positive_int("intervals", intervals)
        self.regularization = validate_range("regularization", regularization, lo=0.0, hi=1e6)
        if self.regularization > 0.0 and self.intervals % self.regularization_points:
            raise ValueError(
                f"intervals = {self.intervals} must be a multiple of regularization_points = "
                f"{self.regularization_points} (the regularization masses sit on interval ends)"
            )
        self.poisson = validate_range("poisson", poisson, lo=-1.0, lo_open=True, hi=0.5)
        if params.D <= 0.0:
            raise ValueError("Params.D must be > 0 for SP: the section properties A, J come from D")
        E = params.youngs_modulus if youngs_modulus is None else youngs_modulus
        self.youngs_modulus = validate_range("youngs_modulus", E, lo=0.0, hi=1e13)
        b = params.material_damping if material_damping is None else material_damping
        self.material_damping = validate_range("material_damping", b, lo=0.0, hi=1e13)
        self.shear_modulus = self.youngs_modulus / (2.0 * (1.0 + self.poisson))
        if gravity_direction is None:
            gd = np.array([-math.sin(params.phi), -math.cos(params.phi), 0.0])
        else:
            gd = np.asarray(gravity_direction, dtype=float).reshape(-1)
            nrm = np.linalg.norm(gd) if gd.shape == (3,) else 0.0
            if gd.shape != (3,) or not np.all(np.isfinite(gd)) or nrm == 0.0:
                raise ValueError(f"gravity_direction must be a finite non-zero 3-vector, got {gravity_direction!r}")
            gd = gd / nrm
        self.gravity_direction = gd
        self._gvec = params.g * gd
        if engine not in ENGINES:
            raise ValueError(f"formulation (engine) must be one of {ENGINES}, got {engine!r}")
        planar_ok = all(m in PLANAR_MODES for m in self.modes) and gd[2] == 0.0 and coriolis == "christoffel"
        if engine == "se2" and not planar_ok:
            raise ValueError(
                "engine='se2' needs planar modes only (kz, sx, sy), gravity in the x-y plane and "
                "coriolis='christoffel'"
            )
        self._engine_arg = engine
        self.engine = ("se2" if planar_ok else "se3") if engine == "auto" else engine
        self.actuators = tuple(
            validate_range(f"actuators[{j}]", s, lo=0.0, hi=1.0) for j, s in enumerate(actuators)
        )
        if self.actuators and self.engine != "se2":
            raise ValueError("actuators are supported by the planar engine only (engine='se2')")
        self._reg_density = 0.0
        self._reg_model: StrainModel | None = None
        self._build()

    # --- construction helpers -----------------------------------------------------------------
    @staticmethod
    def _positive_int(name: str, v) -> int:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        return int(v)

    @staticmethod
    def _parse_modes(modes, params: Params) -> dict[str, int]:
        if modes is None:
            modes = {"kz": params.n - 1}
        elif isinstance(modes, str):
            raise ValueError(f"modes must be a mapping {{mode: order}} or a sequence of modes, got {modes!r}")
        elif not isinstance(modes, Mapping):
            modes = {m: params.n - 1 for m in modes}
        out: dict[str, int] = {}
        for name, order in modes.items():
            canon = MODE_ALIASES.get(name, name)
            if canon not in MODES:
                raise ValueError(
                    f"unknown strain mode {name!r}; valid modes are {MODES} "
                    f"or the aliases {tuple(MODE_ALIASES)}"
                )
            if canon in out:
                raise ValueError(f"strain mode {canon!r} given twice (as {name!r})")
            if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
                raise ValueError(f"order of strain mode {name!r} must be an integer, got {order!r}")
            if not 0 <= order <= MAX_ORDER:
                raise ValueError(
                    f"order of strain mode {name!r} must be in [0, {MAX_ORDER}], got {order}"
                )
            out[canon] = int(order)
        return {m: out[m] for m in MODES if m in out}

    def _basis(self, X) -> np.ndarray:
        """Strain basis ``B_xi(X)`` padded with a zero ``theta_r`` column, ``(len(X), 6, nq)``."""
        X = np.asarray(X, dtype=float).reshape(-1)
        B = np.zeros((X.size, 6, self.nq))
        col = 1
        for m, order in self.modes.items():
            row = MODES.index(m)
            if self.basis == "monomial":
                V = X[:, None] ** np.arange(order + 1)
            else:
                V = legendre.legvander(2.0 * X / self.params.L - 1.0, order)
            B[:, row, col : col + order + 1] = V
            col += order + 1
        return B

    def base_curvature(self, q) -> np.ndarray:
        """``xi_kz(0) = B_kz(0) . q`` [1/m] (the base's bending strain, in any basis and with any
        other modes), ``(...,)``; ``q[..., 1]`` without a ``kz`` mode."""
        if "kz" not in self.modes:
            return super().base_curvature(q)
        q = check_state("q", q, self.nq)
        return q @ self._basis([0.0])[0, MODES.index("kz")]

    def cp_coordinate_map(self) -> np.ndarray | None:
        """``T (nq, nq)`` with ``q_CP = T q``: the paper's CP coordinates ``[theta_r, theta_0, ..]``
        (monomial curvature per unit normalised length) of this model's, for bending only
        (``modes = {"kz": order}``): ``kappa_CP(s) = L k_z(s L)``, so ``T = diag(1, L, .., L^{n})``
        in the monomial basis (:func:`cp_sp_scaling`) and ``T = diag(1, L C)`` in the Legendre one
        (``C`` the powers of ``s`` of ``P_k(2 s - 1)``, :func:`rsip.models.cp.legendre_to_monomial`).
        ``None`` with any other mode (shear, twist, out-of-plane bending): no CP coordinates
        describe those."""
        if set(self.modes) != {"kz"}:
            return None
        n = self.modes["kz"] + 1
        if self.basis == "monomial":
            return cp_sp_scaling(self.params.L, n)
        T = legendre_to_monomial(n)
        T[1:, 1:] *= self.params.L
        return T

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        """Names of the generalized coordinates, ``("theta_r", "kz_0", "kz_1", ...)``."""
        names = ["theta_r"]
        for m, order in self.modes.items():
            names += [f"{m}_{k}" for k in range(order + 1)]
        return tuple(names)

    @property
    def section_inertia(self) -> np.ndarray:
        """Rotational inertia per unit mass about the section's ``(x, y, z)`` axes [m^2]."""
        D2 = self.params.D**2
        if self.section == "strip":
            return np.array([D2 / 6.0, D2 / 12.0, D2 / 12.0])
        return np.array([D2 / 8.0, D2 / 16.0, D2 / 16.0])

    def _build(self) -> None:
        p = self.params
        L, N, ng = p.L, self.intervals, self.gauss
        self._nq = 1 + sum(o + 1 for o in self.modes.values())
        gx, gw = legendre.leggauss(ng)
        hI = L / N
        X = [0.0]
        wq = [0.0]
        for i in range(N):
            X += list(hI * (i + (gx + 1.0) / 2.0)) + [hI * (i + 1)]
            wq += list(gw * hI / 2.0) + [0.0]
        self._X = np.array(X)  # nodes (K,)
        self._wq = np.array(wq)  # quadrature weights at the Gauss nodes
        K = self._X.size
        self._K_nodes = K
        h = np.diff(self._X)
        self._h = h
        S = h.size
        c = lie.magnus_points(self.magnus)
        Xm = self._X[:-1, None] + h[:, None] * c  # (S, m)
        Bm = self._basis(Xm.reshape(-1)).reshape(S, c.size, 6, self.nq)
        # scaled samples h xi = (h B) q + h xi*; jets store the q axis before the twist axis
        self._hB = np.swapaxes(h[:, None, None, None] * Bm, -1, -2)  # (S, m, nq, 6)
        self._hxi0 = h[:, None] * XI_REF  # (S, 6)
        self._hBflat = [np.moveaxis(self._hB[:, i], 1, 0).reshape(self.nq, -1) for i in range(c.size)]
        self._tip_node = K - 1
        # validated range (check_state_range): the rotation of step j is at most
        # |q| . phase_weights[j] (h times the largest angular strain of each coordinate's basis
        # over the step's Magnus points); |alpha| <= |q| . angle_weights (theta_r plus all steps)
        self.phase_weights = np.max(np.linalg.norm(self._hB[..., :3], axis=-1), axis=1)  # (S, nq)
        self.phase_limit = STEP_ANGLE_LIMIT
        self.angle_weights = self.phase_weights.sum(axis=0)
        self.angle_weights[0] = 1.0
        self.angle_limit = ANGLE_LIMIT
        # coordinates whose strain varies along a step: with all of them zero the strain is
        # constant on every step and one exponential is exact at any angle (Magnus error 0)
        spread = np.ptp(self._hB[..., :3], axis=1) / np.maximum(h, 1e-300)[:, None, None]
        self.varying_coordinates = np.any(spread > 1e-12 * (1.0 + np.abs(self._hB[..., :3]).max()), axis=(0, 2))
        self.varying_coordinates.setflags(write=False)
        self._range_W = np.concatenate([self.phase_weights, self.angle_weights[None]], axis=0).T
        self._range_Ws = np.ascontiguousarray(self._range_W / np.concatenate(
            [np.full(len(self.phase_weights), self.phase_limit), [self.angle_limit]]))
        self._range_wmax = self._range_Ws.max(axis=1)
        for a in (self.phase_weights, self.angle_weights, self._range_W, self._range_Ws, self._range_wmax):
            a.setflags(write=False)
        self._build_stiffness()
        self._build_masses()
        if self.engine == "se2" and self._se2_tensor_size() > SE2_MAX_TENSOR:
            if self._engine_arg == "se2":
                raise ValueError(
                    f"engine='se2': the Magnus polynomials need {self._se2_tensor_size():.3g} entries "
                    f"(> {SE2_MAX_TENSOR:.3g}); lower the orders or use engine='se3'"
                )
            self.engine = "se3"
        if self.engine == "se2":
            self._build_se2()
        A = [np.eye(self.nq)[0]]
        if self.actuators:
            A += list(self._planar_angle_jacobian(np.array(self.actuators)))
        self._A = np.stack(A, axis=-1)
        for a in (self._K, self._D, self._A):
            a.setflags(write=False)

    def _build_stiffness(self) -> None:
        p = self.params
        A = p.section_area
        Jz = p.second_moment
        Jx = 2.0 * Jz
        E, G, b = self.youngs_modulus, self.shear_modulus, self.material_damping
        Sigma = np.array([G * Jx, E * Jz, E * Jz, E * A, G * A, G * A])
        Ups = b * np.array([Jx, 3 * Jz, 3 * Jz, 3 * A, A, A])
        deg = 2 * max(self.modes.values(), default=0)
        x, w = legendre.leggauss(deg // 2 + 2)
        Xq = p.L * (x + 1.0) / 2.0
        B = self._basis(Xq)
        wq = w * p.L / 2.0
        self._K = np.einsum("k,kai,a,kaj->ij", wq, B, Sigma, B)
        self._D = np.einsum("k,kai,a,kaj->ij", wq, B, Ups, B)
        self._K[0, 0] = p.k_r
        self._D[0, 0] = p.beta_r

    def _build_masses(self) -> None:
        """Mass nodes (indices into the node grid) and their masses without the tip mass."""
        p = self.params
        K = self._K_nodes
        mu = np.zeros(K)
        if p.rho > 0.0:
            mu += p.rho * self._wq
        if self._reg_density > 0.0:
            P = self.regularization_points
            step = (self.intervals // P) * (self.gauss + 1)
            mu[step * np.arange(1, P + 1)] += self._reg_density * p.L / P
        mask = mu > 0.0
        mask[self._tip_node] = True
        self._mk = np.flatnonzero(mask)  # mass nodes (>= 1)
        self._mu0 = mu[self._mk]
        self._tip_pos = int(np.flatnonzero(self._mk == self._tip_node)[0])

    def _mu(self, dm) -> np.ndarray:
        """Masses at the mass nodes, ``(..., Km)``; ``dm`` may be an array of the batch's shape."""
        dm = self._dm(dm)
        if np.ndim(dm) == 0:
            mu = self._mu0.copy()
            mu[self._tip_pos] += self.params.m + dm
            return mu
        mt = self.params.m + np.asarray(dm, dtype=float)
        mu = np.broadcast_to(self._mu0, mt.shape + self._mu0.shape).copy()
        mu[..., self._tip_pos] += mt
        return mu

    # --- the planar specialisation: precomputed Magnus polynomials ----------------------------------
    def _se2_tensor_size(self) -> int:
        """Entries of the planar Magnus tensor: ``S (nq + 1)^r`` with ``r`` = bracket depth of the
        Magnus formula (0, 1, 3 for orders 2, 4, 6) plus one if ``v`` depends on ``q``."""
        depth = {2: 0, 4: 1, 6: 3}[self.magnus]
        r = max(1, depth + (1 if ("sx" in self.modes or "sy" in self.modes) else 0))
        return self._h.size * (self.nq + 1) ** r

    def _build_se2(self) -> None:
        """Precompute the planar engine: every Magnus step as a polynomial in ``q``.

        In se(2) the bracket of two twists is a pure translation, so ``Omega_w = Zw1 q`` is
        linear (the Gauss rule of ``k_z``) and ``Omega_v`` (complex ``v_x + i v_y``) a polynomial
        of degree ``r <= 4``, stored as a symmetric homogeneous tensor ``T`` in ``x = [1, q]``:
        ``Omega_v = T(x, .., x)``, gradient ``r T(., x, ..)``, ``D^2 Omega_v [qd] = r (r-1) T(., xd, x, ..)``.
        """
        f = _se2_structure()
        rows = [2, 3, 4]
        hB = self._hB[..., rows]  # (S, m, nq, 3)
        pts = [
            _Poly({0: self._hxi0[:, rows], 1: np.swapaxes(hB[:, i], -1, -2)}, f)
            for i in range(hB.shape[1])
        ]
        Z = lie.magnus_combine(pts, self.magnus, br=lambda a, b: a.bracket(b))
        terms = {r: a for r, a in Z.terms.items() if np.any(a != 0.0)}
        for r, a in terms.items():
            if r != 1 and np.any(a[:, 0] != 0.0):
                raise AssertionError("se(2) Magnus step with a nonlinear angle")  # brackets translate
        S, nq = self._h.size, self.nq
        n1 = nq + 1
        zw = terms[1][:, 0] if 1 in terms else np.zeros((S, nq))
        self._Zw1 = zw  # (S, nq)
        cv = {r: a[:, 1] + 1j * a[:, 2] for r, a in terms.items()}
        r = max(max(cv), 1)  # <= 4 (order 6 with stretch or shear modes)
        T = np.zeros((S,) + (n1,) * r, complex)
        for d, c in cv.items():
            blk = (slice(None),) + (0,) * (r - d) + (slice(1, None),) * d
            B = np.zeros_like(T)
            B[blk] = c
            T += _symmetrize(B, r)
        self._r = r
        N3 = n1**r

        T3 = T.reshape(S, N3).T  # (N3, S); real weights with (re, im) pairs -> complex views
        self._W3 = np.stack([T3.real, T3.imag], axis=-1).reshape(N3, 2 * S)
        T2 = np.moveaxis(T.reshape(S, n1, n1 ** (r - 1)), -1, 0)  # (N2, S, n1)
        self._W2 = np.stack([T2.real, T2.imag], axis=-1).reshape(T2.shape[0], -1)
        A = np.zeros((self._K_nodes, nq))
        A[:, 0] = 1.0
        A[1:] += np.cumsum(zw, axis=0)
        self._A_nodes = A  # angle Jacobian at the nodes (constant)
        self._A_steps = A[:-1]
        self._AZ = np.concatenate([A[:-1].T, zw.T], axis=1)  # (nq, 2 S)
        iz = self.section_inertia[2]
        Am = A[self._mk]
        self._Irot0 = iz * np.einsum("k,ki,kj->ij", self._mu0, Am, Am)
        self._Irot_tip = iz * np.outer(A[self._tip_node], A[self._tip_node])

    def _features(self, q, qd):
        """Monomial features of ``x = [1, q]`` and ``xd = [0, qd]`` for the Magnus polynomials
        (derivative factors included): rows of ``F3 (..., c3, n1^r)`` give the value,
        ``r T(xd, x, ..)`` and ``r (r-1) T(xd, xd, x, ..)``; rows of ``F2 (..., c2, n1^(r-1))``
        the gradient ``r T(., x, ..)`` and ``r (r-1) T(., xd, x, ..)``."""
        r = self._r
        lead = q.shape[:-1]
        x = np.concatenate([np.ones(lead + (1,)), q], axis=-1)

        def outer(a, b):
            return (a[..., :, None] * b[..., None, :]).reshape(lead + (-1,))

        xk = [np.ones(lead + (1,))]
        for _ in range(r):
            xk.append(outer(xk[-1], x))
        if qd is None:
            return xk[r][..., None, :], r * xk[r - 1][..., None, :]
        xd = np.concatenate([np.zeros(lead + (1,)), qd], axis=-1)
        if r == 1:
            F3 = np.stack([xk[1], xd], axis=-2)
            return F3, xk[0][..., None, :]
        d1 = outer(xk[r - 2], xd)
        F3 = np.stack([xk[r], r * outer(xk[r - 1], xd), r * (r - 1) * outer(d1, xd)], axis=-2)
        F2 = np.stack([r * xk[r - 1], r * (r - 1) * d1], axis=-2)
        return F3, F2

    def _zv_eval(self, q, qd):
        """``Omega_v`` per step ``(..., S)``, its gradient ``(..., S, nq)`` and, with ``qd``,
        ``d Omega_v / dt``, ``qd^T H qd`` ``(..., S)`` and ``H qd`` ``(..., S, nq)``."""
        S, n1 = self._h.size, self.nq + 1
        F3, F2 = self._features(q, qd)
        V = _mm(F3, self._W3).view(complex)  # (..., c3, S)
        G = _mm(F2, self._W2).view(complex).reshape(F2.shape[:-1] + (S, n1))
        zv, dzv = V[..., 0, :], G[..., 0, :, 1:]
        if qd is None:
            return zv, dzv, None, None, None
        if self._r == 1:
            return zv, dzv, V[..., 1, :], np.zeros_like(zv), np.zeros(dzv.shape, complex)
        return zv, dzv, V[..., 1, :], V[..., 2, :], G[..., 1, :, 1:]

    def _phi(self, w):
        """``phi, phi', phi''`` of the step angles (:func:`rsip.lie.se2_phi`); Taylor polynomials
        through one matmul when every ``|w| <= 0.5`` (error < 1e-17), ``(..., S)`` each."""
        if w.size and np.max(np.abs(w)) > 0.5:
            return lie.se2_phi(w)
        n = _PHI_TAYLOR.shape[0]
        if w.size <= 4096:  # few calls for small batches
            out = np.vander(w.reshape(-1), n, increasing=True) @ _PHI_TAYLOR
        else:  # row-wise powers are faster than vander's accumulate on large arrays
            P = np.empty((n,) + w.shape)
            P[0] = 1.0
            P[1] = w
            for k in range(2, n):
                np.multiply(P[k - 1], w, out=P[k])
            out = P.reshape(n, -1).T @ _PHI_TAYLOR
        out = out.view(complex).reshape(w.shape + (3,))
        return out[..., 0], out[..., 1], out[..., 2]

    def _se2_terms(self, q, qd, dm, need):
        """Planar ``M``, ``C``, ``c = C qd``, ``G``, ``U`` from world-frame point Jacobians:
        ``p_k = sum_{j<k} u_j dp_j``, ``u_j = exp(i a_j)``, ``dp_j = Omega_v phi(Omega_w)``."""
        S = self._h.size
        A, Zw1, mk = self._A_steps, self._Zw1, self._mk - 1
        want_d = "C" in need or "c" in need
        if want_d:
            az = _mm(np.stack([q, qd], axis=-2), self._AZ)
            ad_, zwd = az[..., 1, :S], az[..., 1, S:]
        else:
            az = _mm(q, self._AZ)[..., None, :]
        a, zw = az[..., 0, :S] + math.pi / 2.0, az[..., 0, S:]
        u = np.empty(a.shape, complex)
        uv = u.view(float).reshape(a.shape + (2,))
        np.cos(a, out=uv[..., 0])
        np.sin(a, out=uv[..., 1])
        phi, phi1, phi2 = self._phi(zw)
        zv, dzv, zvd, zvhh, hzv = self._zv_eval(q, qd if want_d else None)
        dp = zv * phi
        uphi = u * phi
        g1 = u * zv * phi1
        F = (1j * u * dp)[..., None] * A + uphi[..., None] * dzv + g1[..., None] * Zw1
        J = np.cumsum(F, axis=-2)[..., mk, :]  # (..., Km, nq) = d p_k / dq
        mu = self._mu(dm)
        out = {}
        if "M" in need:
            Jw = J * np.sqrt(mu)[..., None]
            mt = np.asarray(self.params.m + self._dm(dm), dtype=float)[..., None, None]
            out["M"] = (np.swapaxes(Jw.conj(), -1, -2) @ Jw).real + self._Irot0 + mt * self._Irot_tip
        if want_d:
            dpd = phi * zvd + zv * phi1 * zwd
            if "C" in need:
                e = zvd * phi1 + zv * phi2 * zwd
                Fd = (
                    1j * ad_[..., None] * F
                    + (1j * u * dpd)[..., None] * A
                    + (u * phi1 * zwd)[..., None] * dzv + uphi[..., None] * hzv
                    + (u * e)[..., None] * Zw1
                )
                Jd = np.cumsum(Fd, axis=-2)[..., mk, :]
                out["C"] = (np.swapaxes(J.conj(), -1, -2) @ (mu[..., None] * Jd)).real
            if "c" in need:
                ddq = phi * zvhh + (2.0 * phi1 * zvd + zv * phi2 * zwd) * zwd
                Fdq = u * (2j * ad_ * dpd - dp * ad_**2 + ddq)
                Jdq = np.cumsum(Fdq, axis=-1)[..., mk]
                out["c"] = ((mu * Jdq)[..., None, :] @ J.conj())[..., 0, :].real
        if "Jtip" in need:
            Jt = J[..., self._tip_pos, :]
            out["Jtip"] = np.stack([Jt.real, Jt.imag], axis=-2)
        gc = self._gvec[0] + 1j * self._gvec[1]
        if "G" in need:
            out["G"] = -(np.conj(gc) * (mu[..., None, :] @ J)[..., 0, :]).real
        if "U" in need:
            pos = np.cumsum(u * dp, axis=-1)[..., mk]
            out["U"] = -(np.conj(gc) * np.sum(mu * pos, axis=-1)).real
        return tuple(out[k] for k in need)

    # --- the general SE(3) engine ----------------------------------------------------------------
    def _base_pose(self, theta_r) -> np.ndarray:
        """``exp(xi_R theta_r) R_z(pi/2)`` (eq. 19 with the upright offset), ``(..., 4, 4)``."""
        a = np.asarray(theta_r) + math.pi / 2.0
        g = np.zeros(np.shape(a) + (4, 4))
        c, s = np.cos(a), np.sin(a)
        g[..., 0, 0], g[..., 0, 1], g[..., 1, 0], g[..., 1, 1] = c, -s, s, c
        g[..., 2, 2] = g[..., 3, 3] = 1.0
        return g

    def _steps(self, q, qd):
        """Magnus steps as jets: ``Omega (..., S, 6)``, ``dOmega/dq (..., S, nq, 6)`` and, with
        ``qd``, their time derivatives."""
        hB = self._hB
        m = hB.shape[1]
        pts = []
        for i in range(m):
            W = self._hBflat[i]
            v = (q @ W).reshape(q.shape[:-1] + self._hxi0.shape) + self._hxi0
            dt = None if qd is None else (qd @ W).reshape(v.shape)
            pts.append(_Jet(v, np.broadcast_to(hB[:, i], v.shape[:-1] + hB.shape[-2:]), dt))
        return lie.magnus_combine(pts, self.magnus, br=_jet_bracket)

    @staticmethod
    def _scan(E: np.ndarray) -> np.ndarray:
        """Prefix products ``E_0 E_1 ... E_k`` along axis -3 (Hillis-Steele, log2(S) batched steps)."""
        P = E.copy()
        d = 1
        S = P.shape[-3]
        while d < S:
            P[..., d:, :, :] = P[..., :-d, :, :] @ P[..., d:, :, :]
            d *= 2
        return P

    def _node_poses(self, q, Z=None) -> np.ndarray:
        """Poses at all nodes, ``(..., K, 4, 4)``."""
        if Z is None:
            Z = self._steps(q, None)
        g0 = self._base_pose(q[..., 0])
        P = self._scan(lie.exp_se3(Z.v))
        return np.concatenate([g0[..., None, :, :], g0[..., None, :, :] @ P], axis=-3)

    def _se3_kinematics(self, q, qd):
        """Body Jacobians at all nodes ``(..., K, nq, 6)`` (row ``i`` = column ``i`` of ``J``), the
        node poses, and with ``qd`` the body velocities ``(..., K, 6)`` and ``dJ/dt``."""
        Z = self._steps(q, qd)
        g = self._node_poses(q, Z)
        T = lie.dexp(Z.v)
        Sj = _apply(T, Z.dq)  # T(Omega) dOmega/dq
        AdG = lie.Ad(g[..., :-1, :, :])
        contrib = _apply(AdG, Sj)
        zero = np.zeros(contrib.shape[:-3] + (1,) + contrib.shape[-2:])
        Js = np.concatenate([zero, np.cumsum(contrib, axis=-3)], axis=-3)
        Js[..., 0, 2] = 1.0  # xi_R, the base joint, in the spatial frame
        AdI = lie.Ad_inv(g)
        J = _apply(AdI, Js)
        if qd is None:
            return g, J, None, None
        eta = (qd[..., None, None, :] @ J)[..., 0, :]
        Sd = _apply(lie.dexp_dot(Z.v, Z.dt), Z.dq)
        if Z.dqt is not None:
            Sd = Sd + _apply(T, Z.dqt)
        inner = _apply(lie.ad(eta[..., :-1, :]), Sj) + Sd
        contrib_d = _apply(AdG, inner)
        Jsd = np.concatenate([zero, np.cumsum(contrib_d, axis=-3)], axis=-3)
        Jd = _apply(AdI, Jsd) - _apply(lie.ad(eta), J)
        return g, J, eta, Jd

    def _se3_terms(self, q, qd, dm, need):
        want_d = "C" in need or "c" in need
        g, J, eta, Jd = self._se3_kinematics(q, qd if want_d else None)
        mk = self._mk
        g, J = g[..., mk, :, :], J[..., mk, :, :]
        mu = self._mu(dm)  # (..., Km)
        diag = np.concatenate([self.section_inertia, np.ones(3)])
        Mc = mu[..., None] * diag  # (..., Km, 6) diagonal of M_cal
        out = {}
        if "M" in need:
            Jt = _flat(J)
            out["M"] = (Jt * Mc.reshape(Mc.shape[:-2] + (1, -1))) @ np.swapaxes(Jt, -1, -2)
        if want_d:
            eta, Jd = eta[..., mk, :], Jd[..., mk, :, :]
            adE = lie.ad(eta)
            McM = Mc[..., :, None] * np.eye(6)
            if self.coriolis == "christoffel":
                Cb = 0.5 * (
                    McM @ adE - np.swapaxes(adE, -1, -2) @ McM
                    - lie.ad_transpose_operand(Mc * eta)
                )
            else:
                Cb = -np.swapaxes(adE, -1, -2) @ McM
            Cmat = _flat(J) @ np.swapaxes(_flat(Mc[..., None, :] * Jd + _apply(Cb, J)), -1, -2)
            if "C" in need:
                out["C"] = Cmat
            if "c" in need:
                out["c"] = (Cmat @ qd[..., None])[..., 0]
        if "G" in need:
            gb = mu[..., None] * (self._gvec @ g[..., :3, :3])  # mu R^T g_vec, (..., Km, 3)
            out["G"] = -np.sum((J[..., 3:] @ gb[..., None])[..., 0], axis=-2)
        if "U" in need:
            out["U"] = -np.sum(mu * (g[..., :3, 3] @ self._gvec), axis=-1)
        if "Jtip" in need:  # world-frame velocity of the tip point: R J_v
            t = self._tip_pos
            out["Jtip"] = (g[..., t, :3, :3] @ np.swapaxes(J[..., t, :, 3:], -1, -2))[..., :2, :]
        return tuple(out[k] for k in need)

    def _default_range_ok(self, q) -> bool:
        # one matmul and one max: the weights are scaled by their limits (NaN compares False)
        if _scaled_range_ok(q, self._range_Ws, self._range_wmax):
            return True
        return bool(np.all(self.state_range_mask(q)))

    def _check_range(self, q, where: str) -> None:
        """:class:`NumericalError` for states beyond the Magnus steps' resolution limit (non-finite
        states pass: NaN in, NaN out; forward_dynamics refuses them first)."""
        if not self._default_range_ok(q):
            self.check_state_range(np.where(np.isfinite(q), q, 0.0), where=where or f"{self.name}")

    def state_range_mask(self, q, *, compiled: bool = False) -> np.ndarray:
        """Where the model is validated, ``(...,)`` bool: every Magnus step rotates by at most
        :attr:`phase_limit` (``max |q| . phase_weights``; :data:`STEP_ANGLE_LIMIT` = pi, the
        Magnus series' convergence bound) and ``|alpha| <= angle_limit``. The same for the
        compiled kernels (``compiled`` changes nothing: SP has one discretisation). States whose
        :attr:`varying_coordinates` are all zero (constant strain on every step) are exact at any
        step angle and pass."""
        q = check_state("q", q, self.nq)
        a = np.abs(q) @ self._range_W
        steps_ok = np.all(a[..., :-1] <= self.phase_limit, axis=-1) | np.all(q[..., self.varying_coordinates] == 0.0,
                                                                               axis=-1)
        return np.all(np.isfinite(q), axis=-1) & steps_ok & (a[..., -1] <= self.angle_limit)

    def step_angle(self, q) -> np.ndarray:
        """Bound of the largest Magnus step rotation ``max_j |q| . phase_weights[j]`` [rad], ``(...,)``."""
        q = check_state("q", q, self.nq)
        return np.max(np.abs(q) @ self.phase_weights.T, axis=-1)

    def _range_bound_text(self, *, compiled: bool) -> str:
        return (f"every Magnus step rotates by <= {self.phase_limit:.4g} rad (max |q| . phase_weights; "
                f"{self.intervals} intervals x {self.gauss} Gauss points: more intervals resolve "
                f"stronger curvature) and |alpha| <= {self.angle_limit:g} rad")

    def _terms(self, q, qd, dm, need, where: str = ""):
        """Dispatch to the engine; large batches go in chunks of about ``CHUNK_STEPS`` state-steps,
        which keeps the per-step arrays in cache (3-4x faster than one pass over 1000 states)."""
        run = self._se2_terms if self.engine == "se2" else self._se3_terms
        if qd is not None and qd.shape != q.shape:
            q, qd = np.broadcast_arrays(q, qd)
        lead = q.shape[:-1]
        n = math.prod(lead)
        if n == 0:
            return empty_batch(lambda q1, qd1, dm1: run(q1, qd1, dm1, need), lead, self.nq,
                               qd is not None, dm)
        self._check_range(q, where)
        chunk = max(1, CHUNK_STEPS // self._h.size)
        if n <= chunk:
            return self._with_hub(run(q, qd, dm, need), need)
        q2 = q.reshape(n, -1)
        qd2 = None if qd is None else np.broadcast_to(qd, q.shape).reshape(n, -1)
        dm_arr = None if dm is None or np.ndim(dm) == 0 else np.broadcast_to(dm, lead).reshape(n)
        parts = []
        for i in range(0, n, chunk):
            sl = slice(i, i + chunk)
            parts.append(run(q2[sl], None if qd2 is None else qd2[sl], dm if dm_arr is None else dm_arr[sl], need))
        return self._with_hub(tuple(np.concatenate(col, axis=0).reshape(lead + col[0].shape[1:])
                                    for col in zip(*parts)), need)

    def _with_hub(self, res: tuple, need) -> tuple:
        """``res`` with the hub (rotor) inertia ``params.J_r`` added to ``M[..., 0, 0]``: it turns
        with ``theta_r`` about the base axis (kinetic energy ``J_r thd_r^2 / 2``), as in CP."""
        J_r = self.params.J_r
        if J_r != 0.0 and "M" in need:
            res[need.index("M")][..., 0, 0] += J_r
        return res

    # --- the contract -----------------------------------------------------------------------
    @property
    def formulation(self) -> str:
        """``"se2"`` (the planar specialisation) or ``"se3"`` (the general GVS); also ``engine``."""
        return self.engine

    def compiled_form(self) -> tuple[int, tuple]:
        """``(kind, data)`` for the compiled kernel :mod:`rsip.fast.sp` (packed by
        :mod:`rsip.models.sp_kernel`); :class:`~rsip.errors.UnsupportedModel` for the SE(3)
        formulation and the other cases the kernel does not cover (the message says which)."""
        from rsip.models import sp_kernel

        return sp_kernel.KIND, sp_kernel.pack(self)

    def statics_refinement(self, q) -> np.ndarray:
        """1 where the static terms of ``q (..., nq)`` are resolved on this grid, else 0, ``(...,)``.

        Finer than :meth:`state_range_mask`, which bounds each step's rotation by
        ``|q| . phase_weights`` (every coefficient at its worst sign): here the rotation of each
        step is measured, ``h |k_z(X)|`` at its Magnus points, and must stay below
        :attr:`phase_limit`; high orders have large coefficients of alternating sign whose bound
        is far above the rotation they make. Also ``|alpha| <= angle_limit``."""
        q = check_state("q", q, self.nq)
        rot = np.einsum("...i,smi->...sm", q, self._hB[..., 2])  # h k_z at the Magnus points
        ok = np.all(np.isfinite(q), axis=-1) & (np.max(np.abs(rot), axis=(-1, -2)) <= self.phase_limit)
        ok &= np.abs(q) @ self.angle_weights <= self.angle_limit
        return ok.astype(np.int64)

    def statics_form(self) -> tuple[int, tuple]:
        """``(kind, data)`` for the compiled static terms :mod:`rsip.fast.statics` (``G``, ``dG/dq`` of
        the planar formulation, Hessian in closed form): ``data = (F, Zw, As, Cre, Cim, E, Mu)`` with
        ``F = [g_x, g_y, m]``, the step and section angle Jacobians ``(nq, S)``, the Magnus
        polynomials as coefficients ``(nu, S)`` of the monomials ``E (nu, nq)``, and ``Mu (S)``
        the mass (tip excepted) beyond each step. :class:`~rsip.errors.UnsupportedModel` for the
        SE(3) formulation."""
        from rsip.errors import UnsupportedModel
        from rsip.models.sp_kernel import _expand_tensor

        if self.engine != "se2":
            raise UnsupportedModel(f"the compiled static terms cover the planar formulation, not {self.engine!r}")
        nq, S, r = int(self.nq), int(self._h.size), int(self._r)
        W3 = np.asarray(self._W3)
        E, C = _expand_tensor(W3[:, 0::2] + 1j * W3[:, 1::2], nq, r)
        mk = np.asarray(self._mk)
        Mu = np.array([self._mu0[mk > j].sum() for j in range(S)], dtype=float)
        g = np.asarray(self._gvec, dtype=float)
        F = np.array([g[0], g[1], self.params.m], dtype=float)

        def c(a, dtype=float):
            return np.array(a, dtype=dtype, order="C", copy=True)

        return 1, (c(F), c(self._Zw1.T), c(self._A_steps.T), c(C.real), c(C.imag), c(E, np.int64), c(Mu))

    def __repr__(self) -> str:
        return (
            f"StrainModel(modes={self.modes}, basis={self.basis!r}, intervals={self.intervals}, "
            f"gauss={self.gauss}, magnus={self.magnus}, engine={self.engine!r}, params={self.params})"
        )

    @property
    def nq(self) -> int:
        return self._nq

    @property
    def regularized(self) -> StrainModel:
        """The model :meth:`forward_dynamics` integrates: CP's regularization exactly.

        With ``params.rho == 0`` (the paper's tip mass; singular ``M``) it is this robot plus
        point masses ``regularization * L / P`` at ``s = j / P``, ``j = 1..P`` (CP's panel ends for
        ``P = 2 n``), each with the section inertia; ``M``, ``C``, ``G`` and the energies include
        them. Otherwise, itself.
        """
        if self.params.rho > 0.0 or self.regularization == 0.0 or self._reg_density > 0.0:
            return self
        if self._reg_model is None:
            reg = StrainModel.__new__(StrainModel)
            reg.__dict__.update(self.__dict__)
            reg._reg_density = self.regularization
            reg._reg_model = None
            reg.name = f"{self.name}(regularized)"
            reg._build_masses()
            if reg.engine == "se2":
                reg._build_se2()
            self._reg_model = reg
        return self._reg_model

    def mass_matrix(self, q, *, dm: float | None = None) -> np.ndarray:
        """``M(q)`` (eq. 26), ``(..., nq, nq)``."""
        return self._terms(check_state("q", q, self.nq), None, dm, ("M",), f"{self.name}.mass_matrix")[0]

    def coriolis_matrix(self, q, qd, *, dm: float | None = None) -> np.ndarray:
        """``C(q, qd)`` (eq. 28, Christoffel form by default), ``(..., nq, nq)``."""
        q, qd = check_pair(q, qd, self.nq)
        return self._terms(q, qd, dm, ("C",), f"{self.name}.coriolis_matrix")[0]

    def gravity(self, q, *, dm: float | None = None) -> np.ndarray:
        """``G(q) = dU_g/dq`` (eq. 27), ``(..., nq)``."""
        return self._terms(check_state("q", q, self.nq), None, dm, ("G",), f"{self.name}.gravity")[0]

    def gravity_potential(self, q, *, dm: float | None = None) -> np.ndarray:
        """``U_g(q) = -sum m g_vec . p`` [J] (zero at the base), ``(...,)``."""
        q = check_state("q", q, self.nq)
        return self._terms(q, None, dm, ("U",), f"{self.name}.gravity_potential")[0]

    def dynamics_terms(self, q, qd, *, dm: float | None = None):
        q, qd = check_pair(q, qd, self.nq)
        return self._terms(q, qd, dm, ("M", "c", "G"), f"{self.name}.dynamics_terms")

    def stiffness_matrix(self) -> np.ndarray:
        """``K = blkdiag(k_r, int_0^L B^T Sigma B dX)`` (eq. 29), ``(nq, nq)``."""
        return self._K

    def damping_matrix(self) -> np.ndarray:
        """``D = blkdiag(beta_r, int_0^L B^T Upsilon B dX)`` (eq. 30), ``(nq, nq)``."""
        return self._D

    def input_matrix(self, q=None) -> np.ndarray:
        """``[S^T, A_R(s_a1), ...]`` (eq. 25; actuators as CP's eq. 14), ``(nq, 1 + n_actuators)``."""
        return self._A

    # --- poses ------------------------------------------------------------------------------
    def _partial(self, q, X):
        """Magnus steps from the node before each ``X`` to ``X``: node index ``(ns,)`` and
        ``Omega (..., ns, 6)`` (zero where ``X`` is a node)."""
        j = np.clip(np.searchsorted(self._X, X, side="right") - 1, 0, self._h.size - 1)
        hp = X - self._X[j]
        c = lie.magnus_points(self.magnus)
        Xm = self._X[j][:, None] + hp[:, None] * c
        B = self._basis(Xm.reshape(-1)).reshape(X.size, c.size, 6, self.nq)
        xi = np.einsum("nmdq,...q->...nmd", B, q) + XI_REF
        return j, lie.magnus(xi, hp, self.magnus)

    def pose(self, q, s) -> np.ndarray:
        """Section poses ``g(s L)`` in the inertial frame (eq. 18), ``(..., len(s), 4, 4)``."""
        q = check_state("q", q, self.nq)
        s = self._check_s(s)
        if q.size == 0:
            return np.zeros(q.shape[:-1] + (s.size, 4, 4))
        self._check_range(q, f"{self.name}.pose")
        j, Zp = self._partial(q, s * self.params.L)
        E = lie.exp_se3(Zp)
        if self.engine == "se2":
            a = q @ self._A_nodes.T + math.pi / 2.0
            u = np.exp(1j * a[..., :-1])
            phi = lie.se2_phi(q @ self._Zw1.T)[0]
            zv = self._zv_eval(q, None)[0]
            pos = np.concatenate([np.zeros(q.shape[:-1] + (1,), complex), np.cumsum(u * zv * phi, -1)], -1)
            gj = self._base_pose(a[..., j] - math.pi / 2.0)
            gj[..., 0, 3], gj[..., 1, 3] = pos[..., j].real, pos[..., j].imag
        else:
            gj = self._node_poses(q)[..., j, :, :]
        return gj @ E

    def backbone(self, q, s) -> np.ndarray:
        """Backbone points in the plane of motion ``(x, y)``, ``(..., len(s), 2)`` [m]."""
        return self.pose(q, s)[..., :2, 3]

    def backbone3d(self, q, s) -> np.ndarray:
        """Backbone points ``(..., len(s), 3)`` [m]."""
        return self.pose(q, s)[..., :3, 3]

    def tip_frame(self, q) -> np.ndarray:
        """Tip pose ``g(L)``, ``(..., 4, 4)``."""
        return self.pose(q, [1.0])[..., 0, :, :]

    def tip_jacobian(self, q) -> np.ndarray:
        """Tip position Jacobian ``d p(L) / dq`` in the plane ``(x, y)``, ``(..., 2, nq)`` (as CP)."""
        q = check_state("q", q, self.nq)
        return self._terms(q, None, None, ("Jtip",), f"{self.name}.tip_jacobian")[0]

    def orientation(self, q, s) -> np.ndarray:
        """Inertial angle ``alpha(s)`` of the section (planar model; 0 = upright, as CP),
        ``(..., len(s))`` [rad], unwrapped: ``alpha`` is linear in ``q``."""
        if self.engine != "se2":
            raise ValueError("orientation(q, s) is defined for the planar model (engine='se2'); use pose()")
        q = check_state("q", q, self.nq)
        return q @ self._planar_angle_jacobian(s).T

    def tip_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tip position ``(..., 2)`` and tip angle ``alpha(1)`` ``(...,)`` (planar model, as CP)."""
        return self.tip_position(q), self.orientation(q, [1.0])[..., 0]

    def section_points(self, q, s, d) -> np.ndarray:
        """Points of eq. (6): backbone plus ``d D`` across the section (planar model, as CP),
        ``(..., len(s), len(d), 2)``."""
        al = self.orientation(q, s)
        p = self.backbone(q, s)
        d = np.asarray(d, dtype=float).reshape(-1)
        if not np.all(np.isfinite(d)) or np.any(np.abs(d) > 0.5):
            raise ValueError("d must lie in [-1/2, 1/2]")
        off = self.params.D * d[:, None] * np.stack([np.cos(al), np.sin(al)], axis=-1)[..., None, :]
        return p[..., :, None, :] + off

    def _planar_angle_jacobian(self, s) -> np.ndarray:
        """``d alpha(s) / dq`` for the planar model (constant), ``(len(s), nq)``."""
        s = self._check_s(s)
        eye = np.eye(self.nq)
        j, Zp = self._partial(eye, s * self.params.L)
        _, Z0 = self._partial(np.zeros(self.nq), s * self.params.L)
        return self._A_nodes[j] + (Zp[..., 2] - Z0[..., 2]).T

    @staticmethod
    def _check_s(s) -> np.ndarray:
        s = np.asarray(s, dtype=float).reshape(-1)
        if not np.all(np.isfinite(s)) or np.any((s < 0.0) | (s > 1.0)):
            raise ValueError("s must lie in [0, 1]")
        return s
