"""The runtime of the MuJoCo reference of the R-SIP: :class:`Chain` (state, kinematics,
energies, the reduced (CP) view, the exact PFL, simulation and batched rollouts).

The model itself (frame, discretisation, masses, integrator, names) is built and documented in
:mod:`rsip.mujoco.spec`; the statics (equilibria, blue-sky angle) live in
:mod:`rsip.mujoco.statics` and are also :class:`Chain` methods; the generated files of
``models/`` come from :mod:`rsip.mujoco.files`; the benchmark run from :mod:`rsip.mujoco.bench`.
The names this module exported before that split (``build_spec``, ``model_texts``,
``benchmark_run``, ...) are still importable from it.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from rsip._check import MAX_CHAIN_STEPS, MAX_SAMPLES, MAX_VALUES, check_count, check_outputs, torque_bound
from rsip.errors import NumericalError, SimulationError
from rsip.models.cp import DEFAULT_REGULARIZATION
from rsip.mujoco import statics
from rsip.mujoco.spec import (
    DEFAULT_N_LINKS,
    DEFAULT_TIMESTEP,
    build_spec,
    link_lengths,
    scene_spec,
)
from rsip.mujoco.measurement import Measurement
from rsip.mujoco.statics import ChainEquilibrium
from rsip.params import PAPER, Params, validate_range
from rsip.progress import ProgressArg, Reporter, check_progress, reporter
from rsip.sim.api import Trajectory, check_same_period, constant_payload

__all__ = [
    "DEFAULT_N_LINKS",
    "DEFAULT_TIMESTEP",
    "Chain",
    "ChainEquilibrium",
    "ChainTrajectory",
    "RolloutResult",
    "build_spec",
    "link_lengths",
    "mujoco_messages",
    "open_loop_rollout",
    "scene_spec",
]


@dataclass(frozen=True, eq=False, repr=False)  # Trajectory's short repr, not every array
class ChainTrajectory(Trajectory):
    """A :class:`rsip.Trajectory` of the chain: ``q``, ``qd`` are the reduced (CP)
    coordinates; ``qpos``, ``qvel`` ``(nt, n_links)`` the chain's own joint state."""

    qpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    qvel: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    _ARRAYS = Trajectory._ARRAYS + ("qpos", "qvel")


@dataclass(frozen=True, eq=False)
class RolloutResult:
    """Batched open-loop rollout. Shapes: ``t (nstep,)``, ``qpos, qvel (nbatch, nstep, n_links)``,
    ``tip (nbatch, nstep, 2)``; ``state`` is MuJoCo's full physics state ``(nbatch, nstep, nstate)``.
    Sample ``k`` is the state after ``k + 1`` steps. ``warnings``: MuJoCo's warnings of the batch
    (its texts, :func:`mujoco_messages`; empty when every rollout ran clean)."""

    t: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    tip: np.ndarray
    state: np.ndarray
    wall_s: float
    nthread: int
    warnings: tuple[str, ...] = ()

    @property
    def steps_per_second(self) -> float:
        """Simulated steps (all batch members) per wall-clock second."""
        return self.qpos.shape[0] * self.qpos.shape[1] / self.wall_s


