"""PyElastica peer of ``rsip bench``: damped settle of the R-SIP rod clamped at a rotated base.

Run with the *peers* interpreter (PyElastica is never an rsip dependency)::

    .peers-venv/bin/python benchmarks/peers/pyelastica_settle.py --n-elems 50 --out res.json

The rod of the paper (L = 1 m, D = 0.1 m, E J = k L, E = 0.2037 MPa, tip mass 1 kg) starts straight
along the base direction ``theta`` (counter-clockwise from +y; gravity along -y), its first node and
element clamped (``OneEndFixedBC``), and settles under a uniform analytical damper. Statics do not
depend on inertia, so the rod is *mass scaled*: gravity acts on the physical masses only (the tip
mass plus the light rod of ``--rho-line`` kg/m, the density the MuJoCo chain uses), while the rod's
inertia uses ``--inertia-density`` kg/m so that the explicit PositionVerlet step stays practical.
PyElastica's rod is a Cosserat rod (extensible, shearable); ``--stretch-factor`` multiplies its
shear/stretch stiffness towards the inextensible limit of the elastica and of the chain.

Prints nothing but progress to stderr; writes one JSON object to ``--out`` (or stdout):
wall time of the time loop, steps, final tip, tip samples, residual motion, the versions.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-elems", type=int, default=50)
    ap.add_argument("--theta", type=float, default=1.0, help="base angle [rad] from +y, ccw")
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--dt", type=float, default=0.0, help="time step [s] (0: from a CFL estimate)")
    ap.add_argument("--cfl", type=float, default=0.25, help="dt = cfl * the wave estimate (if --dt is 0)")
    ap.add_argument("--damping", type=float, default=4.0, help="uniform damping constant [1/s]")
    ap.add_argument("--stretch-factor", type=float, default=100.0)
    ap.add_argument("--inertia-density", type=float, default=0.1, help="rod inertia [kg/m]")
    ap.add_argument("--rho-line", type=float, default=1e-3, help="physical rod line density [kg/m]")
    ap.add_argument("--L", type=float, default=1.0)
    ap.add_argument("--D", type=float, default=0.1)
    ap.add_argument("--EJ", type=float, default=1.0, help="bending stiffness k L [N m^2]")
    ap.add_argument("--tip-mass", type=float, default=1.0)
    ap.add_argument("--g", type=float, default=9.81)
    ap.add_argument("--nu", type=float, default=0.5, help="Poisson ratio for G = E / (2 (1 + nu))")
    ap.add_argument("--clamp", default="centred", choices=("centred", "plain"),
                    help="plain: the rod starts at the clamp, its whole first element held (the "
                         "clamp acts at dl / 2: O(dl) tip error); centred: the first element straddles it")
    ap.add_argument("--sample-dt", type=float, default=0.02, help="tip sampling interval [s]")
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)

    import elastica
    import numpy as np
    from elastica import (
        AnalyticalLinearDamper,
        BaseSystemCollection,
        Constraints,
        CosseratRod,
        Damping,
        Forcing,
        NoForces,
        OneEndFixedBC,
        PositionVerlet,
    )

    class Sim(BaseSystemCollection, Constraints, Forcing, Damping):
        pass

    r = a.D / 2.0
    area = math.pi * r * r
    J = math.pi * a.D**4 / 64.0
    E = a.EJ / J
    n = a.n_elems
    th = a.theta
    direction = np.array([-math.sin(th), math.cos(th), 0.0])
    normal = np.array([math.cos(th), math.sin(th), 0.0])
    if a.clamp == "centred":
        # the clamped first element straddles the clamp: it starts dl / 2 behind it, so that its
        # director (held by the BC) sits at X = 0 and the free rod from the clamp to the tip is L
        dl = a.L / (n - 0.5)
        start = -0.5 * dl * direction
    else:
        dl = a.L / n
        start = np.zeros(3)
    rod = CosseratRod.straight_rod(
        n_elements=n, start=start, direction=direction, normal=normal, base_length=n * dl,
        base_radius=r, density=a.inertia_density / area, youngs_modulus=E,
        shear_modulus=E / (2.0 * (1.0 + a.nu)),
    )
    rod.shear_matrix[...] *= a.stretch_factor
    rod.mass[-1] += a.tip_mass
    # physical weights at the nodes: the light rod (lumped like PyElastica's own masses) + tip
    w = np.full(n + 1, a.rho_line * dl)
    w[0] = w[-1] = a.rho_line * dl / 2.0  # (node 0 is clamped: its weight does nothing)
    w[-1] += a.tip_mass
    weight = np.zeros((3, n + 1))
    weight[1] = -a.g * w

    class PhysicalGravity(NoForces):
        def apply_forces(self, system, time: float = 0.0):
            system.external_forces[...] += weight

    sim = Sim()
    sim.append(rod)
    sim.constrain(rod).using(OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    sim.add_forcing_to(rod).using(PhysicalGravity)
    # explicit step: the fastest of the bending, shear/stretch waves of the lightest node
    m_node = a.inertia_density * dl
    ea = a.stretch_factor * E * area
    dt_cfl = min(dl * math.sqrt(m_node / dl / ea), dl * dl * math.sqrt(a.inertia_density / a.EJ))
    dt = a.dt if a.dt > 0 else a.cfl * dt_cfl
    sim.dampen(rod).using(AnalyticalLinearDamper, uniform_damping_constant=a.damping, time_step=dt)
    sim.finalize()
    stepper = PositionVerlet()
    n_steps = round(a.t_final / dt)
    every = max(1, round(a.sample_dt / dt))
    samples = []
    t = 0.0
    wall0 = time.perf_counter()
    for k in range(n_steps):
        t = stepper.step(sim, t, dt)
        if (k + 1) % every == 0:
            samples.append([t, *rod.position_collection[:2, -1].tolist()])
            if not np.all(np.isfinite(rod.position_collection)):
                break
    wall = time.perf_counter() - wall0
    tip = rod.position_collection[:2, -1]
    samples.append([t, *tip.tolist()])
    arr = np.array(samples)
    last = arr[arr[:, 0] >= arr[-1, 0] - 1.0]
    residual = float(np.max(np.linalg.norm(last[:, 1:] - tip, axis=1))) if len(last) else math.nan
    stretch = float(np.sum(rod.lengths) / (n * dl) - 1.0)
    res = {
        "peer": "PyElastica", "version": getattr(elastica, "__version__", "") or _version("pyelastica"),
        "n_elems": n, "clamp": a.clamp, "dl": dl, "theta": th, "t_final": t, "dt": dt, "n_steps": n_steps, "wall_s": wall, "cfl": a.cfl,
        "damping": a.damping, "stretch_factor": a.stretch_factor, "inertia_density": a.inertia_density,
        "rho_line": a.rho_line, "tip": tip.tolist(), "residual_motion_last_1s": residual,
        "stretch": stretch, "finite": bool(np.all(np.isfinite(rod.position_collection))),
        "samples": arr.tolist(),
    }
    text = json.dumps(res)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text)
    else:
        print(text)
    return 0


def _version(dist: str) -> str:
    try:
        from importlib.metadata import version

        return version(dist)
    except Exception:  # noqa: BLE001
        return ""


if __name__ == "__main__":
    sys.exit(main())
