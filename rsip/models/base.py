"""The dynamics contract shared by every R-SIP model.

Every model (CP, SP, the MuJoCo chain's reduced view) answers the same questions with the same
names, for the equations of motion (paper eqs. 9 and 25)

    M(q) qdd + C(q, qd) qd + G(q) + K q + D qd = A(q) tau,

with state ``x = [q, qd]``. All array arguments accept leading batch dimensions: ``q`` has shape
``(..., nq)``. Mass-dependent methods take a keyword ``dm`` (payload at the tip [kg]) that
overrides ``params.dm`` so that a time-varying payload (Section V-A) needs no new model.

Adding a model
--------------
Derive from :class:`DynamicsModel` and put the model in a module of its own
(``rsip/models/<name>.py``), then register its name in :mod:`rsip.registry`.

1. Implement (abstract in the base; shapes for a batch ``q (..., nq)``):

   * ``nq`` (property): the number of generalized coordinates.
   * ``mass_matrix(q, *, dm=None) -> (..., nq, nq)``, symmetric positive definite where the model
     is valid (else :attr:`regularized` must make it so).
   * ``coriolis_matrix(q, qd, *, dm=None) -> (..., nq, nq)`` with ``Mdot - 2 C`` skew-symmetric.
   * ``gravity(q, *, dm=None) -> (..., nq)`` and ``gravity_potential(q, *, dm=None) -> (...,)``
     [J] with ``gravity = dU_g/dq``.
   * ``stiffness_matrix()``, ``damping_matrix()`` ``(nq, nq)``; ``input_matrix(q=None) -> (nq,
     nu)``, the base torque first (``A[:, 0] = e_0``) for the collocated controller.
   * ``backbone(q, s) -> (..., len(s), 2)`` [m] at the normalised abscissae ``s``.
   * ``regularized`` (property): the model :meth:`forward_dynamics` integrates, ``self`` when
     ``M`` is never singular.

   Set ``params`` (:class:`~rsip.params.Params`) and a class attribute ``name``.
2. Optional, for speed or range:

   * ``dynamics_terms(q, qd, *, dm=None) -> (M, C qd, G)`` when computing them together shares
     work (the base calls the three methods).
   * ``state_range_mask(q, *, compiled=False)``, ``_range_bound_text`` and ``_default_range_ok``
     when the discretisation is validated only in a range (the base accepts every finite state).
   * ``gravity_jacobian`` in closed form (the base uses central differences).
   * ``compiled_form() -> (kind, data)``: the model's constants for a compiled kernel of
     :mod:`rsip.fast` (``kind`` the kernel group, ``data`` the tuple documented there), packed
     by code beside the model (as :mod:`rsip.models.cp_kernel`); raise
     :class:`~rsip.errors.UnsupportedModel` with the reason for the variants the kernel does not
     cover. A new kernel group also needs its kernel module in :mod:`rsip.fast` (pure: numpy,
     numba, :mod:`rsip.fast.mathx`, :mod:`rsip._numerics`) and its dispatch in
     :mod:`rsip.fast.closed_loop`. Without it the model runs on the NumPy terms everywhere.
3. What the base gives you: :meth:`forward_dynamics` (``backend="auto"|"compiled"|"numpy"``,
   the singular-mass check of :func:`solve_spd`), :meth:`cached_terms` (the memo that a collocated
   controller and the plant share), :meth:`generalized_force`, the energies
   (:meth:`kinetic_energy`, :meth:`elastic_potential`, :meth:`potential_energy`),
   :meth:`tip_position`, :meth:`potential_hessian` (eq. 32), :meth:`check_state_range`, the
   payload check ``_dm``, and :meth:`compiled_kernel` (the memoised, normalised compiled form).
   With these the model runs in :func:`rsip.simulate` on both backends, in the controllers of
   :mod:`rsip.control` and in the analyses.
4. Test it like CP and SP: the identities of ``tests/test_contract.py`` (symmetric ``M``,
   skew-symmetric ``Mdot - 2 C``, ``G = dU_g/dq``, energy balance), and a compiled form against
   the NumPy terms (``tests/test_fast_cp.py``).
"""

