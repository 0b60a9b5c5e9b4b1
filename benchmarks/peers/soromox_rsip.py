"""SoRoMoX peer of ``rsip bench``: the R-SIP as SoRoMoX's GVS (JAX on the CPU), open loop.

Run with the *peers* interpreter (SoRoMoX is never an rsip dependency)::

    .peers-venv/bin/python benchmarks/peers/soromox_rsip.py --t-final 1 --out res.json

SoRoMoX ships no R-SIP example; the nearest model is its Geometric Variable Strain (GVS) system,
which is the formulation of rsip's SP model: segment 1 is a revolute joint about z (damping
``beta_r``, no stiffness) followed by the soft link (L = 1 m, circular D = 0.1 m, E = k L / J,
material damping ``beta L / (3 J)``, bending ``kappa_z`` only with a monomial basis of order 1:
``kappa(X) = q_1 + q_2 X``, the coordinates of CP/SP for L = 1); segment 2 is a fixed joint and a
rigid disc of 1 kg (the tip mass), ``--tip-length`` thick (0.1 mm) and of radius ``D / sqrt(3)``,
so that its rotational inertia about z, ``m r^2 / 4``, is CP's section spread ``m D^2 / 12``
(eq. 6). The rod itself carries the light line density ``--rho-line`` (rsip regularizes the
tip-mass rod with the same total mass, lumped at 4 points). The tip reported is the rod's end
``s = L`` (where CP's tip mass sits; the disc's centre is ``tip-length / 2`` beyond it).
The base pose rotates SoRoMoX's local x axis onto +y; gravity is -y.

Measures (after JIT compilation, which is reported separately: a warm-up run of
``--warmup`` s with the same array shapes compiles the solver): microseconds per call of the
forward dynamics (one state; a ``vmap`` batch), and the open-loop run from ``theta_r = 0.3`` at
rest over ``--t-final`` seconds with diffrax (``--solver``, adaptive, ``--rtol``/``--atol``), in solves
of ``--chunk`` s (each restarts the step-size controller from the previous end state), stopping early
once the run has taken ``--max-wall`` seconds (``t_reached`` then says how far it got).
Writes one JSON object to ``--out`` (or stdout): timings, versions and tip samples every 10 ms.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-final", type=float, default=1.0)
    ap.add_argument("--theta0", type=float, default=0.3)
    ap.add_argument("--solver", default="Tsit5", choices=("Tsit5", "Kvaerno5", "Dopri8"))
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--rho-line", type=float, default=1e-3)
    ap.add_argument("--tip-length", type=float, default=1e-4)
    ap.add_argument("--tip-radius", type=float, default=0.0, help="0: D / sqrt(3) (CP's section inertia)")
    ap.add_argument("--warmup", type=float, default=0.01, help="simulated s of the compiling warm-up")
    ap.add_argument("--chunk", type=float, default=1.0, help="simulated s per diffrax solve")
    ap.add_argument("--max-wall", type=float, default=900.0, help="stop after the chunk that passes this [s]")
    ap.add_argument("--calls-only", action="store_true", help="skip the run")
    ap.add_argument("--out", default="")
    a = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_platform_name", "cpu")
    import diffrax
    import jax.numpy as jnp
    import numpy as np
    from soromox.systems import GVS, SystemState
    from soromox.systems.components import JointSpec, LinkSpec
    from soromox.systems.gvs import GVSSegment, StrainBasisSpec

    L, D, m, k, beta, beta_r, g = 1.0, 0.1, 1.0, 1.0, 0.1, 0.5, 9.81
    r = D / 2.0
    J = math.pi * D**4 / 64.0
    area = math.pi * r * r
    E = k * L / J
    eta = beta * L / (3.0 * J)
    t_build = time.perf_counter()
    rod = LinkSpec.circular(length=L, radius=r, density=a.rho_line / area,
                            reference_strain=[0, 0, 0, 1, 0, 0], young_modulus=E, poisson_ratio=0.49,
                            material_damping_coefficient=eta)
    r_tip = a.tip_radius if a.tip_radius > 0 else D / math.sqrt(3.0)
    tip = LinkSpec.circular(length=a.tip_length, radius=r_tip, density=m / (math.pi * r_tip**2 * a.tip_length),
                            reference_strain=[0, 0, 0, 1, 0, 0], young_modulus=E, poisson_ratio=0.49)
    segs = [
        GVSSegment(link=rod, joint=JointSpec(type="revolute", axis="z", damping=[[beta_r]]),
                   basis=StrainBasisSpec(type="monomial", strain_selector=("kappa_z",), basis_order=1),
                   num_gauss_points=8),
        GVSSegment(link=tip, joint=JointSpec.fixed(),
                   basis=StrainBasisSpec(type="monomial", strain_selector=[0] * 6, basis_order=0),
                   num_gauss_points=5),
    ]
    s = math.sqrt(0.5)
    robot = GVS.from_segments(segs, gravity=jnp.array([0.0, -g, 0.0]),
                              base_pose=jnp.array([0.0, 0.0, s, s, 0.0, 0.0, 0.0]))
    t_build = time.perf_counter() - t_build
    nq = robot.num_coordinates
    res: dict = {"peer": "SoRoMoX", "version": _version("soromox"), "jax": jax.__version__,
                 "model": (f"GVS: revolute base + kappa_z monomial order 1 + rigid tip disc "
                           f"({a.tip_length * 1e3:g} mm, r = {r_tip * 1e3:.3g} mm)"),
                 "tip_length": a.tip_length, "tip_radius": r_tip, "rho_line": a.rho_line,
                 "nq": int(nq), "build_s": t_build}

    # per-call forward dynamics
    fd = jax.jit(lambda y: robot.forward_dynamics(0.0, y))
    y1 = jnp.array([0.3, 0.8, -0.6, 0.2, -0.4, 0.5])
    t0 = time.perf_counter()
    jax.block_until_ready(fd(y1))
    res["fd_compile_s"] = time.perf_counter() - t0
    res["fd_one_us"] = _time_us(lambda: jax.block_until_ready(fd(y1)))
    rng = np.random.default_rng(0)
    yb = jnp.asarray(np.concatenate([rng.uniform(-2, 2, (a.batch, nq)), rng.normal(size=(a.batch, nq))], 1))
    fdb = jax.jit(jax.vmap(lambda y: robot.forward_dynamics(0.0, y)))
    t0 = time.perf_counter()
    jax.block_until_ready(fdb(yb))
    res["fd_batch_compile_s"] = time.perf_counter() - t0
    res["fd_batch"] = a.batch
    res["fd_batch_us_per_state"] = [v / a.batch for v in _time_us(lambda: jax.block_until_ready(fdb(yb)),
                                                                  repeat=3)]
    tipfk = jax.jit(jax.vmap(lambda q: robot.forward_kinematics(q, s=L)[:2, 3]))
    res["M0"] = np.asarray(robot.inertia_matrix(jnp.zeros(nq))).tolist()
    res["fd_value"] = np.asarray(fd(y1)).tolist()

    if not a.calls_only:
        solver = getattr(diffrax, a.solver)()
        ctrl = diffrax.PIDController(rtol=a.rtol, atol=a.atol)
        y0 = jnp.zeros(2 * nq).at[0].set(a.theta0)
        chunk = min(a.chunk, a.t_final)
        n_save = round(chunk / 0.01) + 1

        def run(t_a: float, y, t_b: float):
            # times and save times as arrays of one shape: the warm-up compiles what the chunks use
            st = SystemState(t=jnp.asarray(t_a), y=y)
            tr = robot.rollout_to(initial_state=st, u=jnp.zeros(robot.num_actuators), t1=jnp.asarray(t_b),
                                  solver_dt=1e-4, save_ts=jnp.linspace(t_a, t_b, n_save), solver=solver,
                                  stepsize_controller=ctrl, max_steps=50_000_000)
            jax.block_until_ready(tr.y)
            return tr

        t0 = time.perf_counter()
        run(0.0, y0, a.warmup)
        first = time.perf_counter() - t0
        ts, ys, wall, t_a, y = [np.zeros(1)], [np.asarray(y0)[None]], 0.0, 0.0, y0
        chunk_walls = []
        n_chunks = max(1, math.ceil(a.t_final / chunk - 1e-9))
        for i in range(n_chunks):
            t_b = a.t_final if i == n_chunks - 1 else (i + 1) * chunk
            t0 = time.perf_counter()
            tr = run(t_a, y, t_b)
            chunk_walls.append(time.perf_counter() - t0)
            wall += chunk_walls[-1]
            ts.append(np.asarray(tr.t)[1:])
            ys.append(np.asarray(tr.y)[1:])
            t_a, y = t_b, tr.y[-1]
            print(f"soromox: t = {t_b:g} s, wall {wall:.1f} s", file=sys.stderr, flush=True)
            if wall > a.max_wall and i < n_chunks - 1:
                break
        q_ts = np.concatenate(ys)[:, :nq]
        tips = np.asarray(tipfk(jnp.asarray(q_ts)))
        res.update({"solver": a.solver, "rtol": a.rtol, "atol": a.atol, "t_final": a.t_final,
                    "t_reached": float(t_a), "chunk": chunk, "warmup_t": a.warmup, "warmup_s": first,
                    "run_s": wall, "chunk_walls": chunk_walls, "t": np.concatenate(ts).tolist(), "tip": tips.tolist(),
                    "q_final": q_ts[-1].tolist()})
    text = json.dumps(res)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text)
    else:
        print(text)
    return 0


def _time_us(fn, *, repeat: int = 5, min_time: float = 0.05):
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t0 >= min_time or n >= 1 << 16:
            break
        n *= 2
    per = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        per.append((time.perf_counter() - t0) / n * 1e6)
    per.sort()
    return [per[len(per) // 2], per[0], per[-1]]


def _version(dist: str) -> str:
    try:
        from importlib.metadata import version

        return version(dist)
    except Exception:  # noqa: BLE001
        return ""


if __name__ == "__main__":
    sys.exit(main())