# --------------------------------------------------------------------------------------------
# The chain
# --------------------------------------------------------------------------------------------
class Chain:
    """The MuJoCo chain of the R-SIP with its reduced (CP) view, statics and exact PFL.

    Args:
      params: physical parameters (paper's by default).
      n_links: number of rigid links ``N >= 2`` (``N - 1`` elastic hinges), at least
        ``params.n + 1``: the reduced view fits ``params.n`` coefficients to the hinges
        (``ValueError`` otherwise, as :meth:`fit_matrix`).
      timestep: integrator step [s]; integrator: ``"implicitfast"`` (default), ``"euler"``,
        ``"discrete"``; regularization: link line density [kg/m] used when ``params.rho == 0``.

    Attributes:
      spec, model, data: the :class:`mujoco.MjSpec`, its compiled :class:`mujoco.MjModel` and the
        :class:`mujoco.MjData` that :meth:`simulate` and the state accessors use.
      params, n_links, h (cell length [m]), rho (link line density used [kg/m]).
    """

    def __init__(
        self,
        params: Params = PAPER,
        n_links: int = DEFAULT_N_LINKS,
        *,
        timestep: float = DEFAULT_TIMESTEP,
        integrator: str = "implicitfast",
        regularization: float = DEFAULT_REGULARIZATION,
    ) -> None:
        self.spec = build_spec(
            params, n_links, timestep=timestep, integrator=integrator, regularization=regularization
        )
        if params.n > int(n_links) - 1:
            # the reduced view fits params.n coefficients to the N - 1 hinge angles: more unknowns
            # than data would be an under-determined fit (the same bound as fit_matrix)
            raise ValueError(
                f"Params.n = {params.n} curvature coefficients cannot be fitted to the {int(n_links) - 1} hinges "
                f"of a chain of n_links = {int(n_links)}: use n_links >= {params.n + 1} or Params.n <= "
                f"{int(n_links) - 1}"
            )
        self.params = params
        self.n_links = int(n_links)
        self.integrator = integrator
        self.h = params.L / (self.n_links - 1)
        self.rho = params.rho if params.rho > 0.0 else float(regularization)
        self.model = self.spec.compile()
        self._data = mujoco.MjData(self.model)
        self._scratch = mujoco.MjData(self.model)
        m = self.model
        self._tip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
        self._payload = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "payload")
        self._tip_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "tip")
        self._links = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"link_{j}") for j in range(self.n_links)]
        )
        assert m.nq == m.nv == self.n_links and m.nu == 1
        # reduced view: joint j >= 1 spans the nodes s_{j-1}, s_j; q_j = int kappa ds over it
        self._joint_basis = _joint_basis(self.n_links, params.n)  # (N - 1, n)
        self._fit = np.linalg.pinv(self._joint_basis)  # (n, N - 1)
        self._fits = {params.n: self._fit}
        # exact PFL: diagonal of the integrator's metric, M + h D (+ h^2 K for "discrete")
        hstep = m.opt.timestep
        self._discrete = integrator == "discrete"
        self._metric_diag = hstep * m.dof_damping + (hstep**2 * m.jnt_stiffness if self._discrete else 0.0)
        self._pfl_x = np.zeros((2, m.nv))
        self._pfl_y = np.zeros((2, m.nv))
        self._pfl_y[1, 0] = 1.0
        self._h_stiffness = hstep * m.jnt_stiffness
        # the metric's diagonal scattered into MuJoCo's sparse layout of M (rows: M_rowadr)
        self._metric_sparse = np.zeros(m.nM)
        self._metric_sparse[m.M_rowadr + m.M_rownnz - 1] = self._metric_diag
        self._M_saved = np.zeros(m.nM)
        # views into self.data's buffers (stable for the life of data): no per-step lookups
        self._views = {name: getattr(self.data, name) for name in ("M", "qfrc_passive", "qfrc_bias", "qvel")}
        self._dm = 0.0
        self.set_payload(params.dm)

    @property
    def data(self) -> mujoco.MjData:
        """The :class:`mujoco.MjData` of :meth:`simulate` and the state accessors (fixed: the
        exact PFL keeps views into its buffers)."""
        return self._data

    def __repr__(self) -> str:
        return (
            f"Chain(n_links={self.n_links}, h={self.h:.4g} m, rho={self.rho:g} kg/m, "
            f"timestep={self.model.opt.timestep:g}, integrator={self.integrator!r})"
        )

    # --- payload ------------------------------------------------------------------------------
    @property
    def payload(self) -> float:
        """Current payload ``dm`` at the tip [kg]."""
        return self._dm

    def set_payload(self, dm: float, *, set_const: bool = True) -> None:
        """Set the payload mass [kg] (``>= 0``) in ``model.body_mass`` and ``body_inertia``.

        ``set_const`` also calls ``mj_setConst`` (mass-dependent constants; not needed for the
        dynamics of this constraint-free model, hence skipped inside :meth:`simulate`)."""
        dm = validate_range("dm", dm, lo=0.0, hi=1e6)
        self._write_payload(dm)
        if set_const:
            mujoco.mj_setConst(self.model, self._scratch)

    def _write_payload(self, dm: float) -> None:
        self._dm = dm
        self.model.body_mass[self._payload] = dm
        D = self.params.D
        self.model.body_inertia[self._payload] = dm * D**2 / 12.0

    # --- state and kinematics -----------------------------------------------------------------
    def qpos_from_reduced(self, q) -> np.ndarray:
        """Joint angles ``(..., n_links)`` of the CP shape ``q = [theta_r, theta_0, ..]``: the link
        angles sample ``alpha(s_j) = theta_r + sum theta_i s_j^(i+1)/(i+1)`` at the nodes."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != self.params.nq:
            raise ValueError(f"q must have shape (..., {self.params.nq}), got {q.shape}")
        return np.concatenate([q[..., :1], q[..., 1:] @ self._joint_basis.T], axis=-1)

    def reset(self, *, q=None, qd=None, qpos=None, qvel=None) -> None:
        """Set the state of :attr:`data` (time 0) from CP coordinates ``q, qd`` or joint
        angles ``qpos, qvel`` (default zeros: straight, upright, at rest) and run ``mj_forward``."""
        qpos, qvel = self._initial_state(q, qd, qpos, qvel)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)

    def _initial_state(self, q, qd, qpos, qvel):
        if q is not None and qpos is not None:
            raise ValueError("give either q (reduced) or qpos (joint angles), not both")
        if qd is not None and qvel is not None:
            raise ValueError("give either qd (reduced) or qvel (joint velocities), not both")
        n = self.n_links
        out = []
        for red, full, name in ((q, qpos, "q"), (qd, qvel, "qd")):
            if red is not None:
                v = self.qpos_from_reduced(np.asarray(red, dtype=float).reshape(-1))
            elif full is not None:
                v = np.asarray(full, dtype=float).reshape(-1)
                if v.shape != (n,):
                    raise ValueError(f"{name}: joint vector must have shape ({n},), got {v.shape}")
            else:
                v = np.zeros(n)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"initial {name} must be finite")
            out.append(v)
        return out[0], out[1]

    def link_angles(self, qpos=None) -> np.ndarray:
        """Absolute link angles ``alpha_j`` ``(..., n_links)`` [rad] (default: current state)."""
        qpos = self.data.qpos if qpos is None else np.asarray(qpos, dtype=float)
        return np.cumsum(qpos, axis=-1)

    def backbone(self, qpos=None) -> np.ndarray:
        """Hinge points and the tip, ``(..., n_links + 1, 2)`` [m]: base, hinges ``X_j``, tip."""
        al = self.link_angles(qpos)
        lengths = link_lengths(self.params.L, self.n_links)
        steps = lengths * np.stack([-np.sin(al), np.cos(al)], axis=-1).swapaxes(-1, -2)
        pts = np.cumsum(steps, axis=-1).swapaxes(-1, -2)
        zero = np.zeros(pts.shape[:-2] + (1, 2))
        return np.concatenate([zero, pts], axis=-2)

    def tip_position(self) -> np.ndarray:
        """Tip position ``(2,)`` [m] of the current state of :attr:`data` (paper's frame)."""
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self._tip_site, :2].copy()

    def fit_matrix(self, n: int | None = None) -> np.ndarray:
        """The least-squares fit ``(n, N - 1)`` from the hinge angles to ``n`` curvature
        coefficients (default ``params.n``; ``1 <= n <= N - 1``): the pseudo-inverse of the
        basis ``[int_{cell j} s^i ds]`` of :meth:`qpos_from_reduced`."""
        if n is None:
            return self._fit
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= self.n_links - 1:
            raise ValueError(
                f"fit order n = {n!r} must be an integer in [1, {self.n_links - 1}] "
                f"(a chain of {self.n_links} links has {self.n_links - 1} hinges to fit)"
            )
        n = int(n)
        fit = self._fits.get(n)
        if fit is None:
            fit = np.linalg.pinv(_joint_basis(self.n_links, n))
            self._fits[n] = fit
        return fit

    def reduced_coordinates(self, qpos=None, *, n: int | None = None) -> np.ndarray:
        """Least-squares CP coordinates ``[theta_r, theta_0, .., theta_{n-1}]`` ``(..., 1 + n)``
        of order ``n`` (default ``params.n``, at most ``N - 1``).

        ``theta_r`` is the base joint; ``theta_i`` fit the joint angles ``q_j ~ int kappa ds`` over
        cell ``j`` (an L2 fit of the curvature, :meth:`fit_matrix`). Exact for a chain set by
        :meth:`qpos_from_reduced` with a curvature polynomial of degree below ``n``.
        """
        fit = self.fit_matrix(n)
        qpos = self.data.qpos if qpos is None else np.asarray(qpos, dtype=float)
        return np.concatenate([qpos[..., :1], qpos[..., 1:] @ fit.T], axis=-1)

    def reduced_velocities(self, qvel=None, *, n: int | None = None) -> np.ndarray:
        """The same linear fit of order ``n`` applied to joint velocities, ``(..., 1 + n)``."""
        qvel = self.data.qvel if qvel is None else np.asarray(qvel, dtype=float)
        return self.reduced_coordinates(qvel, n=n)

    def energy(self, qpos=None, qvel=None) -> tuple[float, float]:
        """``(kinetic, potential)`` [J] from MuJoCo (potential: gravity plus joint springs)."""
        d = self._scratch
        d.qpos[:] = self.data.qpos if qpos is None else qpos
        d.qvel[:] = self.data.qvel if qvel is None else qvel
        mujoco.mj_fwdPosition(self.model, d)
        mujoco.mj_energyPos(self.model, d)
        mujoco.mj_energyVel(self.model, d)
        return float(d.energy[1]), float(d.energy[0])
    # --- statics (rsip.mujoco.statics) -------------------------------------------------------
    def generalized_forces(self, qpos) -> np.ndarray:
        """``qfrc_passive - qfrc_bias`` at rest (springs and gravity), ``(n_links,)`` [N m]."""
        d = self._scratch
        d.qpos[:] = qpos
        d.qvel[:] = 0.0
        mujoco.mj_fwdPosition(self.model, d)
        mujoco.mj_fwdVelocity(self.model, d)
        return d.qfrc_passive - d.qfrc_bias

    def potential_hessian(self, qpos, *, step: float = 1e-6) -> np.ndarray:
        """:func:`rsip.mujoco.statics.potential_hessian` of this chain, ``(N - 1, N - 1)``."""
        return statics.potential_hessian(self, qpos, step=step)

    def shooting_function(self, tip_angle, *, dm: float | None = None):
        """:func:`rsip.mujoco.statics.shooting_function` of this chain: ``(f, df, alphas)``."""
        return statics.shooting_function(self, tip_angle, dm=dm)

    def static_equilibria(
        self, theta_rd: float, dm: float | None = None, *, n_grid: int = 4001, window: float = 2 * math.pi
    ) -> tuple[ChainEquilibrium, ...]:
        """:func:`rsip.mujoco.statics.static_equilibria` of this chain: all equilibria with the
        base held at ``theta_rd`` and payload ``dm`` (``None``: ``params.dm``), sorted by tip angle."""
        return statics.static_equilibria(self, theta_rd, dm, n_grid=n_grid, window=window)

    def blue_sky_angle(self, dm: float | None = None, *, n_grid: int = 4001) -> float:
        """:func:`rsip.mujoco.statics.blue_sky_angle` of this chain [rad] at payload ``dm``
        (``None``: ``params.dm``); ``nan`` without a fold."""
        return statics.blue_sky_angle(self, dm, n_grid=n_grid)

    # --- control ------------------------------------------------------------------------------
    def pfl_torque(self, v: float) -> float:
        """Exact collocated PFL (eq. 44) for the current state of :attr:`data`: the motor torque
        with which the next step realises the base acceleration ``(qvel_0^+ - qvel_0) / h = v``.

        Needs ``mj_step1`` (or ``mj_forward``) done on :attr:`data`. With ``f = qfrc_passive -
        qfrc_bias`` and the integrator's metric ``Mt = M + h D`` (``+ h^2 K`` and ``f - h K qvel``
        for ``"discrete"``), ``tau = (v - [Mt^-1 f]_0) / [Mt^-1]_00``, which is eq. (44) with
        ``Mt`` in place of ``M``: the Schur complement ``1 / [Mt^-1]_00 = M11 - M12 M22^-1 M21``.
        MuJoCo's own sparse factorisation (``mj_factorM`` of ``Mt``, ``mj_solveM``) does it in
        O(nv^2); :meth:`pfl_torque_dense` is the plain dense oracle.
        """
        m, d = self.model, self.data
        Md, saved = self._views["M"], self._M_saved
        np.copyto(saved, Md)
        np.add(Md, self._metric_sparse, out=Md)
        mujoco.mj_factorM(m, d)
        np.copyto(Md, saved)
        y = self._pfl_y
        np.subtract(self._views["qfrc_passive"], self._views["qfrc_bias"], out=y[0])
        if self._discrete:
            y[0] -= self._h_stiffness * self._views["qvel"]
        x = self._pfl_x
        mujoco.mj_solveM(m, d, x, y)
        return float((v - x[0, 0]) / x[1, 0])

    def pfl_torque_dense(self, v: float, *, discrete_time: bool = True) -> float:
        """Eq. (44) literally, from ``mj_fullM`` and ``qfrc_bias``/``qfrc_passive``:
        ``tau = (M11 - M12 M22^-1 M21) v + c_1 - M12 M22^-1 c_2``, ``c = qfrc_bias - qfrc_passive``.
        ``discrete_time`` uses the integrator's metric (as :meth:`pfl_torque`); ``False`` the
        continuous-time ``M`` of the paper."""
        m, d = self.model, self.data
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        c = d.qfrc_bias - d.qfrc_passive
        if discrete_time:
            M[np.diag_indices(m.nv)] += self._metric_diag
            if self._discrete:
                c = c + m.opt.timestep * m.jnt_stiffness * d.qvel
        M12, M22 = M[0, 1:], M[1:, 1:]
        sol = np.linalg.solve(M22, np.stack([M12, c[1:]], axis=-1))
        return float((M[0, 0] - M12 @ sol[:, 0]) * v + c[0] - M12 @ sol[:, 1])

    # --- simulation ---------------------------------------------------------------------------
    def simulate(
        self,
        *,
        t_final: float,
        reference: Callable[[float], tuple[float, float, float]] | None = None,
        kp: float | None = None,
        kd: float | None = None,
        controller: Callable | None = None,
        payload: float | Callable[[float], float] | None = None,
        dt_out: float = 0.01,
        q0=None,
        qd0=None,
        qpos0=None,
        qvel0=None,
        progress: ProgressArg = False,
        control_period: float | None = None,
        measurement: Measurement | None = None,
        backend: str = "auto",
    ) -> ChainTrajectory:
        """Simulate the chain with MuJoCo from time 0 to ``t_final``.

        Input, one of:
          * ``reference`` with gains ``kp, kd``: the exact collocated PFL (:meth:`pfl_torque`) with
            the outer loop ``v = thdd_d + kd (thd_d - thd_r) + kp (th_d - th_r)`` (eq. 45), where
            ``reference(t) -> (th_d, thd_d, thdd_d)`` (or an :class:`rsip.mujoco.ExactPFL`
            controller). It uses the full MuJoCo state and ignores ``measurement``;
          * ``controller(t, q, qd) -> tau`` on the reduced view: ``q, qd`` ``(1 + n,)`` are what
            ``measurement`` gives (fitted CP coordinates of order ``n``, plus noise): a CP- or
            SP-model-based controller driving the chain (model mismatch); called with ``dm=`` too
            if it has ``wants_payload = True``;
          * neither: zero torque.

        Sampling. The input is computed at the samples ``t_k = k T`` (``T = control_period``,
        default: every timestep) from the state at ``t_k`` and held until the next one (zero-order
        hold); the controller is called exactly once per sample, in time order (the sample at
        ``t_final`` included). With ``control_period=None`` a controller's own float attribute
        ``control_period`` (a sampled controller) is used. Under a hold (either way) the
        controller's ``reset()``, if it has one, is called once at the start of the run. The
        motor saturates the held input to ``[-params.tau_max, params.tau_max]``; ``traj.tau`` is
        the applied torque.

        Compiled controllers. A controller with a compiled form (``compiled_form(plant)``, the
        protocol of :mod:`rsip.control.base`: :class:`rsip.control.CollocatedPFL` of a CP or SP
        model, and the sampled :class:`rsip.control.robust.RobustPFL` of
        :func:`rsip.control.robust_controller`) is evaluated in compiled code
        (:mod:`rsip.fast.chain_loop`, the laws of :mod:`rsip.fast.closed_loop`) for
        ``backend="auto"`` (default) or ``"compiled"`` (which refuses, naming why, a controller
        without one); ``"reference"`` calls its Python law. A ``CollocatedPFL``'s
        :class:`~rsip.control.pfl.ControllerLog` is filled either way.

        The native loop. With a compiled law, the exact PFL or no input, ``backend="auto"`` (and
        ``"compiled"``) runs the whole loop in compiled code (:func:`rsip.fast.chain_loop.run_steps`:
        MuJoCo's ``mj_step1`` / ``mj_step2`` called from machine code, no Python per step, the GIL
        released), with the same statements in the same order as the Python loop: the same
        trajectory bit for bit. ``"native"`` insists on it (``ValueError`` naming why it cannot
        run, e.g. a plain Python controller); ``"python"`` steps MuJoCo from Python, with the
        compiled law where there is one (the loop the native one is tested against). A callable
        ``payload(t)`` and a reference that does not take arrays are still called from Python,
        once per step, between chunks of the native loop. ``traj.meta["loop"]`` says which loop ran.

        Args:
          t_final: end time [s], a multiple of the timestep.
          payload: ``dm`` [kg], constant or a callable ``dm(t)``; default ``params.dm``.
          dt_out: output interval [s], a multiple of the timestep.
          q0, qd0: initial CP coordinates (the chain samples that shape), or qpos0, qvel0 joint
            states; default straight, upright, at rest.
          progress: the protocol of :mod:`rsip.progress`, in seconds simulated: False / None
            (default): silent; True: a bar on stderr when it is a terminal; a callable
            ``progress(done, total, what)`` gets ``done`` of ``total = t_final`` [s] about every
            5 % of the run (the native loop returns to Python for it) and ``done == total`` at
            the end. Nothing is printed to stdout.
          control_period: the hold period [s], a positive multiple of the timestep.
          measurement: :class:`rsip.mujoco.Measurement` of a reduced-view controller (default
            ``Measurement()``: the fit of the controller model's order, no noise).
          backend: ``"auto"``, ``"native"``, ``"compiled"``, ``"python"`` or ``"reference"`` (which
            loop steps MuJoCo, and how a controller is evaluated: see above).

        Returns:
          :class:`ChainTrajectory`: ``q, qd`` reduced (order ``params.n``, no noise), ``tau (nt,
          1)`` applied, ``tip``, ``dm``, MuJoCo's kinetic (armature ``J_r`` included) and potential
          energies, ``work_in = sum h tau qvel_0^+``, ``dissipated = sum h qvel^+ . D qvel^+`` (the
          discrete work of the integrator's update), and the chain state ``qpos, qvel``. ``meta``
          adds ``control_period``, ``controller_backend``, ``loop`` (``"native"`` or ``"python"``)
          and ``n_saturated`` (samples clipped by ``tau_max``). The run uses and leaves its final
          state in :attr:`data`.

        Limits. Refused before anything is allocated, with a ``ValueError`` naming the argument:
        more than :data:`rsip.sim.MAX_CHAIN_STEPS` = 10^7 timesteps (``t_final / timestep``),
        more than :data:`rsip.sim.MAX_OUTPUTS` = 10^6 output samples (``t_final / dt_out +
        1``) or :data:`rsip.sim.MAX_VALUES` = 5 10^7 recorded joint values (output samples
        times ``2 n_links``), more than :data:`rsip.sim.MAX_SAMPLES` = 10^7 control samples,
        and sensor noise of more than ``MAX_VALUES`` values; a ``control_period`` other than a
        sampled controller's own (naming both); a :class:`~rsip.mujoco.Measurement` whose order
        does not match the controller's model (naming the measurement). While it runs, an applied
        torque outside the plant's validated range (:func:`rsip._check.torque_bound`, the bound of
        :func:`rsip.simulate`; below MuJoCo's own 1e10) stops it.

        MuJoCo's messages. Every MuJoCo warning of the run (:func:`mujoco_messages`: bad
        accelerations, positions or velocities, a discarded control, ...) stops it at the step
        where it happened, with MuJoCo's text in the error; nothing goes to stderr and no
        ``MUJOCO_LOG.TXT`` is written into the working directory.

        Raises:
          SimulationError: a MuJoCo warning or error, a torque outside the validated range, a
            non-finite state or a numerical failure of the controller; its ``trajectory`` holds the
            samples before it.
        """
        return self._simulate(t_final=t_final, reference=reference, kp=kp, kd=kd, controller=controller,
                              payload=payload, dt_out=dt_out, q0=q0, qd0=qd0, qpos0=qpos0, qvel0=qvel0,
                              progress=progress, control_period=control_period, measurement=measurement,
                              backend=backend)

    def _simulate(self, *, t_final, reference=None, kp=None, kd=None, controller=None, payload=None, dt_out=0.01,
                  q0=None, qd0=None, qpos0=None, qvel0=None, progress=False, control_period=None, measurement=None,
                  backend="auto", messages: list | None = None) -> ChainTrajectory:
        """:meth:`simulate`; ``messages``: a list that already receives MuJoCo's warnings (a batch's,
        :func:`rsip.mujoco.simulate_batch`): no handler of the run's own, and warnings are found
        by this run's counters only (the list holds every run's)."""
        check_progress(progress)
        run = self._run_inputs(t_final=t_final, reference=reference, kp=kp, kd=kd, controller=controller,
                               payload=payload, dt_out=dt_out, q0=q0, qd0=qd0, qpos0=qpos0, qvel0=qvel0,
                               control_period=control_period, measurement=measurement, backend=backend)
        run.messages = messages
        reset = getattr(run.sampled, "reset", None)
        if callable(reset) and run.control_period is not None:
            reset()
        self._start_run(run)
        with reporter(progress, run.t_final, desc="chain", unit="s", counts=False) as run.progress:
            wall, cpu = self._loop_native(run) if run.native else self._loop_python(run)
        return self._run_result(run, wall, cpu)

    def _run_inputs(self, *, t_final, reference, kp, kd, controller, payload, dt_out, q0, qd0, qpos0, qvel0,
                    control_period, measurement, backend) -> _ChainRun:
        """The checked inputs of a run (:meth:`simulate`'s argument checks, in its order)."""
        hstep = self.model.opt.timestep
        t_final = validate_range("t_final", t_final, lo=0.0, lo_open=True, hi=1e7)
        n_steps = self._steps("t_final", t_final, hstep)
        check_count(f"t_final = {t_final:g} s at the timestep {hstep:g} s", n_steps, MAX_CHAIN_STEPS,
                    what="MuJoCo steps", hint="shorten t_final (or raise the timestep)",
                    cap_name="rsip.sim.MAX_CHAIN_STEPS")
        every = self._steps("dt_out", dt_out, hstep)
        check_outputs(0.0, t_final, dt_out, state_size=2 * self.n_links)
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")
        if measurement is not None and not isinstance(measurement, Measurement):
            raise ValueError(
                f"measurement must be a rsip.mujoco.Measurement or None, got {type(measurement).__name__}"
            )
        if reference is not None and controller is not None:
            raise ValueError("give either reference (exact PFL) or controller, not both")
        from rsip.control.base import check_coordinate_basis

        check_coordinate_basis(self, controller, fitted=True)  # the fit is in the model's coordinates
        sampled = controller
        control_period = _control_period(controller, control_period)
        hold = 1 if control_period is None else self._steps("control_period", control_period, hstep)
        if controller is not None and hasattr(controller, "chain_form"):
            # a controller with a chain-native form (rsip.mujoco.ExactPFL): its reference and gains
            if kp is not None or kd is not None:
                raise ValueError("the gains of an ExactPFL controller are its own; do not give kp, kd")
            reference, kp, kd = controller.chain_form(self)
            controller = None
        kp, kd = _check_exact_pfl(reference, kp, kd)
        if controller is not None and not callable(controller):
            raise ValueError("controller must be a callable u(t, q, qd) -> tau")
        if payload is None:
            dm_of_t, varying = constant_payload(self.params.dm), False
        elif callable(payload):
            dm_of_t, varying = payload, True
        else:
            dm_of_t, varying = constant_payload(validate_range("payload", payload, lo=0.0, hi=1e6)), False
        qpos_init, qvel_init = self._initial_state(q0, qd0, qpos0, qvel0)
        run = _ChainRun(t_final=t_final, hstep=hstep, n_steps=n_steps, every=every, hold=hold, reference=reference,
                        kp=kp, kd=kd, controller=controller, sampled=sampled, dm_of_t=dm_of_t, varying=varying,
                        qpos_init=qpos_init, qvel_init=qvel_init, control_period=control_period,
                        wants_dm=bool(getattr(controller, "wants_payload", False)))
        n_samples = n_steps // hold + 1
        check_count(f"control_period = {hold * hstep:g} s over t_final = {t_final:g} s", n_samples, MAX_SAMPLES,
                    what="control samples", hint="raise control_period or shorten t_final",
                    cap_name="rsip.sim.MAX_SAMPLES")
        if controller is not None:
            self._measure_inputs(run, measurement, backend, n_samples)
        native = backend in ("auto", "compiled", "native") and (controller is None or run.compiled is not None)
        if native:
            why = _native_missing()
            if why is not None:
                if backend == "native":
                    raise ValueError(f"backend='native' cannot run on {self!r}: {why}")
                native = False
        run.native = native
        return run

    def _measure_inputs(self, run: _ChainRun, measurement, backend: str, n_samples: int) -> None:
        """What the controller of ``run`` measures (fit, noise) and its compiled law, into ``run``."""
        controller = run.controller
        meas = Measurement() if measurement is None else measurement
        n_meas = meas.order(controller, self.params.n)
        _check_measured_order(meas, n_meas, controller)
        if meas.noisy:
            check_count(f"{meas!r} over {n_samples:,} control samples", n_samples * 2 * (1 + n_meas), MAX_VALUES,
                        what="noise values drawn in advance", hint="raise control_period or shorten t_final",
                        cap_name="rsip.sim.MAX_VALUES")
        run.meas, run.n_meas = meas, n_meas
        run.fitc = meas.fit_matrix(self, controller, n_meas)
        run.noise = meas.noise(n_samples, 1 + n_meas)
        if backend != "reference":
            run.compiled = _compiled_controller(controller, 1 + n_meas, backend=backend,
                                                required=backend in ("compiled", "native"))

    def _start_run(self, run: _ChainRun) -> None:
        """Reset the data to the initial state and make the run's records and buffers."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:] = run.qpos_init
        d.qvel[:] = run.qvel_init
        run.dm = run.dm_of_t(0.0)
        self.set_payload(run.dm)
        run.damping = m.dof_damping.copy()
        n_steps, every = run.n_steps, run.every
        n_out = n_steps // every + 1 + (1 if n_steps % every else 0)
        run.rec_qpos = np.empty((n_out, self.n_links))
        run.rec_qvel = np.empty((n_out, self.n_links))
        run.rec = np.empty((n_out, 5))  # t, tau, dm, work_in, dissipated
        run.warn0 = sum(int(w.number) for w in d.warning)
        # the reference at every step, sampled by one call on the step times while the run is short
        # (one row per step); a long run, or a reference that takes no arrays, calls it per step
        run.table = (
            _sample_reference(run.reference, run.hstep * np.arange(n_steps + 1))
            if run.reference is not None and n_steps < _TABLE_STEPS
            else None
        )
        if run.compiled is not None:
            run.zero_noise = np.zeros((2, 1 + run.n_meas))
            if not run.native:
                _warm_up(run.compiled, d.qpos, d.qvel, run.fitc, run.zero_noise, float(run.dm))
        run.tau_max = self.params.tau_max
        run.tau_bound = torque_bound(self.params, float(run.dm))
        run.checked = run.controller is not None
        # work and dissipation of each step use the velocity after it, qvel^+ (the one the
        # position update uses): sums of tau qvel_0^+ and qvel^+ . D qvel^+, times h. The
        # velocities and torques of the steps since the last output sample (at most `block`) are
        # buffered and summed at once, in step order (rsip.fast.chain_loop.block_sums: both loops)
        run.block = min(every, 512)
        run.vbuf = np.empty((run.block, self.n_links))
        run.tbuf = np.empty(run.block)

    def _fail(self, run: _ChainRun, msg: str, t: float) -> SimulationError:
        """The error of a run stopped at ``t``, with the samples recorded before it."""
        d = self.data
        traj = self._assemble(run.rec_qpos[:run.i_out], run.rec_qvel[:run.i_out], run.rec[:run.i_out], run.dm_of_t,
                              run.varying)
        return SimulationError(msg, t=t, x=np.concatenate([d.qpos, d.qvel]), trajectory=traj)

    def _handler(self, run: _ChainRun):
        """The run's MuJoCo message handler: its own, or the batch's list."""
        return mujoco_messages() if run.messages is None else contextlib.nullcontext(run.messages)

    def _native_call(self, run: _ChainRun):
        """``call(k_end) -> status``: :func:`rsip.fast.chain_loop.run_steps` with the run's arrays."""
        from rsip.fast import chain_loop as cl

        m, d = self.model, self.data
        ip = np.zeros(cl.IP_SIZE, dtype=np.int64)
        ip[[cl.IP_NSTEPS, cl.IP_HOLD, cl.IP_EVERY, cl.IP_BLOCK]] = run.n_steps, run.hold, run.every, run.block
        ip[cl.IP_MODE] = cl.MODE_LAW if run.compiled is not None else (
            cl.MODE_EXACT if run.reference is not None else cl.MODE_OPEN)
        ip[cl.IP_CHECKED], ip[cl.IP_VARYING], ip[cl.IP_DISCRETE] = run.checked, run.varying, self._discrete
        ip[cl.IP_PAYLOAD], ip[cl.IP_WARN0], ip[cl.IP_NOISY] = self._payload, run.warn0, run.noise is not None
        fp = np.zeros(cl.FP_SIZE)
        fp[[cl.FP_H, cl.FP_TAU_MAX, cl.FP_TAU_BOUND]] = run.hstep, run.tau_max, run.tau_bound
        fp[cl.FP_KP], fp[cl.FP_KD] = (run.kp, run.kd) if run.reference is not None else (0.0, 0.0)
        fp[cl.FP_D2] = self.params.D**2
        run.st = st = np.zeros(4)
        st[cl.ST_DM] = float(run.dm)
        run.ist = ist = np.zeros(4, dtype=np.int64)
        ptr = np.array([m._address, d._address], dtype=np.uint64)
        v = self._views
        if run.compiled is not None:
            ctx, qbuf, qdbuf, fit_n = run.compiled.ctx, run.compiled.q, run.compiled.qd, run.fitc
            noise_n = run.zero_noise[None] if run.noise is None else run.noise
        else:
            nq = self.params.nq
            ctx, qbuf, qdbuf = cl.dummy_ctx(nq), np.zeros(nq), np.zeros(nq)
            fit_n, noise_n = np.zeros((nq - 1, self.n_links - 1)), np.zeros((1, 2, nq))
        run.ref_all = None if run.table is None else np.ascontiguousarray(run.table)
        run.ref_rows, run.ref0 = (run.ref_all, 0) if run.ref_all is not None else (np.zeros((1, 3)), 0)
        run.dms, run.dm0 = np.zeros(1), 0
        args = (ptr, ip, fp, st, ist, d.qpos, d.qvel, d.ctrl, d.warning.number, m.body_mass, m.body_inertia, v["M"],
                v["qfrc_passive"], v["qfrc_bias"], run.damping, self._metric_sparse, self._M_saved, self._h_stiffness,
                self._pfl_x, self._pfl_y, fit_n, noise_n, ctx, qbuf, qdbuf)

        def call(k_end: int) -> int:
            return cl.run_steps(k_end, *args, run.ref_rows, run.ref0, run.dms, run.dm0, run.rec_qpos, run.rec_qvel,
                                run.rec, run.vbuf, run.tbuf)

        return call

    def _loop_native(self, run: _ChainRun) -> tuple[float, float]:
        """The run in compiled code (:func:`rsip.fast.chain_loop.run_steps`), in chunks of steps
        between which Python reports progress and samples a per-step reference or payload;
        ``(wall, cpu)`` of the loop [s]."""
        from rsip.fast import chain_loop as cl
        from rsip.fast import compile_notice

        d, hstep, n_steps, reference = self.data, run.hstep, run.n_steps, run.reference
        call = self._native_call(run)
        st, ist = run.st, run.ist
        rep = run.progress
        chunk = max(1, min(_NATIVE_CHUNK, n_steps // 20)) if rep.active else _NATIVE_CHUNK
        kind = int(run.compiled.ctx.kinds.ctrl_model) if run.compiled is not None else 0
        with compile_notice(kind, "chain native"):
            call(0)  # no step: compiles (a cold cache) or loads the loop before the clock starts
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        with self._handler(run) as caught, _run_guard(lambda msg, t: self._fail(run, msg, t), d, run.compiled):
            status = cl.STOP_RUNNING
            while status == cl.STOP_RUNNING:
                k = int(ist[cl.IST_K])
                k_end = min(k + chunk, n_steps + 1)
                if reference is not None and run.ref_all is None:  # the reference per step, in Python
                    run.ref_rows, run.ref0 = _reference_rows(reference, hstep, k, k_end), k
                if run.varying:  # the payload per step, in Python (step 0 keeps dm(0))
                    run.dms, run.dm0 = np.array([float(run.dm_of_t(i * hstep)) for i in range(k, k_end)]), k
                status = call(k_end)
                run.i_out = int(ist[cl.IST_OUT])
                k = int(ist[cl.IST_K])
                tau = float(st[cl.ST_TAU])
                t = min(k, n_steps) * hstep
                if run.varying:
                    self._dm = float(st[cl.ST_DM])
                self._native_status(run, status, tau, t, caught)
                if rep.active:
                    _report_steps(rep, min(k, n_steps), n_steps)
        run.n_sat = int(ist[cl.IST_SAT])
        run.dm = float(st[cl.ST_DM])
        return time.perf_counter() - wall0, time.process_time() - cpu0

    def _native_status(self, run: _ChainRun, status: int, tau: float, t: float, caught) -> None:
        """Raise the error of a native loop that stopped early (status of :data:`~rsip.fast.chain_loop.STOP_TEXT`)."""
        from rsip.fast import chain_loop as cl

        if status == cl.STOP_TAU_NONFINITE:
            raise NumericalError(f"controller returned {tau}", where="controller")
        if status == cl.STOP_TAU_BOUND:
            raise self._fail(run, _torque_message(tau, run.tau_bound), t)
        if status in (cl.STOP_WARNED_OUT, cl.STOP_WARNED_STEP) or (run.messages is None and caught):
            raise self._fail(run, _mujoco_failure(caught if run.messages is None else [], self.data), t)
        if status == cl.STOP_NONFINITE:
            raise self._fail(run, "non-finite state", t)

    def _input_function(self, run: _ChainRun):
        """``input_at(t, dm, k) -> tau`` of the Python loop: the exact PFL on the reference (its
        table or per-step calls), the compiled law, the Python controller, or no input."""
        qpos, qvel = self.data.qpos, self.data.qvel
        kp, kd, reference, controller = run.kp, run.kd, run.reference, run.controller
        hold, noise, fitc = run.hold, run.noise, run.fitc
        pfl = self.pfl_torque
        if run.table is not None:
            table = run.table.tolist()

            def input_at(t: float, dm: float, k: int) -> float:
                th, thd, thdd = table[k]
                return pfl(thdd + kd * (thd - qvel[0]) + kp * (th - qpos[0]))

        elif reference is not None:

            def input_at(t: float, dm: float, k: int) -> float:
                th, thd, thdd = reference(t)
                return pfl(thdd + kd * (thd - qvel[0]) + kp * (th - qpos[0]))

        elif run.compiled is not None:
            from rsip.fast.chain_loop import measured_control as law

            ctx, qbuf, qdbuf, zero_noise = run.compiled.ctx, run.compiled.q, run.compiled.qd, run.zero_noise

            def input_at(t: float, dm: float, k: int) -> float:
                row = zero_noise if noise is None else noise[k // hold]
                return law(t, qpos, qvel, fitc, row, dm, ctx, qbuf, qdbuf)

        elif controller is not None:
            wants_dm = run.wants_dm

            def input_at(t: float, dm: float, k: int) -> float:
                q_red = np.concatenate([qpos[:1], fitc @ qpos[1:]])
                qd_red = np.concatenate([qvel[:1], fitc @ qvel[1:]])
                if noise is not None:
                    q_red += noise[k // hold, 0]
                    qd_red += noise[k // hold, 1]
                tau = controller(t, q_red, qd_red, dm=dm) if wants_dm else controller(t, q_red, qd_red)
                return float(np.asarray(tau, dtype=float).reshape(-1)[0])

        else:

            def input_at(t: float, dm: float, k: int) -> float:
                return 0.0

        return input_at

    def _loop_python(self, run: _ChainRun) -> tuple[float, float]:
        """The run stepped from Python (``mj_step1``, the input, ``mj_step2`` per step); ``(wall,
        cpu)`` of the loop [s]. The same statements, in the same order, as the native loop."""
        m, d = self.model, self.data
        qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
        input_at = self._input_function(run)
        n_steps, hstep, hold, every, block = run.n_steps, run.hstep, run.hold, run.every, run.block
        varying, dm_of_t, checked, tau_max, tau_bound = run.varying, run.dm_of_t, run.checked, run.tau_max, run.tau_bound
        rec_qpos, rec_qvel, rec, vbuf, tbuf, damping = run.rec_qpos, run.rec_qvel, run.rec, run.vbuf, run.tbuf, run.damping
        warn0, own_messages, rep = run.warn0, run.messages is None, run.progress
        # progress at the output samples, about every 5 % of the run (the native loop's chunks)
        report_every = max(1, n_steps // 20) if rep.active else n_steps + 1
        dm, tau, n_sat, i_out, next_report = run.dm, 0.0, 0, 0, report_every
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        isfinite = math.isfinite
        flush = _block_sums_function()
        work = diss = 0.0
        j = 0
        warnings = d.warning  # live views of data's warning counters
        counters = warnings.number

        def fail(msg: str, t: float) -> SimulationError:
            run.i_out = i_out
            return self._fail(run, msg, t)

        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        with self._handler(run) as caught, _run_guard(fail, d, run.compiled):

            def warned() -> str:
                return _mujoco_failure(caught if own_messages else [], d)

            # a warning of this step: MuJoCo's message (a run of its own) or its counters (a batch)
            stepped_warned = (lambda: caught) if own_messages else (lambda: int(counters.sum()) > warn0)
            for k in range(n_steps + 1):
                t = k * hstep
                if varying and k > 0:
                    dm = float(dm_of_t(t))
                    self._write_payload(dm)
                step1(m, d)
                if k % hold == 0:
                    tau = input_at(t, dm, k)
                    if checked and not isfinite(tau):
                        raise NumericalError(f"controller returned {tau}", where="controller")
                    if tau > tau_max:
                        tau = tau_max
                        n_sat += 1
                    elif tau < -tau_max:
                        tau = -tau_max
                        n_sat += 1
                    if tau > tau_bound or tau < -tau_bound:
                        raise fail(_torque_message(tau, tau_bound), t)
                if k % every == 0 or k == n_steps:
                    if (own_messages and caught) or sum(w.number for w in warnings) > warn0:
                        raise fail(warned(), t)
                    if not (isfinite(qpos.sum()) and isfinite(qvel.sum())):
                        raise fail("non-finite state", t)
                    if j:
                        dw, dd = flush(tbuf, vbuf, j, damping)
                        work += dw
                        diss += dd
                        j = 0
                    rec_qpos[i_out] = qpos
                    rec_qvel[i_out] = qvel
                    rec[i_out] = (t, tau, dm, hstep * work, hstep * diss)
                    i_out += 1
                    if k >= next_report or (k == n_steps and rep.active):
                        _report_steps(rep, k, n_steps)
                        next_report = k + report_every
                    if k == n_steps:
                        break
                ctrl[0] = tau
                step2(m, d)
                if stepped_warned():  # MuJoCo warned in this step (e.g. a control it discarded): stop here
                    raise fail(warned(), t)
                vbuf[j] = qvel
                tbuf[j] = tau
                j += 1
                if j == block:
                    dw, dd = flush(tbuf, vbuf, j, damping)
                    work += dw
                    diss += dd
                    j = 0
        run.i_out, run.n_sat, run.dm = i_out, n_sat, dm
        return time.perf_counter() - wall0, time.process_time() - cpu0

    def _run_result(self, run: _ChainRun, wall: float, cpu: float) -> ChainTrajectory:
        """The trajectory of a finished run and its metadata."""
        i_out = run.i_out
        traj = self._assemble(run.rec_qpos[:i_out], run.rec_qvel[:i_out], run.rec[:i_out], run.dm_of_t, run.varying,
                              native=run.native)
        controller, t_final = run.controller, run.t_final
        mode = "exact PFL" if run.reference is not None else ("controller" if controller is not None else "open loop")
        meta = {
            **traj.meta,
            "wall_s": wall,
            "cpu_s": cpu,
            "realtime_factor": t_final / wall,
            "realtime_factor_cpu": t_final / max(cpu, 1e-9),
            "input": mode,
            "kp": run.kp,
            "kd": run.kd,
            "backend": "mujoco",
            "steps": run.n_steps,
            "control_period": run.hold * run.hstep,
            "controller_backend": (
                None if controller is None else ("compiled" if run.compiled is not None else "python")
            ),
            "n_saturated": run.n_sat,
            "loop": "native" if run.native else "python",
        }
        if controller is not None:
            meas = run.meas
            meta["measurement"] = {"n": run.n_meas, "noise_q": meas.noise_q, "noise_qd": meas.noise_qd,
                                   "seed": meas.seed}
        object.__setattr__(traj, "meta", meta)
        return traj

    def simulate_native(self, *, t_final, x0=None, controller=None, payload=None, dt_out=0.01,
                        progress=False, control_period=None, measurement=None,
                        backend="auto") -> ChainTrajectory:
        """The chain's driver behind :func:`rsip.simulate` (``simulate(chain, ...)`` calls this).

        ``x0`` is ``[q, qd]`` in the reduced (CP) coordinates, ``(2 (1 + n),)``, or the joint
        state ``[qpos, qvel]``, ``(2 n_links,)``; default straight, upright, at rest. The
        controller is a reduced-view callable (e.g. :class:`rsip.control.CollocatedPFL` of a CP or
        SP model), seen through ``measurement`` (:class:`rsip.mujoco.Measurement`), or an
        :class:`rsip.mujoco.ExactPFL` of this chain (full state: it ignores ``measurement``).
        ``control_period``: zero-order hold [s], a multiple of the timestep (see :meth:`simulate`).
        """
        kw = {}
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float).reshape(-1)
            nq = self.params.nq
            if x0.shape == (2 * nq,):
                kw = {"q0": x0[:nq], "qd0": x0[nq:]}
            elif x0.shape == (2 * self.n_links,):
                kw = {"qpos0": x0[: self.n_links], "qvel0": x0[self.n_links :]}
            else:
                raise ValueError(
                    f"x0 for {self!r} must be [q, qd] of the reduced view, shape ({2 * nq},), or the "
                    f"joint state [qpos, qvel], shape ({2 * self.n_links},); got {x0.shape}"
                )
        return self.simulate(t_final=t_final, controller=controller, payload=payload, dt_out=dt_out,
                             progress=progress, control_period=control_period,
                             measurement=measurement, backend="auto" if backend is None else backend, **kw)

    @staticmethod
    def _steps(name: str, value: float, hstep: float) -> int:
        value = validate_range(name, value, lo=0.0, lo_open=True, hi=1e7)
        n = round(value / hstep)
        if n < 1 or abs(n * hstep - value) > 1e-9 * max(value, hstep):
            raise ValueError(f"{name} = {value} must be a positive multiple of the timestep {hstep}")
        return n

    def _assemble(self, qpos, qvel, rec, dm_of_t, varying, *, native: bool = False) -> ChainTrajectory:
        nt = len(rec)
        kin = np.empty(nt)
        pot = np.empty(nt)
        tip = np.empty((nt, 2))
        d = self._scratch
        final_dm = self._dm
        if native and nt:  # the same MuJoCo calls per sample (energy()), from compiled code
            from rsip.fast.chain_loop import output_energies

            m = self.model
            output_energies(np.array([m._address, d._address], dtype=np.uint64), d.qpos, d.qvel, d.energy,
                            d.site_xpos, self._tip_site, m.body_mass, m.body_inertia, self._payload,
                            self.params.D**2, varying, np.ascontiguousarray(qpos), np.ascontiguousarray(qvel),
                            np.ascontiguousarray(rec[:, 2]), kin, pot, tip)
        else:
            for i in range(nt):
                if varying:
                    self._write_payload(float(rec[i, 2]))
                kin[i], pot[i] = self.energy(qpos[i], qvel[i])
                tip[i] = d.site_xpos[self._tip_site, :2]
        if varying:
            self._write_payload(final_dm)
        meta = {
            "model": f"MuJoCo chain ({self.n_links} links)",
            "n_links": self.n_links,
            "timestep": self.model.opt.timestep,
            "integrator": self.integrator,
            "rho_links": self.rho,
            "params": self.params.to_dict(),
        }
        return ChainTrajectory(
            t=rec[:, 0].copy(),
            q=self.reduced_coordinates(qpos),
            qd=self.reduced_velocities(qvel),
            tau=rec[:, 1:2].copy(),
            tip=tip,
            dm=rec[:, 2].copy(),
            kinetic=kin,
            potential=pot,
            work_in=rec[:, 3].copy(),
            dissipated=rec[:, 4].copy(),
            meta=meta,
            qpos=np.array(qpos),
            qvel=np.array(qvel),
        )

    # --- batches ------------------------------------------------------------------------------
    def full_state(self, qpos, qvel=None) -> np.ndarray:
        """MuJoCo full physics states ``(nbatch, nstate)`` from joint states ``(nbatch, n_links)``
        (time 0), for :func:`open_loop_rollout`."""
        qpos = np.atleast_2d(np.asarray(qpos, dtype=float))
        qvel = np.zeros_like(qpos) if qvel is None else np.atleast_2d(np.asarray(qvel, dtype=float))
        if qpos.shape[-1] != self.n_links or qvel.shape != qpos.shape:
            raise ValueError(f"qpos, qvel must have shape (nbatch, {self.n_links})")
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        size = mujoco.mj_stateSize(self.model, spec)
        d = self._scratch
        out = np.empty((qpos.shape[0], size))
        for i in range(qpos.shape[0]):
            mujoco.mj_resetData(self.model, d)
            d.qpos[:] = qpos[i]
            d.qvel[:] = qvel[i]
            mujoco.mj_getState(self.model, d, out[i], spec)
        return out

    def payload_models(self, dms: Sequence[float]) -> list[mujoco.MjModel]:
        """Copies of :attr:`model` with the payloads ``dms`` [kg] (for parameter sweeps)."""
        import copy

        old = self._dm
        out = []
        try:
            for dm in dms:
                self.set_payload(dm)
                out.append(copy.copy(self.model))
        finally:
            self.set_payload(old)
        return out


@contextlib.contextmanager
def mujoco_messages() -> Iterator[list[str]]:
    """Route MuJoCo's warnings into a list for the duration of the block, and yield it.

    MuJoCo's own handler prints a warning to stderr and appends it to ``MUJOCO_LOG.TXT`` in the
    current working directory; inside this block neither happens (``mujoco.set_mju_user_warning``)
    and the caller reports the texts in its own error. The handler before the block is restored
    after it. MuJoCo's errors reach Python as :class:`mujoco.FatalError` and write no file."""
    caught: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(caught.append)
    try:
        yield caught
    finally:
        mujoco.set_mju_user_warning(previous)


_WARNING_HINTS = {
    "mjWARN_BADQACC": "MuJoCo reported bad accelerations (unstable step? reduce the timestep or use "
                      "integrator='discrete')",
    "mjWARN_BADCTRL": "MuJoCo discarded the motor command (a non-finite control or one beyond 1e10 is replaced "
                      "by zero): the commanded torque was not applied",
    "mjWARN_BADQPOS": "the joint angles left MuJoCo's range (non-finite or beyond 1e10): the run diverges",
    "mjWARN_BADQVEL": "the joint velocities left MuJoCo's range (non-finite or beyond 1e10): the run diverges",
}


def _mujoco_failure(caught: list[str], d: mujoco.MjData) -> str:
    """The message of a run stopped by MuJoCo's warnings: what each warning means, then MuJoCo's text."""
    kinds = [mujoco.mjtWarning(i).name for i in range(len(d.warning)) if d.warning[i].number > 0]
    hints = [_WARNING_HINTS.get(k, f"MuJoCo warned ({k})") for k in kinds] or ["MuJoCo warned"]
    text = " ".join(" ".join(c.split()) for c in caught)
    return "; ".join(hints) + (f"; MuJoCo's message: {text}" if text else "")


@contextlib.contextmanager
def _run_guard(fail: Callable[[str, float], SimulationError], d: mujoco.MjData, compiled) -> Iterator[None]:
    """A chain run's failures as SimulationErrors (with the partial trajectory of ``fail``): a numerical
    failure of the controller, and MuJoCo's own errors; the compiled law's log is handed back either way."""
    try:
        yield
    except (NumericalError, ArithmeticError) as exc:
        raise fail(str(exc), d.time) from exc
    except mujoco.FatalError as exc:
        raise fail(f"MuJoCo error: {' '.join(str(exc).split())}", d.time) from exc
    finally:
        if compiled is not None:
            compiled.finish()


def _check_measured_order(meas: Measurement, n_meas: int, controller) -> None:
    """``ValueError`` naming the measurement when it gives a controller with a model another number of
    coordinates than its model has (``1 + n`` against ``model.nq``)."""
    model = getattr(controller, "model", None)
    nq = getattr(model, "nq", None)
    if isinstance(nq, (int, np.integer)) and not isinstance(nq, bool) and int(nq) != 1 + n_meas:
        name = getattr(model, "name", type(model).__name__)
        raise ValueError(
            f"{meas!r} gives the controller 1 + n = {1 + n_meas} coordinates (theta_r and a fit of order "
            f"{n_meas}), but controller {type(controller).__name__}'s model {name} has nq = {int(nq)}: "
            f"use Measurement(n={int(nq) - 1}) or n=None (the controller model's order)"
        )


def _compiled_controller(controller, nq: int, *, required: bool, backend: str = "compiled"):
    """The :class:`rsip.fast.chain_loop.ChainPlan` of ``controller``, or None (its Python law
    runs); with ``required`` a controller without one is a ValueError naming why (and ``backend``)."""
    if getattr(controller, "compiled_form", None) is None and not required:
        return None  # a plain callable: no need to import numba
    from rsip.errors import UnsupportedModel

    try:
        from rsip.fast.chain_loop import chain_plan

        return chain_plan(controller, nq)
    except (UnsupportedModel, ImportError) as exc:
        if required:
            raise ValueError(
                f"backend={backend!r} cannot run controller {controller!r} on the chain: {exc}"
            ) from None
        return None


@dataclass(eq=False)
class _ChainRun:
    """One run of :meth:`Chain.simulate`: its checked inputs (:meth:`Chain._run_inputs`), its
    records and buffers (:meth:`Chain._start_run`) and the loop's state at the end (or at a failure)."""

    t_final: float
    hstep: float
    n_steps: int
    every: int
    hold: int
    reference: Any
    kp: float | None
    kd: float | None
    controller: Any
    sampled: Any
    dm_of_t: Callable
    varying: bool
    qpos_init: np.ndarray
    qvel_init: np.ndarray
    control_period: float | None
    wants_dm: bool
    meas: Measurement | None = None
    n_meas: int = 0
    fitc: np.ndarray | None = None
    noise: np.ndarray | None = None
    compiled: Any = None
    native: bool = False
    progress: Reporter | None = None  # the run's (rsip.progress.reporter), while it runs
    messages: list | None = None
    # records and buffers
    damping: np.ndarray | None = None
    rec_qpos: np.ndarray | None = None
    rec_qvel: np.ndarray | None = None
    rec: np.ndarray | None = None
    warn0: int = 0
    table: np.ndarray | None = None
    zero_noise: np.ndarray | None = None
    tau_max: float = math.inf
    tau_bound: float = math.inf
    checked: bool = False
    block: int = 1
    vbuf: np.ndarray | None = None
    tbuf: np.ndarray | None = None
    # the native loop's arrays
    st: np.ndarray | None = None
    ist: np.ndarray | None = None
    ref_all: np.ndarray | None = None
    ref_rows: np.ndarray | None = None
    ref0: int = 0
    dms: np.ndarray | None = None
    dm0: int = 0
    # the loop's state
    dm: float = 0.0
    i_out: int = 0
    n_sat: int = 0


def _control_period(controller, control_period: float | None) -> float | None:
    """The run's hold [s]: ``control_period``, else the controller's own (checked to agree when
    both are given)."""
    if control_period is None and controller is not None:
        own = getattr(controller, "control_period", None)
        if own is not None:
            if isinstance(own, bool) or not isinstance(own, (int, float, np.integer, np.floating)):
                raise ValueError(f"controller.control_period must be a number [s] or None, got {own!r}")
            control_period = float(own)
    elif controller is not None and getattr(controller, "control_period", None) is not None:
        check_same_period(control_period, controller.control_period, controller)
    return control_period


def _check_exact_pfl(reference, kp, kd) -> tuple[float | None, float | None]:
    """The exact PFL's gains, checked: both with a reference, neither without one."""
    if reference is not None:
        if not callable(reference):
            raise ValueError("reference must be a callable ref(t) -> (th, thd, thdd)")
        if kp is None or kd is None:
            raise ValueError("the exact PFL needs both gains kp and kd")
        kp = validate_range("kp", kp, lo=0.0, hi=1e9)
        kd = validate_range("kd", kd, lo=0.0, hi=1e9)
        _check_reference(reference)
    elif kp is not None or kd is not None:
        raise ValueError("kp and kd are the gains of the reference's PFL; give a reference")
    return kp, kd


BACKENDS = ("auto", "native", "compiled", "python", "reference")
"""Values of :meth:`Chain.simulate`'s ``backend``."""

_NATIVE_CHUNK = 8192
"""Steps of the native loop between its returns to Python (progress, Ctrl-C, a per-step payload or
reference sampled in Python): ~0.1 s of a 21-link chain."""


def _report_steps(rep: Reporter, k: int, n_steps: int) -> None:
    """``k`` of the run's ``n_steps`` steps done: ``t_final k / n_steps`` seconds simulated (exactly
    ``t_final`` at the end), reported when it moved."""
    done = rep.total * k / n_steps if n_steps else rep.total
    if done > rep.done:
        rep.update(done)


def _native_missing() -> str | None:
    """Why the native loop cannot run in this process, or None."""
    from rsip import fast

    if not fast.available():
        return "numba is not importable"
    from rsip.fast.chain_loop import load_library

    if not load_library():
        return "libmujoco's functions (mj_step1, mj_step2, ...) cannot be loaded from the mujoco package"
    return None


def _torque_message(tau: float, tau_bound: float) -> str:
    return (f"the controller applies a base torque of {tau:.4g} N m, outside the validated "
            f"range |tau| <= {tau_bound:.3g} N m (rsip._check.torque_bound); saturate it "
            "(Params.tau_max) or check the controller")


def _block_sums_function():
    """:func:`rsip.fast.chain_loop.block_sums` (the native loop's sums), or the same sums in numpy
    when numba is missing (then no native loop runs to agree with)."""
    from rsip import fast

    if fast.available():
        from rsip.fast.chain_loop import block_sums

        return block_sums

    def sums(tbuf, vbuf, j, damping):
        dw = dd = 0.0
        for i in range(j):
            dw += float(tbuf[i] * vbuf[i, 0])
            dd += float(np.sum(vbuf[i] * vbuf[i] * damping))
        return dw, dd

    return sums


def _reference_rows(reference, hstep: float, k0: int, k1: int) -> np.ndarray:
    """``(k1 - k0, 3)``: the reference at the steps ``k0 .. k1 - 1`` from one scalar call each
    (the values the Python loop's per-step calls give)."""
    out = np.empty((k1 - k0, 3))
    for i in range(k0, k1):
        th, thd, thdd = reference(i * hstep)
        out[i - k0] = (th, thd, thdd)
    return out


def _warm_up(plan, qpos, qvel, fit, noise, dm: float) -> None:
    """One call of the compiled law on a scratch log (compiles it on a cold cache, with the
    notice of :func:`rsip.fast.compile_notice`), so that the run's log counts only its samples."""
    from rsip.fast import compile_notice
    from rsip.fast.chain_loop import measured_control

    ctx = plan.scratch_ctx()  # the run's log and a sampled law's state stay untouched
    with compile_notice(int(plan.ctx.kinds.ctrl_model), "chain"):
        measured_control(0.0, qpos, qvel, fit, noise, dm, ctx, plan.q.copy(), plan.qd.copy())


def _joint_basis(n_links: int, n: int) -> np.ndarray:
    """``(N - 1, n)``: hinge ``j`` spans the nodes ``s_{j-1}, s_j``, so its angle is ``sum_i
    theta_i (s_j^(i+1) - s_{j-1}^(i+1)) / (i+1)`` (``alpha(s_j) - theta_r`` differenced)."""
    s = np.arange(n_links) / (n_links - 1)
    powers = s[:, None] ** (np.arange(n) + 1) / (np.arange(n) + 1)
    return np.diff(powers, axis=0)


_TABLE_STEPS = 1_000_000
"""Runs of fewer steps sample the exact PFL's reference into a table first (24 B per step, a
Python list of ~100 B per step in the Python loop); longer ones call it once per step."""


def _sample_reference(reference, t: np.ndarray) -> np.ndarray | None:
    """``[(th, thd, thdd)]`` at the step times from one call on the array ``t`` when ``reference``
    accepts arrays and agrees with its scalar calls (checked at a few times); else None (the loop
    then calls it once per step). The references of :mod:`rsip.references` accept arrays."""
    try:
        with np.errstate(all="ignore"):
            out = reference(t)
        cols = np.stack([np.broadcast_to(np.asarray(x, dtype=float), t.shape) for x in out], axis=-1)
    except Exception:  # noqa: BLE001 - a scalar-only callable: fall back to per-step calls
        return None
    if cols.shape != t.shape + (3,) or not np.all(np.isfinite(cols)):
        return None
    for k in np.unique(np.linspace(0, t.size - 1, 7).astype(int)):
        if not np.allclose([float(x) for x in reference(float(t[k]))], cols[k], rtol=1e-12, atol=1e-12):
            return None
    return np.ascontiguousarray(cols, dtype=float)


def _check_reference(reference) -> None:
    try:
        val = reference(0.0)
        th, thd, thdd = (float(x) for x in val)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"reference(t) must return three numbers (theta_d, theta_d_dot, theta_d_ddot): {exc}"
        ) from None
    if not all(math.isfinite(x) for x in (th, thd, thdd)):
        raise ValueError(f"reference(0) is not finite: {val}")


def open_loop_rollout(
    chain: Chain,
    initial_states: np.ndarray,
    control: np.ndarray | None = None,
    *,
    nstep: int | None = None,
    nthread: int = 1,
    models: Sequence[mujoco.MjModel] | None = None,
) -> RolloutResult:
    """Batched open-loop rollouts of the chain with :mod:`mujoco.rollout` on ``nthread`` threads.

    Args:
      chain: the chain (its model unless ``models`` is given, e.g. :meth:`Chain.payload_models`).
      initial_states: ``(nbatch, nstate)`` from :meth:`Chain.full_state`.
      control: motor torques ``([nbatch or 1], [nstep or 1], 1)`` [N m]; default zero.
      nstep: steps per rollout (inferred from ``control`` when given).
      nthread: worker threads; 1 runs on the calling thread.

    MuJoCo's warnings (a diverging rollout) go to the result's ``warnings``, not to stderr or a
    ``MUJOCO_LOG.TXT`` in the working directory.
    """
    if isinstance(nthread, bool) or not isinstance(nthread, (int, np.integer)) or nthread < 1:
        raise ValueError(f"nthread must be an integer >= 1, got {nthread!r}")
    initial_states = np.atleast_2d(np.asarray(initial_states, dtype=float))
    nbatch = initial_states.shape[0]
    model = chain.model if models is None else list(models)
    if models is not None and len(model) != nbatch:
        raise ValueError(f"models must have one model per initial state ({nbatch}), got {len(model)}")
    if control is None:
        if nstep is None:
            raise ValueError("give nstep when control is None")
        control = np.zeros((1, 1, 1))
    control = np.asarray(control, dtype=float)
    data = [mujoco.MjData(chain.model) for _ in range(nthread)]
    wall0 = time.perf_counter()
    with mujoco_messages() as caught, mj_rollout.Rollout(nthread=0 if nthread == 1 else nthread) as pool:
        state, _ = pool.rollout(model, data, initial_states, control, nstep=nstep)
    wall = time.perf_counter() - wall0
    nv = chain.n_links
    # full physics state: time, qpos, qvel, act (none), ...
    qpos = state[..., 1 : 1 + nv]
    qvel = state[..., 1 + nv : 1 + 2 * nv]
    # the tip from the link angles: the tip_pos sensor lags a step (sensors see the pre-step state)
    tip = chain.backbone(qpos)[..., -1, :]
    return RolloutResult(
        t=state[0, :, 0].copy(),
        qpos=qpos,
        qvel=qvel,
        tip=tip,
        state=state,
        wall_s=wall,
        nthread=int(nthread),
        warnings=tuple(" ".join(c.split()) for c in caught),
    )

