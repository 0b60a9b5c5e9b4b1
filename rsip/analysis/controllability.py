"""Linearisation and controllability at equilibria (paper Section III-C-2, eqs. 35-36).

At an equilibrium ``q_bar`` of eq. (31) with constant input ``tau_bar`` the linearisation of
``M qdd + C qd + G + K q + D qd = A(q) tau`` in ``x = [q - q_bar, qd]`` is (eq. 35)

    A = [[0, I], [-M^-1 H, -M^-1 D]],   B = [[0], [M^-1 A(q_bar)]],
    H = dG/dq + K - d(A(q) tau_bar)/dq          (the Coriolis term is quadratic in qd),

where ``H`` is the Hessian of eq. (32) (the paper's ``A_21 = -M^-1 K`` with its bold ``K`` of eq. 32).

Why not the Kalman rank of eq. (36): ``[B, AB, ..., A^5 B]`` mixes powers of a matrix whose
eigenvalues span several decades (soft, stiff, and with the tip-mass model an almost massless
mode), so its singular values fall below rounding long before controllability is lost; its rank
is not a reliable verdict (:attr:`Controllability.kalman_ratio` shows it). Two sound tests:

* **PBH, first order**: the pair is controllable iff ``rank [A - lambda I, B] = 2 nq`` for every
  eigenvalue ``lambda`` of ``A``. In balanced coordinates (diagonal state scaling by
  ``scipy.linalg.matrix_balance``, ``B`` scaled to the norm of ``A``) the margin is
  ``min_lambda sigma_min([A - lambda I, B]) / |[A, B]|`` (a relative distance, 0 = lost).
* **PBH, second order** (Laub & Arnold): with ``P(lambda) = lambda^2 M + lambda D + H``, controllable
  iff ``rank [P(lambda), S] = nq`` at every finite root of ``det P``. A left null vector ``u`` of
  ``P(lambda)`` is a mode shape, and the test fails iff ``u_0 = 0``: the mode does not move the
  actuated joint. This form needs no ``M^-1``: it is valid for the tip-mass model whose ``M`` is
  singular (the roots come from the pencil ``([[0, I], [-H, -D]], diag(I, M))``, infinite ones
  dropped).

Finding (paper parameters, CP and SP alike): the paper's "controllable at every equilibrium" does
not hold. Controllability of the linearisation is lost at isolated equilibria: a mode with
``u_0 = 0`` is a pole of the free system that coincides with a pole of the clamped one
(``theta_r`` fixed, the zero dynamics), a single real condition, hence generic at isolated points
of a one-parameter branch. On the closed branch of eq. (31) this happens at four unstable
(saddle) equilibria, holding torques ``tau = +-0.38275`` and ``+-0.46455`` N m (real modes near
-3.2 and -8.5 1/s); both PBH tests vanish there (modal margin ~1e-11, first-order ~1e-14) and
the modal margin is back above 1e-5 0.02 N m away. Stable equilibria keep a modal margin >= 0.029.
The losses persist with a payload and with a distributed rod (:func:`controllability_scan`).

Singular ``M``: the tip-mass model's own ``M`` is singular on a curve through ``q = 0`` (one of
eq. 33's equilibria). The first-order test then uses the mass matrix of ``model.regularized``
(the same robot with a light rod, the one the simulator integrates) and says so in
:attr:`Controllability.mass`; the second-order margin with the model's own ``M`` is always
reported beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import linalg, optimize

from rsip._check import check_model, check_payload, check_real
from rsip.analysis.continuation import correct
from rsip.analysis.problems import make_problem, potential_hessian
from rsip.analysis.stability import new_figure
from rsip.errors import NumericalError
from rsip.io import atomic_write_csv, load_npz, save_npz

__all__ = [
    "Controllability",
    "ControllabilityScan",
    "Linearization",
    "controllability",
    "controllability_scan",
    "linearize",
]

#: ``cond(M)`` above which ``M`` counts as singular and the regularized mass matrix is used.
SINGULAR_COND = 1e8
#: Margin below which controllability counts as lost (relative; about sqrt(eps)).
TOL = 1e-8


@dataclass(frozen=True, eq=False)
class Linearization:
    """``xdot = A x + B u`` at an equilibrium (eq. 35); ``x = [q, qd]``, ``2 nq`` states.

    Attributes:
      q: the equilibrium ``(nq,)``; tau: the constant input ``(nu,)`` [N m]; dm: payload [kg].
      A: ``(2 nq, 2 nq)``; B: ``(2 nq, nu)``.
      M: the mass matrix used; M_model: the model's own; mass: ``'model'`` or ``'regularized'``.
      H: stiffness ``dG/dq + K - d(A tau)/dq`` ``(nq, nq)``; D: damping; S: input matrix ``(nq, nu)``.
      cond_M: condition number of the model's own ``M``.
      residual: ``|G + K q - A tau|`` [N m] (0 at an equilibrium).
    """

    q: np.ndarray
    tau: np.ndarray
    dm: float
    A: np.ndarray
    B: np.ndarray
    M: np.ndarray
    M_model: np.ndarray
    mass: str
    H: np.ndarray
    D: np.ndarray
    S: np.ndarray
    cond_M: float
    residual: float


def linearize(model, q_eq, *, tau=0.0, dm: float | None = None, mass: str = "auto") -> Linearization:
    """Linearisation (eq. 35) at ``q_eq`` ``(nq,)`` with constant input ``tau`` (scalar or ``(nu,)``).

    Args:
      dm: payload at the tip [kg]; ``None`` (default): ``model.params.dm``.
      mass: ``'auto'`` (the model's ``M`` unless ``cond(M) > 1e8``, then ``model.regularized``'s),
        ``'model'`` or ``'regularized'``.

    Raises :class:`~rsip.errors.NumericalError` if the ``M`` to be inverted is singular
    (``cond >= 1e15``; e.g. ``mass='model'`` at the straight tip-mass rod).
    """
    check_model(model)
    dm = check_payload(model, dm)
    if mass not in ("auto", "model", "regularized"):
        raise ValueError(f"mass must be 'auto', 'model' or 'regularized', got {mass!r}")
    nq = model.nq
    q = np.asarray(q_eq, dtype=float)
    if q.shape != (nq,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q_eq must be a finite ({nq},) array, got shape {q.shape}")
    S = np.asarray(model.input_matrix(q), dtype=float)
    nu = S.shape[1]
    tau = np.asarray(tau, dtype=float)
    if tau.ndim == 0:
        tau_v = np.zeros(nu)
        tau_v[0] = float(tau)
    elif tau.shape == (nu,):
        tau_v = tau.copy()
    else:
        raise ValueError(f"tau must be a scalar (base torque) or ({nu},), got shape {tau.shape}")
    if not np.all(np.isfinite(tau_v)):
        raise ValueError("tau must be finite")
    K = np.asarray(model.stiffness_matrix(), dtype=float)
    Dm = np.asarray(model.damping_matrix(), dtype=float)
    H = potential_hessian(model, q, dm=dm)
    # input matrix that depends on q: its derivative enters the stiffness
    h = 1e-6
    dA = np.zeros((nq, nq))
    for j in range(nq):
        e = np.zeros(nq)
        e[j] = h
        dA[:, j] = (np.asarray(model.input_matrix(q + e)) - np.asarray(model.input_matrix(q - e))) @ tau_v / (2 * h)
    H = H - dA
    residual = float(np.linalg.norm(np.asarray(model.gravity(q, dm=dm)) + K @ q - S @ tau_v))
    M_model = np.asarray(model.mass_matrix(q, dm=dm), dtype=float)
    cond = float(np.linalg.cond(M_model))
    use_reg = mass == "regularized" or (mass == "auto" and not cond < SINGULAR_COND)
    if use_reg:
        reg = getattr(model, "regularized", model)
        M = np.asarray(reg.mass_matrix(q, dm=dm), dtype=float)
        used = "regularized" if reg is not model else "model"
    else:
        M, used = M_model, "model"
    if not np.linalg.cond(M) < 1e15:
        raise NumericalError(f"the mass matrix used is singular (cond = {np.linalg.cond(M):.3g}) and the model "
                             "offers no regularized one: the first-order form (eq. 35) needs M^-1",
                             where="linearize")
    Minv_H = np.linalg.solve(M, H)
    Minv_D = np.linalg.solve(M, Dm)
    Minv_S = np.linalg.solve(M, S)
    A = np.block([[np.zeros((nq, nq)), np.eye(nq)], [-Minv_H, -Minv_D]])
    B = np.vstack([np.zeros((nq, nu)), Minv_S])
    return Linearization(q=q.copy(), tau=tau_v, dm=dm, A=A, B=B, M=M, M_model=M_model, mass=used, H=H, D=Dm,
                         S=S, cond_M=cond, residual=residual)


@dataclass(frozen=True, eq=False)
class Controllability:
    """Controllability of the linearisation at one equilibrium.

    Attributes:
      controllable: ``margin > tol``.
      margin: the modal margin, ``min`` over the modes of ``|S^T u| / |S|`` for the unit mode
        shapes ``u`` (``P(lambda) u = 0``) of the model's own ``M`` — the second-order PBH test
        (0 = lost; 1 = the least actuated mode moves only ``theta_r``). Dimensionless, since all
        coordinates are angles; valid for a singular ``M``.
      shares: the same per mode ``(k,)``; eigenvalues: the finite roots ``(k,)`` [1/s].
      margin_used: the modal margin with the mass matrix of the first-order test (see
        :attr:`mass`; equal to ``margin`` unless the regularized ``M`` was used).
      margin_pbh: first-order PBH ``min_lambda sigma_min([A - lambda I, B]) / |[A, B]|`` in balanced
        coordinates (with the ``M`` named by :attr:`mass`); pbh: per eigenvalue of ``A``;
        eigenvalues_pbh: of ``A`` ``(2 nq,)``. Small wherever the eigenvalues of ``A`` spread over
        decades (the tip-mass model near ``q = 0``), so it is reported, not used for the verdict.
      distance: local estimate of the relative distance to uncontrollability of ``(A, B)`` (the
        minimum of the first-order ratio over complex ``lambda``, searched from each eigenvalue;
        ``<= margin_pbh``), or NaN if not asked for.
      kalman_rank, kalman_ratio: numerical rank (tolerance ``2 nq eps sigma_max``) and
        ``sigma_min / sigma_max`` of the scaled Kalman matrix of eq. (36) (shown, not trusted).
      mass, cond_M, residual, tol: see :class:`Linearization`; linearization: the ``A, B`` used.
    """

    controllable: bool
    margin: float
    shares: np.ndarray
    eigenvalues: np.ndarray
    margin_used: float
    margin_pbh: float
    pbh: np.ndarray
    eigenvalues_pbh: np.ndarray
    distance: float
    kalman_rank: int
    kalman_ratio: float
    mass: str
    cond_M: float
    residual: float
    tol: float
    linearization: Linearization = field(repr=False)


def _balanced(A: np.ndarray, B: np.ndarray):
    _, (scale, _) = linalg.matrix_balance(A, permute=False, separate=True)
    As = A * (1.0 / scale)[:, None] * scale[None, :]
    Bs = B / scale[:, None]
    nA = np.linalg.norm(As, 2)
    nB = np.linalg.norm(Bs, 2)
    if nB > 0:
        Bs = Bs * (nA / nB)
    return As, Bs, np.linalg.norm(np.hstack([As, Bs]), 2)


def _pbh_first_order(A, B):
    As, Bs, nrm = _balanced(A, B)
    lam = np.linalg.eigvals(As)
    n = A.shape[0]
    I = np.eye(n)
    vals = np.array([np.linalg.svd(np.hstack([As - l * I, Bs]), compute_uv=False)[-1] for l in lam]) / nrm
    return lam, vals, (As, Bs, nrm)


def _distance(As, Bs, nrm, lam) -> float:
    n = As.shape[0]
    I = np.eye(n)

    def f(z):
        return np.linalg.svd(np.hstack([As - (z[0] + 1j * z[1]) * I, Bs]), compute_uv=False)[-1] / nrm

    best = math.inf
    for l0 in lam:
        r = optimize.minimize(f, [l0.real, l0.imag], method="Nelder-Mead",
                              options={"xatol": 1e-10 * (1 + abs(l0)), "fatol": 1e-16, "maxiter": 400})
        best = min(best, float(r.fun))
    return best


def _modes(M, D, H):
    """Finite roots ``lambda`` of ``det(lambda^2 M + lambda D + H)`` (from the pencil
    ``([[0, I], [-H, -D]], diag(I, M))``, which needs no ``M^-1``) and unit mode shapes ``u`` with
    ``P(lambda) u = 0`` (right singular vector of the smallest singular value), ``(k,)``, ``(k, nq)``."""
    nq = M.shape[0]
    Ad = np.block([[np.zeros((nq, nq)), np.eye(nq)], [-H, -D]])
    E = linalg.block_diag(np.eye(nq), M)
    w = linalg.eigvals(Ad, E, homogeneous_eigvals=True)
    alpha, beta = w[0], w[1]
    finite = np.abs(beta) > 1e-12 * np.abs(alpha)
    lam = alpha[finite] / beta[finite]
    U = np.empty((len(lam), nq), dtype=complex)
    for i, l in enumerate(lam):
        _, _, vh = np.linalg.svd(l * l * M + l * D + H)
        U[i] = vh[-1].conj()
    return lam, U


def _modal_margin(M, D, H, S):
    """Per mode: the input's share of the mode shape, ``|S^T u| / (|S| |u|)`` (second-order PBH: the
    mode is uncontrollable iff ``S^T u = 0``; for ``S = e_0`` it is ``|u_0|``, how much the mode moves
    the actuated joint). Returns ``(lambda, shares)``."""
    lam, U = _modes(M, D, H)
    share = np.linalg.norm(U @ S, axis=-1) / max(np.linalg.norm(S, 2), 1e-300)
    return lam, share


def _kalman(As, Bs, nrm):
    n = As.shape[0]
    Ah = As / max(np.linalg.norm(As, 2), 1e-300)
    blocks = [Bs]
    for _ in range(n - 1):
        blocks.append(Ah @ blocks[-1])
    R = np.hstack(blocks)
    sv = np.linalg.svd(R, compute_uv=False)
    rank = int(np.sum(sv > n * np.finfo(float).eps * sv[0]))
    return rank, float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0


def controllability(model, q_eq, *, tau=0.0, dm: float | None = None, tol: float = TOL, mass: str = "auto",
                    distance: bool = True) -> Controllability:
    """Controllability of the linearisation (eq. 35) at the equilibrium ``q_eq`` ``(nq,)``.

    Args:
      tau: the constant input holding the equilibrium (scalar base torque or ``(nu,)``); it
        enters only through ``d A(q) tau / dq`` (zero for a constant input matrix) and
        :attr:`Controllability.residual`.
      dm: payload [kg] (``None``, the default: ``model.params.dm``).
      tol: margin below which controllability counts as lost.
      mass: the mass matrix of the first-order test, see :func:`linearize`.
      distance: also estimate the first-order distance to uncontrollability (slower).
    """
    tol = check_real("tol", tol)
    if not 0.0 < tol < 1.0:
        raise ValueError(f"tol = {tol} is out of range; valid range (0, 1)")
    lin = linearize(model, q_eq, tau=tau, dm=dm, mass=mass)
    lam2, shares = _modal_margin(lin.M_model, lin.D, lin.H, lin.S)
    margin = float(np.min(shares)) if len(shares) else math.nan
    if lin.M is lin.M_model:
        margin_used = margin
    else:
        margin_used = float(np.min(_modal_margin(lin.M, lin.D, lin.H, lin.S)[1]))
    lam, vals, (As, Bs, nrm) = _pbh_first_order(lin.A, lin.B)
    dist = _distance(As, Bs, nrm, lam) if distance else math.nan
    rank, ratio = _kalman(As, Bs, nrm)
    return Controllability(
        controllable=bool(margin > tol), margin=margin, shares=shares, eigenvalues=lam2, margin_used=margin_used,
        margin_pbh=float(np.min(vals)), pbh=vals, eigenvalues_pbh=lam, distance=dist, kalman_rank=rank,
        kalman_ratio=ratio, mass=lin.mass, cond_M=lin.cond_M, residual=lin.residual, tol=tol, linearization=lin,
    )


@dataclass(frozen=True, eq=False)
class ControllabilityScan:
    """Controllability along the branches of an equilibrium map (``N`` points).

    Attributes:
      branch, s: branch index and arclength ``(N,)``; q ``(N, nq)``; tau: holding torque ``(N,)``;
      margin: modal margin ``(N,)``; margin_pbh: first-order PBH margin ``(N,)`` (see
      :class:`Controllability`); mass_regularized ``(N,)``: where the first-order test used the
      regularized ``M``; stable ``(N,)``: stability of the equilibrium (its own problem).
      minima: the local minima of ``margin`` along the branches, each refined by a bounded search
      along the branch, rows ``[branch, s, margin, margin_pbh, tau, *q]``;
      lost: the rows of ``minima`` with ``margin <= tol`` (equilibria where controllability of the
      linearisation is lost); tol; meta.
    """

    branch: np.ndarray
    s: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    margin: np.ndarray
    margin_pbh: np.ndarray
    mass_regularized: np.ndarray
    stable: np.ndarray
    minima: np.ndarray
    tol: float
    meta: dict[str, Any] = field(default_factory=dict)

    _ARRAYS = ("branch", "s", "q", "tau", "margin", "margin_pbh", "mass_regularized", "stable", "minima")

    @property
    def lost(self) -> np.ndarray:
        if self.minima.size == 0:
            return self.minima
        return self.minima[self.minima[:, 2] <= self.tol]

    @property
    def controllable_everywhere(self) -> bool:
        return bool(np.all(self.margin > self.tol) and len(self.lost) == 0)

    def save(self, path) -> None:
        save_npz(path, {k: getattr(self, k) for k in self._ARRAYS}, dict(self.meta, tol=self.tol))

    @classmethod
    def load(cls, path) -> ControllabilityScan:
        a, meta = load_npz(path)
        meta = dict(meta)
        tol = meta.pop("tol")
        return cls(tol=float(tol), meta=meta, **{k: a[k] for k in cls._ARRAYS})

    def to_csv(self, path) -> None:
        nq = self.q.shape[1]
        atomic_write_csv(path, ["branch", "s", *[f"q{i}" for i in range(nq)], "tau", "margin", "margin_pbh",
                        "mass_regularized", "stable"],
                 [[int(self.branch[j]), self.s[j], *self.q[j], self.tau[j], self.margin[j], self.margin_pbh[j],
                   bool(self.mass_regularized[j]), bool(self.stable[j])] for j in range(len(self.s))])

    def plot(self, *, fig=None):
        """Both margins along the branches (log scale); losses marked."""
        if fig is None:
            fig = new_figure((6.5, 3.8))
        ax = fig.subplots()
        first = True
        for b in np.unique(self.branch):
            sel = self.branch == b
            ax.semilogy(self.s[sel], self.margin[sel], "-", color="tab:blue",
                        label="modal margin $|u_0|$ (second-order PBH)" if first else None)
            ax.semilogy(self.s[sel], self.margin_pbh[sel], "--", color="tab:orange", lw=0.8,
                        label="first-order PBH $\\sigma_{min}[A-\\lambda I, B]$" if first else None)
            first = False
        lost = self.lost
        if len(lost):
            ax.semilogy(lost[:, 1], np.maximum(lost[:, 2], 1e-17), "rv", ms=6, label="lost")
        ax.axhline(self.tol, color="tab:red", lw=0.8, ls=":", label="tol")
        ax.set(xlabel="arclength along the branch", ylabel="margin",
               title=f"controllability, {self.meta.get('model', '')} {self.meta.get('problem', '')}")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        return fig


def controllability_scan(model, emap, *, tol: float = TOL, refine: bool = True) -> ControllabilityScan:
    """Controllability at every point of the branches of ``emap`` (an
    :class:`~rsip.analysis.equilibria.EquilibriumMap` of the same model, either problem; each
    point is held by its holding torque), with every local minimum of the modal margin refined
    by a bounded search along the branch (the continuation's corrector between the neighbouring
    points). Losses are isolated: a mode whose shape has ``u_0 = 0`` is a pole of the free system
    that equals a pole of the clamped one (``theta_r`` fixed), one real condition, so it happens
    at isolated points of a one-parameter branch. Trace the map with a small ``h_max`` (e.g.
    0.05) so that neighbouring minima are resolved. The paper's claim "controllable at every
    equilibrium" holds on the scanned set iff :attr:`ControllabilityScan.controllable_everywhere`."""
    tol = check_real("tol", tol)
    prob = make_problem(model, emap.problem, emap.dm)
    rows = {k: [] for k in ("branch", "s", "q", "tau", "margin", "margin_pbh", "reg", "stable")}
    minima = []

    def at(q, tau):
        c = controllability(model, q, tau=tau, dm=emap.dm, tol=tol, distance=False)
        return c.margin, c.margin_pbh, c.mass == "regularized"

    for bi, b in enumerate(emap.branches):
        m1 = np.empty(len(b))
        m2 = np.empty(len(b))
        for j in range(len(b)):
            m1[j], m2[j], reg = at(b.q[j], b.tau[j])
            rows["reg"].append(reg)
        rows["branch"].append(np.full(len(b), bi))
        rows["s"].append(b.s)
        rows["q"].append(b.q)
        rows["tau"].append(b.tau)
        rows["margin"].append(m1)
        rows["margin_pbh"].append(m2)
        rows["stable"].append(b.stable)
        if not refine:
            continue
        Y = prob.y_of(b.q, b.value)
        for j in range(1, len(b) - 1):
            if not (m1[j] <= m1[j - 1] and m1[j] <= m1[j + 1]):
                continue
            ya, ta = Y[j - 1], b.tangent[j - 1]
            s_hi = float(ta @ (Y[j + 1] - ya))

            def f(sig, ya=ya, ta=ta):
                res = correct(prob, ya + sig * ta, ta, ta @ ya + sig, maxit=20)
                if res is None:
                    return math.inf
                y = res[0]
                return at(prob.q_of(y), prob.holding_torque(y))[0]

            r = optimize.minimize_scalar(f, bounds=(0.0, max(s_hi, 1e-12)), method="bounded",
                                         options={"xatol": 1e-12})
            res = correct(prob, ya + r.x * ta, ta, ta @ ya + r.x, maxit=20)
            if res is None:
                continue
            y = res[0]
            qm = prob.q_of(y)
            tm = float(prob.holding_torque(y))
            v1, v2, _ = at(qm, tm)
            minima.append([bi, b.s[j - 1] + r.x, v1, v2, tm, *qm])
    nq = model.nq
    cat = {k: np.concatenate(v) for k, v in rows.items() if v and k != "reg"}
    return ControllabilityScan(
        branch=cat.get("branch", np.zeros(0, int)), s=cat.get("s", np.zeros(0)),
        q=cat.get("q", np.zeros((0, nq))), tau=cat.get("tau", np.zeros(0)), margin=cat.get("margin", np.zeros(0)),
        margin_pbh=cat.get("margin_pbh", np.zeros(0)), mass_regularized=np.array(rows["reg"], dtype=bool),
        stable=cat.get("stable", np.zeros(0, bool)), minima=np.array(minima).reshape(len(minima), 5 + nq), tol=tol,
        meta={"model": getattr(model, "name", type(model).__name__), "problem": emap.problem, "dm": emap.dm},
    )
