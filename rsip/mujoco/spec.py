"""Model building for the MuJoCo reference of the R-SIP: a planar chain of rigid links joined by
elastic hinges, described with ``mujoco.MjSpec`` (:func:`build_spec`), and the scene around it
(:func:`scene_spec`). The runtime is :class:`rsip.mujoco.Chain`; the generated files of
``models/`` are written by :mod:`rsip.mujoco.files`.

Frame and axes
--------------
MuJoCo's ``x-y`` plane *is* the paper's plane: gravity ``(-g sin(phi), -g cos(phi), 0)`` (``-y`` for the
paper's ``phi = 0``), all hinges about ``+z`` (angles counter-clockwise), and at ``qpos = 0`` the rod
points along ``+y``: ``theta_r = 0`` is upright, as in eq. (3). A link at absolute angle ``alpha``
points along ``(-sin(alpha), cos(alpha))``. ``tip_position()`` is MuJoCo's ``x, y`` of the tip site.

Discretisation (second order)
-----------------------------
``N = n_links`` rigid links, ``N - 1`` elastic hinges, cell length ``h = L / (N - 1)``. The hinges
sit at ``X_j = (j - 1/2) h``, ``j = 1 .. N-1``, so link ``j`` spans ``[X_j, X_{j+1}]`` and is centred
on the node ``X = j h``; the first and last links are half links (``[0, h/2]``, clamped to the
motor, and ``[L - h/2, L]``, carrying the tip). With ``alpha_j`` read as ``alpha(j h)`` the chain's
potential is exactly the P1 finite-element energy of the rod with the trapezoidal rule for the
gravity integrals,

    V = sum_j EJ / (2 h) (alpha_j - alpha_{j-1})^2 + g (m + dm) y_tip + g rho int y,

so statics converge at second order in ``h`` (observed 2.0, ``scripts/chain_convergence.py``).
Putting the first hinge at the clamp instead (equal links, no half link) misplaces the clamp by
``h / 2`` and converges at first order only.

Each elastic hinge carries stiffness ``EJ / h = k L / h`` and damping ``beta L / h`` (the CP energy
``k/2 int kappa(s)^2 ds`` per metre of rod, see :attr:`rsip.params.Params.youngs_modulus`); the base
hinge ``joint_0`` carries ``k_r``, ``beta_r``, the hub (rotor) inertia ``J_r`` as its ``armature``
(MuJoCo adds it to ``M[0, 0]``, so ``mj_fullM``, the kinetic energy of ``mj_energyVel`` and the
exact PFL all include it, as CP and SP add it to ``M11``) and the torque motor ``motor`` (gear 1;
with a finite ``tau_max`` its control is limited to ``[-tau_max, tau_max]``, ``ctrlrange``, so
MuJoCo itself saturates every input, batched rollouts included).
A link of length ``l`` has mass ``rho l``, centre of mass at its middle and inertia
``rho l (l^2 + D^2) / 12`` about ``z`` (the strip of the CP section, eq. 6). The body ``tip`` at
``X = L`` carries ``m`` with ``m D^2 / 12``; the body ``payload`` beside it carries ``dm`` (set at
run time with :meth:`rsip.mujoco.Chain.set_payload`, which writes ``model.body_mass`` / ``body_inertia``; no
other model field depends on it without constraints, ``mj_setConst`` refreshes the rest).

The paper's rod is massless (``rho = 0``); MuJoCo needs mass in every moving body, so the links
then get the line density ``regularization`` (default 1e-3 kg/m, the same light rod that CP's
forward dynamics uses, :data:`rsip.models.cp.DEFAULT_REGULARIZATION`). :attr:`rsip.mujoco.Chain.rho` is the
density actually used; the elastica comparisons pass it on.

Integrator
----------
``implicitfast`` with ``timestep = 1e-3`` s by default. The hinges are stiff (``EJ / h``) on very
light links (``rho h``), but their damping is stiffness-proportional (``beta / k = 0.1 s``), and
MuJoCo integrates joint damping implicitly: every mode is then stable for ``timestep < 2 beta / k``
whatever ``N`` (checked up to ``timestep = 0.1`` s at ``N = 100``). The scheme is first order:
on the Fig. 5b step (N = 20) the tip differs from the ``timestep -> 0`` limit by at most 4 mm at
1 ms (8 mm at 2 ms). With ``beta = 0`` use ``integrator="discrete"`` (implicit in the joint
stiffness too, effective metric ``M + h D + h^2 K``) or a small step. The exact PFL
(:meth:`rsip.mujoco.Chain.pfl_torque`) accounts for the integrator's metric.

Names
-----
Bodies ``link_0 .. link_{N-1}``, ``tip``, ``payload``; joints ``joint_0`` (base) .. ``joint_{N-1}``;
actuator ``motor``; sites ``base``, ``tip``; sensor ``tip_pos``. Default classes ``rsip`` (root),
``base`` and ``elastic`` (joints), ``link``, ``tip_mass`` (geoms).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from rsip.models.cp import DEFAULT_REGULARIZATION
from rsip.params import PAPER, Params, validate_range

__all__ = [
    "DEFAULT_N_LINKS",
    "DEFAULT_TIMESTEP",
    "INTEGRATORS",
    "MAX_LINKS",
    "build_spec",
    "link_lengths",
    "scene_spec",
]

DEFAULT_N_LINKS = 21  # 20 cells of h = 0.05 m for L = 1: round numbers in the generated MJCF
DEFAULT_TIMESTEP = 1e-3
MAX_LINKS = 2000

INTEGRATORS = {
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "discrete": mujoco.mjtIntegrator.mjINT_DISCRETE,
}


def _check_n_links(n_links) -> int:
    if isinstance(n_links, bool) or not isinstance(n_links, (int, np.integer)):
        raise ValueError(f"n_links must be an integer in [2, {MAX_LINKS}], got {n_links!r}")  # noqa: TRY004
    n = int(n_links)
    if not 2 <= n <= MAX_LINKS:
        raise ValueError(
            f"n_links = {n} is out of range; valid range [2, {MAX_LINKS}] "
            "(a chain needs at least two links and one elastic hinge)"
        )
    return n


def _check_params(params) -> Params:
    if not isinstance(params, Params):
        raise ValueError(f"params must be a rsip.Params, got {type(params).__name__}")  # noqa: TRY004
    if params.k <= 0.0:
        raise ValueError(f"Params.k = {params.k}: the chain needs a bending stiffness k > 0")
    return params


def link_lengths(L: float, n_links: int) -> np.ndarray:
    """Lengths of the ``n_links`` links: ``[h/2, h, ..., h, h/2]`` with ``h = L / (n_links - 1)``."""
    n = _check_n_links(n_links)
    h = L / (n - 1)
    lengths = np.full(n, h)
    lengths[0] = lengths[-1] = h / 2.0
    return lengths


def build_spec(
    params: Params = PAPER,
    n_links: int = DEFAULT_N_LINKS,
    *,
    timestep: float = DEFAULT_TIMESTEP,
    integrator: str = "implicitfast",
    regularization: float = DEFAULT_REGULARIZATION,
) -> mujoco.MjSpec:
    """The chain as an :class:`mujoco.MjSpec` (see the module docstring for the layout).

    Raises ``ValueError`` for ``n_links < 2``, ``k <= 0``, a bad timestep or integrator, or a rod
    without mass in its links (``rho = 0`` and ``regularization = 0``).
    """
    p = _check_params(params)
    n = _check_n_links(n_links)
    timestep = validate_range("timestep", timestep, lo=0.0, lo_open=True, hi=0.1)
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {tuple(INTEGRATORS)}, got {integrator!r}")
    regularization = validate_range("regularization", regularization, lo=0.0, hi=1e6)
    rho = p.rho if p.rho > 0.0 else regularization
    if rho <= 0.0:
        raise ValueError(
            "the links need mass: Params.rho = 0 and regularization = 0; set regularization > 0 "
            f"(default {DEFAULT_REGULARIZATION} kg/m)"
        )
    L, D = p.L, p.D
    lengths = link_lengths(L, n)
    h = L / (n - 1)
    ej, damp = p.k * L, p.beta * L

    spec = mujoco.MjSpec()
    spec.modelname = "rsip_chain"
    spec.compiler.degree = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.timestep = timestep
    spec.option.integrator = INTEGRATORS[integrator]
    spec.option.gravity = [-p.g * math.sin(p.phi), -p.g * math.cos(p.phi), 0.0]
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    spec.stat.center = [0.0, 0.0, 0.0]
    spec.stat.extent = 2.0 * L

    radius = max(D / 2.0, 0.01 * L)  # visual only; geoms carry no mass and never collide
    root = spec.add_default("rsip", spec.default)
    root.joint.type = mujoco.mjtJoint.mjJNT_HINGE
    root.joint.axis = [0.0, 0.0, 1.0]
    root.geom.contype = 0
    root.geom.conaffinity = 0
    root.geom.group = 1
    root.site.group = 3
    base_cls = spec.add_default("base", root)
    base_cls.joint.stiffness = [p.k_r, 0.0, 0.0]
    base_cls.joint.damping = [p.beta_r, 0.0, 0.0]
    base_cls.joint.armature = p.J_r
    elastic = spec.add_default("elastic", root)
    elastic.joint.stiffness = [ej / h, 0.0, 0.0]
    elastic.joint.damping = [damp / h, 0.0, 0.0]
    link_cls = spec.add_default("link", root)
    link_cls.geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    link_cls.geom.size = [radius, 0.0, 0.0]
    link_cls.geom.rgba = [0.95, 0.55, 0.15, 1.0]
    tip_cls = spec.add_default("tip_mass", root)
    tip_cls.geom.type = mujoco.mjtGeom.mjGEOM_SPHERE
    tip_cls.geom.size = [max(1.6 * radius, 0.06 * L), 0.0, 0.0]
    tip_cls.geom.rgba = [0.2, 0.3, 0.8, 1.0]

    spec.worldbody.add_site(name="base", pos=[0.0, 0.0, 0.0], size=[radius, 0, 0])
    spec.worldbody.add_geom(  # the motor housing, visual only
        root,
        name="motor",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[1.5 * radius, 0.02 * L, 0.0],
        pos=[0.0, 0.0, -0.03 * L],
        rgba=[0.3, 0.3, 0.32, 1.0],
    )
    parent = spec.worldbody
    pos = [0.0, 0.0, 0.0]
    for j, length in enumerate(lengths):
        body = parent.add_body(name=f"link_{j}", pos=pos)
        mass = rho * length
        body.mass = mass
        body.ipos = [0.0, length / 2.0, 0.0]
        body.iquat = [1.0, 0.0, 0.0, 0.0]
        izz = mass * (length**2 + D**2) / 12.0
        body.inertia = [izz, izz, izz]  # only I_zz acts in the plane; equal axes pass the
        # triangle inequality that MuJoCo checks
        body.explicitinertial = True
        body.add_joint(base_cls if j == 0 else elastic, name=f"joint_{j}")
        body.add_geom(link_cls, name=f"link_{j}", fromto=[0.0, 0.0, 0.0, 0.0, length, 0.0])
        parent = body
        pos = [0.0, float(length), 0.0]
    tip = parent.add_body(name="tip", pos=pos)
    _set_point_mass(tip, p.m, D)
    tip.add_geom(tip_cls, name="tip")
    tip.add_site(name="tip", size=[radius, 0, 0])
    payload = tip.add_body(name="payload")
    _set_point_mass(payload, p.dm, D)
    motor = spec.add_actuator(name="motor", target="joint_0", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    motor.set_to_motor()
    if math.isfinite(p.tau_max):
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        motor.ctrlrange = [-p.tau_max, p.tau_max]
    spec.add_sensor(
        name="tip_pos",
        type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="tip",
    )
    return spec


def _set_point_mass(body, mass: float, D: float) -> None:
    """A mass spread uniformly over the section ``[-D/2, D/2]`` along the local ``x`` (eq. 6)."""
    body.mass = mass
    body.ipos = [0.0, 0.0, 0.0]  # unset (nan) would put the mass at the body's offset
    body.iquat = [1.0, 0.0, 0.0, 0.0]
    izz = mass * D**2 / 12.0
    body.inertia = [izz, izz, izz]  # only I_zz acts in the plane
    body.explicitinertial = True


def scene_spec(params: Params = PAPER, *, object_pos: Sequence[float] = (-0.6, -0.75)) -> mujoco.MjSpec:
    """The scene around the chain (without it): backdrop in the ``x-y`` plane, floor, lights, a
    camera looking at the plane along ``-z``, and the object to pick (mocap body ``object``, a
    sphere; move it with ``data.mocap_pos``). Lengths scale with ``params.L``."""
    L = params.L
    spec = mujoco.MjSpec()
    spec.modelname = "rsip_scene"
    spec.compiler.degree = False
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    spec.visual.global_.azimuth = 90.0
    spec.visual.global_.elevation = -89.0
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.55, 0.58, 0.62],
        rgb2=[0.45, 0.48, 0.52],
        width=300,
        height=300,
    )
    spec.add_material(name="grid", textures=["", "grid"], texrepeat=[4.0, 4.0], texuniform=True)
    wb = spec.worldbody
    wb.add_light(
        name="key",
        pos=[0.0, 0.0, 4.0 * L],
        dir=[0.0, 0.0, -1.0],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        diffuse=[0.5, 0.5, 0.5],
    )
    floor_y = -1.3 * L
    wb.add_geom(
        name="backdrop",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[2.5 * L, 2.0 * L, 0.1],
        pos=[0.0, -0.2 * L, -0.2 * L],
        material="grid",
        contype=0,
        conaffinity=0,
    )
    wb.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[2.5 * L, 0.02 * L, 0.3 * L],
        pos=[0.0, floor_y - 0.02 * L, 0.0],
        rgba=[0.35, 0.35, 0.38, 1.0],
        contype=0,
        conaffinity=0,
    )
    wb.add_camera(name="front", pos=[0.0, -0.15 * L, 3.0 * L], fovy=45.0)
    obj = wb.add_body(name="object", mocap=True, pos=[float(object_pos[0]), float(object_pos[1]), 0.0])
    obj.add_geom(
        name="object",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.06 * L, 0, 0],
        rgba=[0.85, 0.1, 0.1, 1.0],
        contype=0,
        conaffinity=0,
    )
    return spec