from __future__ import annotations

import abc
import math

import numpy as np

from rsip._numerics import SINGULAR_RCOND
from rsip.errors import NumericalError, UnsupportedModel
from rsip.params import Params

__all__ = [
    "ANGLE_LIMIT", "BACKENDS", "DynamicsModel", "SINGULAR_RCOND", "check_finite", "check_pair",
    "check_state", "empty_batch", "solve_spd",
]

ANGLE_LIMIT = 1e6
"""Largest section angle |alpha| [rad] a model accepts: beyond it ``cos``/``sin`` of the angle
carry absolute rounding errors above ~1e-10 (``|alpha| eps``)."""


def check_state(name: str, x, nq: int) -> np.ndarray:
    """Return ``x`` as a float array whose last axis has length ``nq``; raise ``ValueError``."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 0 or a.shape[-1] != nq:
        raise ValueError(f"{name} must have shape (..., {nq}), got {a.shape}")
    return a


def check_pair(q, qd, nq: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`check_state` for ``q`` and ``qd``, and ``ValueError`` naming both shapes unless their
    batch shapes broadcast (equal, or one of them a single state)."""
    q = check_state("q", q, nq)
    qd = check_state("qd", qd, nq)
    if q.shape != qd.shape:
        try:
            np.broadcast_shapes(q.shape, qd.shape)
        except ValueError:
            raise ValueError(
                f"q and qd must have the same batch shape (or one of them be a single state): "
                f"got q {q.shape} and qd {qd.shape}"
            ) from None
    return q, qd


def check_finite(name: str, a: np.ndarray) -> np.ndarray:
    """``ValueError`` naming ``name`` and the index of its first non-finite entry."""
    if not np.all(np.isfinite(a)):
        i = tuple(int(k) for k in np.argwhere(~np.isfinite(a))[0])
        raise ValueError(f"{name} contains a non-finite value at index {i if len(i) != 1 else i[0]}: {a[i]}")
    return a


def _scaled_range_ok(q: np.ndarray, Ws: np.ndarray, wmax: np.ndarray) -> bool:
    """``max(|q| @ Ws) <= 1`` (False for NaN, True for an empty batch): a model's range test with
    its weights ``(nq, k)`` scaled by their limits. A single state first tries the looser bound
    ``|q| . wmax`` with ``wmax = Ws.max(axis=1)`` (one dot product: the hot path of
    ``forward_dynamics``)."""
    if q.ndim == 1:
        # a few coordinates: plain floats beat three numpy calls (NaN compares False)
        bound = 0.0
        for x, w in zip(q.tolist(), wmax.tolist()):
            bound += abs(x) * w
        if bound <= 1.0:
            return True
    a = np.abs(q) @ Ws
    return a.size == 0 or bool(a.max() <= 1.0)


def empty_batch(fn, lead: tuple, nq: int, with_qd: bool, dm):
    """Results of ``fn(q, qd, dm) -> tuple`` for an empty batch ``lead`` (a zero in it): ``fn`` is
    evaluated at one zero state and its outputs are returned with shape ``lead + trailing``."""
    one = np.zeros((1, nq))
    res = fn(one, one if with_qd else None, dm if dm is None or np.ndim(dm) == 0 else None)
    return tuple(np.zeros(lead + np.shape(x)[1:], dtype=np.result_type(x)) for x in res)




