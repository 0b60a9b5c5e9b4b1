"""The shared front of :class:`StrainModel`: options, strain basis, grid, masses, ``K``, ``D``, ``A``,
the validated range, batching and the dynamics contract; the terms and poses come from its
formulation, :mod:`rsip.models.sp.planar` (``"se2"``) or :mod:`rsip.models.sp.spatial` (``"se3"``),
chosen at construction (see :mod:`rsip.models.sp.formulation`). The model itself is described in
:mod:`rsip.models.sp`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.polynomial import legendre

from rsip import lie
from rsip.errors import UnsupportedModel
from rsip.models.base import (
    ANGLE_LIMIT,
    DynamicsModel,
    _scaled_range_ok,
    check_pair,
    check_state,
    empty_batch,
)
from rsip.models.cp import legendre_to_monomial
from rsip.models.sp.formulation import Formulation
from rsip.models.sp.mapping import cp_sp_scaling
from rsip.models.sp.planar import PLANAR
from rsip.models.sp.spatial import SPATIAL
from rsip.params import PAPER, Params, validate_range

__all__ = ["DEFAULT_REGULARIZATION", "FORMULATIONS", "MODES", "MODE_ALIASES", "StrainModel"]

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
MAX_ORDER = 20
CHUNK_STEPS = 8192  # batch chunk size in states x Magnus steps (cache-sized)
SE2_MAX_TENSOR = 1 << 22  # planar formulation only when its Magnus tensors stay below this size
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

FORMULATIONS: dict[str, Formulation] = {PLANAR.name: PLANAR, SPATIAL.name: SPATIAL}
"""The formulations by name (``formulation=`` of :class:`StrainModel`, except ``"auto"``)."""
FORMULATION_CHOICES = ("auto", *FORMULATIONS)
"""The values of ``formulation=`` of :class:`StrainModel`."""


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
      coriolis: ``"christoffel"`` (default) or ``"eq28"`` (see :mod:`rsip.models.sp`).
      formulation: ``"auto"`` (planar specialisation when possible: planar modes, gravity in the
        plane, Magnus tensors below ``SE2_MAX_TENSOR`` entries), ``"se2"`` or ``"se3"``; the
        chosen one is :attr:`formulation` (only ``"se2"`` has a compiled form), the object that
        computes the terms and poses is ``FORMULATIONS[model.formulation]``.
      actuators: normalised abscissae of embedded torque actuators about the local z axis (as CP's
        ``A_R(s_a)``, eq. 14); planar formulation only.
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
        formulation: str = "auto",
        actuators: Sequence[float] = (),
    ) -> None:
        if not isinstance(params, Params):
            raise ValueError(f"params must be a rsip.Params, got {type(params).__name__}")  # noqa: TRY004 (bad input: ValueError)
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
        if formulation not in FORMULATION_CHOICES:
            raise ValueError(f"formulation must be one of {FORMULATION_CHOICES}, got {formulation!r}")
        planar_ok = all(m in PLANAR_MODES for m in self.modes) and gd[2] == 0.0 and coriolis == "christoffel"
        if formulation == "se2" and not planar_ok:
            raise ValueError(
                "formulation='se2' needs planar modes only (kz, sx, sy), gravity in the x-y plane and "
                "coriolis='christoffel'"
            )
        self._formulation_arg = formulation
        self._formulation = FORMULATIONS[("se2" if planar_ok else "se3") if formulation == "auto" else formulation]
        self.actuators = tuple(
            validate_range(f"actuators[{j}]", s, lo=0.0, hi=1.0) for j, s in enumerate(actuators)
        )
        if self.actuators and self.formulation != "se2":
            raise ValueError("actuators are supported by the planar formulation only (formulation='se2')")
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
                raise ValueError(f"order of strain mode {name!r} must be an integer, got {order!r}")  # noqa: TRY004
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
        if self.formulation == "se2" and PLANAR.tensor_size(self) > SE2_MAX_TENSOR:
            if self._formulation_arg == "se2":
                raise ValueError(
                    f"formulation='se2': the Magnus polynomials need {PLANAR.tensor_size(self):.3g} entries "
                    f"(> {SE2_MAX_TENSOR:.3g}); lower the orders or use formulation='se3'"
                )
            self._formulation = SPATIAL
        self._formulation.build(self)
        A = [np.eye(self.nq)[0]]
        if self.actuators:
            A += list(PLANAR.angle_jacobian(self, np.array(self.actuators)))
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
        """Dispatch to the formulation; large batches go in chunks of about ``CHUNK_STEPS``
        state-steps, which keeps the per-step arrays in cache (3-4x faster than one pass over 1000
        states)."""
        run = functools.partial(self._formulation.terms, self)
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
        """``"se2"`` (the planar specialisation) or ``"se3"`` (the general GVS)."""
        return self._formulation.name

    def compiled_form(self):
        """:class:`~rsip.fast.layout.KernelForm` ``(kind, data)`` for the compiled kernel
        :mod:`rsip.fast.sp` (packed by :mod:`rsip.models.sp_kernel`);
        :class:`~rsip.errors.UnsupportedModel` for the SE(3) formulation and the other cases the
        kernel does not cover (the message says which)."""
        from rsip.fast.layout import KernelForm
        from rsip.models import sp_kernel

        return KernelForm(sp_kernel.KIND, sp_kernel.pack(self))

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
        if self.formulation != "se2":
            raise UnsupportedModel(f"the compiled static terms cover the planar formulation, not {self.formulation!r}")
        return PLANAR.statics_form(self)

    def __repr__(self) -> str:
        return (
            f"StrainModel(modes={self.modes}, basis={self.basis!r}, intervals={self.intervals}, "
            f"gauss={self.gauss}, magnus={self.magnus}, formulation={self.formulation!r}, params={self.params})"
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
            reg._formulation.build(reg)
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
        gj = self._formulation.node_poses(self, q, j)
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
        if self.formulation != "se2":
            raise ValueError("orientation(q, s) is defined for the planar model (formulation='se2'); use pose()")
        q = check_state("q", q, self.nq)
        return q @ PLANAR.angle_jacobian(self, s).T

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

    @staticmethod
    def _check_s(s) -> np.ndarray:
        s = np.asarray(s, dtype=float).reshape(-1)
        if not np.all(np.isfinite(s)) or np.any((s < 0.0) | (s > 1.0)):
            raise ValueError("s must lie in [0, 1]")
        return s
