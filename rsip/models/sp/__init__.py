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

Differential kinematics (eqs. 20-24) is computed recursively along the rod: body Jacobians in
SE(3) (:mod:`rsip.models.sp.spatial`) or, for the planar formulation, world-frame point
Jacobians with complex positions (:mod:`rsip.models.sp.planar`).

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

Formulations and layout
-----------------------
:class:`StrainModel` (:mod:`rsip.models.sp.base`) holds what both formulations share: the options,
the strain basis, the grid, the mass nodes, ``K``, ``D``, ``A``, the validated range and the
batching (large batches are processed in cache-sized chunks). Its terms and poses come from one of
two formulations (:mod:`rsip.models.sp.formulation`), chosen at construction and named by
:attr:`StrainModel.formulation`:

* ``"se2"``, :mod:`rsip.models.sp.planar`: with only planar modes (``kz, sx, sy``) and gravity in
  the plane, complex positions and every Magnus step precomputed as a polynomial in ``q`` (no
  sequential products, since SO(2) commutes); the only one with a compiled form
  (:mod:`rsip.models.sp_kernel` packs it for :mod:`rsip.fast.sp`);
* ``"se3"``, :mod:`rsip.models.sp.spatial`: the general SE(3) model, all six strain modes (jets
  through the Magnus formulas, closed-form ``exp`` / ``dexp`` / ``d dexp / dt``, a log-depth
  prefix product of the step exponentials). The planar formulation is tested against it.

The CP <-> SP conversions live in :mod:`rsip.models.sp.mapping`.
"""

from rsip.models.sp.base import (  # noqa: F401 (the options' and the grid's constants: importable here too)
    BASES,
    CHUNK_STEPS,
    CORIOLIS,
    DEFAULT_GAUSS,
    DEFAULT_INTERVALS_PER_POINT,
    DEFAULT_MAGNUS,
    DEFAULT_REGULARIZATION,
    FORMULATION_CHOICES,
    MAX_ORDER,
    MODE_ALIASES,
    MODES,
    PLANAR_MODES,
    SE2_MAX_TENSOR,
    SECTIONS,
    STEP_ANGLE_LIMIT,
    XI_REF,
    StrainModel,
)
from rsip.models.sp.mapping import (
    bending_stiffness_from_sp,
    cp_from_sp,
    cp_sp_scaling,
    damping_from_sp,
    material_damping_from_cp,
    params_from_sp,
    sp_from_cp,
    youngs_modulus_from_cp,
)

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