def solve_spd(M: np.ndarray, b: np.ndarray, *, where: str) -> np.ndarray:
    """Solve ``M x = b`` for a batch of symmetric positive definite matrices.

    A Cholesky factorisation detects indefinite matrices; the squared ratio of its smallest to
    largest diagonal entry (a cheap reciprocal-condition estimate) detects numerically singular
    ones, which :class:`NumericalError` reports instead of returning huge accelerations.
    Shapes: ``M (..., n, n)``, ``b (..., n)``; returns ``(..., n)``.
    """
    try:
        Lc = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise NumericalError("mass matrix is not positive definite (singular configuration?)",
                             where=where) from None
    d = np.diagonal(Lc, axis1=-2, axis2=-1)
    rc = (d.min(axis=-1) / d.max(axis=-1)) ** 2
    if np.any(~(rc > SINGULAR_RCOND)):
        raise NumericalError(f"mass matrix is numerically singular (rcond ~ {np.min(rc):.1e}); "
                             "use the model's regularization or a rod density rho > 0", where=where)
    x = np.linalg.solve(M, b[..., None])[..., 0]
    if not np.all(np.isfinite(x)):
        raise NumericalError("non-finite accelerations", where=where)
    return x


BACKENDS = ("auto", "compiled", "numpy")
"""Values of ``backend=`` of :meth:`DynamicsModel.forward_dynamics`."""

_FAST_FORWARD = []


def _fast_forward():
    """:func:`rsip.fast.dispatch.forward_dynamics`, imported once (it pulls in numba)."""
    if not _FAST_FORWARD:
        from rsip.fast.dispatch import forward_dynamics

        _FAST_FORWARD.append(forward_dynamics)
    return _FAST_FORWARD[0]


