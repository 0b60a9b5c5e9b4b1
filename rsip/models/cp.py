"""Curvature Parametrization (CP) of the R-SIP, paper Section III-A.

Coordinates ``q = [theta_r, theta_0, ..., theta_{n-1}]``; curvature ``kappa(s) = sum theta_i s^i``
(eq. 1, 4); inertial orientation ``alpha(s) = Phi(s) . q`` with
``Phi(s) = [1, s, s^2/2, ..., s^n/n]`` (eq. 2 plus the base angle; ``Phi`` is also the transposed
orientation Jacobian ``A_R(s)`` of eq. 14); backbone ``p(s) = L int_0^s [-sin alpha, cos alpha]``
(eq. 3 rotated by ``theta_r``), so ``theta_r = 0`` is upright.

Mass model: the tip mass ``m + dm`` at ``s = 1`` spread uniformly over the section
(eq. 6 with ``d`` uniform in ``[-1/2, 1/2]``: rotational inertia ``(m + dm) D^2 / 12``) plus an
optional line density ``rho`` [kg/m] with the same section spread. Then

    M = sum over mass elements of  mu (J_p^T J_p + D^2/12 Phi Phi^T)          (eq. 10)
        + J_r e_0 e_0^T   (the hub/rotor inertia ``params.J_r`` about the base axis; 0 in the paper)
    C = sum of mu J_p^T Jdot_p   (equal to the Christoffel form: Gamma_ijk = J_i . d^2p/dq_j dq_k)
    U_g = g L int_0^1 W(v) cos(alpha(v) + phi) dv,  W(v) = m_t + rho L (1 - v)     (eq. 12)
    G = -g L int_0^1 W(v) sin(alpha(v) + phi) Phi(v) dv
    K = diag(k_r, k H), D = diag(beta_r, beta H), H_ij = 1 / (i + j + 1)         (eq. 13)

(the thickness terms of eq. 6 cancel in gravity; the rod's gravity reduces to one integral by
``int_0^1 int_0^s f = int_0^1 (1 - v) f``).

Two routes for the integrals ``int_0^1 {cos, sin}(alpha) Phi`` and ``... Phi Phi^T``:

* ``"quadrature"`` (default): composite Gauss-Legendre. No division by the curvature, so it is
  exact to rounding at and near the straight rod; accurate to ~1e-13 relative for ``|theta| <= 30``
  with the default nodes (tested against mpmath at 30 digits).
  Strongly curved states (a coiled rod, a heavy payload's equilibria) are resolved per state:
  the phase change of ``alpha`` over a panel is at most ``|q| . phase_weights[p]``, and a
  ``per_panel``-point rule integrates ``cos``/``sin`` to 1e-13 while it stays below
  :attr:`phase_limit` (19.8 rad for 16 points, :func:`rsip.quadrature.panel_phase_limit`). States
  beyond it are evaluated on ``r`` sub-panels per panel (``r`` a power of two, states grouped by
  ``r``, lumped masses kept at the original panel ends); normal states take the default nodes
  unchanged (bit for bit) after one small matmul. Past ``MAX_REFINE`` sub-panels
  (``MAX_REFINE_ROD`` with ``rho > 0``) or ``|alpha| > ANGLE_LIMIT`` the methods raise
  :class:`~rsip.errors.NumericalError` naming the state. The compiled kernels (:mod:`rsip.fast`)
  use the default nodes only: :meth:`state_range_mask` with ``compiled=True`` says where they are
  valid, and ``forward_dynamics(backend="auto")`` falls back to these numpy terms elsewhere.
* ``"closed_form"``: the paper's route (ref. [2]) for affine curvature, Fresnel integrals of
  ``(theta_0 + s theta_1) / sqrt(pi theta_1)`` and the moment recurrence
  ``int v^k cos = (...) / theta_1``. It keeps the published codes' clamp ``|theta_1| < 1e-5 ->
  +1e-5`` so as to reproduce their numerical behaviour (cancellation near ``theta_1 = 0``,
  Fig. 3a); use it only for that comparison.

Singular ``M``: with the tip mass only (``rho = 0``) ``M`` is singular on a curve through the
straight rod (null vector ``[1, -4, 6]`` at ``q = 0``, see ``shared/PHYSICS.md``). The model's
:meth:`mass_matrix` returns that true ``M``; :meth:`forward_dynamics` integrates
:attr:`regularized`, the same robot with a rod line density ``regularization`` (default
1e-3 kg/m, 0.1 % of the tip mass) — the physical fix, a real rod has mass. Refining it by 10x
moves the tip by < 1e-3 m over the test runs (``tests/test_cp.py``).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import special

from rsip.errors import NumericalError
from rsip.models.base import (
    ANGLE_LIMIT,
    DynamicsModel,
    _scaled_range_ok,
    check_pair,
    check_state,
    empty_batch,
)
from rsip.params import PAPER, Params, validate_range
from rsip.quadrature import NodeSet, node_set, panel_phase_limit

__all__ = ["CurvatureModel", "DEFAULT_REGULARIZATION", "BASES", "shape_functions", "legendre_to_monomial"]

DEFAULT_REGULARIZATION = 1e-3  # kg/m added to a tip-mass-only rod for forward dynamics

ROUTES = ("quadrature", "closed_form")
BASES = ("monomial", "legendre")
"""Curvature bases of :class:`CurvatureModel`: ``kappa(s) = sum q_{k+1} s^k`` (the paper's) or
``sum q_{k+1} P_k(2 s - 1)`` (shifted Legendre; the same family, well-conditioned coordinates)."""
MAX_REFINE = 4096  # most sub-panels per panel for strongly curved states (tip and lumped masses)
MAX_REFINE_ROD = 8  # the same with a distributed rod (rho > 0: dense cumulative matrices)


def _phi_exponents(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``Phi_i(s) = s^e_i / c_i``: exponents and divisors, ``(n + 1,)`` each."""
    e = np.arange(n + 1)
    c = np.maximum(e, 1).astype(float)
    return e, c


def shape_functions(basis: str, n: int, s) -> np.ndarray:
    """``Phi(s) = [1, int_0^s b_0, ..., int_0^s b_{n-1}]`` (the orientation ``alpha = Phi . q``,
    eq. 2) of the curvature basis ``b_k``, ``(len(s), n + 1)``: ``b_k = s^k`` (monomial: ``s^{k+1}
    / (k + 1)``) or ``P_k(2 s - 1)`` (legendre: ``s`` for ``k = 0``, else ``(P_{k+1} - P_{k-1})(2 s -
    1) / (2 (2 k + 1))``, by ``(2k + 1) P_k = (P_{k+1} - P_{k-1})'``)."""
    s = np.asarray(s, dtype=float).reshape(-1)
    if basis == "monomial":
        e, c = _phi_exponents(n)
        return s[:, None] ** e / c
    x = 2.0 * s - 1.0
    V = np.polynomial.legendre.legvander(x, n)  # P_0..P_n at x, (len(s), n + 1)
    out = np.empty((s.size, n + 1))
    out[:, 0] = 1.0
    if n >= 1:
        out[:, 1] = s
    for k in range(1, n):
        out[:, k + 1] = (V[:, k + 1] - V[:, k - 1]) / (2.0 * (2 * k + 1))
    return out


def legendre_to_monomial(n: int) -> np.ndarray:
    """``T`` ``(n + 1, n + 1)`` with ``q_monomial = T q_legendre`` (the same curvature, ``theta_r``
    unchanged): column ``k + 1`` holds the coefficients of ``P_k(2 s - 1)`` in powers of ``s``."""
    T = np.zeros((n + 1, n + 1))
    T[0, 0] = 1.0
    for k in range(n):
        poly = np.polynomial.Legendre.basis(k, domain=[0.0, 1.0]).convert(kind=np.polynomial.Polynomial)
        c = poly.coef
        T[1:1 + c.size, k + 1] = c
    return T


class CurvatureModel(DynamicsModel):
    """CP model of the R-SIP (paper Section III-A), any number ``n = params.n`` of coefficients.

    Args:
      params: physical parameters.
      route: ``"quadrature"`` (default, robust) or ``"closed_form"`` (paper, n = 2 only).
      basis: the curvature basis of the coordinates (:data:`BASES`): ``"monomial"`` (default,
        the paper's ``kappa = sum theta_k s^k``) or ``"legendre"`` (``kappa = sum q_{k+1}
        P_k(2 s - 1)``): the same model family, coordinates related by
        :meth:`monomial_coordinates` / :meth:`from_monomial`. ``K`` and ``D`` are then diagonal
        (``k / (2 k + 1)``) and ``M`` is far better conditioned (cond 3e9 against 1e15 at n = 6),
        so CP(n >= 5) simulates; quadrature route only.
      actuators: normalised abscissae ``s_a`` of embedded soft actuators (pure torques, eq. 14).
      regularization: rod line density [kg/m] used by :meth:`forward_dynamics` when
        ``params.rho == 0`` (tip-mass model, singular ``M``); 0 disables it.
      panels, per_panel: Gauss-Legendre nodes on [0, 1]; default ``2 n`` panels of 16 points.
      clamp: the closed-form route's ``|theta_1|`` clamp (published codes use 1e-5).
    """

    name = "CP"

    def __init__(
        self,
        params: Params = PAPER,
        *,
        route: str = "quadrature",
        basis: str = "monomial",
        actuators: Sequence[float] = (),
        regularization: float = DEFAULT_REGULARIZATION,
        panels: int | None = None,
        per_panel: int = 16,
        clamp: float = 1e-5,
    ) -> None:
        if not isinstance(params, Params):
            raise ValueError(f"params must be a rsip.Params, got {type(params).__name__}")
        if route not in ROUTES:
            raise ValueError(f"route must be one of {ROUTES}, got {route!r}")
        if route == "closed_form" and params.n != 2:
            raise ValueError(f"route='closed_form' needs affine curvature (n = 2), got n = {params.n}")
        if basis not in BASES:
            raise ValueError(f"basis must be one of {BASES}, got {basis!r}")
        if basis != "monomial" and route != "quadrature":
            raise ValueError(f"route={route!r} is written for the monomial basis; basis={basis!r} needs "
                             "route='quadrature'")
        self.params = params
        self.route = route
        self.basis = basis
        self._to_monomial = legendre_to_monomial(params.n) if basis == "legendre" else None
        self.actuators = tuple(
            validate_range(f"actuators[{j}]", s, lo=0.0, hi=1.0) for j, s in enumerate(actuators)
        )
        self.regularization = validate_range("regularization", regularization, lo=0.0, hi=1e6)
        self.clamp = validate_range("clamp", clamp, lo=0.0, lo_open=True, hi=1.0)
        panels = 2 * params.n if panels is None else int(panels)
        self.nodes: NodeSet = node_set(panels, int(per_panel))
        e, c = _phi_exponents(params.n)
        self._e, self._c = e, c
        s = self.nodes.s
        self._Phi = shape_functions(basis, params.n, s)  # (K, nq)
        self._PhiPhi = self._Phi[:, :, None] * self._Phi[:, None, :]  # (K, nq, nq)
        self._a_tip = shape_functions(basis, params.n, [1.0])[0]  # Phi(1)
        self._rod_weight = (1.0 - s)  # int_0^1 int_0^s f = int_0^1 (1 - v) f
        if basis == "monomial":  # Gram matrix int_0^1 b_i b_j of the curvature basis
            H = 1.0 / (np.arange(params.n)[:, None] + np.arange(params.n)[None, :] + 1.0)
        else:
            H = np.diag(1.0 / (2.0 * np.arange(params.n) + 1.0))
        self._K = np.zeros((self.nq, self.nq))
        self._K[0, 0] = params.k_r
        self._K[1:, 1:] = params.k * H
        self._D = np.zeros((self.nq, self.nq))
        self._D[0, 0] = params.beta_r
        self._D[1:, 1:] = params.beta * H
        A = [np.eye(self.nq)[0]]
        A += [shape_functions(basis, params.n, [s_a])[0] for s_a in self.actuators]
        self._A = np.stack(A, axis=-1)
        for a in (self._Phi, self._PhiPhi, self._K, self._D, self._A):
            a.setflags(write=False)
        self._reg_model: CurvatureModel | None = None
        self._reg_density = 0.0  # > 0 only in the regularized clone
        self._Phi_ends = shape_functions(basis, params.n, np.arange(1, panels + 1) / panels)  # (P, nq)
        N = self.nodes.per_panel
        self._mass_panels = panels  # lumped masses sit at the ends of these panels
        self._Phi_panels = self._Phi.reshape(panels, N, self.nq)
        self._PhiPhi_panels = self._PhiPhi.reshape(panels, N, self.nq * self.nq)
        # Validated range of these nodes (see check_state_range): the phase change of
        # alpha(s) over panel p is at most |q| . phase_weights[p] (alpha is monotone in each
        # monomial), and |alpha(s)| <= |q| . angle_weights.
        ends = np.arange(panels + 1) / panels
        if basis == "monomial":
            self.phase_weights = np.diff(shape_functions(basis, params.n, ends), axis=0)
            self.angle_weights = 1.0 / c
        else:  # |P_k| <= 1: a panel turns by at most its width per unit |q_k|; |Phi_{k+1}| <= 1 / (2k + 1)
            self.phase_weights = np.tile(np.diff(ends)[:, None], (1, self.nq))
            self.angle_weights = np.concatenate([[1.0, 1.0], 1.0 / (2.0 * np.arange(1, params.n) + 1.0)])
        self.phase_weights[:, 0] = 0.0
        self.phase_limit = panel_phase_limit(self.nodes.per_panel)
        self.angle_limit = ANGLE_LIMIT
        self._range_W = np.concatenate([self.phase_weights, self.angle_weights[None]], axis=0).T
        self._range_Ws = np.ascontiguousarray(self._range_W / np.concatenate(
            [np.full(len(self.phase_weights), self.phase_limit), [self.angle_limit]]))
        self._range_wmax = self._range_Ws.max(axis=1)
        for a in (self.phase_weights, self.angle_weights, self._range_W, self._range_Ws, self._range_wmax):
            a.setflags(write=False)
        self._refined_models: dict[int, CurvatureModel] = {}

    def compiled_form(self):
        """:class:`~rsip.fast.layout.KernelForm` ``(kind, data)`` for the compiled kernel
        :mod:`rsip.fast.cp` (packed by :mod:`rsip.models.cp_kernel`);
        :class:`~rsip.errors.UnsupportedModel` for the closed-form route, which the kernel does
        not implement."""
        from rsip.fast.layout import KernelForm
        from rsip.models import cp_kernel

        return KernelForm(cp_kernel.KIND, cp_kernel.pack(self))

    def statics_refinement(self, q) -> np.ndarray:
        """Sub-panels per panel (a power of two; 1 = the default nodes) on which the static terms
        of each state ``q (..., nq)`` are resolved, ``(...,)``; 0 outside :meth:`state_range_mask`
        (beyond ``MAX_REFINE`` or the angle limit: the numpy route raises for those)."""
        q = check_state("q", q, self.nq)
        return np.where(self.state_range_mask(q), self._refinement(q), 0)

    def statics_form(self, *, refinement: int = 1) -> tuple[int, tuple]:
        """``(kind, data)`` for the compiled static terms :mod:`rsip.fast.statics` (``G``, ``dG/dq``
        on the default nodes): ``data = (F, PhiT, w, W1)`` with ``F = [g, L, phi, m]``, the shape
        functions ``PhiT (nq, K)``, the node weights ``w (K)`` (the tip mass sees every node) and
        ``W1 (K)``, the payload-independent weights of the regularization's lumped masses (a mass
        at the end of panel ``j`` sees the nodes of panels ``<= j``) and of the rod
        (``rho L w (1 - s)``); ``refinement``: on that many sub-panels per panel (the nodes
        :meth:`statics_refinement` asks for). :class:`~rsip.errors.UnsupportedModel` for the
        closed-form route."""
        from rsip.errors import UnsupportedModel

        if self.route != "quadrature":
            raise UnsupportedModel(f"the compiled static terms implement the quadrature route, not {self.route!r}")
        if refinement != 1:
            return self._refined(int(refinement)).statics_form()
        p = self.params
        w = np.asarray(self.nodes.w, dtype=float)
        K = w.size
        W1 = np.zeros(K)
        if self._reg_density > 0.0:
            P = self._mass_panels
            panel = np.arange(K) // (K // P)
            W1 += self._reg_density * p.L / P * (P - panel) * w
        if p.rho > 0.0:
            W1 += p.rho * p.L * w * self._rod_weight
        F = np.array([p.g, p.L, p.phi, p.m], dtype=float)
        return 0, tuple(np.array(a, dtype=float, order="C", copy=True)
                        for a in (F, self._Phi.T, w, W1))

    def __repr__(self) -> str:
        b = "" if self.basis == "monomial" else f", basis={self.basis!r}"
        return f"CurvatureModel(route={self.route!r}{b}, params={self.params})"

    @property
    def nq(self) -> int:
        return self.params.nq

    @property
    def regularized(self) -> "CurvatureModel":
        """The model :meth:`forward_dynamics` integrates.

        With ``params.rho == 0`` (the paper's tip mass; singular ``M``) it is this robot plus a
        light rod of line density ``regularization`` lumped at the panel ends ``s = j / P``
        (mass ``regularization * L / P`` each, with section inertia), which makes ``M``
        positive definite; ``M``, ``C``, ``G`` and the energies all include it, so the
        regularized system is itself a consistent mechanical system. Otherwise, itself.
        """
        if self.params.rho > 0.0 or self.regularization == 0.0 or self._reg_density > 0.0:
            return self
        if self._reg_model is None:
            reg = CurvatureModel(
                self.params,
                route="quadrature",
                basis=self.basis,
                actuators=self.actuators,
                regularization=self.regularization,
                panels=self.nodes.panels,
                per_panel=self.nodes.per_panel,
                clamp=self.clamp,
            )
            reg._reg_density = self.regularization
            reg.name = f"{self.name}(regularized)"
            self._reg_model = reg
        return self._reg_model

    # --- resolution: finer nodes for strongly curved states ---------------------------------
    def panel_phase(self, q) -> np.ndarray:
        """Largest phase change of ``alpha(s)`` over one panel of the default nodes [rad],
        ``(...,)``; the default nodes are validated up to :attr:`phase_limit`."""
        q = check_state("q", q, self.nq)
        return np.max(np.abs(q) @ self.phase_weights.T, axis=-1)

    def _refinement(self, q: np.ndarray) -> np.ndarray:
        """Sub-panels per panel (a power of two, 1 = the default nodes) that bring every panel's
        phase change below :attr:`phase_limit`, ``(...,)``."""
        ph = np.max(np.abs(q) @ self.phase_weights.T, axis=-1)
        r = np.ones(ph.shape, dtype=np.int64)
        big = ~(ph <= self.phase_limit)
        if np.any(big):
            with np.errstate(invalid="ignore", divide="ignore"):
                lev = np.ceil(np.log2(ph[big] / self.phase_limit))
            lev = np.where(np.isfinite(lev), np.minimum(lev, 62), 62)
            r[big] = (2.0**lev).astype(np.int64)
        return r

    def _max_refine(self) -> int:
        return MAX_REFINE_ROD if self.params.rho > 0.0 else MAX_REFINE

    def state_range_mask(self, q, *, compiled: bool = False) -> np.ndarray:
        """Where this model is validated, ``(...,)`` bool: ``|alpha| <= angle_limit`` and the
        panel phase within reach, i.e. ``<= phase_limit`` for the default nodes (``compiled``:
        what the compiled kernels use) or ``<= phase_limit * MAX_REFINE`` for the numpy methods,
        which refine the nodes per state (``MAX_REFINE_ROD`` with a distributed rod)."""
        q = check_state("q", q, self.nq)
        ok = np.all(np.isfinite(q), axis=-1) & (np.abs(q) @ self.angle_weights <= self.angle_limit)
        if self.route == "closed_form" and not compiled:
            return ok  # Fresnel integrals: no nodes to resolve
        lim = self.phase_limit * (1 if compiled else self._max_refine())
        return ok & (np.max(np.abs(q) @ self.phase_weights.T, axis=-1) <= lim)

    def _range_bound_text(self, *, compiled: bool) -> str:
        lim = self.phase_limit * (1 if compiled else self._max_refine())
        return (f"|alpha(s)| <= {self.angle_limit:g} rad (|q| . angle_weights) and a phase change of "
                f"alpha per panel <= {lim:.4g} rad (max |q| . phase_weights <= "
                f"{'phase_limit' if compiled else 'phase_limit * refinement cap'})")

    def _default_range_ok(self, q) -> bool:
        # one matmul and one max: the weights are scaled by their limits (NaN compares False)
        return bool(_scaled_range_ok(q, self._range_Ws, self._range_wmax))

    def _refined(self, r: int) -> "CurvatureModel":
        """This model on ``r`` sub-panels per panel; lumped masses stay at the original panel ends."""
        m = self._refined_models.get(r)
        if m is None:
            P, N = self.nodes.panels, self.nodes.per_panel
            m = CurvatureModel(self.params, route="quadrature", basis=self.basis, actuators=self.actuators,
                               regularization=self.regularization, panels=P * r, per_panel=N,
                               clamp=self.clamp)
            m._reg_density = self._reg_density
            m.name = self.name
            m._mass_panels = P
            m._Phi_ends = self._Phi_ends
            m._Phi_panels = m._Phi.reshape(P, r * N, self.nq)
            m._PhiPhi_panels = m._PhiPhi.reshape(P, r * N, self.nq * self.nq)
            self._refined_models[r] = m
        return m

    def _resolve(self, fn, q: np.ndarray, qd: np.ndarray | None, dm, *, where: str):
        """``fn(model, q, qd, dm) -> tuple of arrays with the batch shape leading``, evaluated on
        nodes fine enough for each state: the default nodes where they are validated (the common
        case, one cheap test), finer ones elsewhere, grouped by refinement level.

        Raises :class:`NumericalError` naming the state if it is beyond the refinement cap or
        ``|alpha| > angle_limit``.
        """
        lead = q.shape[:-1] if qd is None else np.broadcast_shapes(q.shape[:-1], qd.shape[:-1])
        if math.prod(lead) == 0:
            return empty_batch(lambda q1, qd1, dm1: fn(self, q1, qd1, dm1), lead, self.nq, qd is not None, dm)
        if self._default_range_ok(q):  # the common case: one small matmul
            return fn(self, q, qd, dm)
        # non-finite states pass through unchanged (NaN out); forward_dynamics refuses them
        bad = ~self.state_range_mask(q) & np.all(np.isfinite(q), axis=-1)
        if np.any(bad):
            i = tuple(int(k) for k in np.unravel_index(np.flatnonzero(bad)[0], bad.shape))
            qi = q[i]
            raise NumericalError(
                f"state q{list(i) if i else ''} = {np.array2string(qi, precision=6)} is outside CP's "
                f"validated range: {self._range_bound_text(compiled=False)}; got |alpha| <= "
                f"{float(np.abs(qi) @ self.angle_weights):.4g} rad and a panel phase of "
                f"{float(np.max(np.abs(qi) @ self.phase_weights.T)):.4g} rad",
                where=where, state=qi)
        if self.route == "closed_form":
            return fn(self, q, qd, dm)
        n = math.prod(lead)
        q2 = np.broadcast_to(q, lead + (self.nq,)).reshape(n, self.nq)
        qd2 = None if qd is None else np.broadcast_to(qd, lead + (self.nq,)).reshape(n, self.nq)
        dm2 = None
        if dm is not None and np.ndim(dm) > 0:
            dm2 = np.broadcast_to(np.asarray(dm, dtype=float), lead).reshape(n)
        r = self._refinement(np.where(np.isfinite(q2), q2, 0.0))
        out = None
        for lev in np.unique(r):
            idx = np.flatnonzero(r == lev)
            model = self if lev == 1 else self._refined(int(lev))
            res = fn(model, q2[idx], None if qd2 is None else qd2[idx], dm if dm2 is None else dm2[idx])
            if out is None:
                out = [np.empty((n,) + np.shape(x)[1:], dtype=np.result_type(x)) for x in res]
            for o, x in zip(out, res):
                o[idx] = x
        return tuple(o.reshape(lead + o.shape[1:]) for o in out)

    # --- integrals over the rod -------------------------------------------------------------
    def _alpha_nodes(self, q: np.ndarray) -> np.ndarray:
        return q @ self._Phi.T  # (..., K)

    def _tip_integrals(self, q: np.ndarray):
        """``int_0^1 (cos, sin)(alpha) Phi`` ``(..., nq)`` and ``... Phi Phi^T`` ``(..., nq, nq)``."""
        if self.route == "closed_form":
            Ic, Is = self._closed_form_moments(q, 2 * self.params.n)
            e, c = self._e, self._c
            ee = e[:, None] + e[None, :]
            cc = c[:, None] * c[None, :]
            return (Ic[..., e] / c, Is[..., e] / c, Ic[..., ee] / cc, Is[..., ee] / cc)
        al = self._alpha_nodes(q)
        wc = self.nodes.w * np.cos(al)
        ws = self.nodes.w * np.sin(al)
        return (
            wc @ self._Phi,
            ws @ self._Phi,
            np.tensordot(wc, self._PhiPhi, axes=(-1, 0)),
            np.tensordot(ws, self._PhiPhi, axes=(-1, 0)),
        )

    def _closed_form_moments(self, q: np.ndarray, kmax: int):
        """``int_0^1 v^k (cos, sin)(alpha(v)) dv`` for ``k = 0..kmax`` by Fresnel integrals and
        the recurrence in ``1/theta_1`` (paper's ref. [2]); ``(..., kmax + 1)`` each."""
        th_r, t0, t1 = q[..., 0], q[..., 1], q[..., 2]
        # published codes: |theta_1| < clamp -> +clamp (the sign is dropped)
        t1 = np.where(np.abs(t1) < self.clamp, self.clamp, t1)
        sgn = np.sign(t1)
        a0, a1 = sgn * t0, sgn * t1  # beta(v; t0, t1) = sgn * beta(v; a0, a1), a1 > 0
        cb, sb = self._fresnel_cs(a0, a1, np.ones_like(a1))
        sb = sgn * sb
        beta1 = t0 + t1 / 2.0
        cos1, sin1 = np.cos(beta1), np.sin(beta1)
        Ic = [cb]
        Is = [sb]
        for k in range(1, kmax + 1):
            ic = (sin1 - (k - 1) * (Is[k - 2] if k >= 2 else 0.0) - t0 * Ic[k - 1]) / t1
            is_ = (-cos1 + (1.0 if k == 1 else 0.0) + (k - 1) * (Ic[k - 2] if k >= 2 else 0.0)
                   - t0 * Is[k - 1]) / t1
            Ic.append(ic)
            Is.append(is_)
        Ic = np.stack(Ic, axis=-1)
        Is = np.stack(Is, axis=-1)
        cr, sr = np.cos(th_r)[..., None], np.sin(th_r)[..., None]
        return cr * Ic - sr * Is, sr * Ic + cr * Is

    @staticmethod
    def _fresnel_cs(a0, a1, s):
        """``int_0^s (cos, sin)(a0 v + a1 v^2 / 2) dv`` for ``a1 > 0`` via Fresnel integrals."""
        r = np.sqrt(np.pi * a1)
        u0 = a0 / r
        u1 = (a0 + s * a1) / r
        S0, C0 = special.fresnel(u0)
        S1, C1 = special.fresnel(u1)
        c = a0**2 / (2.0 * a1)
        f = np.sqrt(np.pi / a1)
        dC, dS = C1 - C0, S1 - S0
        return f * (np.cos(c) * dC + np.sin(c) * dS), f * (np.cos(c) * dS - np.sin(c) * dC)

    def _tip_mass(self, dm, extra: int) -> np.ndarray:
        mt = np.asarray(self.params.m + self._dm(dm), dtype=float)
        return mt.reshape(mt.shape + (1,) * extra)

    def _node_jacobians(self, q: np.ndarray, qd: np.ndarray | None = None):
        """Position Jacobians at the nodes ``(..., K, 2, nq)`` and, given ``qd``, their rates."""
        al = self._alpha_nodes(q)
        c, s = np.cos(al), np.sin(al)
        Q, Phi, L = self.nodes.Q, self._Phi, self.params.L
        # J_k[:, i] = L int_0^{s_k} [-cos, -sin] Phi_i  (matmul with the cumulative matrix Q)
        Jx = -L * (Q @ (c[..., :, None] * Phi))
        Jy = -L * (Q @ (s[..., :, None] * Phi))
        J = np.stack([Jx, Jy], axis=-2)
        if qd is None:
            return J, None
        om = qd @ Phi.T  # (..., K): alpha-dot at the nodes
        Jdx = L * (Q @ ((s * om)[..., :, None] * Phi))
        Jdy = -L * (Q @ ((c * om)[..., :, None] * Phi))
        return J, np.stack([Jdx, Jdy], axis=-2)

    # --- the contract -----------------------------------------------------------------------
    def tip_jacobian(self, q) -> np.ndarray:
        """Tip position Jacobian ``d p(1) / dq`` (eqs. 7-8), ``(..., 2, nq)``."""
        q = check_state("q", q, self.nq)

        def run(m, q, qd, dm):
            Ac, As, _, _ = m._tip_integrals(q)
            return (-m.params.L * np.stack([Ac, As], axis=-2),)

        return self._resolve(run, q, None, None, where=f"{self.name}.tip_jacobian")[0]

    def tip_singularity(self, q) -> np.ndarray:
        """Signed ``det [d p(1)/dq; d alpha(1)/dq]`` (3 x 3, ``n = 2``), ``(...,)``.

        For the tip-mass model ``det M = m_t^2 I_t det(.)^2``: ``M`` is singular exactly where
        this changes sign (a curve through ``q = 0``, see ``shared/PHYSICS.md``).
        """
        if self.nq != 3:
            raise ValueError("tip_singularity is defined for n = 2 (three coordinates)")
        J = self.tip_jacobian(q)
        a = np.broadcast_to(self._a_tip, J.shape[:-2] + (1, self.nq))
        return np.linalg.det(np.concatenate([J, a], axis=-2))

    def mass_matrix(self, q, *, dm: float | None = None) -> np.ndarray:
        """``M(q)`` (eq. 10), ``(..., nq, nq)``."""
        return self._resolved_terms(check_state("q", q, self.nq), None, dm, ("M",), "mass_matrix")[0]

    def coriolis_matrix(self, q, qd, *, dm: float | None = None) -> np.ndarray:
        """``C(q, qd) = sum mu J^T Jdot`` (the Christoffel form), ``(..., nq, nq)``."""
        q, qd = check_pair(q, qd, self.nq)
        return self._resolved_terms(q, qd, dm, ("C",), "coriolis_matrix")[0]

    def gravity(self, q, *, dm: float | None = None) -> np.ndarray:
        """``G(q) = dU_g/dq`` (eq. 12), ``(..., nq)``."""
        return self._resolved_terms(check_state("q", q, self.nq), None, dm, ("G",), "gravity")[0]

    def _resolved_terms(self, q, qd, dm, need, name):
        return self._resolve(lambda m, q, qd, dm: m._terms(q, qd, dm, need=need), q, qd, dm,
                             where=f"{self.name}.{name}")

    def gravity_jacobian(self, q, *, dm: float | None = None, h: float = 0.0) -> np.ndarray:
        """``dG/dq`` (analytic), ``(..., nq, nq)``."""
        q = check_state("q", q, self.nq)
        return self._resolve(lambda m, q, _qd, dm: (m._gravity_jacobian(q, dm),), q, None, dm,
                             where=f"{self.name}.gravity_jacobian")[0]

    def _gravity_jacobian(self, q, dm):
        p = self.params
        mu, _, B = self._point_masses(q, dm)
        dG = p.g * p.L * np.einsum(
            "...p,...pij->...ij", mu, math.sin(p.phi) * B[..., 1, :, :] - math.cos(p.phi) * B[..., 0, :, :]
        )
        if p.rho > 0.0:
            al = self._alpha_nodes(q)
            wr = p.rho * p.L * self.nodes.w * self._rod_weight
            dG = dG - p.g * p.L * np.tensordot(np.cos(al + p.phi) * wr, self._PhiPhi, axes=(-1, 0))
        return dG

    def gravity_potential(self, q, *, dm: float | None = None) -> np.ndarray:
        """``U_g(q)`` [J] (eq. 12), ``(...,)``."""
        q = check_state("q", q, self.nq)
        return self._resolve(lambda m, q, _qd, dm: (m._gravity_potential(q, dm),), q, None, dm,
                             where=f"{self.name}.gravity_potential")[0]

    def _gravity_potential(self, q, dm):
        p = self.params
        mu, A, _ = self._point_masses(q, dm)
        # point positions: p = L [-int sin, int cos] = L [-As_0, Ac_0]
        u = p.L * np.einsum("...p,...p->...", mu, math.cos(p.phi) * A[..., 0, 0] - math.sin(p.phi) * A[..., 1, 0])
        if p.rho > 0.0:
            al = self._alpha_nodes(q)
            u = u + p.rho * p.L**2 * (np.cos(al + p.phi) @ (self.nodes.w * self._rod_weight))
        return p.g * u

    def _point_masses(self, q, dm):
        """Lumped point masses with their integrals ``int_0^{s_j} (cos, sin)(alpha) Phi`` and
        ``... Phi Phi^T``: ``mu (..., P)``, ``A (..., P, 2, nq)``, ``B (..., P, 2, nq, nq)``.

        Only the tip (``P = 1``) unless this is the regularized clone; then the panel ends.
        """
        if self._reg_density == 0.0:
            Ac, As, Bc, Bs = self._tip_integrals(q)
            A = np.stack([Ac, As], axis=-2)[..., None, :, :]
            B = np.stack([Bc, Bs], axis=-3)[..., None, :, :, :]
            mu = np.asarray(self.params.m + self._dm(dm), dtype=float)[..., None]
            return mu, A, B
        al = self._alpha_nodes(q)
        P, nq = self._mass_panels, self.nq
        N = self.nodes.s.size // P
        # (..., P, 2, N) @ (P, N, .) per panel, then partial sums over the panels
        CS = np.stack([np.cos(al), np.sin(al)], axis=-2) * self.nodes.w  # (..., 2, K)
        CS = np.swapaxes(CS.reshape(CS.shape[:-1] + (P, N)), -2, -3)
        A = np.cumsum(CS @ self._Phi_panels, axis=-3)
        B = np.cumsum(CS @ self._PhiPhi_panels, axis=-3).reshape(A.shape[:-1] + (nq, nq))
        return self._lumped_masses(dm), A, B

    def _lumped_masses(self, dm) -> np.ndarray:
        """Point masses at the panel ends ``s_j = j / P``, ``(..., P)``: the tip mass at ``s = 1``
        plus, in the regularized model, the light rod ``reg_density * L`` lumped equally."""
        P = self._mass_panels
        mt = np.asarray(self.params.m + self._dm(dm), dtype=float)
        mu = np.zeros(mt.shape + (P,))
        mu[..., -1] = mt
        if self._reg_density > 0.0:
            mu = mu + self._reg_density * self.params.L / P
        return mu

    def _terms(self, q, qd, dm, *, need):
        """Shared evaluation of ``M``, ``C`` (matrix), ``c = C qd`` and ``G``.

        The lumped masses sit at the panel ends, where positions and Jacobians are partial sums
        of the tip quadrature (free); the accurate distributed rod (``rho > 0``) uses the
        node Jacobians and the cumulative integration matrix.
        """
        p = self.params
        L = p.L
        out = {}
        rot = p.D**2 / 12.0
        mu, A, B = self._point_masses(q, dm)
        a = self._a_tip[None, :] if mu.shape[-1] == 1 else self._Phi_ends
        J = -L * A  # (..., P, 2, nq)
        Jt = np.swapaxes(J, -1, -2)
        mu2 = mu[..., None, None]
        if "M" in need:
            out["M"] = np.sum(mu2 * (Jt @ J + rot * a[:, :, None] * a[:, None, :]), axis=-3)
        if qd is not None:
            # Jdot[:, i] = L int [sin, -cos] Phi_i (Phi . qd)
            Bq = B @ qd[..., None, None, :, None]  # (..., P, 2, nq, 1)
            Jd = L * np.concatenate([Bq[..., 1:2, :, 0], -Bq[..., 0:1, :, 0]], axis=-2)
            if "C" in need:
                out["C"] = np.sum(mu2 * (Jt @ Jd), axis=-3)
            if "c" in need:
                Jdq = Jd @ qd[..., None, :, None]  # (..., P, 2, 1)
                out["c"] = np.sum(mu[..., None] * (Jt @ Jdq)[..., 0], axis=-2)
        if "G" in need:
            gdir = np.array([math.sin(p.phi), math.cos(p.phi)])
            out["G"] = p.g * np.sum(mu[..., None] * (Jt @ gdir), axis=-2)
        if p.rho > 0.0:
            mu_r = p.rho * L
            Jn, Jdn = self._node_jacobians(q, qd)
            w = self.nodes.w
            # stack the K nodes and 2 components into one axis: sum_k w_k J_k^T X_k as a matmul
            sh = Jn.shape[:-3] + (-1, self.nq)
            Jw = (Jn * np.sqrt(w)[:, None, None]).reshape(sh)
            if "M" in need:
                out["M"] = out["M"] + mu_r * (
                    np.swapaxes(Jw, -1, -2) @ Jw + rot * np.tensordot(w, self._PhiPhi, axes=(0, 0))
                )
            if "C" in need or "c" in need:
                Jdw = (Jdn * np.sqrt(w)[:, None, None]).reshape(sh)
                Cr = mu_r * (np.swapaxes(Jw, -1, -2) @ Jdw)
                if "C" in need:
                    out["C"] = out["C"] + Cr
                if "c" in need:
                    out["c"] = out["c"] + np.einsum("...ij,...j->...i", Cr, qd)
            if "G" in need:
                al = self._alpha_nodes(q)
                wr = mu_r * w * self._rod_weight
                out["G"] = out["G"] - p.g * L * (np.sin(al + p.phi) * wr) @ self._Phi
        if "M" in need and p.J_r != 0.0:
            out["M"][..., 0, 0] += p.J_r  # the hub (rotor) turns with theta_r: T gains J_r thd_r^2 / 2
        return tuple(out[k] for k in need)

    def dynamics_terms(self, q, qd, *, dm: float | None = None):
        q, qd = check_pair(q, qd, self.nq)
        return self._resolved_terms(q, qd, dm, ("M", "c", "G"), "dynamics_terms")

    @property
    def singular_mass_hint(self) -> str:
        """What to say when ``M`` of this model is found singular: in the monomial basis from
        ``n = 4`` on, that the Legendre basis is the same model with a usable ``M`` (its condition
        number grows like the Hilbert matrix's in the monomial basis: 1e15 at ``n = 6``, 3e9 in the
        Legendre one); ``""`` otherwise."""
        if self.basis != "monomial" or self.params.n < 4:
            return ""
        return (f"; the monomial CP(n = {self.params.n}) mass matrix is ill-conditioned (a Hilbert-like Gram "
                "matrix): use CurvatureModel(params, basis=\"legendre\"), the same model, well conditioned "
                "(CurvatureModel.from_monomial converts states)")

    def forward_dynamics(self, q, qd, tau, *, dm: float | None = None, backend: str = "auto") -> np.ndarray:
        """:meth:`rsip.models.base.DynamicsModel.forward_dynamics`; a singular mass matrix of a
        monomial CP(n >= 4) names the Legendre basis (:attr:`singular_mass_hint`)."""
        try:
            return super().forward_dynamics(q, qd, tau, dm=dm, backend=backend)
        except NumericalError as exc:
            hint = self.singular_mass_hint
            if not hint or "singular" not in str(exc):
                raise
            raise exc.with_hint(hint) from None

    def monomial_coordinates(self, q) -> np.ndarray:
        """The paper's coordinates ``[theta_r, theta_0, .., theta_{n-1}]`` (``kappa = sum theta_k
        s^k``) of the states ``q (..., nq)`` of this model's basis (a copy for the monomial
        basis); velocities map the same way. :meth:`from_monomial` is the inverse."""
        q = check_state("q", q, self.nq)
        if self.basis == "monomial":
            return np.array(q, dtype=float)
        return q @ self._to_monomial.T

    def cp_coordinate_map(self) -> np.ndarray:
        """``T (nq, nq)`` with ``q_CP = T q``: the paper's coordinates ``[theta_r, theta_0, ..]``
        (monomial curvature per unit normalised length, eq. 2) of this model's (the identity in
        the monomial basis, :func:`legendre_to_monomial` in the Legendre one); velocities map the
        same way. Controllers and plants in other coordinates meet through it
        (:func:`rsip.control.base.coordinate_change`)."""
        return np.eye(self.nq) if self.basis == "monomial" else self._to_monomial.copy()

    def from_monomial(self, theta) -> np.ndarray:
        """This model's coordinates of the paper's monomial ones ``theta (..., nq)`` (the inverse
        of :meth:`monomial_coordinates`; a triangular solve)."""
        theta = check_state("theta", theta, self.nq)
        if self.basis == "monomial":
            return np.array(theta, dtype=float)
        from scipy.linalg import solve_triangular

        T = self._to_monomial
        flat = theta.reshape(-1, self.nq)
        return solve_triangular(T, flat.T, lower=False).T.reshape(theta.shape)

    def base_curvature(self, q) -> np.ndarray:
        """``theta_0 = kappa(0)`` of the states ``q (..., nq)`` [rad]: ``q[..., 1]`` in the
        monomial basis, ``sum_k (-1)^k q[..., k + 1]`` in the Legendre one (``P_k(-1) = (-1)^k``);
        its sign is the branch label of the snap detector (:mod:`rsip.planning.snap`)."""
        if self.basis == "monomial":
            return super().base_curvature(q)
        q = check_state("q", q, self.nq)
        return q[..., 1:] @ (-1.0) ** np.arange(self.params.n)

    def stiffness_matrix(self) -> np.ndarray:
        """``K = diag(k_r, k H)`` (eq. 13), ``(nq, nq)``."""
        return self._K

    def damping_matrix(self) -> np.ndarray:
        """``D = diag(beta_r, beta H)`` (eq. 13), ``(nq, nq)``."""
        return self._D

    def input_matrix(self, q=None) -> np.ndarray:
        """``[S^T, A_R(s_a1), ...]`` (eq. 14), ``(nq, 1 + n_actuators)``."""
        return self._A

    def orientation(self, q, s) -> np.ndarray:
        """Inertial angle ``alpha(s)`` of the section at ``s``, ``(..., len(s))`` [rad]."""
        q = check_state("q", q, self.nq)
        s = np.asarray(s, dtype=float).reshape(-1)
        return q @ shape_functions(self.basis, self.params.n, s).T

    def backbone(self, q, s) -> np.ndarray:
        """Backbone points ``p(s)`` (eq. 3 in the inertial frame), ``(..., len(s), 2)`` [m]."""
        q = check_state("q", q, self.nq)
        s = np.asarray(s, dtype=float).reshape(-1)
        if np.any((s < 0.0) | (s > 1.0)) or not np.all(np.isfinite(s)):
            raise ValueError("s must lie in [0, 1]")
        return self._resolve(lambda m, q, _qd, _dm: (m._backbone(q, s),), q, None, None,
                             where=f"{self.name}.backbone")[0]

    def _backbone(self, q, s):
        # p(s) for s <= 1 sees at most the phase change of the full panel (s^i b^i - s^i a^i <=
        # b^i - a^i), so the nodes that resolve the state resolve every point of the backbone
        L = self.params.L
        if self.route == "closed_form":
            t1 = np.where(np.abs(q[..., 2]) < self.clamp, self.clamp, q[..., 2])
            sgn = np.sign(t1)
            cb, sb = self._fresnel_cs((sgn * q[..., 1])[..., None], (sgn * t1)[..., None], s)
            sb = sgn[..., None] * sb
            cr, sr = np.cos(q[..., 0])[..., None], np.sin(q[..., 0])[..., None]
            ca, sa = cr * cb - sr * sb, sr * cb + cr * sb
            return L * np.stack([-sa, ca], axis=-1)
        # p(s) = L s int_0^1 [-sin, cos](alpha(s u)) du
        u, w = self.nodes.s, self.nodes.w
        su = s[:, None] * u[None, :]  # (ns, K)
        Ph = shape_functions(self.basis, self.params.n, su.reshape(-1)).reshape(su.shape + (self.nq,))
        al = np.einsum("...i,nki->...nk", q, Ph)
        x = -L * s * (np.sin(al) @ w)
        y = L * s * (np.cos(al) @ w)
        return np.stack([x, y], axis=-1)

    def section_points(self, q, s, d) -> np.ndarray:
        """Points ``p_sd`` of eq. (6): backbone plus ``d D`` along the section, ``(..., ns, nd, 2)``."""
        p = self.backbone(q, s)
        al = self.orientation(q, s)
        d = np.asarray(d, dtype=float).reshape(-1)
        if np.any(np.abs(d) > 0.5):
            raise ValueError("d must lie in [-1/2, 1/2]")
        off = self.params.D * d[:, None] * np.stack([np.cos(al), np.sin(al)], axis=-1)[..., None, :]
        return p[..., :, None, :] + off

    def tip_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tip position ``(..., 2)`` and tip angle ``alpha(1)`` ``(...,)``."""
        return self.tip_position(q), self.orientation(q, [1.0])[..., 0]