class DynamicsModel(abc.ABC):
    """Abstract base: the dynamics contract plus what every model shares.

    Subclasses implement the model-specific terms; forward dynamics, energies and derived
    quantities are shared. Attributes: ``params`` (:class:`~rsip.params.Params`), ``nq``, ``nu``.
    """

    params: Params
    name: str = "model"

    @property
    @abc.abstractmethod
    def nq(self) -> int:
        """Number of generalized coordinates."""

    @property
    def nu(self) -> int:
        """Number of inputs (columns of the input matrix)."""
        return self.input_matrix().shape[-1]

    # --- model-specific terms -------------------------------------------------------------
    @abc.abstractmethod
    def mass_matrix(self, q, *, dm: float | None = None) -> np.ndarray:
        """Inertia matrix ``M(q)``, ``(..., nq, nq)``."""

    @abc.abstractmethod
    def coriolis_matrix(self, q, qd, *, dm: float | None = None) -> np.ndarray:
        """Coriolis matrix ``C(q, qd)`` with ``Mdot - 2 C`` skew-symmetric, ``(..., nq, nq)``."""

    @abc.abstractmethod
    def gravity(self, q, *, dm: float | None = None) -> np.ndarray:
        """Gravity vector ``G(q) = dU_g/dq``, ``(..., nq)``."""

    @abc.abstractmethod
    def gravity_potential(self, q, *, dm: float | None = None) -> np.ndarray:
        """Gravitational potential energy ``U_g(q)`` [J], ``(...,)``."""

    @abc.abstractmethod
    def stiffness_matrix(self) -> np.ndarray:
        """Constant stiffness matrix ``K``, ``(nq, nq)``."""

    @abc.abstractmethod
    def damping_matrix(self) -> np.ndarray:
        """Constant damping matrix ``D``, ``(nq, nq)``."""

    @abc.abstractmethod
    def input_matrix(self, q=None) -> np.ndarray:
        """Input matrix ``A(q)`` mapping inputs to generalized forces, ``(nq, nu)``."""

    @abc.abstractmethod
    def backbone(self, q, s) -> np.ndarray:
        """Backbone points at normalised abscissae ``s`` (1-D), ``(..., len(s), 2)`` [m]."""

    @property
    @abc.abstractmethod
    def regularized(self) -> "DynamicsModel":
        """The model that :meth:`forward_dynamics` integrates (itself, or itself plus a small
        rod density where its own ``M`` is singular). See the model's documentation."""

    # --- shared ---------------------------------------------------------------------------
    def _dm(self, dm: float | None) -> float:
        if dm is None:
            return self.params.dm
        if type(dm) is float or type(dm) is int:  # the hot path: one payload value
            if not (math.isfinite(dm) and self.params.m + dm >= 0.0):
                raise ValueError(f"dm = {dm} makes the tip mass negative or non-finite (m = {self.params.m})")
            return dm
        dm_arr = np.asarray(dm, dtype=float)
        if not np.all(np.isfinite(dm_arr)) or np.any(self.params.m + dm_arr < 0.0):
            raise ValueError(f"dm = {dm} makes the tip mass negative or non-finite (m = {self.params.m})")
        return dm

    # --- validated range ----------------------------------------------------------------
    def state_range_mask(self, q, *, compiled: bool = False) -> np.ndarray:
        """Where the model's answers are validated, ``(...,)`` bool. ``compiled``: for the
        default discretisation that the compiled kernels of :mod:`rsip.fast` use. The base
        accepts every finite state; models with a discretisation override it."""
        q = check_state("q", q, self.nq)
        return np.all(np.isfinite(q), axis=-1)

    def _range_bound_text(self, *, compiled: bool) -> str:
        return "finite states"

    def _default_range_ok(self, q: np.ndarray) -> bool:
        """Fast test that every (finite) state of ``q`` is inside the compiled kernels' range."""
        return True

    def check_state_range(self, q, *, compiled: bool = False, where: str = "") -> np.ndarray:
        """``q`` as an array, or :class:`NumericalError` naming the first state outside
        :meth:`state_range_mask` and the bound it breaks (``NumericalError.state`` holds it)."""
        q = check_state("q", q, self.nq)
        ok = self.state_range_mask(q, compiled=compiled)
        if not np.all(ok):
            i = tuple(int(k) for k in np.unravel_index(np.flatnonzero(~ok)[0], ok.shape))
            qi = q[i]
            kind = "the compiled kernels' default discretisation" if compiled else "the model"
            raise NumericalError(
                f"state q{list(i) if i else ''} = {np.array2string(qi, precision=6)} is outside the "
                f"range validated for {kind} ({self._range_bound_text(compiled=compiled)})",
                where=where or f"{self.name}.check_state_range", state=qi)
        return q

    def tip_position(self, q) -> np.ndarray:
        """Tip position in the inertial frame, ``(..., 2)`` [m]."""
        return self.backbone(q, np.array([1.0]))[..., 0, :]

    def dynamics_terms(self, q, qd, *, dm: float | None = None):
        """``(M, C qd, G)`` at once; models override it when sharing work pays."""
        q, qd = check_pair(q, qd, self.nq)
        M = self.mass_matrix(q, dm=dm)
        c = np.einsum("...ij,...j->...i", self.coriolis_matrix(q, qd, dm=dm), qd)
        return M, c, self.gravity(q, dm=dm)

    def cached_terms(self, q, qd, *, dm: float | None = None):
        """:meth:`dynamics_terms` with a one-entry memo on ``(q, qd, dm)``.

        A collocated controller and the plant evaluate the same terms at the same state on
        every right-hand side call; the memo halves that work. The returned arrays are
        read-only.
        """
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        key = (q.shape, q.tobytes(), qd.tobytes(), None if dm is None else np.asarray(dm, dtype=float).tobytes())
        memo = getattr(self, "_terms_memo", None)
        if memo is not None and memo[0] == key:
            return memo[1]
        res = self.dynamics_terms(q, qd, dm=dm)
        for a in res:
            if isinstance(a, np.ndarray):
                a.setflags(write=False)
        self._terms_memo = (key, res)
        return res

    def generalized_force(self, q, qd, tau) -> np.ndarray:
        """``A(q) tau - K q - D qd``, ``(..., nq)``. ``tau`` is ``(...)`` if ``nu == 1``."""
        q, qd = check_pair(q, qd, self.nq)
        A = self.input_matrix(q)
        tau = np.asarray(tau, dtype=float)
        if A.shape[-1] == 1 and (tau.ndim == 0 or tau.shape[-1] != 1 or q.ndim == 1):
            f_in = A[..., 0] * tau[..., None] if tau.ndim else A[..., 0] * tau
        else:
            if tau.shape[-1] != A.shape[-1]:
                raise ValueError(f"tau must have shape (..., {A.shape[-1]}), got {tau.shape}")
            f_in = np.einsum("...ij,...j->...i", A, tau)
        try:
            return f_in - q @ self.stiffness_matrix().T - qd @ self.damping_matrix().T
        except ValueError:
            raise ValueError(
                f"tau, q and qd must have matching batch shapes: got tau {tau.shape}, q {q.shape}, "
                f"qd {qd.shape}"
            ) from None

    def forward_dynamics(self, q, qd, tau, *, dm: float | None = None, backend: str = "auto") -> np.ndarray:
        """Accelerations ``qdd`` from eq. (9)/(25), ``(..., nq)``.

        Integrates :attr:`regularized` (see there). Raises :class:`NumericalError` if the mass
        matrix is singular or the result non-finite. ``backend``: ``"numpy"`` (the model's own
        terms, the reference), ``"compiled"`` (the numba kernel of :mod:`rsip.fast`, from
        :meth:`compiled_form`; ValueError if the model has none) or ``"auto"`` (default: compiled
        when available).
        """
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        model = self.regularized
        q, qd = check_pair(q, qd, self.nq)
        # one cheap test; the named checks run only when it fails (or a sum overflows)
        if q.ndim == 1 and qd.ndim == 1 and type(tau) is float:
            # one state: a float sum is finite iff every entry is (or it overflowed: the named
            # checks below then pass); faster than numpy's reductions on three numbers
            ok = math.isfinite(sum(q.tolist()) + sum(qd.tolist()) + tau)
        else:
            t_ok = math.isfinite(tau) if type(tau) is float else bool(np.all(np.isfinite(tau)))
            ok = t_ok and math.isfinite(np.vdot(q, q) + np.vdot(qd, qd))
        if not ok:
            check_finite("q", q)
            check_finite("qd", qd)
            check_finite("tau", np.asarray(tau, dtype=float))
        if dm is not None and not (type(dm) is float or type(dm) is int):
            check_finite("dm", np.asarray(dm, dtype=float))
        if backend != "numpy":
            if model._has_kernel(required=backend == "compiled"):
                # the kernels use the default discretisation: where it is not validated, the
                # numpy terms (which refine or refuse) answer for "auto"; "compiled" refuses
                if model._default_range_ok(q):
                    consts = model.__dict__.get("_fast_consts") or model._compiled_consts()
                    dmv = model.params.dm if dm is None else model._dm(dm)
                    return _fast_forward()(consts, q, qd, tau, dmv, name=model.name)
                if backend == "compiled":
                    model.check_state_range(q, compiled=True, where=f"{self.name}.forward_dynamics")
        M, c, G = model.cached_terms(q, qd, dm=dm)
        rhs = model.generalized_force(q, qd, tau) - c - G
        return solve_spd(M, rhs, where=f"{self.name}.forward_dynamics")

    # --- compiled form ------------------------------------------------------------------------
    def compiled_form(self):
        """:class:`rsip.fast.layout.KernelForm` ``(kind, data)``: this exact model's constants for a
        compiled kernel of :mod:`rsip.fast` (``kind`` the kernel group, ``data`` its
        :class:`~rsip.fast.layout.KernelData`), or :class:`~rsip.errors.UnsupportedModel` saying
        why there is none. The base has none."""
        raise UnsupportedModel(f"{type(self).__name__} has no compiled form (CP and planar SP have one)")

    def compiled_kernel(self):
        """:meth:`compiled_form` as the compiled code takes it (memoised): a
        :class:`~rsip.fast.layout.KernelForm` whose arrays are fresh writable C-contiguous copies,
        so that one numba specialisation serves every model. Raises
        :class:`~rsip.errors.UnsupportedModel` like :meth:`compiled_form`."""
        k = self.__dict__.get("_fast_kernel")
        if k is None:
            from rsip.fast.layout import KernelData, KernelForm

            kind, data = self.compiled_form()
            if not isinstance(data, KernelData):
                raise TypeError(f"{type(self).__name__}.compiled_form() gave {type(data).__name__} data, not "
                                "rsip.fast.layout.KernelData")
            k = KernelForm(int(kind), data.fresh())
            self._fast_kernel = k
        return k

    def _compiled_consts(self) -> tuple:
        """``(kind, data, A, K, D)`` for :func:`rsip.fast.dispatch.forward_dynamics` (memoised)."""
        consts = self.__dict__.get("_fast_consts")
        if consts is None:
            kind, data = self.compiled_kernel()
            consts = (kind, data) + tuple(np.ascontiguousarray(a, dtype=float) for a in
                                          (self.input_matrix(), self.stiffness_matrix(), self.damping_matrix()))
            self._fast_consts = consts
        return consts

    def _has_kernel(self, *, required: bool = False) -> bool:
        """Whether this exact model has a compiled form and numba imports (memoised)."""
        ok = self.__dict__.get("_kernel_ok")
        if ok is None:
            from rsip.fast import available

            reason = "numba is not importable"
            ok = available()
            if ok:
                try:
                    self.compiled_kernel()
                except UnsupportedModel as exc:
                    ok, reason = False, str(exc)
            self._kernel_ok, self._kernel_reason = ok, reason
        if required and not ok:
            raise ValueError(f"backend='compiled': {self._kernel_reason}")
        return ok

    def kinetic_energy(self, q, qd, *, dm: float | None = None) -> np.ndarray:
        """``T = qd^T M qd / 2`` [J], ``(...,)``."""
        q, qd = check_pair(q, qd, self.nq)
        M = self.mass_matrix(q, dm=dm)
        return 0.5 * np.einsum("...i,...ij,...j->...", qd, M, qd)

    def base_curvature(self, q) -> np.ndarray:
        """The bending strain at the base ``theta_0 = kappa(0)`` of the states ``q (..., nq)``,
        ``(...,)``: its sign is the branch label of the snap detector (:mod:`rsip.planning.snap`)
        and of :func:`rsip.planning.pick_place.equilibrium_state`. Here ``q[..., 1]`` (the paper's
        monomial coordinates); models in another basis override it."""
        q = check_state("q", q, self.nq)
        return np.array(q[..., 1], dtype=float)

    def elastic_potential(self, q) -> np.ndarray:
        """``q^T K q / 2`` [J], ``(...,)``."""
        q = check_state("q", q, self.nq)
        return 0.5 * np.einsum("...i,ij,...j->...", q, self.stiffness_matrix(), q)

    def potential_energy(self, q, *, dm: float | None = None) -> np.ndarray:
        """Gravity plus elastic potential energy [J], ``(...,)``."""
        return self.gravity_potential(q, dm=dm) + self.elastic_potential(q)

    def gravity_jacobian(self, q, *, dm: float | None = None, h: float = 1e-6) -> np.ndarray:
        """``dG/dq`` (Hessian of ``U_g``), ``(..., nq, nq)``; central differences by default."""
        q = check_state("q", q, self.nq)
        cols = []
        for i in range(self.nq):
            e = np.zeros(self.nq)
            e[i] = h
            cols.append((self.gravity(q + e, dm=dm) - self.gravity(q - e, dm=dm)) / (2 * h))
        return np.stack(cols, axis=-1)

    def potential_hessian(self, q, *, dm: float | None = None) -> np.ndarray:
        """``dG/dq + K``, the matrix of eq. (32), ``(..., nq, nq)``."""
        return self.gravity_jacobian(q, dm=dm) + self.stiffness_matrix()
